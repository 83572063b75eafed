"""tracker: the DH-PSF estimator-controller.

Subscribes ``photon_scan``; for each valid scan publishes ``stage/command`` (the scan centre
plus the eq. (8) correction, stamped with the scan's stamp) and ``tracker/estimate``. The
tracker keeps no state between scans: it acts on the centre each scan reports, so a
restarted tracker picks up where the stage is. It depends only on the hardware contract
(photon_scan in, stage/command out), never on the simulator.

Malformed scans (length mismatch, fewer than 3 points, non-finite values, radius <= 0) are
logged, counted and dropped.

``delay_compensation`` (default off) selects the delay-compensated command
(core.tracker.compensated_command_nm): it starts from the tracker's own last command
instead of the scan centre, so a loop delay of several scans does not slow the correction
down; with no delay it commands what eq. (8) commands. Off, the tracker keeps no state.

``estimator`` selects the estimator-controller: ``halves`` (the paper's, default) or ``ml``
(core.ml_tracker: Poisson MAP offset from all counts, filtered over scans, its PSF model
from the ``ml_*`` parameters and ``rotation_rad_per_nm``). The ml filter keeps its state
between scans and resets at scan_index 0 (a new episode).

Per scan, the estimate runs in Python floats (core.tracker.SingleScanEstimator: the same
numbers as core.tracker.estimate without numpy's per-call overhead); photon_scan is taken
as CDR bytes (a raw subscription) and stage/command published as bytes packed into a
buffer kept per frame (dh_tracker_common.core.cdr: the same message on the wire, no rclpy
message conversion either way); DH_TRACKER_PROFILE=<folder> records per-callback timings.
"""

from __future__ import annotations

import math
import time
from typing import Any

from geometry_msgs.msg import PointStamped
from rclpy.node import Node

from dh_tracker_common import topics
from dh_tracker_common.core.cdr import (
    CdrError,
    PhotonScanView,
    PointStampedPacker,
    unpack_photon_scan,
)
from dh_tracker_common.params import (
    CallbackTiming,
    Param,
    declare,
    queue_qos,
    run_node,
    validate_changes,
)
from dh_tracker_msgs.msg import PhotonScan, TrackerEstimate

from .core.ml_tracker import MlSettings, PsfModel, SingleScanMl
from .core.tracker import ESTIMATORS, ControllerConfig, SingleScanEstimator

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
    Param("delay_compensation", False,
          "start each command from the last command instead of the scan centre "
          "(u = (1-a) u_prev + a c + K e): holds the correction rate under a loop delay"),
    Param("compensation_loop_gain_xy", 0.24,
          "a = K J assumed by delay_compensation for x and y (counts->nm loop gain)",
          0.0, 2.0),
    Param("compensation_loop_gain_z", 0.07,
          "a = K J assumed by delay_compensation for z", 0.0, 2.0),
    Param("scan_best_effort", False,
          "subscribe photon_scan best-effort (no acknowledgements; real time)",
          read_only=True),
    Param("estimator", "halves", "estimator-controller: halves (the paper's half sums and "
          "peak angle) or ml (Poisson MAP over all counts, filtered over scans)",
          choices=ESTIMATORS),
    Param("ml_peak_counts", 22.565, "ml model: G, counts at a lobe centre per point", 1e-9, 1e4),
    Param("ml_lobe_radius_nm", 971.9, "ml model: particle -> lobe distance, nm", 1e-9, 1e5),
    Param("ml_lobe_sigma_nm", 200.0, "ml model: lobe standard deviation, nm", 1e-9, 1e5),
    Param("ml_background_counts", 1.0, "ml model: N_B per point", 1e-9, 1e4),
    Param("ml_diffusion_um2_per_s", 1.0, "ml motion model: D, um^2/s", 0.0, 1e3),
    Param("ml_rate_hz", 2000.0, "ml motion model: scan rate, Hz", 1e-3, 1e6),
    Param("ml_iterations", 3, "ml: Fisher-scoring steps per scan", 1, 50),
    Param("ml_velocity_gain", 0.0, "ml: drift integral gain (0: no drift term)", 0.0, 1.0),
    Param("loop_delay_scans", 0,
          "m, the loop's declared delay (the command answering scan k acts on scan k + 1 + m): "
          "the ml command predicts the particle m + 1 scans ahead", 0, 10_000),
    Param("scan_queue_depth", 1000,
          "photon_scan messages kept for the tracker (1: always act on the newest scan, "
          "as real time wants; lockstep has one scan in flight)", 1, 100_000, read_only=True),
)


