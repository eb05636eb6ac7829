# Transforms between frames: on dynav/agent/{id}/tf, the world -> body transform of the agent.
geometry_msgs/TransformStamped[] transforms
