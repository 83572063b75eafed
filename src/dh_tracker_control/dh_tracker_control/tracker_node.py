"""tracker: the DH-PSF estimator-controller.

Subscribes ``photon_scan``; for each valid scan publishes ``stage/command`` (the scan centre
plus the eq. (8) correction, stamped with the scan's stamp) and ``tracker/estimate``. The
tracker keeps no state between scans: it acts on the centre each scan reports, so a
restarted tracker picks up where the stage is. It depends only on the hardware contract
(photon_scan in, stage/command out), never on the simulator.

Malformed scans (length mismatch, fewer than 3 points, non-finite values, radius <= 0) are
logged, counted and dropped.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from dh_tracker_msgs.msg import PhotonScan, TrackerEstimate
from dh_tracker_sim import topics
from dh_tracker_sim.conversions import nm_to_point, point_to_nm
from dh_tracker_sim.ros_params import Param, declare, run_node, validate_changes

from .core.tracker import ControllerConfig, estimate, next_command_nm

__all__ = ["TRACKER_PARAMS", "Tracker", "main", "scan_problem"]

TRACKER_PARAMS = (
    Param("k1_nm_per_count", 2.0, "gain on e_x, nm per count", 0.0, 1e4),
    Param("k2_nm_per_count", 2.0, "gain on e_y, nm per count", 0.0, 1e4),
    Param("k3_nm_per_rad", 62.19, "gain on theta_hat, nm per rad (the paper's k_z)", 0.0, 1e6),
    Param("xy_error_sign", 1, "sign applied to k1, k2 (+1 as printed in the paper)", -1, 1),
    Param("z_error_sign", -1, "sign applied to k3 (-1: consistent with eq. 4)", -1, 1),
    Param("min_peak_separation_rad", math.pi / 4,
          "minimum angle between the two peaks used for theta_hat, rad", 0.0, math.pi),
    Param("rotation_rad_per_nm", 0.001,
          "k_theta assumed to report z_error = -theta_hat / k_theta, rad/nm", 1e-9, 10.0),
    Param("min_total_counts", 0,
          "scans with fewer counts hold the stage (lock_state ACQUIRING)", 0, 2**31),
)


def build_config(values: dict[str, Any]) -> ControllerConfig:
    """Core configuration from parameter values; raises ConfigError when invalid."""
    return ControllerConfig(
        k1_nm_per_count=values["k1_nm_per_count"], k2_nm_per_count=values["k2_nm_per_count"],
        k3_nm_per_rad=values["k3_nm_per_rad"], xy_error_sign=values["xy_error_sign"],
        z_error_sign=values["z_error_sign"],
        min_peak_separation_rad=values["min_peak_separation_rad"],
        rotation_rad_per_nm=values["rotation_rad_per_nm"])


def scan_problem(msg: PhotonScan) -> str | None:
    """What is wrong with a photon scan, or None if it is usable."""
    n = len(msg.counts)
    if len(msg.angles) != n:
        return f"{len(msg.angles)} angles for {n} counts"
    if n < 3:
        return f"{n} points; at least 3 are needed"
    centre = (msg.centre.x, msg.centre.y, msg.centre.z)
    if not all(math.isfinite(v) for v in centre):
        return f"non-finite centre {centre}"
    if not math.isfinite(msg.radius) or msg.radius <= 0.0:
        return f"radius {msg.radius} m; expected a finite value > 0"
    if not np.all(np.isfinite(np.asarray(msg.angles))):
        return "non-finite angles"
    return None


class Tracker(Node):
    """Estimator-controller node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tracker", **kwargs)
        values = declare(self, TRACKER_PARAMS)
        self._config = build_config(values)
        self._min_counts = int(values["min_total_counts"])
        validate_changes(self, TRACKER_PARAMS, build_config, self._apply)
        self._command_pub = self.create_publisher(PointStamped, topics.STAGE_COMMAND,
                                                  topics.LOOP_QOS)
        self._estimate_pub = self.create_publisher(TrackerEstimate, topics.TRACKER_ESTIMATE,
                                                   topics.LOOP_QOS)
        self.create_subscription(PhotonScan, topics.PHOTON_SCAN, self._on_scan, topics.LOOP_QOS)
        self.scans_used = 0
        self.scans_dropped = 0
        self.get_logger().info(f"tracker ready: gains {self._config.gains.tolist()}")

    def _apply(self, config: object, values: dict[str, Any]) -> None:
        self._config = config  # type: ignore[assignment]
        self._min_counts = int(values["min_total_counts"])

    def _on_scan(self, msg: PhotonScan) -> None:
        problem = scan_problem(msg)
        if problem is not None:
            self.scans_dropped += 1
            self.get_logger().error(
                f"dropping malformed photon scan {msg.scan_index}: {problem} "
                f"({self.scans_dropped} dropped so far)", throttle_duration_sec=1.0)
            return
        counts = np.asarray(msg.counts, dtype=np.int64)
        est = estimate(counts, np.asarray(msg.angles), self._config.min_peak_separation_rad)
        centre = point_to_nm(msg.centre)
        locked = int(est.total) >= self._min_counts
        command = next_command_nm(centre, est, self._config) if locked else centre

        cmd = PointStamped(point=nm_to_point(command))
        cmd.header = msg.header
        self._command_pub.publish(cmd)
        out = TrackerEstimate(
            scan_index=msg.scan_index, e_x=float(est.e_x), e_y=float(est.e_y),
            theta_hat=float(est.theta_hat),
            z_error=-float(est.theta_hat) / self._config.rotation_rad_per_nm * 1e-9,
            total_counts=int(est.total), command=cmd.point,
            lock_state=TrackerEstimate.STATE_LOCKED if locked else TrackerEstimate.STATE_ACQUIRING)
        out.header = msg.header
        self._estimate_pub.publish(out)
        self.scans_used += 1


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_control tracker``."""
    run_node(Tracker, args)


if __name__ == "__main__":
    main()
