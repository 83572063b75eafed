# Parameters of the bag recorder (dh_tracker_bag recorder). Load with
# `--ros-args --params-file config/recorder.yaml`; see docs/bags.md.
recorder:
  ros__parameters:
    output: ""                  # bag directory to create ("" : bag_<UTC date_time>)
    topics: ""                  # comma-separated; "" records every topic
    exclude_topics: "/rosout,/parameter_events"
    depth: 10000                # subscription keep-last depth: 5 s at 2 kHz buffered by the DDS
                                # reader while the recorder thread is descheduled
    discovery_period_s: 0.1
    chunk_size_bytes: 786432    # close a chunk at 768 KiB ...
    chunk_interval_s: 0.5       # ... or 0.5 s: at most this much is lost on SIGKILL
    compression: none           # none | zstd | lz4
    fsync: false
    max_duration_s: 0.0         # 0: until SIGINT/SIGTERM
    take_period_s: 0.01         # system time: every topic taken this often (no wake-up per message)
    stats_period_s: 5.0
    subscribe_last: ""          # e.g. /photon_scan: subscribed only after ...
    subscribe_last_after: ""    # ... these (comma-separated) are; graph --record sets both
    subscribe_last_timeout_s: 10.0
