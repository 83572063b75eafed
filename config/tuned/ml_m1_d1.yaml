# ml tuned by evaluate (budget quick, loop delay m = 1, D = 1 um^2/s): mean T 10.000 s over 50 trajectories of 10 s
instrument:
  ros__parameters:
    background_counts: 1.0
    lobe_radius_nm: 934.2978236123558
    lobe_sigma_nm: 200.0
    n_points: 15
    peak_counts: 25.767371950738454
    rotation_rad_per_nm: 0.001
    scan_radius_nm: 1190.3645027698874
tracker:
  ros__parameters:
    estimator: ml
    k1_nm_per_count: 2.0
    k2_nm_per_count: 2.0
    k3_nm_per_rad: 62.19
    min_peak_separation_rad: 0.7853981633974483
    ml_background_counts: 1.0
    ml_lobe_radius_nm: 934.2978236123558
    ml_lobe_sigma_nm: 200.0
    ml_peak_counts: 25.767371950738454
    ml_velocity_gain: 0.0
    rotation_rad_per_nm: 0.001
    xy_error_sign: 1
    z_error_sign: -1
