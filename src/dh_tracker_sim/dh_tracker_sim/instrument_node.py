"""instrument: simulated particle + DH-PSF + photon counter, publishing one scan per period.

The loop's timing model (both clock modes; docs/hardware_contract.md has the picture): the
command answering scan k acts on scan k + 1 + m, for the declared pipeline delay
m = ``loop_delay_scans``. Scan j is measured at the stage state answering scan
max(0, j - 1 - m); scan 0 at the episode's start position.

Clock modes (``clock_mode``):

* ``lockstep``: the instrument is the clock master. It publishes /clock, the particle's
  ground truth and scan k, then waits for the stage state answering scan k (its stamp is
  scan k's stamp) before it measures scan k+1 (at the state answering scan k - m).
  Deterministic at any machine speed; no deadline is ever missed.
* ``realtime``: an episode starts by *locking on*: scan 0 (the particle at its start, the
  stage at the start position) is published again, identical, each time the stage state
  answering it comes back (re-sent every ``lock_timeout_s`` while none comes),
  ``lock_on_scans`` times, so the loop instrument -> tracker -> stage -> instrument is
  closed and warm before the particle moves. From then on scan j is due at
  t_lock + j T (T = 1 / rate_hz), stamped with that time, as a hardware photon
  counter would produce it, and measured at the stage state answering scan
  max(0, j - 1 - m) if that state had arrived by scan j's due time (its *deadline*). If it
  had not, the scan is a **deadline miss**: counted, the stage held at the previous
  scan's position (as a scan-synchronous driver holds the galvo), and the state's
  lateness recorded when it comes. Whenever no deadline is missed, the episode is the
  lockstep episode with the same m, count for count; with its misses given to lockstep as
  ``hold_scans`` (the stage held at the previous scan's position at those scans), as long
  as the tracker answered every scan. A backlog of more than
  ``max_catch_up_scans`` is dropped and counted (one warning per episode).
  ``particle/ground_truth`` is built only while someone subscribes.

Every scan's timing (the scan whose command positioned the stage, deadline missed, slack)
goes out on ``loop/timing`` (dh_tracker_msgs/LoopTiming) in batches of rate_hz / 100 scans.

Per-scan work avoids numpy's per-call overhead (core.instrument.SingleScanMeasurer);
photon_scan and the ground truth are published as CDR bytes packed into buffers kept per
episode and stage/state is taken raw (dh_tracker_common.core.cdr: the same messages on the
wire without rclpy's message conversion); DH_TRACKER_PROFILE=<folder> records per-callback
timings (ros_params.CallbackTiming).
"""

from __future__ import annotations

import copy
import math
import threading
import time
from array import array
from collections import deque
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from dh_tracker_common import topics
from dh_tracker_common.conversions import ns_to_stamp
from dh_tracker_common.core.cdr import (
    PhotonScanPacker,
    PointStampedPacker,
    unpack_point_stamped,
)
from dh_tracker_common.core.validation import ConfigError, check_range
from dh_tracker_common.params import (
    M_PER_NM,
    CallbackTiming,
    Param,
    declare,
    run_node,
    validate_changes,
)
from dh_tracker_common.unpack import unpack_or_log
from dh_tracker_msgs.msg import EpisodeEvent, EpisodeResult, LoopTiming, PhotonScan
from dh_tracker_msgs.srv import EndEpisode

from .core.config import MotionConfig, PsfConfig, ScanConfig
from .core.instrument import SingleScanMeasurer
from .core.physics import brownian_trajectory_nm, scan_angles_rad

__all__ = ["INSTRUMENT_PARAMS", "Instrument", "finished", "main"]

