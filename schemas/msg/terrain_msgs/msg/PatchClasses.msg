# Patch-wise class posteriors of one frame: one modality's classifier (color, texture, range) or a fusion
# method's output (bayes, meta, data; thesis §3.1-3.4, Eq. 17-24).
#
# n = n_patches, k = len(class_names). Per-patch arrays are flat and row-major.

# stamp = the source frame's stamp; frame_id = the frame the ground cells are in (e.g. "odom")
std_msgs/Header header
# sequence number of the source frame
uint64 sequence
# wall-clock time (UNIX seconds) at which the source published the frame; 0 when unknown
float64 source_publish_time

# modality ("color", "texture", "range") or fusion method ("bayes", "meta", "data")
string method
# the k classes, in column order of `posteriors`
string[] class_names
# bit i of `missing` refers to modalities[i] (e.g. color, texture, range)
string[] modalities

# how the patches were made: "ground" or "block" (as PatchFeatures.kind), and their cell edge
string kind
float64 cell_size
# rover pose in header.frame_id when the frame was taken (for distance-weighted voting, Eq. 31)
geometry_msgs/Pose rover_pose

uint32 n_patches
# (n, 2) cell index per patch (as PatchFeatures.cells)
int32[] cells
# (n, 2) cell centres (x, y) in header.frame_id [m]
float32[] cell_centers
# (n, k) posteriors P(C_i | y_t); rows sum to 1; NaN rows where no modality was available
float32[] posteriors
# (n,) ML decision D_t (Eq. 6); 255 = unknown
uint8[] labels
# (n,) calibrated model confidence P(y_t) in [0, 1] (Eq. 34); NaN when unknown
float32[] confidence
# (n,) log mixture density ln f(y_t) of the classified feature; empty when not computed
float32[] log_density
# (n,) bitmask: bit i set = modalities[i] was missing for that patch (e.g. no range data)
uint8[] missing
# the version of a learned model that classified the frame (terrain/class/learned: the near-to-far learner's
# ModelVersion.version, 0 = none yet); 0 for the trained bundle's fixed classifiers and the fusions
uint32 model_version
# why the method did not judge this frame, "" when it did: "<reason>: <detail>" (e.g. "gray_input: a gray image
# into a color model trained on colour images"). An abstaining modality publishes NaN posteriors, labels 255 and NaN
# confidence for every patch; fusion drops it as it drops a modality without data (Eq. 18), and a fusion method
# abstains only when every modality did.
string abstained
# names of the columns of `feature_means` (e.g. H, D, V); empty when the message carries none
string[] feature_names
# (n, len(feature_names)) the modality's pixel features averaged over each patch (Eq. 22-23), float32: the stage that
# computes a modality's pixel features anyway publishes their patch means here (the texture stage its HDV means, for
# data fusion and the near-to-far learner), so no other stage computes them again; empty otherwise
float32[] feature_means
