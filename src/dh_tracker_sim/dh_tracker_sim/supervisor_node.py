"""supervisor: watches a simulated episode, detects loss and publishes episode results.

Pairs each photon scan (whose centre is the stage position x_s[k]) with the particle's
ground truth x_p[k] by stamp, accounts the tracking error with the same
:class:`~dh_tracker_sim.core.metrics.MetricsAccumulator` as the reference runner, and
publishes ``episode/result`` when the episode ends or, with ``end_episode_on_loss``, as
soon as |x_s - x_p| > gamma (then it asks the instrument to end the episode).

With ``truth_from_seed`` (config/realtime.yaml) it reads neither the ground truth nor
photon_scan: it regenerates the particle's trajectory from the episode's seed, D and
duration (the start event) and its start (scan 0's centre: each episode starts with the
particle at the scan centre), the same counter-based draws as the instrument's, and takes
each scan's centre and total count from ``loop/timing``, the instrument's 100 Hz batches of
20 scans, accounting each batch when it comes (MetricsAccumulator.add_scans: a loss is
found at most one batch, 10 ms, later). No 2 kHz stream reaches it: a reader off the loop
that falls behind at 2 kHz (this one runs at normal scheduling beside the loop's SCHED_FIFO
processes) made the loop's writers repair it in bursts, and real-time runs stalled for
20-200 ms (docs/performance.md). In lockstep it takes the scans and the ground truth
every 10 ms, as CDR bytes, from readers that no executor spins, and pairs them by stamp.

The loop's timing (``loop/timing``, from the instrument) gives each episode's deadline
misses: the result reports those among the tracked scans, the loop's declared delay and
the largest lateness known when it is published.

Scans that never arrive (dropped by a real-time instrument that fell behind) are skipped
and reported in one warning per episode.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from dh_tracker_common import topics
from dh_tracker_common.core.cdr import unpack_photon_scan, unpack_point_stamped
from dh_tracker_common.core.validation import check_range
from dh_tracker_common.params import (
    CallbackTiming,
    Param,
    declare,
    queue_qos,
    run_node,
    validate_changes,
)
from dh_tracker_common.unpack import unpack_or_log
from dh_tracker_common.view import Tap
from dh_tracker_msgs.msg import EpisodeEvent, EpisodeResult, LoopTiming, PhotonScan
from dh_tracker_msgs.srv import EndEpisode

from .core.metrics import MetricsAccumulator
from .core.physics import brownian_trajectory_nm

__all__ = ["SUPERVISOR_PARAMS", "Supervisor", "main"]

SUPERVISOR_PARAMS = (
    Param("gamma_nm", 500.0, "loss threshold on the 3D distance |x_s - x_p|, nm", 1e-3, 1e9),
    Param("end_episode_on_loss", True, "ask the instrument to end an episode once it is lost"),
    Param("rate_hz", 2000.0, "scan rate of the instrument, Hz", 1.0, 1e5, read_only=True),
    Param("background_counts", 1.0, "N_B, to report the signal count rate per lobe", 0.0, 50.0),
    Param("scan_queue_depth", 1000,
          "photon_scan messages kept for the supervisor while it is busy (lockstep: it needs "
          "every one)", 1, 1_000_000, read_only=True),
    Param("truth_from_seed", False,
          "regenerate the ground truth from the episode's seed and take the scans' centres "
          "and counts from loop/timing, instead of subscribing to particle/ground_truth and "
          "photon_scan", read_only=True),
)


def _check(values: dict[str, Any]) -> float:
    return check_range("gamma_nm", values["gamma_nm"], 0.0, 1e9, low_open=True)


@dataclass
class _Episode:
    """Bookkeeping of one episode: scans accounted in order, until published."""

    acc: MetricsAccumulator
    start: EpisodeEvent | None = None
    expected_scans: int | None = None
    end_stamp: Any = None
    next_scan: int = 0
    n_points: int = 0
    published: bool = False
    missed: int = 0
    pending: dict[int, tuple[tuple[float, float, float], int, int]] = field(default_factory=dict)
    #: truth_from_seed: the particle's trajectory (nm) once the start and scan 0 are known
    trajectory: np.ndarray | None = None
    #: truth_from_seed: scans that came before the trajectory was known
    waiting: list[tuple[int, tuple[float, float, float], int, int]] = field(
        default_factory=list)
    #: index of the first scan beyond gamma (the loss), once lost
    lost_at: int | None = None
    #: truth_from_seed: the centre of scan 0, where the particle starts
    first_centre: tuple[float, float, float] | None = None
    #: loop/timing: the scans whose command missed its deadline, the declared delay, and
    #: the largest lateness known, s
    deadline_missed: list[int] = field(default_factory=list)
    loop_delay_scans: int = 0
    max_lateness_s: float = 0.0
    #: loop/timing: scans 0 .. timed_through - 1 have their timing here
    timed_through: int = 0
    #: the result waiting for the timing of its tracked scans: (result, tracked scans,
    #: steady ns when it was made)
    waiting_result: Any = None



class Supervisor(Node):
    """Episode supervisor; see the module docstring."""

    #: scans buffered behind a missing one before the gap is skipped
    MAX_PENDING = 200
    #: a result waits at most this long for the loop/timing of its tracked scans, s
    TIMING_WAIT_S = 0.5
    #: lockstep: how often the scans and the ground truth are taken, s
    TAKE_PERIOD_S = 0.01

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("supervisor", **kwargs)
        self._values = declare(self, SUPERVISOR_PARAMS)
        _check(self._values)
        validate_changes(self, SUPERVISOR_PARAMS, _check,
                         lambda _c, values: self._values.update(values))
        self._result_pub = self.create_publisher(EpisodeResult, topics.EPISODE_RESULT,
                                                 topics.EVENTS_QOS)
        self._timing = timing = CallbackTiming.from_env(self.get_name())
        self._truth_from_seed = bool(self._values["truth_from_seed"])
        self._warned_no_centres = False      # truth_from_seed: loop/timing without them
        scan_qos = queue_qos(int(self._values["scan_queue_depth"]))
        self._end_client = self.create_client(EndEpisode, topics.END_EPISODE_SERVICE)
        # The instrument's first scan waits for this node's photon_scan reader (lockstep) or
        # its loop/timing reader (real time): each is created after every other reader, so
        # once the instrument sees it, it has matched the others too (a participant
        # announces its readers in the order they were created). Created first, the
        # photon_scan reader let an episode start before the ground-truth reader had
        # matched: the instrument built no ground truth for it and no result came.
        self.create_subscription(EpisodeEvent, topics.EPISODE_EVENT, self._on_event,
                                 topics.EVENTS_QOS)
        # Lockstep: every scan and its ground truth, as CDR bytes, taken in batches every
        # TAKE_PERIOD_S from readers that no executor spins: ~40 us of CPU per message
        # against ~100 us for a callback (bench/bench_transport.py), and no Python thread
        # woken at the loop's rate. Nothing waits for this node; it accounts what it took.
        self._tap = None if self._truth_from_seed else Tap(self)
        if self._tap is not None:
            self._tap.subscribe(PointStamped, topics.GROUND_TRUTH, raw=True,
                                qos=topics.LOOP_QOS)
        self.create_subscription(LoopTiming, topics.LOOP_TIMING, self._on_timing,
                                 topics.LOOP_QOS)
        if self._tap is not None:
            self._tap.subscribe(PhotonScan, topics.PHOTON_SCAN, raw=True, qos=scan_qos)
            self._take_scans = timing.wrap("take scans", self._take)
            self.create_timer(self.TAKE_PERIOD_S, self._take_scans)
        # Scans and ground truth arrive on separate topics: pair them by stamp, then account
        # them in scan order per episode, whatever order the messages came in.
        # Only what the metrics need is kept: positions in nm, total counts, points.
        self._truth: dict[int, tuple[float, float, float]] = {}
        self._scans: dict[int, tuple[int, int, tuple[float, float, float], int, int]] = {}
        self._episodes: dict[int, _Episode] = {}
        self.results: list[EpisodeResult] = []

    def _episode(self, index: int) -> _Episode:
        if index not in self._episodes:
            self._episodes[index] = _Episode(MetricsAccumulator(1, self._values["gamma_nm"]))
        return self._episodes[index]

    def _on_event(self, msg: EpisodeEvent) -> None:
        episode = self._episode(msg.episode_index)
        if msg.event == EpisodeEvent.EVENT_START:
            episode.start = msg
            self._replay_waiting(msg.episode_index)
        elif msg.event == EpisodeEvent.EVENT_END:
            episode.start = episode.start or msg
            episode.expected_scans = int(msg.scans)
            episode.end_stamp = msg.header.stamp
            # Scans still missing a second after the end never come: finish without them.
            timer = self.create_timer(1.0, lambda: self._finish(msg.episode_index, timer))
        self._advance(msg.episode_index)

    def _on_timing(self, msg: LoopTiming) -> None:
        episode = self._episode(msg.episode_index)
        episode.loop_delay_scans = int(msg.loop_delay_scans)
        first = int(msg.first_scan_index)
        for i, (missed, slack) in enumerate(zip(msg.deadline_missed, msg.slack, strict=False)):
            if missed:
                episode.deadline_missed.append(first + i)
                if slack < 0.0:
                    episode.max_lateness_s = max(episode.max_lateness_s, -float(slack))
        episode.timed_through = max(episode.timed_through, first + len(msg.deadline_missed))
        if self._truth_from_seed:
            self._scans_from_timing(msg)
        if episode.waiting_result is not None:
            self._send_when_timed(episode, retry=False)

    def _scans_from_timing(self, msg: LoopTiming) -> None:
        """truth_from_seed: each scan of a loop/timing batch (its centre, its total count),
        then the batch accounted."""
        n = len(msg.deadline_missed)
        xs, ys, zs, totals = (msg.scan_centre_x, msg.scan_centre_y, msg.scan_centre_z,
                              msg.total_counts)
        if not (len(xs) == len(ys) == len(zs) == len(totals) == n):
            if not self._warned_no_centres:
                self._warned_no_centres = True
                self.get_logger().error(
                    f"loop/timing of episode {msg.episode_index} has {len(xs)} scan centres "
                    f"and {len(totals)} counts for {n} scans; truth_from_seed needs one of "
                    "each per scan (an instrument that fills them): its scans are not "
                    "accounted")
            return
        index, first, points = int(msg.episode_index), int(msg.first_scan_index), int(
            msg.points_per_scan)
        for i in range(n):
            self._scan_from_seed(index, first + i, (xs[i] * 1e9, ys[i] * 1e9, zs[i] * 1e9),
                                 int(totals[i]), points)
        self._account_batches()

    def _finish(self, index: int, timer: Any) -> None:
        timer.cancel()
        self.destroy_timer(timer)
        episode = self._episode(index)
        if episode.published or not self.context.ok():
            return
        while episode.pending:
            first = min(episode.pending)
            episode.missed += first - episode.next_scan
            episode.next_scan = first
            self._advance(index)
            if episode.published:
                return
        self._publish(episode, episode.end_stamp)

    def _take(self) -> None:
        """Lockstep: account the ground truth and the scans that came since the last take
        (each pairs with the other by stamp, in whatever order they came)."""
        assert self._tap is not None
        for data in self._tap.take(topics.GROUND_TRUTH):
            self._on_truth(data)
        for data in self._tap.take(topics.PHOTON_SCAN):
            self._on_scan(data)

    def _on_truth(self, data: bytes) -> None:
        msg = unpack_or_log(unpack_point_stamped, data, self.get_logger(), "ground truth")
        if msg is None:
            return
        key = msg.sec * 1_000_000_000 + msg.nanosec
        self._truth[key] = (msg.x * 1e9, msg.y * 1e9, msg.z * 1e9)
        self._match(key)

    def _on_scan(self, data: bytes) -> None:
        msg = unpack_or_log(unpack_photon_scan, data, self.get_logger(), "photon scan")
        if msg is None:
            return
        key = msg.sec * 1_000_000_000 + msg.nanosec
        cx, cy, cz = msg.centre_m
        counts = msg.counts
        self._scans[key] = (msg.episode_index, msg.scan_index,
                            (cx * 1e9, cy * 1e9, cz * 1e9), sum(counts), len(counts))
        self._match(key)

    def _scan_from_seed(self, index: int, scan: int, centre: tuple[float, float, float],
                        total: int, n: int) -> None:
        episode = self._episode(index)
        if episode.published:
            return
        if episode.trajectory is None:
            episode.waiting.append((scan, centre, total, n))
            if scan == 0 and episode.first_centre is None:
                episode.first_centre = centre
                self._replay_waiting(index)
            return
        if scan >= episode.trajectory.shape[0] or scan < episode.next_scan:
            return
        px, py, pz = episode.trajectory[scan]
        cx, cy, cz = centre
        episode.pending[scan] = ((cx - px, cy - py, cz - pz), total, n)

    def _account_batches(self) -> None:
        """truth_from_seed: account every episode's consecutive pending scans at once."""
        for index, episode in list(self._episodes.items()):
            if episode.published or episode.start is None or not episode.pending:
                continue
            if len(episode.pending) > self.MAX_PENDING and episode.next_scan not in \
                    episode.pending:
                self._advance(index)             # reports and skips the gap
                if episode.published:            # (it may have found the loss)
                    continue
            errors, totals = [], []
            while episode.next_scan in episode.pending:
                error, total, episode.n_points = episode.pending.pop(episode.next_scan)
                errors.append(error)
                totals.append(total)
                episode.next_scan += 1
            tracked = int(episode.acc.tracked[0])
            if errors and not episode.acc.add_scans(np.array(errors), np.array(totals)):
                episode.lost_at = episode.next_scan - len(errors) + int(
                    episode.acc.tracked[0]) - tracked
                if self._values["end_episode_on_loss"]:
                    self._publish(episode, None)
                    if self._end_client.service_is_ready():
                        self._end_client.call_async(EndEpisode.Request(episode_index=index))
                    continue
            self._advance(index)

    def _replay_waiting(self, index: int) -> None:
        """truth_from_seed: build the trajectory once the start event and scan 0 are here,
        then account the scans that waited for it."""
        episode = self._episode(index)
        if not self._truth_from_seed or episode.trajectory is not None or episode.start is None:
            return
        if episode.first_centre is None:
            return
        start = episode.start
        steps = max(1, int(round(start.duration * self._values["rate_hz"])))
        episode.trajectory = brownian_trajectory_nm(
            int(start.seed), steps, start.diffusion_coefficient * 1e12,
            1.0 / self._values["rate_hz"], start_nm=np.array(episode.first_centre))
        waiting, episode.waiting = episode.waiting, []
        for scan, centre, total, n in waiting:
            self._scan_from_seed(index, scan, centre, total, n)

    def _match(self, key: int) -> None:
        if key not in self._truth or key not in self._scans:
            return
        px, py, pz = self._truth.pop(key)
        episode_index, scan_index, (cx, cy, cz), total, n = self._scans.pop(key)
        episode = self._episode(episode_index)
        if scan_index >= episode.next_scan and not episode.published:
            episode.pending[scan_index] = ((cx - px, cy - py, cz - pz), total, n)
        self._advance(episode_index)

    def _advance(self, index: int) -> None:
        episode = self._episode(index)
        if episode.published or episode.start is None:
            return
        if episode.pending and len(episode.pending) > self.MAX_PENDING \
                and episode.next_scan not in episode.pending:
            # A scan never arrived (a reader too slow for its QoS depth): skip the gap
            # rather than wait for it forever, and say so.
            first = min(episode.pending)
            if not episode.missed:
                self.get_logger().warn(f"episode {index}: scans {episode.next_scan}..{first - 1} "
                                       "never arrived; skipping them (further gaps are "
                                       "counted and reported at the episode's end)")
            episode.missed += first - episode.next_scan
            episode.next_scan = first
        while episode.next_scan in episode.pending:
            error, total, episode.n_points = episode.pending.pop(episode.next_scan)
            episode.next_scan += 1
            was_alive = bool(episode.acc.alive[0])
            alive = episode.acc.add_one(*error, total)
            if was_alive and not alive:
                episode.lost_at = episode.next_scan - 1
            if not alive and self._values["end_episode_on_loss"]:
                self._publish(episode, None)
                if self._end_client.service_is_ready():
                    self._end_client.call_async(EndEpisode.Request(episode_index=index))
                return
        if episode.expected_scans is not None and episode.next_scan >= episode.expected_scans:
            self._publish(episode, episode.end_stamp)

    def _publish(self, state: _Episode, stamp: Any) -> None:
        state.published = True
        if state.missed:
            index = state.start.episode_index if state.start is not None else -1
            self.get_logger().warn(f"episode {index}: {state.missed} scans never arrived "
                                   "and were not accounted")
        episode = state.start
        assert episode is not None
        m = state.acc.result(1.0 / self._values["rate_hz"], state.n_points,
                             self._values["background_counts"])
        tracking_time = float(m.tracking_time_s[0])
        if state.missed:
            # Scans that never arrived are not in the sums; the tracking time is the time
            # until the loss (or the episode's end), as the scan indices say.
            scans = state.lost_at if state.lost_at is not None else max(
                state.next_scan, state.expected_scans or 0)
            tracking_time = scans / self._values["rate_hz"]
        result = EpisodeResult(
            episode_index=episode.episode_index, seed=episode.seed,
            diffusion_coefficient=episode.diffusion_coefficient, duration=episode.duration,
            tracking_time=tracking_time, lost=bool(m.lost[0]),
            scans=int(m.tracked_scans[0]),
            error_xy=_nan_m(m.error_xy_nm[0]), error_xyz=_nan_m(m.error_xyz_nm[0]),
            mae=[_nan_m(v) for v in m.mae_nm[0]],
            mean_counts_per_scan=float(m.mean_counts_per_scan[0]),
            count_rate=float(m.count_rate_kcps[0]) * 1e3)
        result.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
        # The deadline misses of the tracked scans: their loop/timing batches (every 10 ms)
        # may come after the loss was found; wait for them at most TIMING_WAIT_S.
        state.waiting_result = (result, int(m.tracked_scans[0]), time.monotonic_ns())
        self._send_when_timed(state)

    def _send_when_timed(self, state: _Episode, retry: bool = True) -> None:
        result, tracked, made_ns = state.waiting_result
        if state.timed_through < tracked and \
                time.monotonic_ns() - made_ns < self.TIMING_WAIT_S * 1e9:
            if retry and self.context.ok():
                timer = self.create_timer(0.02, lambda: self._retry_send(state, timer))
            return
        state.waiting_result = None
        result.loop_delay_scans = state.loop_delay_scans
        result.deadline_misses = sum(1 for k in state.deadline_missed if k < tracked)
        result.max_lateness = state.max_lateness_s
        episode = state.start
        self._result_pub.publish(result)
        self.results.append(result)
        self.get_logger().info(
            f"episode {episode.episode_index}: tracked {result.tracking_time:.3f} s "
            f"of {episode.duration:.3f} s{' (lost)' if result.lost else ''}, "
            f"E_xy {result.error_xy * 1e9:.1f} nm, E_xyz {result.error_xyz * 1e9:.1f} nm, "
            f"{result.deadline_misses} deadline misses (loop delay {result.loop_delay_scans} "
            f"scans)")

    def _retry_send(self, state: _Episode, timer: Any) -> None:
        timer.cancel()
        self.destroy_timer(timer)
        if state.waiting_result is not None:
            self._send_when_timed(state)

    def destroy_node(self) -> None:
        self._timing.write(episodes_published=len(self.results))
        if self._tap is not None:
            self._tap.destroy()
        super().destroy_node()


def _nan_m(value_nm: float) -> float:
    return float(value_nm) * 1e-9


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_sim supervisor``."""
    run_node(Supervisor, args)


if __name__ == "__main__":
    main()