INSTRUMENT_PARAMS = (
    Param("seed", 0, "seed of episode 0's random streams; episode i uses seed + i", 0, 2**62),
    Param("diffusion_um2_per_s", 1.0, "particle diffusion coefficient D, um^2/s", 0.0, 1000.0),
    Param("rate_hz", 2000.0, "scans per second (controller update rate)", 1.0, 1e5,
          read_only=True),
    Param("peak_counts", 22.565, "G: expected counts at a lobe centre per scan point", 0.0, 300.0),
    Param("lobe_radius_nm", 971.9, "distance from the particle to each lobe centre, nm",
          1.0, 1e5),
    Param("lobe_sigma_nm", 200.0, "sigma_DH: standard deviation of each lobe, nm", 1.0, 1e5),
    Param("rotation_rad_per_nm", 0.001, "k_theta: lobe rotation per nm of defocus, rad/nm",
          1e-9, 10.0),
    Param("background_counts", 1.0, "N_B: background counts per scan point", 0.0, 50.0),
    Param("n_points", 15, "scan points per circular scan", 3, 1024),
    Param("scan_radius_nm", 1200.0, "scan circle radius, nm", 1.0, 1e5),
    Param("clock_mode", "lockstep", "how scans are paced", choices=("lockstep", "realtime"),
          read_only=True),
    Param("episode_duration_s", 10.0, "length of each episode, s", 1e-3, 1e5),
    Param("episodes", 1, "episodes to run before stopping (0: run forever)", 0, 2**31),
    Param("shutdown_when_done", True, "exit the process after the last episode"),
    Param("wait_for_graph", True,
          "start only once min_scan_subscribers subscribe and a stage publishes"),
    Param("min_scan_subscribers", 2,
          "photon_scan subscribers to wait for (tracker and supervisor)", 0, 1000),
    Param("min_timing_subscribers", 0,
          "loop/timing subscribers to wait for (real time: the supervisor, which reads the "
          "scans' centres and counts there)", 0, 1000),
    Param("resend_timeout_s", 0.5,
          "lockstep: re-publish the pending scan if no stage state answers within this time, s",
          1e-3, 60.0),
    Param("frame_id", "stage", "frame of the scan centre and the ground truth"),
    Param("progress_period_s", 10.0,
          "lockstep: log the episode's progress this often (wall time), s (0: never)",
          0.0, 86400.0),
    Param("max_catch_up_scans", 200,
          "realtime: scans a late timer measures at once; a larger backlog is dropped",
          1, 100_000),
    Param("lock_timeout_s", 0.1,
          "realtime: re-send the lock-on scan if its stage state has not come back, s",
          1e-3, 60.0),
    Param("lock_on_scans", 50,
          "realtime: round trips of the lock-on scan before the episode's clock starts (the "
          "particle is held meanwhile; they warm up every process of the loop)", 1, 100_000),
    Param("loop_delay_scans", 0,
          "m: the command answering scan k acts on scan k + 1 + m (the loop's declared "
          "pipeline delay; in real time a command later than that is a deadline miss and "
          "the stage holds)", 0, 10_000, read_only=True),
    Param("hold_scans", (),
          "lockstep: scans measured at the previous scan's stage position, as a deadline "
          "miss holds the stage in real time (in every episode; empty: none). With a "
          "real-time episode's missed scans (loop/timing's deadline_missed) lockstep "
          "replays that episode, its misses included", 1, 2**31, read_only=True),
    Param("result_timeout_s", 30.0,
          "after the last episode, wait at most this long for its episode/result (when a "
          "node, the supervisor, publishes results) before the process exits, s (0: do "
          "not wait)", 0.0, 86400.0),
)


#: stage/state samples the instrument's reader keeps until its executor takes them
STATE_READER_DEPTH = 100
#: real time: the period of the timer that starts episodes and re-sends an unanswered
#: lock-on scan, s. The lock-on round trips themselves are answered from the stage state's
#: callback; during an episode the timer has nothing to do, so it runs at 50 Hz (at 500 Hz
#: it woke the executor ~500 times a second for nothing, beside the 2 kHz loop).
LOCK_ON_TICK_S = 0.02

#: after the last episode: wait at most this long for subscribers to acknowledge, s
ACK_TIMEOUT_S = 5.0


def build_config(values: dict[str, Any]) -> tuple[PsfConfig, ScanConfig, MotionConfig]:
    """Core configuration from parameter values; raises ConfigError when invalid."""
    psf = PsfConfig(peak_counts=values["peak_counts"], lobe_radius_nm=values["lobe_radius_nm"],
                    lobe_sigma_nm=values["lobe_sigma_nm"],
                    rotation_rad_per_nm=values["rotation_rad_per_nm"],
                    background_counts=values["background_counts"])
    scan = ScanConfig(n_points=values["n_points"], scan_radius_nm=values["scan_radius_nm"],
                      rate_hz=values["rate_hz"])
    motion = MotionConfig(diffusion_um2_per_s=values["diffusion_um2_per_s"])
    check_range("episode_duration_s", values["episode_duration_s"], 0.0, 1e5, low_open=True)
    if values["clock_mode"] != "lockstep" and values["hold_scans"]:
        raise ConfigError(f"hold_scans = {list(values['hold_scans'])} is a lockstep parameter; "
                          "expected none in real time, where the stage holds on the loop's "
                          "own deadline misses")
    return psf, scan, motion


