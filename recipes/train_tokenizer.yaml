# Defaults of recipes/train_tokenizer.py (fields of vqace.policies.vqace.training.TrainConfig).
# Unset fields (steps, batch_size, lr, lr_step_epochs, lr_gamma, eval_every, checkpoint_every) come from the preset:
#   small: 1000 steps, batch 256, lr 1e-3 (10x the paper's, for a few-minute CPU run), x0.9 every 10 epochs,
#          2 layers, d_model 32
#   paper: 10000 steps, batch 3072, lr 1e-4, x0.95 every 100 epochs (the authors'), 3 layers, 4 heads, d_model 128,
#          ff 512 (a GPU job)
# The lr schedule is a StepLR stepped once per EPOCH (one pass over the training windows, i.e.
# ceil(train windows / (batch_size * processes)) steps): lr = lr * lr_gamma ** (epoch // lr_step_epochs).
# To override a preset's schedule, set e.g.  lr: 1e-3  lr_step_epochs: 10  lr_gamma: 0.9  (or the flags --lr,
# --lr-step-epochs, --lr-gamma).
dataset: outputs/demo/dataset
output_dir: outputs/tokenizer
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
chunk_from: action  # target chunks: the action column (a glove dataset's is the next state); state: the next states
