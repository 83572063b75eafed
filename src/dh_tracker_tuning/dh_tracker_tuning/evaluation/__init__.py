"""The paper's Fig. 4 / Fig. 5 pipeline and what goes past it (no ROS imports).

* :mod:`.stats`: intervals and the paper's histogram bins;
* :mod:`.trajectories`: Brownian, drift and confinement generators, ``.npy``/CSV loader;
* :mod:`.crb`: Cramér-Rao bound of one scan and the mean T a loop at that precision reaches;
* :mod:`.pipeline`: per-D tuning (Algorithm 1 on episode bags) and N-trajectory evaluation,
  checkpointed per (estimator, D); ``results.json`` / ``results.csv``;
* :mod:`.figures`: Fig. 4 and Fig. 5 in the paper's layout;
* :mod:`.cli`: the ``evaluate`` command.
"""
