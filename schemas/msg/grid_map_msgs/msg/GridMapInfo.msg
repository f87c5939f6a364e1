# grid_map_msgs/GridMapInfo as defined by ANYbotics grid_map's ROS 2 package (grid_map_msgs/msg/GridMapInfo.msg).
# Field names, types and order are that package's (the ROS 2 version: the header moved to GridMap).

# Resolution of the grid [m/cell].
float64 resolution

# Length in x-direction [m].
float64 length_x

# Length in y-direction [m].
float64 length_y

# Pose of the grid map center in the frame defined in `header` [m].
geometry_msgs/Pose pose