def ml_parts(values: dict[str, Any]) -> tuple[PsfModel, MlSettings]:
    """The ml estimator's model and filter settings; raises ConfigError when invalid."""
    model = PsfModel(values["ml_peak_counts"], values["ml_lobe_radius_nm"],
                     values["ml_lobe_sigma_nm"], values["rotation_rad_per_nm"],
                     values["ml_background_counts"])
    settings = MlSettings(values["ml_diffusion_um2_per_s"], 1.0 / values["ml_rate_hz"],
                          int(values["ml_iterations"]), velocity_gain=values["ml_velocity_gain"],
                          delay_scans=int(values["loop_delay_scans"]))
    return model, settings


def build_config(values: dict[str, Any]) -> ControllerConfig:
    """Core configuration from parameter values; raises ConfigError when invalid."""
    ml_parts(values)
    return ControllerConfig(
        k1_nm_per_count=values["k1_nm_per_count"], k2_nm_per_count=values["k2_nm_per_count"],
        k3_nm_per_rad=values["k3_nm_per_rad"], xy_error_sign=values["xy_error_sign"],
        z_error_sign=values["z_error_sign"],
        min_peak_separation_rad=values["min_peak_separation_rad"],
        rotation_rad_per_nm=values["rotation_rad_per_nm"], estimator=values["estimator"],
        ml_iterations=int(values["ml_iterations"]), ml_velocity_gain=values["ml_velocity_gain"])


def scan_problem(msg: PhotonScan | PhotonScanView) -> str | None:
    """What is wrong with a photon scan (a message or its unpacked CDR), or None if it is
    usable."""
    n = len(msg.counts)
    if len(msg.angles) != n:
        return f"{len(msg.angles)} angles for {n} counts"
    if n < 3:
        return f"{n} points; at least 3 are needed"
    if isinstance(msg, PhotonScanView):
        centre, radius = msg.centre_m, msg.radius_m
    else:
        centre, radius = (msg.centre.x, msg.centre.y, msg.centre.z), msg.radius
    if not all(math.isfinite(v) for v in centre):
        return f"non-finite centre {centre}"
    if not math.isfinite(radius) or radius <= 0.0:
        return f"radius {radius} m; expected a finite value > 0"
    if not all(map(math.isfinite, msg.angles)):
        return "non-finite angles"
    return None


