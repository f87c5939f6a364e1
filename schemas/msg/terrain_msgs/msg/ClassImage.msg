# Pixel-wise class probabilities of one low-level classifier for one frame (thesis §2.2-2.4, Eq. 5-6).

# stamp = the source frame's stamp; frame_id = the camera's optical frame
std_msgs/Header header
# sequence number of the source frame
uint64 sequence
# wall-clock time (UNIX seconds) at which the source published the frame; 0 when unknown
float64 source_publish_time

# "color" | "texture" (| any other pixel-wise modality)
string modality
# the k classes, in channel order of `probabilities`
string[] class_names
# 32FC<k> image (H, W, k) of posteriors P(C_i | y) per pixel; channels sum to 1 (NaN where not classified);
# height = width = 0 when not sent (terrain/class/<m>/image: the labels only; terrain/class/<m>/posteriors has both)
sensor_msgs/Image probabilities
# mono8 ML labels (Eq. 4), 255 = unknown; height = width = 0 when not sent (then probabilities must be)
sensor_msgs/Image labels