class Instrument(Node):
    """Simulated photon-counting instrument; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("instrument", **kwargs)
        values = declare(self, INSTRUMENT_PARAMS)
        self._psf, self._scan, self._motion = build_config(values)
        self._measurer = SingleScanMeasurer(self._psf, self._scan)
        self._values = values
        validate_changes(self, INSTRUMENT_PARAMS, build_config, self._apply)
        self._lockstep = values["clock_mode"] == "lockstep"
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._lock = threading.Lock()   # realtime: the pacing thread vs the executor's

        self._scan_pub = self.create_publisher(PhotonScan, topics.PHOTON_SCAN, topics.LOOP_QOS)
        self._truth_pub = self.create_publisher(PointStamped, topics.GROUND_TRUTH, topics.LOOP_QOS)
        self._event_pub = self.create_publisher(EpisodeEvent, topics.EPISODE_EVENT,
                                                topics.EVENTS_QOS)
        # /clock keeps LOOP_QOS's 1000 samples like every loop topic: with the usual depth
        # 10, a recorder that falls 5 ms behind (a busy machine) lost /clock samples the
        # writer had already overwritten (test_graph_record_keeps_every_message...).
        self._clock_pub = self.create_publisher(ClockMsg, "/clock", topics.LOOP_QOS) \
            if self._lockstep else None
        self._loop_timing_pub = self.create_publisher(LoopTiming, topics.LOOP_TIMING,
                                                      topics.LOOP_QOS)
        self._timing = timing = CallbackTiming.from_env(self.get_name())
        self._send_scan = timing.wrap("publish photon_scan", self._scan_pub.publish)
        self._send_truth = timing.wrap("publish ground_truth", self._truth_pub.publish)
        self._measure = timing.wrap("measure (core)", self._measurer.counts)
        # Every state counts (each answers its own scan): a reader keeping only the last one
        # lost the older of two states that came together.
        state_qos = copy.copy(topics.STATE_QOS)
        state_qos.depth = STATE_READER_DEPTH
        self._state_sub = self.create_subscription(
            PointStamped, topics.STAGE_STATE, timing.wrap("on_state", self._on_state),
            state_qos, raw=True)
        self.create_service(EndEpisode, topics.END_EPISODE_SERVICE, self._on_end_request)
        # (episode, seed) of the results published so far: the process exits once the last
        # episode's result is out, so a launch that ends with this process has the result
        self._reported: set[tuple[int, int]] = set()
        self.create_subscription(EpisodeResult, topics.EPISODE_RESULT,
                                 lambda r: self._reported.add((r.episode_index, r.seed)),
                                 topics.EVENTS_QOS)
        self._done_ns = 0              # steady time the last episode ended

        self._stage_nm = [0.0, 0.0, 0.0]
        self._start_nm = [0.0, 0.0, 0.0]   # the stage position an episode started at
        self._state_stamp_ns = -1
        # the loop's declared delay m: the command answering scan k acts on scan k + 1 + m
        self._delay = int(values["loop_delay_scans"])
        # lockstep: positions answering the last m + 1 scans
        self._delayed: deque[list[float]] = deque(maxlen=self._delay + 1)
        # realtime: the states answering this episode's scans, by scan index: (first arrival
        # steady ns, position nm); the position held on a deadline miss and the index of
        # the scan whose command put the stage there
        self._answers: dict[int, tuple[int, list[float]]] = {}
        self._held: list[float] = self._start_nm
        self._held_command = -1
        # lockstep: the scans to measure at the previous scan's position (hold_scans)
        self._hold_scans = frozenset(values["hold_scans"])
        # realtime: scans whose due state was late, by that state's scan index: (scan, its
        # deadline steady ns), so the lateness is recorded when the state comes
        self._late: dict[int, tuple[int, int]] = {}
        self.deadline_misses = 0
        self.late_states = 0
        self.max_lateness_ns = 0
        # loop/timing: the batch being filled (consecutive scans from _batch_first)
        self._batch_size = max(1, int(math.ceil(values["rate_hz"] / 100.0)))
        self._batch_first = -1
        self._batch_command = array("q")
        self._batch_missed: list[bool] = []
        self._batch_slack = array("d")
        self._batch_centre = (array("d"), array("d"), array("d"))
        self._batch_total = array("I")
        self._batch_stamp_ns = 0
        #: the last scan published: its centre (nm) and total count, for its timing entry
        self._last_scan: tuple[list[float] | tuple[float, ...], int] = ((0.0, 0.0, 0.0), 0)
        self._locking = False          # realtime: waiting for the lock-on round trip
        self._scan0_stamp_ns = -1
        self._lock_answers = 0          # realtime: lock-on round trips so far
        # realtime: (episode, scan, stage position, counts) of the next scan, measured as
        # soon as the stage state it will be measured at arrived before its due time
        self._pre: tuple | None = None
        # profiling: the last real-time scans (index, lateness us, scans of delay, stage nm,
        # particle nm), for a replay of how an episode was lost
        self._trace: deque[tuple] | None = deque(maxlen=4000) if timing.enabled else None
        # profiling: the index of every scan that missed its deadline (the first 100,000)
        self._missed: list[int] | None = [] if timing.enabled else None
        # CDR buffers reused scan after scan (set up per episode); only the fields change.
        self._scan_cdr: PhotonScanPacker | None = None
        self._truth_cdr: PointStampedPacker | None = None
        self._clock_msg = ClockMsg()
        self._t0_ns = 0                # realtime: ROS time of scan 0 of the episode
        self._t0_steady_ns = 0         # steady time of scan 0 of the episode
        self._progress_ns = 0          # lockstep: steady time of the last progress line
        self.scans_dropped = 0         # realtime: backlog beyond max_catch_up_scans
        self._episode = -1
        self._total_scans = 0          # scans over all episodes: the lockstep clock
        self._k = 0
        self._pending_ns = -1          # lockstep: stamp of the scan awaiting its stage state
        self._timed_k = -1             # lockstep: the last scan added to loop/timing
        self._sent_at_ns = time.monotonic_ns()  # steady time the last scan went out, ns
        self._running = False
        self.scans_published = 0
        self.fresh_scans = 0
        self.done = False

        if self._lockstep:
            self._timer = self.create_timer(0.05, self._lockstep_watchdog, clock=self._steady)
        else:
            # The timer starts episodes and locks on; a pacing thread of its own (it inherits
            # the process's SCHED_FIFO) sleeps until each scan's due time and measures it:
            # a ROS timer's callback comes ~80 us after its time on this machine and more
            # under load (its own thread, then the executor's), a sleeping thread ~10-50 us.
            self._go = threading.Event()
            self._stopping = False
            self._timer = self.create_timer(LOCK_ON_TICK_S,
                                            timing.wrap("tick", self._realtime_tick),
                                            clock=self._steady)
            self._pacer = threading.Thread(target=self._pace, name="scan_pacing", daemon=True)
            self._pacer.start()
        self.get_logger().info(
            f"instrument ready: {values['clock_mode']}, D={self._motion.diffusion_um2_per_s} "
            f"um^2/s, {self._scan.n_points} points at {self._scan.rate_hz:g} Hz, "
            f"loop delay {self._delay} scans, seed {values['seed']}")

    # -- parameters -------------------------------------------------------------------
    def _apply(self, config: object, values: dict[str, Any]) -> None:
        self._psf, self._scan, self._motion = config  # type: ignore[misc]
        self._measurer = SingleScanMeasurer(self._psf, self._scan)
        self._measure = self._timing.wrap("measure (core)", self._measurer.counts)
        self._values = values

    # -- episodes ---------------------------------------------------------------------
    @property
    def _period_ns(self) -> int:
        return int(round(1e9 / self._scan.rate_hz))

    def _now_ns(self) -> int:
        if self._lockstep:
            return self._total_scans * self._period_ns
        return self.get_clock().now().nanoseconds

    def _start_episode(self) -> None:
        self._episode += 1
        self._seed = int(self._values["seed"]) + self._episode
        self._n_scans = max(1, int(round(self._values["episode_duration_s"] * self._scan.rate_hz)))
        # Each episode starts with the particle at the scan centre, wherever the stage is
        # (the origin for the first episode, as in the reference runner).
        self._start_nm = list(self._stage_nm)
        self._trajectory = brownian_trajectory_nm(
            self._seed, self._n_scans, self._motion.diffusion_um2_per_s, self._scan.period_s,
            start_nm=np.array(self._start_nm)).tolist()
        self._k = 0
        frame = str(self._values["frame_id"])
        self._scan_cdr = PhotonScanPacker(frame, scan_angles_rad(self._scan.n_points).tolist(),
                                          self._scan.scan_radius_nm * M_PER_NM,
                                          self._scan.dwell_time_s)
        self._truth_cdr = PointStampedPacker(frame)
        self._t0_ns = self.get_clock().now().nanoseconds
        # steady (CLOCK_MONOTONIC) time, the same base as self._steady
        self._t0_steady_ns = self._progress_ns = time.monotonic_ns()
        self._scan0_stamp_ns = self._t0_ns
        self._delayed.clear()
        self._answers.clear()
        self._late.clear()
        self._timed_k = -1
        self._held, self._held_command = self._start_nm, -1
        self.deadline_misses = self.late_states = self.max_lateness_ns = 0
        self._batch_first = -1
        self._pending_ns = -1
        self._lock_answers = 0
        self._running = True
        self._locking = not self._lockstep
        self._publish_event(EpisodeEvent.EVENT_START)
        self.get_logger().info(f"episode {self._episode} started (seed {self._seed}, "
                               f"{self._n_scans} scans)")

    def _end_episode(self) -> None:
        self._running = False
        self._flush_timing()
        if self._lockstep and self._pending_ns >= 0:
            # Ended early (supervisor's end_episode_on_loss): the stage's answer to the last
            # scan is still in flight, stamped with that scan's time. Skip that time so the
            # next episode's first scan gets a stamp of its own; else the late answer would
            # be taken for the new scan's, and scan 1 measured at the old episode's command.
            self._total_scans += 1
            self._pending_ns = -1
        self._publish_event(EpisodeEvent.EVENT_END)
        fresh = (f", {self.deadline_misses} deadline misses (loop delay {self._delay} scans; "
                 f"{self.late_states} late states came, the latest "
                 f"{self.max_lateness_ns / 1000:.0f} us late), {self.scans_dropped} dropped"
                 if not self._lockstep else
                 f", {self.deadline_misses} held as real-time misses (hold_scans)"
                 if self.deadline_misses else "")
        if self.scans_dropped:
            self.get_logger().warn(f"episode {self._episode}: {self.scans_dropped} scans were "
                                   "dropped (the instrument fell more than max_catch_up_scans "
                                   "behind); they never reach the tracker or the supervisor")
        self.get_logger().info(f"episode {self._episode} ended after {self._k} scans{fresh}")
        episodes = int(self._values["episodes"])
        if episodes and self._episode + 1 >= episodes:
            self.done = True
            self._done_ns = time.monotonic_ns()
            return
        self._start_episode()
        if self._lockstep:
            self._publish_scan()

    def _publish_event(self, event: int) -> None:
        msg = EpisodeEvent(episode_index=self._episode, seed=self._seed,
                           diffusion_coefficient=self._motion.diffusion_um2_per_s * 1e-12,
                           duration=self._n_scans * self._scan.period_s, scans=self._k,
                           event=event)
        msg.header.stamp = ns_to_stamp(self._now_ns())
        msg.header.frame_id = str(self._values["frame_id"])
        self._event_pub.publish(msg)

    def _on_end_request(self, request: EndEpisode.Request,
                        response: EndEpisode.Response) -> EndEpisode.Response:
        with self._lock:
            if not self._running or request.episode_index != self._episode:
                # (a loss found after its episode ended on its own must not end the next)
                response.success = False
                response.message = (f"episode {request.episode_index} is not running"
                                    + (f" (episode {self._episode} is)" if self._running
                                       else ""))
                return response
            response.success = True
            response.message = f"ended episode {self._episode} at scan {self._k}"
            self._end_episode()
        return response

    # -- scans ------------------------------------------------------------------------
    def _scan_stamp_ns(self) -> int:
        if self._lockstep:
            return self._total_scans * self._period_ns
        if self._k == 0:
            return self._scan0_stamp_ns                  # the lock-on scan
        return self._t0_ns + self._k * self._period_ns   # when scan k is due

    def _scan_of_state(self, stamp_ns: int) -> int:
        """realtime: the index of this episode's scan a state's stamp answers (-1: none)."""
        if stamp_ns == self._scan0_stamp_ns:
            return 0
        if self._locking:
            return -1
        steps, rest = divmod(stamp_ns - self._t0_ns, self._period_ns)
        return steps if not rest and 1 <= steps < self._n_scans else -1

    def _time_scan(self, k: int, command: int, missed: bool, slack_s: float) -> None:
        """Add scan k's timing to the loop/timing batch (published every rate_hz / 100 scans)."""
        if self._batch_first >= 0 and k != self._batch_first + len(self._batch_missed):
            self._flush_timing()                  # not consecutive (dropped scans)
        if self._batch_first < 0:
            self._batch_first, self._batch_stamp_ns = k, self._scan_stamp_ns()
        self._batch_command.append(command)
        self._batch_missed.append(missed)
        self._batch_slack.append(slack_s)
        centre, total = self._last_scan
        for axis, value in zip(self._batch_centre, centre, strict=True):
            axis.append(value / 1e9)             # as photon_scan carries it
        self._batch_total.append(total)
        if len(self._batch_missed) >= self._batch_size:
            self._flush_timing()

    def _flush_timing(self) -> None:
        if self._batch_first < 0:
            return
        msg = LoopTiming(episode_index=max(self._episode, 0), first_scan_index=self._batch_first,
                         loop_delay_scans=self._delay, command_scan_index=self._batch_command,
                         deadline_missed=self._batch_missed, slack=self._batch_slack,
                         scan_centre_x=self._batch_centre[0], scan_centre_y=self._batch_centre[1],
                         scan_centre_z=self._batch_centre[2], total_counts=self._batch_total,
                         points_per_scan=self._scan.n_points)
        msg.header.stamp = ns_to_stamp(self._batch_stamp_ns)
        msg.header.frame_id = str(self._values["frame_id"])
        self._loop_timing_pub.publish(msg)
        self._batch_first = -1
        self._batch_command, self._batch_missed, self._batch_slack = array("q"), [], array("d")
        self._batch_centre = (array("d"), array("d"), array("d"))
        self._batch_total = array("I")

    def _publish_scan(self, stage: list[float] | None = None) -> None:
        """Measure and publish scan k at ``stage`` (default: the current stage position)."""
        stamp_ns = self._scan_stamp_ns()
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        particle = self._trajectory[self._k]
        held = False
        if stage is None:
            stage = self._delayed[0] if self._delay and self._delayed else self._stage_nm
            command = max(0, self._k - 1 - self._delay)
            if self._k == 0:
                stage, command = self._start_nm, -1
            elif self._k in self._hold_scans:        # a real-time miss, replayed
                stage, command, held = self._held, self._held_command, True
            self._held, self._held_command = stage, command
        pre = self._pre
        if pre is not None and pre[0] == self._episode and pre[1] == self._k \
                and pre[2] is stage:
            counts = pre[3]            # measured when this stage state arrived (below)
        else:
            counts = self._measure(self._seed, self._k, stage, particle)
        self._pre = None
        self._last_scan = (stage, sum(counts))
        assert self._scan_cdr is not None and self._truth_cdr is not None
        data = self._scan_cdr.pack(sec, nanosec, self._k, self._episode,
                                   (stage[0] / 1e9, stage[1] / 1e9, stage[2] / 1e9), counts)
        # The scan first: it is on the loop's critical path; truth and clock are not.
        self._timing.sent(stamp_ns)
        self._send_scan(data)
        if self._lockstep or self._truth_pub.get_subscription_count():
            self._send_truth(self._truth_cdr.pack(sec, nanosec, particle[0] / 1e9,
                                                  particle[1] / 1e9, particle[2] / 1e9))
        if self._clock_pub is not None and self._clock_pub.get_subscription_count():
            clock = self._clock_msg.clock
            clock.sec, clock.nanosec = sec, nanosec
            self._clock_pub.publish(self._clock_msg)
        self.scans_published += 1
        if self._lockstep and self._k != self._timed_k:
            self._timed_k = self._k                 # (not again for a re-sent scan)
            if held:
                self.deadline_misses += 1
            self._time_scan(self._k, self._held_command, held, math.nan)
        self._pending_ns = stamp_ns
        self._sent_at_ns = time.monotonic_ns()

    def _advance(self) -> None:
        self._k += 1
        self._total_scans += 1
        if self._k >= self._n_scans:
            self._end_episode()
        elif self._lockstep and not self._k % 200:
            self._log_progress()

    def _log_progress(self) -> None:
        """Lockstep: a progress line every progress_period_s of wall time in a long episode."""
        period = float(self._values["progress_period_s"])
        now = self._steady.now().nanoseconds
        if not period or now - self._progress_ns < period * 1e9:
            return
        self._progress_ns = now
        wall_s = (now - self._t0_steady_ns) * 1e-9
        speed = self._k * self._scan.period_s / wall_s if wall_s > 0 else 0.0
        self.get_logger().info(f"episode {self._episode}: {self._k} of {self._n_scans} scans "
                               f"({self._k / self._n_scans:.0%}), {speed:.2f}x real time")

    def _on_state(self, data: bytes) -> None:
        msg = unpack_or_log(unpack_point_stamped, data, self.get_logger(), "stage state")
        if msg is None:
            return
        stamp_ns = msg.sec * 1_000_000_000 + msg.nanosec
        self._stage_nm = position = [msg.x * 1e9, msg.y * 1e9, msg.z * 1e9]
        self._state_stamp_ns = stamp_ns
        self._timing.answered(stamp_ns)
        if not self._lockstep:
            now = time.monotonic_ns()
            with self._lock:
                if self._running:
                    self._on_realtime_state(now, position, stamp_ns)
            return
        if not self._running or stamp_ns != self._pending_ns:
            return
        if self._delay:
            self._delayed.append(position)
        self._pending_ns = -1
        self._advance()
        if self._running:
            self._publish_scan()

    def _on_realtime_state(self, now: int, position: list[float], stamp_ns: int) -> None:
        """realtime: keep the state answering scan i (its first arrival; its position until
        its deadline, for a stage that reports its motion), lock on, record a late state's
        lateness, and measure the next scan ahead of its due time when its state is here."""
        i = self._scan_of_state(stamp_ns)
        if i < 0:
            return
        period = self._period_ns
        if self._locking:
            self._lock_answers += 1
            if self._lock_answers < int(self._values["lock_on_scans"]):
                self._publish_scan()    # the lock-on scan again, identical
                return
            # The loop is closed: the episode's clock starts now, scan 1 due one period
            # later (scan k one period after scan k - 1); the pacing thread takes over.
            # (With scan 1 due at once, the pacing thread's wake-up made it 160-340 us late
            # and scan 3 missed its deadline in 5 of 6 episodes.)
            self._answers[0] = (now, position)
            self._locking = False
            self._t0_steady_ns = now
            self._t0_ns = self.get_clock().now().nanoseconds
            self._time_scan(0, -1, False, math.nan)
            self._k = 1
            self._total_scans += 1
            self._go.set()
            return
        deadline = self._t0_steady_ns + (i + 1 + self._delay) * period
        first = self._answers.get(i)
        if first is None:
            self._answers[i] = (now, position)
        elif now <= deadline:
            self._answers[i] = (first[0], position)
        late = self._late.pop(i, None)
        if late is not None and first is None:
            scan, scan_deadline = late
            lateness = now - scan_deadline
            self.late_states += 1
            self.max_lateness_ns = max(self.max_lateness_ns, lateness)
            j = scan - self._batch_first
            if self._batch_first >= 0 and 0 <= j < len(self._batch_slack):
                self._batch_slack[j] = -lateness * 1e-9
        k = self._k
        if k < self._n_scans and i == max(0, k - 1 - self._delay) \
                and now < self._t0_steady_ns + k * period:
            # This state positions the next scan: measure that scan now, off the critical
            # path (published at its due time).
            self._pre = (self._episode, k, self._answers[i][1], array("I", self._measure(
                self._seed, k, self._answers[i][1], self._trajectory[k])))

    def _lockstep_watchdog(self) -> None:
        if self.done or not self._graph_ready():
            return
        if self._episode < 0:
            self._start_episode()
            self._publish_scan()
            return
        waited = (time.monotonic_ns() - self._sent_at_ns) * 1e-9
        if self._running and self._pending_ns >= 0 and waited > self._values["resend_timeout_s"]:
            self.get_logger().warn(f"no stage state for scan {self._k} after {waited:.2f} s; "
                                   "re-sending it", throttle_duration_sec=5.0)
            self._publish_scan()

    def _graph_ready(self) -> bool:
        """The readers and the stage to wait for are there: counted as this node's own
        writers (and its stage/state reader) have matched them, not as the ROS graph lists
        them. The graph lists a subscription a few ms to a second before its DDS reader has
        matched; a volatile reader matched later misses the first samples (a viewer that
        missed scan 0's loop/timing batch had no particle; a recorder lacked the first
        scans)."""
        if not self._values["wait_for_graph"]:
            return True
        wanted = int(self._values["min_scan_subscribers"])
        return (self._scan_pub.get_subscription_count() >= wanted
                and self._loop_timing_pub.get_subscription_count()
                >= int(self._values["min_timing_subscribers"])
                # lockstep: the supervisor pairs scans with the ground truth; in real time
                # it may regenerate the truth from the seed (truth_from_seed)
                and (not self._lockstep
                     or self._truth_pub.get_subscription_count() >= min(wanted, 1))
                and self._state_sub.get_publisher_count() > 0)

    def _realtime_tick(self) -> None:
        """Start the first episode once the graph is there; lock each episode on."""
        with self._lock:
            if self._episode < 0 and not self.done and self._graph_ready():
                self._start_episode()
            if self._running and self._locking:
                self._lock_on()

    def _lock_on(self) -> None:
        if self._locking:
            if self._k == 0 and self._pending_ns < 0:
                self.fresh_scans = self.scans_dropped = 0
                self._publish_scan()          # the lock-on scan, at the start position
            elif (time.monotonic_ns() - self._sent_at_ns) * 1e-9 \
                    > self._values["lock_timeout_s"]:
                self._publish_scan()          # its state did not come back: send it again

    def _pace(self) -> None:
        """Pacing thread: sleep until the next scan is due, then measure what is due."""
        period = self._period_ns
        while not self._stopping:
            if not self._go.wait(0.1):
                continue
            with self._lock:
                if not self._running or self._locking:
                    self._go.clear()
                    continue
                due_ns = self._t0_steady_ns + self._k * period
            wait_ns = due_ns - time.monotonic_ns()
            if wait_ns > 0:
                time.sleep(wait_ns * 1e-9)     # clock_nanosleep: no busy wait at FIFO
            with self._lock:
                if self._stopping:
                    return
                if self._running and not self._locking:
                    try:
                        self._measure_due()
                    except Exception:           # shutting down under us
                        if self._stopping or not self.context.ok():
                            return
                        raise

    def _measure_due(self) -> None:
        # Scans k .. due-1 are due by now (scan k at t0 + k T): measure each of them at the
        # stage position valid at its own due time, at most max_catch_up_scans at once; a
        # longer backlog is dropped (and counted).
        period = self._period_ns
        elapsed = time.monotonic_ns() - self._t0_steady_ns
        due = min(elapsed // period + 1, self._n_scans)
        backlog = due - self._k - int(self._values["max_catch_up_scans"])
        if backlog > 0:
            if not self.scans_dropped:
                self.get_logger().warn(
                    f"episode {self._episode}: the instrument fell {backlog} scans behind at "
                    f"scan {self._k} and dropped them (more are counted, reported at the "
                    "episode's end)")
            self.scans_dropped += backlog
            self._k += backlog
            self._total_scans += backlog
        episode = self._episode
        while self._running and self._episode == episode and self._k < due:
            k = self._k
            deadline = self._t0_steady_ns + k * period
            want = max(0, k - 1 - self._delay)
            answer = self._answers.get(want)
            if answer is not None and answer[0] <= deadline:
                stage = self._held = answer[1]
                self._held_command = want
                missed, slack = False, (deadline - answer[0]) * 1e-9
                self._answers.pop(want - 1, None)
            else:
                # Deadline miss: the stage holds the previous scan's position.
                stage, missed, slack = self._held, True, math.nan
                self.deadline_misses += 1
                if self._missed is not None and len(self._missed) < 100_000:
                    self._missed.append(k)
                if answer is None:
                    self._late[want] = (k, deadline)
                else:                              # came after the deadline, before now
                    slack = (deadline - answer[0]) * 1e-9
                    self.late_states += 1
                    self.max_lateness_ns = max(self.max_lateness_ns, answer[0] - deadline)
            if self._held_command == k - 1:
                self.fresh_scans += 1
            if self._trace is not None:
                self._trace.append((k, (time.monotonic_ns() - deadline) // 1000,
                                    k - 1 - self._held_command, *stage,
                                    *self._trajectory[k]))
            self._publish_scan(stage)
            self._time_scan(k, self._held_command, missed, slack)
            self._advance()
        if len(self._answers) > 4 * (self._delay + 2) or len(self._late) > 1000:
            keep = self._k - 2 - self._delay
            self._answers = {i: a for i, a in self._answers.items() if i >= keep}
            self._late = {i: v for i, v in self._late.items() if i >= keep - 1000}

    def destroy_node(self) -> None:
        if not self._lockstep:
            self._stopping = True
            self._go.set()
            self._pacer.join(1.0)
        self._timing.write(clock_mode=self._values["clock_mode"],
                           scans_published=self.scans_published, fresh_scans=self.fresh_scans,
                           scans_in_episode=self._k, scans_dropped=self.scans_dropped,
                           loop_delay_scans=self._delay, deadline_misses=self.deadline_misses,
                           late_states=self.late_states, max_lateness_ns=self.max_lateness_ns,
                           trace_fields=["scan", "late_us", "delay_scans", "stage_x_nm",
                                         "stage_y_nm", "stage_z_nm", "particle_x_nm",
                                         "particle_y_nm", "particle_z_nm"],
                           trace=list(self._trace or ()), missed_scans=self._missed or [])
        super().destroy_node()

    @property
    def shutdown_when_done(self) -> bool:
        """Whether the process should exit after the last episode."""
        return bool(self._values["shutdown_when_done"])

    def drained(self) -> bool:
        """True once every reliable subscriber has acknowledged the last episode's messages
        (at least 0.3 s after its last scan, at most ACK_TIMEOUT_S): what a subscriber has
        not taken when this process exits is lost (a busy recorder lost the last /clock
        samples: /clock is a plain type, which Fast DDS delivers by data sharing from the
        writer's own memory)."""
        waited_ns = time.monotonic_ns() - self._sent_at_ns
        if waited_ns < 300_000_000:
            return False
        if waited_ns > ACK_TIMEOUT_S * 1e9:
            return True
        now = Duration(seconds=0)
        return all(p.wait_for_all_acked(now) for p in (
            self._scan_pub, self._truth_pub, self._event_pub, self._clock_pub) if p is not None)


    def reported(self) -> bool:
        """True once the last episode's result is out: a result for it (episode and seed)
        came, or no node publishes episode/result, or result_timeout_s passed since the
        episode ended (then with one warning). A supervisor that fell behind the loop (real
        time, a loaded machine) reports seconds after the last scan; a launch that ends
        with this process would otherwise stop it before it has."""
        if (self._episode, self._seed) in self._reported:
            return True
        if not self.count_publishers(topics.EPISODE_RESULT):
            return True
        timeout_s = float(self._values["result_timeout_s"])
        if (time.monotonic_ns() - self._done_ns) * 1e-9 < timeout_s:
            return False
        if timeout_s > 0:
            self.get_logger().warn(f"no episode/result for episode {self._episode} after "
                                   f"{timeout_s:g} s; exiting without it", once=True)
        return True


def finished(node: Instrument) -> bool:
    """Whether an instrument process may exit: episodes done, their messages out and the
    last episode's result published."""
    return node.done and bool(node.shutdown_when_done) and node.drained() \
        and node.reported()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_sim instrument``."""
    run_node(Instrument, args, finished=finished)


if __name__ == "__main__":
    main()
