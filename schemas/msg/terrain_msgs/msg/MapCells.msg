# World cells of the successive-frame map (thesis §4.4.1, Eq. 29-34), with their full accumulated state: the
# cells that left the rover-centred window this frame ("evicted", written out rather than lost) or a snapshot of
# the window ("snapshot", e.g. at shutdown, so a restarted map can resume).
#
# m = n_cells, k = len(class_names), q = len(methods). Per-cell arrays are flat and row-major.

# stamp = the stamp of the source frame that caused the write-out; frame_id = the map's world frame
std_msgs/Header header
# sequence number of that source frame
uint64 sequence
# wall-clock time (UNIX seconds) at which the source published that frame; 0 when unknown
float64 source_publish_time

string REASON_EVICTED=evicted
string REASON_SNAPSHOT=snapshot
# "evicted" | "snapshot"
string reason
# cell edge [m]
float64 cell_size
# the k classes
string[] class_names
# successive-frame methods of `labels` columns (majority, weighted_distance, weighted_posterior, confidence)
string[] methods

uint32 n_cells
# (m, 2) world cell indices (floor(x / cell_size), floor(y / cell_size))
int64[] cells
# (m,) frames in which the cell was observed
int32[] observations
# (m,) sequence number of the last frame that observed the cell
int64[] last_seen
# (m, k) vote counts W(C_i) (Eq. 29-30)
int32[] votes
# (m, k) sequence number of the last vote for each class (-1 = never), for the tie rule of Eq. 30
int64[] vote_sequence
# (m, k) distance-weighted votes (Eq. 31)
float64[] distance_votes
# (m, k) posterior-weighted votes (Eq. 32)
float64[] posterior_votes
# (m, k) confidence sums sum_t P(y_t) P(C_i | y_t) (Eq. 34)
float64[] confidence_sums
# (m, q) fused label of each cell by each method; 255 = unknown
uint8[] labels