class Tracker(Node):
    """Estimator-controller node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tracker", **kwargs)
        values = declare(self, TRACKER_PARAMS)
        self._apply(build_config(values), values)
        validate_changes(self, TRACKER_PARAMS, build_config, self._apply)
        self._command_pub = self.create_publisher(PointStamped, topics.STAGE_COMMAND,
                                                  topics.LOOP_QOS)
        self._estimate_pub = self.create_publisher(TrackerEstimate, topics.TRACKER_ESTIMATE,
                                                   topics.LOOP_QOS)
        self._command_cdr: PointStampedPacker | None = None   # per frame_id, reused
        self._estimate_msg = TrackerEstimate()      # reused: publish copies it
        self._timing = timing = CallbackTiming.from_env(self.get_name())
        self._send_command = timing.wrap("publish stage/command", self._command_pub.publish)
        self._send_estimate = timing.wrap("publish tracker/estimate", self._estimate_pub.publish)
        self.create_subscription(PhotonScan, topics.PHOTON_SCAN,
                                 timing.wrap("on_scan", self._on_scan),
                                 queue_qos(int(values["scan_queue_depth"]),
                                           bool(values["scan_best_effort"])), raw=True)
        self.scans_used = 0
        self.scans_dropped = 0
        self._last_command: list[float] | None = None
        self._last_episode = -1
        # profiling: reaction time (callback entry -> stage/command published) and the age
        # of each scan on arrival (its stamp is its due time, system clock)
        self._reaction = timing.samples("reaction (scan -> command published)")
        self._age = timing.samples("scan age on arrival (stamp -> callback)")
        gains = ", ".join(f"{g:.4g}" for g in self._config.gains.tolist())
        self.get_logger().info(f"tracker ready: gains [{gains}] (k1, k2 nm/count, k3 nm/rad)")

    def _apply(self, config: object, values: dict[str, Any]) -> None:
        self._config = config  # type: ignore[assignment]
        self._min_counts = int(values["min_total_counts"])
        self._estimator = SingleScanEstimator(self._config.min_peak_separation_rad)
        self._gains = self._config.gains.tolist()
        self._compensate = bool(values["delay_compensation"])
        a_xy, a_z = values["compensation_loop_gain_xy"], values["compensation_loop_gain_z"]
        self._loop_gains = [float(a_xy), float(a_xy), float(a_z)]
        self._ml = SingleScanMl(*ml_parts(values)) if self._config.estimator == "ml" else None

    def _on_scan(self, data: bytes) -> None:
        if self._reaction is not None:
            start = time.perf_counter_ns()
        try:
            msg = unpack_photon_scan(data)
        except CdrError as error:
            self.scans_dropped += 1
            self.get_logger().error(f"dropping a malformed photon scan: {error} "
                                    f"({self.scans_dropped} dropped so far)",
                                    throttle_duration_sec=1.0)
            return
        if self._reaction is not None:
            self._age.append(time.time_ns() - msg.sec * 1_000_000_000 - msg.nanosec)
        problem = scan_problem(msg)
        if problem is not None:
            self.scans_dropped += 1
            self.get_logger().error(
                f"dropping malformed photon scan {msg.scan_index}: {problem} "
                f"({self.scans_dropped} dropped so far)", throttle_duration_sec=1.0)
            return
        est = self._estimator.estimate(msg.counts, msg.angles)
        cx, cy, cz = msg.centre_m
        centre = [cx * 1e9, cy * 1e9, cz * 1e9]
        locked = est.total >= self._min_counts
        if self._ml is not None and msg.scan_index == 0:
            self._ml.reset()
        if not locked:
            x, y, z = centre
        elif self._ml is not None:
            (x, y, z), _ = self._ml.command_nm(centre, msg.counts, msg.angles,
                                               msg.radius_m * 1e9)
        elif self._compensate:
            if self._last_command is None or msg.episode_index != self._last_episode \
                    or msg.scan_index == 0:
                # a new episode (or the repeated lock-on scan 0 of a real-time one)
                self._last_command, self._last_episode = centre, msg.episode_index
            x, y, z = self._last_command = self._estimator.compensated_command_nm(
                centre, self._last_command, est, self._gains, self._loop_gains)
        else:
            x, y, z = self._estimator.command_nm(centre, est, self._gains)

        cmd = self._command_cdr
        if cmd is None or cmd.frame_id != msg.frame_id:
            cmd = self._command_cdr = PointStampedPacker(msg.frame_id)
        # the command carries the scan's header (stamp and frame)
        self._send_command(cmd.pack(msg.sec, msg.nanosec, x / 1e9, y / 1e9, z / 1e9))
        if self._reaction is not None:
            self._reaction.append(time.perf_counter_ns() - start)
        if not self._estimate_pub.get_subscription_count():
            # Volatile topic: a message nobody is matched to reaches no one; skip building it.
            self.scans_used += 1
            return
        out = self._estimate_msg
        out.header.stamp.sec, out.header.stamp.nanosec = msg.sec, msg.nanosec
        out.header.frame_id = msg.frame_id
        out.scan_index = msg.scan_index
        out.e_x, out.e_y, out.theta_hat = est.e_x, est.e_y, est.theta_hat
        out.z_error = -est.theta_hat / self._config.rotation_rad_per_nm * 1e-9
        out.total_counts = est.total
        point = out.command
        point.x, point.y, point.z = x / 1e9, y / 1e9, z / 1e9
        out.lock_state = TrackerEstimate.STATE_LOCKED if locked else TrackerEstimate.STATE_ACQUIRING
        self._send_estimate(out)
        self.scans_used += 1

    def destroy_node(self) -> None:
        # what a recording of the run can be checked against (one stage/command per scan used)
        self.get_logger().info(f"{self.scans_used} scans answered with a stage/command, "
                               f"{self.scans_dropped} dropped")
        self._timing.write(scans_used=self.scans_used, scans_dropped=self.scans_dropped)
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run dh_tracker_control tracker``."""
    run_node(Tracker, args)


if __name__ == "__main__":
    main()
