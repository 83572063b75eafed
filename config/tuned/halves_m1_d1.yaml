# halves tuned by evaluate (budget quick, loop delay m = 1, D = 1 um^2/s): mean T 9.782 s over 50 trajectories of 10 s
instrument:
  ros__parameters:
    background_counts: 1.0
    lobe_radius_nm: 971.9
    lobe_sigma_nm: 200.0
    n_points: 15
    peak_counts: 22.565
    rotation_rad_per_nm: 0.001
    scan_radius_nm: 1200.0
tracker:
  ros__parameters:
    compensation_loop_gain_xy: 0.24
    compensation_loop_gain_z: 0.07
    delay_compensation: true
    estimator: halves
    k1_nm_per_count: 2.0
    k2_nm_per_count: 2.0
    k3_nm_per_rad: 62.19
    min_peak_separation_rad: 0.7853981633974483
    rotation_rad_per_nm: 0.001
    xy_error_sign: 1
    z_error_sign: -1
