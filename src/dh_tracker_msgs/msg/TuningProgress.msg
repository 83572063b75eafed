# Progress of a PSO tuning run (Algorithm 1), published by the tuner on tuner/progress
# after every PSO iteration, refinement evaluation and validation, and once when done.

uint8 PHASE_PSO=0               # particle swarm iterations
uint8 PHASE_REFINE=1            # local refinement, episodes held fixed
uint8 PHASE_VALIDATE=2          # validation on fresh episodes finished (rho set)
uint8 PHASE_DONE=3              # tuning finished; the fields describe the result

std_msgs/Header header          # stamp: wall time of the report
uint8 phase                     # one of PHASE_*
uint32 attempt                  # 0 for the first run, i for the i-th restart
uint32 max_attempts             # 1 + R_max
uint32 iteration                # PSO iterations done in this attempt (REFINE: evaluations)
uint32 max_iter                 # PSO iteration budget
float64 best_j                  # best J = E[T] - alpha E[C] - lambda Std(T) so far, s
float64 best_g                  # G of the best Theta: counts at a lobe centre per scan point
float64 best_r                  # R of the best Theta, m
uint32 best_n_circle_pts        # n_CirclePts of the best Theta, scan points
float64 best_r_scan             # r_scan of the best Theta, m
float64 best_k3                 # k_3 of the best Theta, m/rad
float64 rho                     # validation success rate in [0, 1]; NaN until validated
uint64 evaluations              # Theta vectors evaluated so far (each on every training episode)
float64 elapsed                 # wall time since the tuning (re)started, s
