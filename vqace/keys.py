"""Key names of TensorDicts and dataset features: the one place they are spelled."""

# LeRobot dataset features
STATE = "observation.state"
ACTION = "action"
KEYPOINTS = "observation.keypoints"
TASK = "task"
EPISODE_INDEX = "episode_index"
FRAME_INDEX = "frame_index"
TIMESTAMP = "timestamp"
COMPAT_FILE = "meta/vqace.json"

# Tokenizer TensorDict keys
Q = "q"  # (B, 11) conditioning joint position q_t
ACTION_CHUNK = "action_chunk"  # (B, 50, 11)
TOKENS = "tokens"  # (B, 5) int64 codebook indices
DECODED = "decoded_chunk"  # (B, T, 11)

# Env keys
OBSERVATION = "observation"
HAND_QPOS = "hand_qpos"
HAND_QVEL = "hand_qvel"
OBJECT_POS = "object_pos"
OBJECT_QUAT = "object_quat"
OBJECT_VEL = "object_vel"
GOAL = "goal"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
SUCCESS = "success"
COST = "cost"
CHUNK_MASK = "mask"  # (B, 50) bool, True on valid steps of a chunk window
TOKEN = "token"  # (B,) int64 one code index (short one-token chunk for RL)
ARM_QPOS = "arm_qpos"  # (N, nu - 11) joints driven by the wrist / arm actuators
ARM_QVEL = "arm_qvel"
SUCCESS_COUNT = "success_count"  # (N, 1) int64 successes since the episode began (consecutive successes)
COST_TERMS = "cost_terms"  # nested: one (N, 1) entry per cost term
SIM_STATE = "sim_state"  # (N, nstate) float64 get_state()["physics"] rows (make_env(..., emit_state=True))

# Planner outputs (vqace.policies.mpc), written into every step the planner acts on
MPC_COST = ("mpc", "cost")  # (N, 1) mean per-step cost of the chosen plan over its horizon
MPC_TOKENS = ("mpc", "tokens")  # (N, m) int64 the chosen plan's tokens (latent planners over a discrete tokenizer)
MPC_LATENTS = ("mpc", "latents")  # (N, m, D) the chosen plan's continuous latents (VAE tokenizer)
MPC_PLANNING_MS = ("mpc", "planning_ms")  # (N, 1) wall time of the iteration that made the plan (ms)
MPC_REPLANNED = ("mpc", "replanned")  # (N, 1) bool, True where this step ran a planning iteration
CHUNK_ACTION = "chunk_action"  # (N, 11) nominal a_t of the current action chunk (ChunkedActionTransform)
CHUNK_SELECT = "chunk_select"  # (N, K) chunk-selection state x_s (ChunkedActionTransform)
CHUNK_TRIGGER = "chunk_trigger"  # (N, 1) bool, True where the step decoded a new chunk (ChunkedActionTransform)
EPISODE_SUCCESS = "episode_success"  # (N, 1) bool, success_count > 0: the episode has succeeded (latched)
REWARD_TERMS = "reward_terms"  # nested: one (N, 1) entry per reward term (HandEnv.REWARD_TERMS)
PREV_ACTION = "prev_action"  # (N, nu) the applied control normalised to [-1, 1] of each ctrl range (RL tasks)
GOAL_RELATIVE = "goal_relative"  # (N, G') goal relative to the object: quat diff (reorientation), position (stacking)
FINGERTIP_POS = "fingertip_pos"  # (N, 15) the five fingertip bodies' positions, world frame, thumb first (RL tasks)
POLICY_OBSERVATION = "policy_observation"  # (N, D) the PPO actor's / critic's inputs, concatenated and normalised
EPISODE_REWARD = "episode_reward"  # (N, 1) return so far of the episode (TorchRL RewardSum's key)
STEP_COUNT = "step_count"  # (N, 1) int64 steps so far of the episode (TorchRL StepCounter's key)
