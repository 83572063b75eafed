# Parameters of the bag player (dh_tracker_bag player). Load with
# `--ros-args --params-file config/player.yaml -p bag:=my_bag`; see docs/bags.md.
player:
  ros__parameters:
    bag: ""                     # bag directory to play (required)
    rate: 1.0                   # speed factor
    loop: false
    start_offset_s: 0.0
    topics: ""                  # comma-separated; "" plays every topic
    remap: ""                   # comma-separated from:=to
    start_paused: false         # resume with the ~/resume service
    clock_hz: 0.0               # > 0: publish the bag time on /clock
    qos_depth: 0                # 0: depth the recorded publishers offered
    wait_for_subscribers: 0
    wait_timeout_s: 30.0
    delay_s: 0.0
    shutdown_when_done: true
    ack_timeout_s: 5.0          # at the end, wait for reliable subscribers to acknowledge
