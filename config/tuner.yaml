# Parameters of the tuner node (PSO tuning, Algorithm 1). Every option of the `tune` command
# is a parameter here, same name (tune --help lists them with units and ranges).
#   install/dh_tracker_tuning/lib/dh_tracker_tuning/tuner --ros-args --params-file config/tuner.yaml
tuner:
  ros__parameters:
    episodes: ["episodes/d_1um2_per_s"]   # bag dirs, dirs of bags or globs; [] = simulated
    output_dir: tuning
    resume: true
    diffusion_um2_per_s: -1.0     # negative: the episodes' D
    duration_s: 0.0               # 0: the episodes' length
    executor: process             # process | serial | dask
    dask_scheduler_address: ""    # tcp://host:8786 for executor dask
    workers: 0                    # 0: os.cpu_count()
    # Algorithm 1 (the paper's settings)
    swarm_size: 64
    max_iter: 150
    stall_iterations: 20          # stop when J improved < function_tolerance in 20 iterations
    function_tolerance: 1.0e-6    # (MATLAB particleswarm's defaults; 0 iterations: off)
    rho_star: 0.9
    max_restarts: 3
    t_val_s: 0.0                  # 0: 9 s for D <= 7 um^2/s, else 1 s
    n_val_episodes: 100           # simulated validation episodes (no validation_episodes)
    alpha: 0.01                   # s per count
    lambda_std: 0.5
    bounds_G: [5.0, 100.0]
    bounds_R_nm: [700.0, 1200.0]
    bounds_n_points: [15.0, 70.0]
    bounds_r_scan_nm: [700.0, 1200.0]
    bounds_k3_nm_per_rad: [10.0, 220.0]
    pso_seed: 0
