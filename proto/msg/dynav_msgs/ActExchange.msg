# A copy of one answered act query, published by the policy server on
# dynav/policy/{name}/exchange so that recordings hold the observations and the actions.
dynav_msgs/ActRequest request
dynav_msgs/ActReply reply
