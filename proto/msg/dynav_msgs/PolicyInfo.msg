# Metadata of a served policy: the reply of dynav/policy/{name}/info.
std_msgs/Header header
string policy
uint64 version
string preset
float32 a_max
string obs_spec
string obs_spec_hash
string onnx_sha256
string[] input_names
string[] output_names
uint32 max_batch
uint64 served_requests
uint64 served_observations
