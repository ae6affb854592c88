# Settings of recipes/ppo_chunked.py: the fields of its PPOConfig. The top level is the `default` preset; then a
# task's section (`cube_reorientation:`), a preset under `presets` (`--preset quick`) and a `PRESET/TASK` section set
# fields on top, in that order. Flags and `--set FIELD=VALUE` win over all of them.
# Starting values are TorchRL's PPO MuJoCo example (sota-implementations/ppo/config_mujoco.yaml: lr 3e-4, gamma 0.99,
# GAE lambda 0.95, clip 0.2, Adam eps 1e-5, lr annealed to 0) with a batch of 64 envs x 32 steps; nothing here was
# tuned to pass a bound.
task: cube_reorientation
chunks: true
num_envs: 64
steps_per_batch: 32        # frames per batch = num_envs * steps_per_batch
total_frames: 2000000
max_episode_steps: 300     # 6 s at 50 Hz
hidden: [256, 256]
lr: 3.0e-4
anneal_lr: true
gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.2
entropy_coef: 0.0
critic_coef: 0.5
max_grad_norm: 1.0
ppo_epochs: 5
num_minibatches: 4
init_std: 1.0              # the policy's pre-tanh std at initialisation
delta_max: 0.1             # chunked arm: hand residual range (rad), ChunkedActionTransform's default
u_max: 0.25                # chunked arm: chunk-selection range, ChunkedActionTransform's default (see its docstring)
chunk_anchor: qpos         # chunked arm: decode from the observed hand pose (the paper), or `target` (the played target)
min_chunk_steps: 0         # chunked arm: steps a chunk plays before a trigger may replace it (0: the paper, any step)
eval_every: 200000         # frames between evaluations (0: only at the end)
eval_envs: 8
checkpoint_every: 20       # batches between checkpoints (0: only at the end)
video: true                # an MP4 of eval env 0 at every evaluation
# On a CPU, uniform SO(3) goals are out of reach of any run that fits a session: the CPU runs turn the cube within
# +-90 degrees about one of its face axes (docs/envs.md); the gpu preset keeps the paper's uniform goals.
cube_reorientation:
  env_kwargs: {goals: face90}
gpu/cube_reorientation:
  env_kwargs: {goals: uniform}
presets:
  # about 10 minutes on one core of this 2-core machine at ~450 frames/s (measured: docs/rl.md); under heavy
  # load from other jobs it takes longer
  quick:
    num_envs: 32
    steps_per_batch: 32
    total_frames: 245760
    max_episode_steps: 200
    hidden: [128, 128]
    eval_every: 20480
    eval_envs: 16
    checkpoint_every: 20
  default: {}
  # the paper's scale: 4096 envs (the physics still steps on the CPU cores; the networks on the GPU)
  gpu:
    num_envs: 4096
    steps_per_batch: 16
    total_frames: 200000000
    max_episode_steps: 600
    hidden: [512, 256, 128]
    num_minibatches: 8
    eval_every: 5000000
    eval_envs: 64
    checkpoint_every: 50
    device: cuda
    nthread: 16
