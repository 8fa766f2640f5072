# Summary published at the end of each episode.
std_msgs/Header header
string env
uint32 episode
uint32 task
float64 episode_return
uint32 steps
uint32 meta_steps
bool success

# Number of times each option was chosen: reactive, short, medium, long.
uint32[4] option_counts
uint32 fallbacks
