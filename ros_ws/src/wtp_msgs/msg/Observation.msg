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

# SHA-256 of each camera's Image message (its CDR bytes), 32 bytes per camera in `cameras` order:
# the MAC covers them, so an image is as authentic as this message.
uint8[] image_digests

# Authentication (wtp_sim.auth; docs/ros.md "Trust boundary"): the sender's sequence number, strictly
# increasing and near the sender's clock in nanoseconds, and HMAC-SHA256 with the run's key over the
# message with mac zeroed. All zero when the graph runs without a key.
uint64 sequence
uint8[32] mac
