# What one wheel measures of the ground under it, besides its leg's vibration (wheels/<wheel>/imu): its sinkage
# estimate (Brooks 2004) and its ground speed, at 10 Hz (thesis §5.2, near-to-far learning).

# stamp = the end of the 0.1 s the values average; frame_id = the wheel's frame (e.g. "front_left_wheel")
std_msgs/Header header
# sinkage below the undisturbed surface [m], >= 0
float32 sinkage
# the wheel's ground speed [m/s]
float32 speed
