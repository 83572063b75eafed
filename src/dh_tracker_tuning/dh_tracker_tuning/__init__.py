"""dh_tracker_tuning: closed-loop evaluation of the tracker on episodes and PSO tuning of its
hyperparameters (core + tuner node + commands).
"""
