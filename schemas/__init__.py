"""ROS 2 message definitions (terrain_msgs, grid_map_msgs), the CDR codec and the topic names."""
