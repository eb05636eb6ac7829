# The quantities a pilot watches, for live plots: published on dynav/agent/{id}/flight at the
# control rate by the simulator and by the drone bridge.
std_msgs/Header header
uint32 agent_id
# Horizontal speed, m/s.
float32 speed
# Magnitude of the horizontal acceleration command applied, m/s^2.
float32 accel_cmd
# Horizontal distance to the nearest lidar return the obstacle map counts (within d_max and the
# height band), m; d_max when the newest sub-scan has none.
float32 nearest_return
# Distance from the drone's surface to the nearest obstacle surface, m: the simulator's ground
# truth; NaN where it is not known (a real drone).
float32 clearance
# Horizontal distance to the goal, m; NaN without a goal.
float32 goal_distance
