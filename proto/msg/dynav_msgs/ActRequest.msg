# A batch of observations for the policy's act queryable (dynav/policy/{name}/act).
uint8 MODE_DETERMINISTIC=0
uint8 MODE_STOCHASTIC=1
std_msgs/Header header
string policy
uint8 mode
uint64 seed
uint32 batch
uint32[] agent_ids
float32[] obstacle_map
float32[] state
float32[] command
