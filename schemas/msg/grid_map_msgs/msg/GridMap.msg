# grid_map_msgs/GridMap as defined by ANYbotics grid_map's ROS 2 package (grid_map_msgs/msg/GridMap.msg).
# Field names, types and order are that package's, so our CDR is wire-compatible with grid_map's ROS 2 nodes,
# RViz's grid_map plugin and Foxglove. Comments are ours.

# Header (time and frame); stamp = stamp of the source frame that last updated the map.
std_msgs/Header header

# Grid map header.
GridMapInfo info

# Grid map layer names.
string[] layers

# Grid map basic layer names (optional). The basic layers determine which layers from `layers` need to be
# valid in order for a cell of the grid map to be valid.
string[] basic_layers

# Grid map data: one Float32MultiArray per layer, column-major ("column_index", "row_index" dimensions) as
# grid_map_ros writes it.
std_msgs/Float32MultiArray[] data

# Row start index of the circular buffer (default 0).
uint16 outer_start_index

# Column start index of the circular buffer (default 0).
uint16 inner_start_index
