# The tokenizer of the "chunks from planner demonstrations" experiment (docs/results.md): recipes/train_tokenizer.yaml
# with the shipped REFERENCE's model options (recipes/train_reference.py, PRIOR: causal encoder, residual decoding),
# trained on sampling-MPC episodes of cube reorientation instead of the Leap Motion recordings.
dataset: outputs/mpc_demos/dataset
output_dir: outputs/mpc_demos/tokenizer
preset: small
device: cpu
seed: 0
log_every: 10
val_fraction: 0.25  # share of EPISODES held out (never windows)
split_seed: 0
slowdown: true      # random 0.5-1x slow-down of each chunk
q_noise_std: 0.03   # Gaussian noise on q_t, radians
quantizer: ema_vq
conditional: true
model:
  encoder_causal: true
  decode_residual: true
