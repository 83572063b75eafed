"""Helpers shared by the bag tests (a uniquely named module: `conftest` is ambiguous when
test/graph and test/bag run in one session)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BAG_BIN = ROOT / "install/dh_tracker_bag/lib/dh_tracker_bag"
TUNING_BIN = ROOT / "install/dh_tracker_tuning/lib/dh_tracker_tuning"
BRINGUP_BIN = ROOT / "install/dh_tracker_bringup/lib/dh_tracker_bringup"


def point_stamped(store, i: int, frame: str = "stage"):
    """PointStamped number i: stamp i ms, x = i m."""
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=i // 1000, nanosec=(i % 1000) * 1_000_000)
    return T["geometry_msgs/msg/PointStamped"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame),
        point=T["geometry_msgs/msg/Point"](x=float(i), y=-0.5 * i, z=1e-9 * i))
