"""dh_tracker_control: the DH-PSF estimator-controller (numpy core) and the tracker node."""
