"""dh_tracker_control: DH-PSF estimator-controller, evaluation and tuning (core + ROS 2 nodes)."""
