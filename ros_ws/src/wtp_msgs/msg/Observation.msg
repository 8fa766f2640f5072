# The reactive policy's observation of one decision state. Its camera images travel on
# /wtp/sim/camera/<name> (sensor_msgs/Image) with the same header stamp; this message names them
# and carries the vector part.
std_msgs/Header header
uint32 episode
uint32 step

# Cameras of this observation, in the env's order (topics /wtp/sim/camera/<name>).
string[] cameras

# The vector part of the observation, flattened (empty for image-only observations).
float32[] vector
