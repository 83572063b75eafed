# One circular scan of the photon counter: photon counts at n points on a circle
# around the scan centre. This message, stage/command and stage/state form the
# hardware contract: a real FPGA photon counter driver publishes exactly this.

std_msgs/Header header      # stamp: time the scan started; frame_id: frame of `centre` (e.g. "stage")
uint64 scan_index           # scan counter k, +1 per scan, starts at 0 for an episode
uint64 episode_index        # episode counter, +1 each time the instrument resets the episode
geometry_msgs/Point centre  # scan centre, m: x, y lateral (galvo), z = focal plane position (piezo)
float64 radius              # scan circle radius, m
float64[] angles            # angle of each point, rad, counter-clockwise from +x; len == len(counts)
uint32[] counts             # photon counts detected at each point, counts
float64 dwell_time          # dwell time at each point, s
