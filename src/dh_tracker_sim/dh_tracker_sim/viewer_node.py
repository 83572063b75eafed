"""sim_viewer: the ground-truth side of the live view (simulation only).

At ``display_rate_hz`` (default 30 Hz) it takes the newest ``particle/ground_truth`` and
``photon_scan`` and publishes ``viewer/sim`` (visualization_msgs/MarkerArray: the particle
and its trail, the error from the scan centre, a text with T and E_xy) and
``viewer/error`` (particle - scan centre, m); ``episode/event`` starts a new trail and
``episode/result`` puts the supervisor's T_track and E_xy into the text
(dh_tracker_common.view). It reads the 2 kHz topics through an unspun tap (best effort,
keep last) and runs in a process of its own: it never slows the loop down.

With ``truth_from_seed`` (config/realtime.yaml) it reads neither 2 kHz topic, as the
supervisor does: it regenerates the particle's path from the episode's START event and
scan 0's centre (core.view.TruthFromSeed) and takes the scan centres from ``loop/timing``
(100 Hz batches; in real time the instrument publishes the ground truth only for a
subscriber, and a 2 kHz reader off the loop is one more process for DDS to wake every
scan). The markers' size then follows ``scan_radius_nm`` (loop/timing carries no radius).
"""

from __future__ import annotations

from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from dh_tracker_common import topics, view
from dh_tracker_common.core.view import ViewSettings
from dh_tracker_common.params import Param, declare, run_node
from dh_tracker_msgs.msg import EpisodeEvent, EpisodeResult, LoopTiming, PhotonScan

from .core.view import EpisodeSummary, ScanHead, SimView, TruthFromSeed, TruthSample

__all__ = ["SIM_VIEWER_PARAMS", "SimViewer", "main"]

#: samples of photon_scan and particle/ground_truth the tap keeps (to pair them by stamp)
PAIR_DEPTH = 4
#: truth_from_seed: loop/timing batches the tap keeps between ticks (2 s at 100 Hz: the
#: batch of scan 0 must be among them even when this nice-10 process waits for the CPU
#: on a busy machine)
TIMING_DEPTH = 200

SIM_VIEWER_PARAMS = (
    Param("display_rate_hz", 30.0, "marker arrays published per second, Hz",
          0.1, 1000.0),
    Param("trail_s", 5.0, "length of the particle trail, s", 0.0, 3600.0),
    Param("units_per_m", 1e6, "display scale: display units per metre (1e6: 1 um per unit)",
          1e-3, 1e12),
    Param("gamma_nm", 500.0, "loss threshold of the running T (as the supervisor's), nm",
          1e-3, 1e9),
    Param("truth_from_seed", False, "regenerate the particle's path from the episode's seed "
          "instead of subscribing to particle/ground_truth (real time)", read_only=True),
    Param("rate_hz", 2000.0, "scan rate of the instrument (truth_from_seed), Hz", 1.0, 1e5,
          read_only=True),
    Param("scan_radius_nm", 1200.0, "scan circle radius, for the markers' size with "
          "truth_from_seed (loop/timing carries no radius), nm", 1.0, 1e5),
)


def _key(header: Any) -> tuple[int, int]:
    return header.stamp.sec, header.stamp.nanosec


