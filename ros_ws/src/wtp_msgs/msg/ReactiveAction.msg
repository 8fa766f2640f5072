# Action proposed by the reactive (model-free) policy.
std_msgs/Header header
uint32 episode
uint32 step

# Discrete envs: one element holding the action index. Continuous envs: the action vector.
float64[] action

# Policy uncertainty for this state (used by the meta-controller).
float64 uncertainty
