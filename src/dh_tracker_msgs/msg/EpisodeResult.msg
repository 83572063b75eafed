# Summary of one closed-loop tracking episode (published by the supervisor).

std_msgs/Header header          # stamp: time the episode ended
uint64 episode_index            # episode counter
uint64 seed                     # seed of the episode's random streams
float64 diffusion_coefficient   # D, m^2/s
float64 duration                # episode length simulated, s
float64 tracking_time           # T_track: time until |x_s - x_p| first exceeded gamma, s (= duration if never)
bool lost                       # true if |x_s - x_p| exceeded gamma before the episode ended
uint64 scans                    # number of scans in the tracked part of the episode
float64 error_xy                # E_xy: mean lateral distance stage-particle over the tracked part, m
float64 error_xyz               # E_xyz: mean 3D distance stage-particle over the tracked part, m
float64[3] mae                  # mean absolute error per axis x, y, z over the tracked part, m
float64 mean_counts_per_scan    # C-bar: mean total counts per scan, counts
float64 count_rate              # mean detected count rate, counts/s
uint32 loop_delay_scans         # m: the loop's declared delay, scans (the command answering scan k acts on scan k + 1 + m)
uint64 deadline_misses          # scans of the tracked part whose command had missed its deadline (the stage held; real time)
float64 max_lateness            # the latest of those commands' lateness, as far as it was known, s (0: none known)
