# halves Theta given to evaluate (--params-file theta_m0.json; not tuned in that run), evaluated at loop delay m = 1, D = 10 um^2/s: mean T 0.023 s over 50 trajectories of 10 s
# Theta: the medium-budget tuning at m = 0 (docs/REPRODUCTION.md), which did better at m = 1 than the quick tuning at m = 1 on 50 validation trajectories (docs/REPRODUCTION.md)
instrument:
  ros__parameters:
    background_counts: 1.0
    lobe_radius_nm: 750.162851
    lobe_sigma_nm: 200.0
    n_points: 17
    peak_counts: 44.690214
    rotation_rad_per_nm: 0.001
    scan_radius_nm: 946.825714
tracker:
  ros__parameters:
    compensation_loop_gain_xy: 0.24
    compensation_loop_gain_z: 0.24762823605081205
    delay_compensation: true
    estimator: halves
    k1_nm_per_count: 2.0
    k2_nm_per_count: 2.0
    k3_nm_per_rad: 220.0
    min_peak_separation_rad: 0.7853981633974483
    rotation_rad_per_nm: 0.001
    xy_error_sign: 1
    z_error_sign: -1
