"""Per-scan costs of the graph's pieces, one at a time, in one process (not a test).

    . ./env.sh && python bench/bench_scan_costs.py [--out FILE] [--domain 91]

Times each step a scan goes through (core numerics, message building, serialisation, an
rclpy publish with and without an in-process subscriber) with timeit, best of 5, and writes
the results to --out (default: a new build/bench/graph_scan_costs_<time>.json; the
committed figures are bench/results/graph_scan_costs.json). The inter-process hops are
measured in the running graph by bench/bench_graph.py (the nodes' own callback timings).
"""

from __future__ import annotations

import json
import os
import sys
import timeit
from array import array
from pathlib import Path

import numpy as np
import rclpy
from benchlib import out_path, parser
from geometry_msgs.msg import Point, PointStamped
from rclpy.serialization import deserialize_message, serialize_message

from dh_tracker_common import topics
from dh_tracker_common.conversions import nm_to_point, ns_to_stamp, point_to_nm
from dh_tracker_common.params import make_executor
from dh_tracker_control.core.tracker import (
    ControllerConfig,
    SingleScanEstimator,
    estimate,
    next_command_nm,
)
from dh_tracker_msgs.msg import PhotonScan
from dh_tracker_sim.core.config import PsfConfig, ScanConfig
from dh_tracker_sim.core.instrument import SingleScanMeasurer, measure_scan
from dh_tracker_sim.core.physics import scan_angles_rad


def best_us(fn, number: int = 2000) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def core_costs(n: int) -> dict[str, float]:
    """Batch numpy core vs the single-scan fast paths for one scan of n points, us."""
    psf, scan = PsfConfig(), ScanConfig(n_points=n)
    stage, particle = np.array([10.0, 20.0, 30.0]), np.array([50.0, -40.0, 100.0])
    angles = scan_angles_rad(n)
    fast_m = SingleScanMeasurer(psf, scan)
    fast_e = SingleScanEstimator()
    counts = fast_m.counts(3, 100, stage.tolist(), particle.tolist())
    wire_counts, wire_angles = array("I", counts), array("d", angles.tolist())
    config = ControllerConfig()
    est = estimate(np.array(counts), angles)
    gains = config.gains.tolist()
    return {
        "measure_scan numpy": best_us(lambda: measure_scan(3, 100, stage, particle, psf, scan)),
        "SingleScanMeasurer.counts": best_us(
            lambda: fast_m.counts(3, 100, [10.0, 20.0, 30.0], [50.0, -40.0, 100.0])),
        "estimate numpy": best_us(lambda: estimate(np.asarray(wire_counts, np.int64),
                                                   np.asarray(wire_angles))),
        "SingleScanEstimator.estimate": best_us(lambda: fast_e.estimate(wire_counts,
                                                                        wire_angles)),
        "next_command_nm numpy": best_us(lambda: next_command_nm(stage, est, config)),
        "SingleScanEstimator.command_nm": best_us(
            lambda: fast_e.command_nm([10.0, 20.0, 30.0], est, gains)),
    }


def main() -> int:
    p = parser(__doc__.split("\n\n")[0], "graph_scan_costs")
    p.add_argument("--domain", type=int, default=int(os.environ.get("DH_BENCH_DOMAIN", "91")),
                   help="ROS domain of the publish measurements (env DH_BENCH_DOMAIN)")
    args = p.parse_args()
    out: dict[str, dict[str, float]] = {f"core_n{n}": core_costs(n) for n in (15, 70)}

    n = 15
    angles = scan_angles_rad(n)
    counts = np.arange(n, dtype=np.int64)
    stage = np.array([10.0, 20.0, 30.0])

    def build_old() -> PhotonScan:
        msg = PhotonScan(scan_index=1, episode_index=0, centre=nm_to_point(stage),
                         radius=1.2e-6, angles=angles.tolist(),
                         counts=counts.astype(np.uint32).tolist(), dwell_time=1e-5)
        msg.header.stamp, msg.header.frame_id = ns_to_stamp(123_456_789), "stage"
        return msg

    reused = build_old()
    reused.angles = array("d", angles.tolist())
    plain_counts = counts.tolist()

    def build_new() -> PhotonScan:
        reused.counts = array("I", plain_counts)
        reused.scan_index = 1
        c = reused.centre
        c.x, c.y, c.z = 10.0 / 1e9, 20.0 / 1e9, 30.0 / 1e9
        reused.header.stamp.sec, reused.header.stamp.nanosec = divmod(123_456_789, 10**9)
        return reused

    wire = serialize_message(reused)
    state = PointStamped(point=Point(x=1e-8, y=2e-8, z=3e-8))
    out["messages"] = {
        "PhotonScan built anew (lists)": best_us(build_old),
        "PhotonScan reused (array.array)": best_us(build_new),
        "serialize PhotonScan (publish's conversion + CDR)": best_us(
            lambda: serialize_message(reused)),
        "deserialize PhotonScan (take's CDR + conversion)": best_us(
            lambda: deserialize_message(wire, PhotonScan)),
        "PointStamped anew + nm_to_point": best_us(
            lambda: PointStamped(point=nm_to_point(stage))),
        "point_to_nm (numpy)": best_us(lambda: point_to_nm(state.point)),
        "point to nm list (Python floats)": best_us(
            lambda: [state.point.x * 1e9, state.point.y * 1e9, state.point.z * 1e9]),
    }

    # rclpy publish: no subscriber, then one in the same process (Fast DDS delivers it
    # within the participant) and the executor's dispatch of it.
    domain = args.domain
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("bench_scan_costs", context=context)
    pub = node.create_publisher(PhotonScan, "bench_scan_costs/alone", topics.LOOP_QOS)
    alone = best_us(lambda: pub.publish(reused), 1000)
    got = []
    pub2 = node.create_publisher(PhotonScan, "bench_scan_costs/echo", topics.LOOP_QOS)
    node.create_subscription(PhotonScan, "bench_scan_costs/echo", got.append, topics.LOOP_QOS)
    executor = make_executor(context)
    executor.add_node(node)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.05)

    def hop() -> None:
        pub2.publish(reused)
        executor.spin_once(timeout_sec=1.0)

    in_process = best_us(hop, 1000)
    out["rclpy"] = {"executor": type(executor).__name__,
                    "publish PhotonScan, no subscriber": alone,
                    "publish + dispatch to an in-process subscriber": in_process,
                    "messages received": len(got)}
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=context)

    out["loadavg"] = {"value": Path("/proc/loadavg").read_text().strip()}  # type: ignore[dict-item]
    for section, values in out.items():
        print(section)
        for k, v in values.items():
            print(f"  {k:55s} {v:9.1f}" if isinstance(v, float) else f"  {k:55s} {v}")
    path = out_path(args, "graph_scan_costs")
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
