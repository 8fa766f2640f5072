# Snapshot of the simulated world after a reset or a step.
std_msgs/Header header

# Environment id (e.g. "doorkey", "fetch_reach").
string env
uint32 episode
uint32 task
uint32 step

# Compact world-model state vector (what the planner and the world model consume).
float64[] state

float64 distance_to_goal
float64 reward
bool terminated
bool truncated

# True when the current task belongs to the training distribution.
bool in_distribution

# A moving obstacle blocked (or shortened) the step that led here (dynamics "moving"; always false
# in a static world and after a reset).
bool collision
# The world did other than the action asked in the step that led here: action noise changed it or
# a moving obstacle blocked it (an interruptible plan's monitor reads it; false after a reset).
bool deviated
