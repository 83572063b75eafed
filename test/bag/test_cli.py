"""The record / info / play / recover commands end to end, and the player's pause, /clock
and loop, on real DDS in the harness's own domain."""

from __future__ import annotations

import subprocess
import time

import pytest
from bag_helpers import BAG_BIN, point_stamped

from dh_tracker_bag.core import BagWriter

pytest.importorskip("rclpy", reason="node tests need rclpy (run via make test)")

PS = "geometry_msgs/msg/PointStamped"


def test_record_info_play_recover_commands(graph_harness, tmp_path):
    g = graph_harness
    from geometry_msgs.msg import PointStamped

    from dh_tracker_common import topics

    pub = g.node.create_publisher(PointStamped, "/cli/points", topics.LOOP_QOS)
    bag = tmp_path / "cli_bag"
    log = open(tmp_path / "record.log", "w")
    rec = subprocess.Popen([str(BAG_BIN / "record"), "-o", str(bag), "/cli/points",
                            "--max-duration-s", "60"], env=g.env, stdout=log,
                           stderr=subprocess.STDOUT)
    g.wait_for(lambda: pub.get_subscription_count() > 0, 30, "record to subscribe")
    for i in range(300):
        msg = PointStamped()
        msg.point.x = float(i)
        pub.publish(msg)
        time.sleep(0.002)
    time.sleep(0.3)
    rec.send_signal(2)                                   # Ctrl-C: drain, close
    assert rec.wait(20) == 0

    info = subprocess.run([str(BAG_BIN / "info"), str(bag)], env=g.env, capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    assert "Messages:          300" in info.stdout
    assert "Topic: /cli/points | Type: geometry_msgs/msg/PointStamped | Count: 300" in info.stdout

    bad = subprocess.run([str(BAG_BIN / "info"), str(tmp_path / "missing")], env=g.env,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "missing: no such bag" in bad.stderr
    again = subprocess.run([str(BAG_BIN / "recover"), str(bag)], env=g.env,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "nothing to recover" in again.stderr

    g.listen(PointStamped, "/cli/replayed", topics.LOOP_QOS)
    play = subprocess.run([str(BAG_BIN / "play"), str(bag), "--rate", "4", "--remap",
                           "/cli/points:=/cli/replayed", "--wait-for-subscribers", "1"],
                          env=g.env, capture_output=True, text=True, timeout=120)
    assert play.returncode == 0, play.stderr[-2000:]
    g.wait_for(lambda: len(g.received("/cli/replayed")) >= 300, 30, "300 replayed points")
    assert [m.point.x for m in g.received("/cli/replayed")] == [float(i) for i in range(300)]


def test_player_start_paused_resume_clock_and_loop(graph_harness, tmp_path, store):
    g = graph_harness
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger

    from dh_tracker_common import topics

    bag = tmp_path / "short"
    with BagWriter(bag, typestore=store) as w:
        c = w.add_topic("/p", PS)
        for i in range(20):                              # 20 messages, 10 ms apart, t0 = 5 s
            w.write(c, 5 * 10**9 + i * 10_000_000,
                    store.serialize_cdr(point_stamped(store, i), PS))
    g.listen(PointStamped, "/p", topics.LOOP_QOS)
    g.listen(Clock, "/clock", 10)
    g.start("player", bag=str(bag), start_paused=True, loop=True, clock_hz=200.0,
            wait_for_subscribers=1, delay_s=0.5)
    client = g.node.create_client(Trigger, "/player/resume")
    g.wait_for(client.service_is_ready, 30, "the player's resume service")
    time.sleep(1.5)
    assert g.received("/p") == []                         # paused: nothing played
    future = client.call_async(Trigger.Request())
    g.wait_for(future.done, 10, "resume to answer")
    assert future.result().success
    g.wait_for(lambda: len(g.received("/p")) >= 45, 30, "two loops and more")
    xs = [m.point.x for m in g.received("/p")][:45]
    assert xs == [float(i % 20) for i in range(45)]        # loop starts over
    clocks = [c.clock.sec * 10**9 + c.clock.nanosec for c in g.received("/clock")]
    assert clocks and all(5 * 10**9 <= t <= 5 * 10**9 + 190_000_000 for t in clocks)
