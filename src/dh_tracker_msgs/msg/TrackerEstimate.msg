# The estimator-controller's reading of one photon scan and the command it issued.

uint8 STATE_ACQUIRING=0     # too few photons to trust the error signals
uint8 STATE_LOCKED=1        # error signals in use, stage following the particle
uint8 STATE_LOST=2          # the supervisor declared the particle lost

std_msgs/Header header      # stamp: stamp of the photon scan this estimate answers
uint64 scan_index           # scan_index of that photon scan
float64 e_x                 # lateral x error signal, counts (right half minus left half, signed per xy_error_sign)
float64 e_y                 # lateral y error signal, counts (top half minus bottom half, signed per xy_error_sign)
float64 theta_hat           # estimated lobe angle, rad, in (-pi/2, pi/2]
float64 z_error             # axial error estimate particle - focal plane, m (= -theta_hat / k_theta)
uint32 total_counts         # sum of counts over the scan, counts
geometry_msgs/Point command # stage position commanded in answer to this scan, m
uint8 lock_state            # one of the STATE_* constants
