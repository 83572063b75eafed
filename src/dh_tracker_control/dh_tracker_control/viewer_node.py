"""tracker_viewer: the tracker side of the live view (no ground truth needed).

At ``display_rate_hz`` (default 30 Hz) it takes the newest ``photon_scan`` and ``tracker/estimate``
and publishes ``viewer/tracker`` (visualization_msgs/MarkerArray: scan centre and trail,
the scan's points coloured by counts, the two lobes the estimator takes, the command, a
text with time, lock state and counts), ``viewer/lobe_counts`` and, from the
``loop/timing`` batches when an instrument publishes them, ``viewer/loop``
(dh_tracker_common.view). It reads the loop's topics through an unspun tap (best effort,
keep last): it never slows the loop down and runs in a process of its own.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray

from dh_tracker_common import topics, view
from dh_tracker_common.core.view import ViewSettings
from dh_tracker_common.params import Param, declare, run_node
from dh_tracker_msgs.msg import LoopTiming, PhotonScan, TrackerEstimate

from .core.view import ScanView, TrackerView, summarise_loop_timing

__all__ = ["VIEWER_PARAMS", "TrackerViewer", "main"]

#: samples of photon_scan and tracker/estimate the tap keeps
PAIR_DEPTH = 4

VIEWER_PARAMS = (
    Param("display_rate_hz", 30.0, "marker arrays published per second, Hz",
          0.1, 1000.0),
    Param("trail_s", 5.0, "length of the scan-centre trail, s", 0.0, 3600.0),
    Param("units_per_m", 1e6, "display scale: display units per metre (1e6: 1 um per unit)",
          1e-3, 1e12),
    Param("min_peak_separation_rad", math.pi / 4,
          "the estimator's minimum angle between the two lobe peaks, rad", 0.0, math.pi),
)


def _key(header: Any) -> tuple[int, int]:
    return header.stamp.sec, header.stamp.nanosec


def _stamp_s(header: Any) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


class TrackerViewer(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tracker_viewer", **kwargs)
        p = declare(self, VIEWER_PARAMS)
        self.settings = ViewSettings(p["display_rate_hz"], p["trail_s"], p["units_per_m"])
        self.view = TrackerView(self.settings, p["min_peak_separation_rad"])
        self.tap = view.Tap(self)
        # A few of the newest scans and estimates, so that the newest scan already answered
        # is among them (the estimate follows its scan by a fraction of a period).
        self.tap.subscribe(PhotonScan, topics.PHOTON_SCAN, depth=PAIR_DEPTH)
        self.tap.subscribe(TrackerEstimate, topics.TRACKER_ESTIMATE, depth=PAIR_DEPTH)
        self.tap.subscribe(LoopTiming, topics.LOOP_TIMING, depth=50)
        self.markers_pub = self.create_publisher(MarkerArray, view.TRACKER_MARKERS,
                                                 view.VIEW_QOS)
        self.lobes_pub = self.create_publisher(Vector3Stamped, view.LOBE_COUNTS,
                                               view.VIEW_QOS)
        self.loop_pub = self.create_publisher(Vector3Stamped, view.LOOP, view.VIEW_QOS)
        # keyed by stamp (sec, nanosec): an estimate carries its scan's stamp
        self.scans: dict[tuple[int, int], PhotonScan] = {}
        self.estimates: dict[tuple[int, int], TrackerEstimate] = {}
        self.create_timer(1.0 / self.settings.display_rate_hz, self.tick)

    def tick(self) -> None:
        for scan in self.tap.take(topics.PHOTON_SCAN):
            self.scans[_key(scan.header)] = scan
        for est in self.tap.take(topics.TRACKER_ESTIMATE):
            self.estimates[_key(est.header)] = est
        for batch in self.tap.take(topics.LOOP_TIMING):
            s = summarise_loop_timing(batch.first_scan_index, batch.command_scan_index,
                                      batch.deadline_missed, batch.slack)
            self.loop_pub.publish(view.vector3_stamped(
                batch.header.stamp, (s.delay_scans, s.miss_fraction, s.min_slack_s)))
        if not self.scans:
            return
        answered = [key for key in self.scans if key in self.estimates]
        key = max(answered or self.scans)
        scan, est = self.scans[key], self.estimates.get(key)
        self.scans = {k: v for k, v in self.scans.items() if k > key}
        self.estimates = {k: v for k, v in self.estimates.items() if k > key}
        if len(scan.counts) != len(scan.angles):
            return
        sv = ScanView(
            stamp_s=_stamp_s(scan.header), scan_index=scan.scan_index,
            episode_index=scan.episode_index,
            centre_m=(scan.centre.x, scan.centre.y, scan.centre.z), radius_m=scan.radius,
            angles_rad=np.asarray(scan.angles, dtype=float),
            counts=np.asarray(scan.counts, dtype=np.int64), dwell_time_s=scan.dwell_time,
            lock_state=None if est is None else est.lock_state,
            theta_hat_rad=None if est is None else est.theta_hat,
            command_m=None if est is None else (est.command.x, est.command.y,
                                                est.command.z))
        self.markers_pub.publish(view.marker_array(self.view.update(sv), scan.header.stamp))
        lobes = self.view.lobe_counts(sv)
        if lobes is not None:
            self.lobes_pub.publish(view.vector3_stamped(scan.header.stamp, lobes))

    def destroy_node(self) -> None:
        self.tap.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    run_node(TrackerViewer, args)


if __name__ == "__main__":
    main()
