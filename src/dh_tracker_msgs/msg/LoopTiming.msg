# Timing of the closed loop over a batch of consecutive scans of one episode.
#
# The loop's timing model: the command answering scan k acts on scan k + 1 + m, for the
# declared pipeline delay m (loop_delay_scans). A command that has not arrived by the start
# of its scan is a deadline miss: the stage holds its last position for that scan.
# Published by the instrument (simulated or real) in batches of at most ~100 per second,
# so that watching the loop costs it nothing per scan.

std_msgs/Header header          # stamp: start time of the batch's first scan
uint64 episode_index            # episode counter (as in PhotonScan)
uint64 first_scan_index         # scan_index of the first scan in this batch
uint32 loop_delay_scans         # m: declared pipeline delay, scans
int64[] command_scan_index      # per scan: index of the scan whose command positioned the stage (-1: none yet)
bool[] deadline_missed          # per scan: the command due for this scan had not arrived; the stage held
float64[] slack                 # per scan: time from the due command's arrival to its deadline, s (negative: late; NaN: not arrived)

# Where each scan was measured and what it counted, so that a watcher of the episode (the
# simulator's supervisor) needs this 100 Hz stream, not the 2 kHz photon_scan. Empty where
# the publisher does not fill them (a hardware driver need not).
float64[] scan_centre_x         # per scan: x of the scan centre (the stage position it was measured at), m
float64[] scan_centre_y         # per scan: y, m
float64[] scan_centre_z         # per scan: z, m
uint32[] total_counts           # per scan: photons counted over all its points
uint32 points_per_scan          # scan points per scan (0: not filled)
