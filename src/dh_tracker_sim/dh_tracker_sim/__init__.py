"""dh_tracker_sim: the simulated instrument (particle, DH-PSF, photon counter), stage and episode
supervisor: everything that knows the ground truth (core + ROS 2 nodes).
"""
