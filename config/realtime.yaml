# Overlay for real-time mode: load after graph.yaml. Every node runs on its own 2 kHz
# timer, as hardware would.
instrument:
  ros__parameters:
    clock_mode: realtime
stage:
  ros__parameters:
    clock_mode: realtime
