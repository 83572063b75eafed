"""dh_tracker_bringup: the graph description, the graph command, the component container and the
launch file.
"""
