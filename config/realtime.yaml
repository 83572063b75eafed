# Overlay for real-time mode: load after graph.yaml. Every node runs on its own 2 kHz
# timer, as hardware would.
instrument:
  ros__parameters:
    clock_mode: realtime
    # the tracker reads photon_scan; the supervisor reads loop/timing (100 Hz) instead
    min_scan_subscribers: 1
    min_timing_subscribers: 1
stage:
  ros__parameters:
    clock_mode: realtime
    command_queue_depth: 1
    command_best_effort: true     # no acknowledgement per command (see tracker below)
# In real time the loop acts on the newest scan and command only: a backlog of queued ones
# would be stale by the time it is handled (lockstep has one of each in flight anyway).
tracker:
  ros__parameters:
    scan_queue_depth: 1
    # best-effort reader: the loop acts on the newest scan only, so it needs no repeats,
    # and it saves an acknowledgement (a wake-up of the other process) per scan
    scan_best_effort: true
    # the loop's delay is about one scan in the `separate` layout on 2 cores
    # (docs/performance.md): the delay-compensated command keeps the correction rate of
    # the undelayed loop (lockstep keeps eq. 8, the reference runner's law)
    delay_compensation: true
    # gains for that delay (lockstep with loop_delay_scans: 1, 16 seeds x 60 s, D = 1:
    # 3 of 16 lost with these, 7 of 16 with the paper's 2 / 2 / 62.19; 1 of 16 undelayed)
    k1_nm_per_count: 3.0
    k2_nm_per_count: 3.0
    k3_nm_per_rad: 100.0
    compensation_loop_gain_xy: 0.36    # a = K J: 0.24 per 2 nm/count, 0.07 per 62.19 nm/rad
    compensation_loop_gain_z: 0.113
# In real time the supervisor regenerates the ground truth from the episode's seed and
# takes the scans' centres and counts from loop/timing: the instrument then skips a 2 kHz
# publish nobody else needs (a recorder still gets it), and no 2 kHz stream goes to a
# process off the loop (a reader at normal scheduling that fell behind made the loop's
# writers repair it in bursts: stalls of 20-200 ms).
supervisor:
  ros__parameters:
    truth_from_seed: true
# The live view likewise (graph --viewer): its particle from the seed and its scan centres
# from loop/timing, so that it reads no 2 kHz topic.
sim_viewer:
  ros__parameters:
    truth_from_seed: true
