# The near-to-far learner's remote head after it took in one frame (thesis §5.2): the wheels label the cells the
# cameras saw, a softmax head on the patches' colour and texture features learns from them. One message per
# features frame (the version unchanged when the frame brought no update), so a classify stage knows which version
# belongs to each frame and a replay reproduces them.
#
# d = n_features, k = len(class_names); arrays are row-major; the model arrays are empty while version = 0.

# stamp = the features frame taken in; frame_id = the frame the cells are in (e.g. "odom")
std_msgs/Header header
# sequence number of that frame
uint64 sequence
# wall-clock time (UNIX seconds) at which the source published the frame; 0 when unknown
float64 source_publish_time

# numbered from 1 by each update; 0 = no model yet (fewer than 2 classes labelled)
uint32 version
string[] class_names
uint32 n_features
# (d, k) weights and (k,) intercepts of the softmax on standardised features (x - mean) / scale
float64[] coef
float64[] intercept
float64[] mean
float64[] scale

# the edge of the cells [m]; cells whose camera features are remembered, and of them those a wheel has labelled
float64 cell_size
uint32 n_seen
uint32 n_labelled
# the wheel labels taken in with this frame: (m, 2) cell indices, (m,) the wheels' class (255: the cameras never
# saw the cell, nothing learned) and confidence in [0, 1]
int32[] labelled_cells
uint8[] labelled_classes
float32[] labelled_confidence
# CPU time of this frame's update [ms]; 0 without one (not part of the model: a replay's differs)
float64 update_ms
