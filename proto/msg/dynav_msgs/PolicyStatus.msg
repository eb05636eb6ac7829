# Events of a policy server for one policy, on dynav/policy/{name}/status.
uint8 EVENT_SERVING=0
uint8 EVENT_LOADED=1
uint8 EVENT_REFUSED=2
uint8 EVENT_STOPPED=3
std_msgs/Header header
string policy
uint8 event
uint64 version
string detail
