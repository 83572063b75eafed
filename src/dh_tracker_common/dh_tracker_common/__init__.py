"""dh_tracker_common: the hardware contract (topic names, QoS, units on the wire) and the node
helpers every node shares (parameter tables, validation errors, node runners).
"""
