# Summary published at the end of each episode.
std_msgs/Header header
string env
uint32 episode
uint32 task
# Episode seed (start/goal variant, action noise; the task too when it was drawn).
int64 seed
float64 episode_return
uint32 steps
uint32 meta_steps
bool success

# Number of times each option was chosen: reactive, short, medium, long.
uint32[4] option_counts
uint32 fallbacks
# World steps a moving obstacle blocked (dynamics "moving"; 0 in a static world).
uint32 collisions
# Plan searches the arbiter cancelled (asynchronous planning's action goals: timed out, or the
# episode ended while the plan was made).
uint32 cancellations
# Interruptible plans (interrupt true): meta-steps that continued a running plan (not in
# option_counts), and decisions that interrupted one.
uint32 continues
uint32 interruptions

# False when the episode was cut short because a node of the graph was lost.
bool complete
# Why the episode is not a valid episode of its run (e.g. a foreign reset); empty when valid.
string invalid_reason
