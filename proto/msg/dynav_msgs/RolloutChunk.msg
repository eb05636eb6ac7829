# Experience of one rollout worker (worker -> learner), on dynav/train/rollout/{worker}.
# `steps` (T) decisions of `n_envs` (N) environments, step-major: entry t * N + e.
# Observations follow the policy contract; actions are network units in [-1, 1] (accel / a_max).
uint8 OUTCOME_SUCCESS=0
uint8 OUTCOME_COLLISION=1
uint8 OUTCOME_TIMEOUT=2
std_msgs/Header header
string worker
uint64 seq
string policy
uint32 n_envs
uint32 steps
float32[] obstacle_map
float32[] state
float32[] command
float32[] action
float32[] log_prob
float32[] value
float32[] reward
uint8[] terminated
uint8[] truncated
uint64[] policy_version
float32[] bootstrap_value
uint8[] episode_outcome
float32[] episode_return
uint32[] episode_steps
float32[] episode_speed
# Privileged observations for an asymmetric critic (privileged_len P = 0: none): T * N * P values,
# and the observation after the last step (N maps, states, commands and privileged observations).
uint32 privileged_len
float32[] privileged
float32[] bootstrap_obstacle_map
float32[] bootstrap_state
float32[] bootstrap_command
float32[] bootstrap_privileged
float32[] reward_parts
