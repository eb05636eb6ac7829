# Reply to an ActRequest: one action per observation, or an error.
uint8 STATUS_OK=0
uint8 STATUS_BAD_REQUEST=1
uint8 STATUS_UNKNOWN_POLICY=2
uint8 STATUS_OVERLOADED=3
uint8 STATUS_INTERNAL=4
std_msgs/Header header
uint8 status
string error
string policy
uint64 policy_version
uint32 batch
uint32[] agent_ids
float32[] accel
float32[] log_prob
float32[] value
uint64 queue_ns
uint64 inference_ns
