# Action proposed by the reactive (model-free) policy.
std_msgs/Header header
uint32 episode
uint32 step

# Discrete envs: one element holding the action index. Continuous envs: the action vector.
float64[] action

# Policy uncertainty for this state (used by the meta-controller).
float64 uncertainty

# Messages the answering node refused so far (forged or replayed): shown in the run's summary.
uint32 refused

# Authentication (wtp_sim.auth; docs/ros.md "Trust boundary"): the sender's sequence number, strictly
# increasing and near the sender's clock in nanoseconds, and HMAC-SHA256 with the run's key over the
# message with mac zeroed. All zero when the graph runs without a key.
uint64 sequence
uint8[32] mac
