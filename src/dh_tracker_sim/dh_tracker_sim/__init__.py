"""dh_tracker_sim: simulated DH-PSF tracking instrument and stage (core + ROS 2 nodes)."""
