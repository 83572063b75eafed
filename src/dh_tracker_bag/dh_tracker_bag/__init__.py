"""Record, replay, inspect and recover rosbag2 MCAP bags (rosbags + mcap, no rosbag2)."""
