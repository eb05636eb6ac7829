# A new model for the policy servers (learner -> servers), on dynav/policy/{name}/update.
std_msgs/Header header
string policy
uint64 version
string sha256
uint8[] onnx
