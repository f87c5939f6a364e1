# Per-frame completion of one stage, for lockstep replay (the replayer publishes frame N+1 after the last stage
# reported frame N) and for latency measurement.

# stamp = the source frame's stamp
std_msgs/Header header
# sequence number of the source frame
uint64 sequence
# the stage that finished the frame (e.g. "map", "features")
string stage
# wall-clock time (UNIX seconds) at which the source published the frame; 0 when unknown
float64 source_publish_time
# false when the stage failed on this frame (it still counts as done, so the replay moves on)
bool ok
# empty, or what went wrong
string message
