# Start or end of a simulated episode (sim-only topic, like the ground truth).

uint8 EVENT_START=0         # a new episode begins with scan_index 0
uint8 EVENT_END=1           # the episode ended (duration reached or ended on request)

std_msgs/Header header      # stamp: time of the event
uint64 episode_index        # episode counter
uint64 seed                 # seed of the episode's random streams
float64 diffusion_coefficient  # D, m^2/s
float64 duration            # planned episode length, s
uint64 scans                # scans published in this episode so far
uint8 event                 # one of the EVENT_* constants
