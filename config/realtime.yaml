# Overlay for real-time mode: load after graph.yaml. Every node runs on its own 2 kHz
# timer, as hardware would.
instrument:
  ros__parameters:
    clock_mode: realtime
stage:
  ros__parameters:
    clock_mode: realtime
    command_queue_depth: 1
# In real time the loop acts on the newest scan and command only: a backlog of queued ones
# would be stale by the time it is handled (lockstep has one of each in flight anyway).
tracker:
  ros__parameters:
    scan_queue_depth: 1
