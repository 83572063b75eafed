# Parameters of the tracker graph (ROS 2 params file). Every node reads its own section;
# `/**` applies to all. Load with `--ros-args --params-file config/graph.yaml`.
# Defaults are the paper's Fig. 4 example under the project's reading
# (docs/paper_study.md): the paper's R = 1200 nm is the scan radius, its r_scan = 971.9 nm
# the lobe distance, k_theta = 0.001 rad/nm, z sign -1.
/**:
  ros__parameters:
    rate_hz: 2000.0
    rotation_rad_per_nm: 0.001   # k_theta: instrument's PSF and tracker's z_error report

instrument:
  ros__parameters:
    clock_mode: lockstep          # lockstep | realtime
    seed: 0
    diffusion_um2_per_s: 1.0
    peak_counts: 22.565           # G
    lobe_radius_nm: 971.9
    lobe_sigma_nm: 200.0
    background_counts: 1.0        # N_B
    n_points: 15
    scan_radius_nm: 1200.0
    episode_duration_s: 10.0
    episodes: 1
    shutdown_when_done: true

stage:
  ros__parameters:
    clock_mode: lockstep
    bandwidth_xy_hz: 0.0          # 0: ideal galvo
    bandwidth_z_hz: 0.0           # 0: ideal piezo
    travel_xy_nm: 100000.0
    travel_z_nm: 100000.0

tracker:
  ros__parameters:
    k1_nm_per_count: 2.0
    k2_nm_per_count: 2.0
    k3_nm_per_rad: 62.19
    xy_error_sign: 1
    z_error_sign: -1

supervisor:
  ros__parameters:
    gamma_nm: 500.0
    end_episode_on_loss: true
    background_counts: 1.0
