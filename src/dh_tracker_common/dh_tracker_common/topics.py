"""Topic names, types and QoS of the tracker graph: the hardware contract in code.

| topic                  | type                          | from -> to                     | QoS |
|------------------------|-------------------------------|--------------------------------|-----|
| photon_scan            | dh_tracker_msgs/PhotonScan    | instrument -> tracker          | LOOP |
| stage/command          | geometry_msgs/PointStamped    | tracker -> stage               | LOOP |
| stage/state            | geometry_msgs/PointStamped    | stage -> instrument, tracker   | STATE |
| tracker/estimate       | dh_tracker_msgs/TrackerEstimate | tracker -> (bags, plots)  | LOOP |
| particle/ground_truth  | geometry_msgs/PointStamped    | instrument (sim) -> supervisor | LOOP |
| episode/event          | dh_tracker_msgs/EpisodeEvent  | instrument (sim) -> supervisor | EVENTS |
| episode/result         | dh_tracker_msgs/EpisodeResult | supervisor -> (launcher, bags) | EVENTS |
| tuner/progress         | dh_tracker_msgs/TuningProgress | tuner -> (monitors)           | EVENTS |

LOOP: reliable, keep last 20000, volatile. Lockstep needs every message (a lost scan would
stall the loop until the re-send timeout); on loopback reliability costs little. A reliable
keep-last writer overwrites samples a slow reader has not acknowledged, so the writer's
depth (10 s at 2 kHz) is what lets a busy subscriber (supervisor, recorder) that fell
behind get every message repaired: with 1000 (0.5 s) a real-time recording on a loaded
2-core machine kept a quarter of the scans (its reader got no CPU for longer than that).
The loop's own readers keep depth 1 (best effort in real time) and are not repaired. The
lockstep instrument's /clock uses LOOP too (not the customary depth 10, which lost /clock
samples to a recorder stalled for ~10 ms).
STATE: reliable, transient local: a node that starts late still gets the current stage
position, as from a latched topic. The stage's writer keeps the last 1000 states
(STATE_PUBLISHER_QOS), so that a reader that falls behind (a recorder) still gets every one;
the loop's readers keep only the newest (depth 1).
EVENTS: reliable, keep last 100, transient local: episode events and results survive a
subscriber that joins late.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "END_EPISODE_SERVICE",
    "EPISODE_EVENT",
    "EPISODE_RESULT",
    "EVENTS_QOS",
    "GROUND_TRUTH",
    "LOOP_QOS",
    "LOOP_TIMING",
    "PHOTON_SCAN",
    "STAGE_COMMAND",
    "STAGE_STATE",
    "STATE_PUBLISHER_QOS",
    "STATE_QOS",
    "TRACKER_ESTIMATE",
    "TUNER_PROGRESS",
]

PHOTON_SCAN = "photon_scan"
STAGE_COMMAND = "stage/command"
STAGE_STATE = "stage/state"
TRACKER_ESTIMATE = "tracker/estimate"
GROUND_TRUTH = "particle/ground_truth"
EPISODE_EVENT = "episode/event"
EPISODE_RESULT = "episode/result"
END_EPISODE_SERVICE = "instrument/end_episode"
TUNER_PROGRESS = "tuner/progress"
LOOP_TIMING = "loop/timing"           # LoopTiming batches (instrument, real time)

LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATE_PUBLISHER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENTS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
