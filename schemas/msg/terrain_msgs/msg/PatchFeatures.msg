# Patch-wise features of one stereo frame (features service -> classifiers, data fusion; thesis §2.3-2.5, §3.4).
#
# n = n_patches. Per-patch arrays are flat and row-major: an (n, c) matrix is stored as n*c values, patch after
# patch. Numeric arrays stay numpy arrays in rosbags (never Python lists).

# stamp = the source frame's stamp; frame_id = the frame the ground cells are in (e.g. "odom").
std_msgs/Header header
# sequence number of the source frame
uint64 sequence
# wall-clock time (UNIX seconds) at which the source published the frame; 0 when unknown
float64 source_publish_time

# how the patches were made
string KIND_GROUND=ground
string KIND_BLOCK=block
# "ground": 20 cm ground cells from 3-D points; "block": image blocks (no range data, mono)
string kind
# cell edge: metres for "ground", pixels for "block"
float64 cell_size
# rover pose in header.frame_id when the frame was taken (for distance-weighted voting, Eq. 31)
geometry_msgs/Pose rover_pose

uint32 n_patches
# (n, 2) cell index per patch: (floor(x / cell_size), floor(y / cell_size)) for "ground", (row, col) for "block"
int32[] cells
# (n,) pixels per patch (N of Eq. 17, 23, 25)
uint32[] pixel_counts

# false for a mono frame / failed stereo: range_features is then all NaN
bool has_range
# names of the range features (e.g. azimuth, inclination, step_height of Eq. 13)
string[] range_names
# (n, len(range_names)) range features; NaN where a patch has no usable range data
float32[] range_features
# names of the color channels (e.g. r, g, b)
string[] color_names
# (n, len(color_names)) mean color per patch (Eq. 22), intensity in [0, 1]
float32[] color_means
# names of the texture features (e.g. H, D, V); empty when the texture stage sends the texture means instead (its
# PatchClasses.feature_means: a stream that runs a texture classifier computes the HDV features there only)
string[] texture_names
# (n, len(texture_names)) mean texture features per patch (Eq. 23)
float32[] texture_means

# optional pixel -> patch map: 32SC1 image of patch ids (-1 = no patch); height = width = 0 when not sent
sensor_msgs/Image patch_ids
# the left camera_info the features stage rectified the left image with (raw K, D, R, P, as the source sent it):
# patch_ids are in the pixels of its rectified image, so a stage that decodes the left image itself rectifies it with
# this calibration first; width = height = 0 when the image came rectified (image_rect, or D = 0, R = I, P = K)
sensor_msgs/CameraInfo camera_info
