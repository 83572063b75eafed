"""Pure-Python core of dh_tracker_common (no ROS imports)."""