class SimViewer(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_viewer", **kwargs)
        p = declare(self, SIM_VIEWER_PARAMS)
        self.settings = ViewSettings(p["display_rate_hz"], p["trail_s"], p["units_per_m"])
        self.view = SimView(self.settings, gamma_m=p["gamma_nm"] * 1e-9)
        self.tap = view.Tap(self)
        self.seed_truth = TruthFromSeed(p["rate_hz"]) if p["truth_from_seed"] else None
        self._period_ns = int(round(1e9 / p["rate_hz"]))
        self._radius_m = p["scan_radius_nm"] * 1e-9
        self._warned_no_centres = False
        if self.seed_truth is None:
            self.tap.subscribe(PointStamped, topics.GROUND_TRUTH, depth=PAIR_DEPTH)
            self.tap.subscribe(PhotonScan, topics.PHOTON_SCAN, depth=PAIR_DEPTH)
        else:
            self.tap.subscribe(LoopTiming, topics.LOOP_TIMING, depth=TIMING_DEPTH)
        self.create_subscription(EpisodeEvent, topics.EPISODE_EVENT, self.on_event,
                                 topics.EVENTS_QOS)
        self.create_subscription(EpisodeResult, topics.EPISODE_RESULT, self.on_result,
                                 topics.EVENTS_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, view.SIM_MARKERS, view.VIEW_QOS)
        self.error_pub = self.create_publisher(Vector3Stamped, view.ERROR, view.VIEW_QOS)
        self._last: tuple[TruthSample, Any] | None = None
        self.truths: dict[tuple[int, int], PointStamped] = {}
        self.scans: dict[tuple[int, int], PhotonScan] = {}
        self.create_timer(1.0 / self.settings.display_rate_hz, self.tick)

    def on_event(self, msg: EpisodeEvent) -> None:
        if msg.event == EpisodeEvent.EVENT_START and self.seed_truth is not None:
            self.seed_truth.start(msg.episode_index, msg.seed, msg.diffusion_coefficient,
                                  msg.duration)
        if msg.event == EpisodeEvent.EVENT_START and msg.episode_index != self.view.episode_index:
            self.view.start(msg.episode_index, msg.header.stamp.sec
                            + 1e-9 * msg.header.stamp.nanosec)

    def on_result(self, msg: EpisodeResult) -> None:
        if msg.episode_index == self.view.episode_index:
            self.view.finish(EpisodeSummary(msg.episode_index, msg.tracking_time,
                                            msg.error_xy, msg.lost))
            if self._last is not None:      # the scans have stopped: show the result now
                sample, stamp = self._last
                self.markers_pub.publish(view.marker_array(self.view.markers(sample), stamp))

    def tick(self) -> None:
        if self.seed_truth is not None:
            self.tick_from_seed()
            return
        for truth in self.tap.take(topics.GROUND_TRUTH):
            self.truths[_key(truth.header)] = truth
        for scan in self.tap.take(topics.PHOTON_SCAN):
            self.scans[_key(scan.header)] = scan
        if not self.truths:
            return
        paired = [k for k in self.truths if k in self.scans]
        key = max(paired or self.truths)
        truth, scan = self.truths[key], self.scans.get(key)
        self.truths = {k: v for k, v in self.truths.items() if k > key}
        self.scans = {k: v for k, v in self.scans.items() if k > key}
        p = truth.point
        sample = TruthSample(
            stamp_s=key[0] + 1e-9 * key[1], particle_m=(p.x, p.y, p.z),
            centre_m=None if scan is None else (scan.centre.x, scan.centre.y, scan.centre.z),
            radius_m=0.0 if scan is None else scan.radius)
        self._last = (sample, truth.header.stamp)
        self.markers_pub.publish(view.marker_array(self.view.update(sample),
                                                   truth.header.stamp))
        if sample.error_m is not None:
            self.error_pub.publish(view.vector3_stamped(truth.header.stamp, sample.error_m))

    def _newest_scan(self, batch: LoopTiming) -> ScanHead | None:
        """The last scan of a loop/timing batch (scan 0 if the batch starts with it, at its
        own stamp: the lock-on scan's stamp is not on the episode's grid); scan 0 is noted
        as the episode's start. None for a batch without scan centres."""
        assert self.seed_truth is not None
        xs, ys, zs = batch.scan_centre_x, batch.scan_centre_y, batch.scan_centre_z
        n = len(batch.deadline_missed)
        if n == 0 or not len(xs) == len(ys) == len(zs) == n:
            if not self._warned_no_centres:
                self._warned_no_centres = True
                self.get_logger().error(
                    f"loop/timing of episode {batch.episode_index} has {len(xs)} scan centres "
                    f"for {n} scans; truth_from_seed needs one per scan (an instrument that "
                    "fills them): the particle is not shown")
            return None
        stamp_ns = batch.header.stamp.sec * 1_000_000_000 + batch.header.stamp.nanosec
        first = int(batch.first_scan_index)
        i = 0 if first == 0 else n - 1
        head = ScanHead(stamp_ns + i * self._period_ns, first + i, int(batch.episode_index),
                        (xs[i], ys[i], zs[i]), self._radius_m)
        self.seed_truth.scan(head)
        return head

    def tick_from_seed(self) -> None:
        assert self.seed_truth is not None
        newest = None
        for batch in self.tap.take(topics.LOOP_TIMING):
            newest = self._newest_scan(batch) or newest
        if newest is None:
            return
        particle = self.seed_truth.position_m(newest.episode_index, newest.scan_index)
        if particle is None:
            return
        stamp = Time(sec=newest.stamp_ns // 1_000_000_000,
                     nanosec=newest.stamp_ns % 1_000_000_000)
        sample = TruthSample(stamp_s=newest.stamp_ns * 1e-9, particle_m=particle,
                             centre_m=newest.centre_m, radius_m=newest.radius_m)
        self._last = (sample, stamp)
        self.markers_pub.publish(view.marker_array(self.view.update(sample), stamp))
        self.error_pub.publish(view.vector3_stamped(stamp, sample.error_m))

    def destroy_node(self) -> None:
        self.tap.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(SimViewer, args)


if __name__ == "__main__":
    main()
