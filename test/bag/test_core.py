"""Bag core without ROS: round trip, independent readers, corrupt and interrupted bags."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import yaml
from conftest import ROOT, point_stamped

from dh_tracker_bag.core import (
    BagError,
    BagReader,
    BagWriter,
    format_info,
    make_qos,
    recover,
)

PS = "geometry_msgs/msg/PointStamped"
SCAN = "dh_tracker_msgs/msg/PhotonScan"


def _scan(store, k: int):
    import numpy as np

    T = store.types
    return T[SCAN](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=500_000 * k), frame_id="stage"),
        scan_index=k, episode_index=0, centre=T["geometry_msgs/msg/Point"](x=1e-9 * k, y=0.0,
                                                                          z=-2e-9 * k),
        radius=1.2e-6, angles=np.linspace(0, 6, 15), counts=np.arange(15, dtype=np.uint32) + k,
        dwell_time=1 / 30000)


def _write(path, store, n=500, **kw):
    sent = []
    with BagWriter(path, typestore=store, **kw) as bag:
        a = bag.add_topic("/truth", PS, qos=[make_qos(depth=1000)])
        b = bag.add_topic("/photon_scan", SCAN,
                          qos=[make_qos(depth=100, transient_local=True)])
        for i in range(n):
            msg = point_stamped(store, i)
            data = store.serialize_cdr(msg, PS)
            bag.write(a, 1_000_000 * i, data)
            sent.append(("/truth", 1_000_000 * i, data))
            if i % 2 == 0:
                data = store.serialize_cdr(_scan(store, i), SCAN)
                bag.write(b, 1_000_000 * i + 1, data)
                sent.append(("/photon_scan", 1_000_000 * i + 1, data))
    return sent


def test_round_trip_bytes_stamps_types_and_qos(tmp_path, store):
    sent = _write(tmp_path / "bag", store)
    with BagReader(tmp_path / "bag") as bag:
        got = [(m.topic, m.timestamp_ns, m.data) for m in bag.messages()]
        assert got == sent
        topics = {t.topic: t for t in bag.topics()}
        assert topics["/truth"].count == 500 and topics["/photon_scan"].count == 250
        assert topics["/truth"].msgtype == PS
        assert topics["/photon_scan"].qos[0].depth == 100
        assert topics["/photon_scan"].qos[0].durability.name == "TRANSIENT_LOCAL"
        assert topics["/truth"].rihs01 == store.hash_rihs01(PS)
        first = bag.decode(next(bag.messages(["/photon_scan"])))
        assert list(first.counts) == list(range(15)) and first.radius == 1.2e-6
        assert bag.start_ns == 0 and bag.end_ns == 499_000_000
        assert len(list(bag.messages(["/truth"], start_ns=10_000_000, stop_ns=20_000_000))) == 10
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["bag_0.mcap"] and info["message_count"] == 750


def test_rosbags_reader_reads_the_bag(tmp_path, store):
    from rosbags.highlevel import AnyReader

    sent = _write(tmp_path / "bag", store, n=50)
    with AnyReader([tmp_path / "bag"]) as reader:
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        msg = reader.deserialize(got[0][2], PS)
    assert got == sent
    assert msg.point.x == 0.0 and msg.header.frame_id == "stage"


def test_independent_mcap_reader_decodes_with_embedded_schemas_only(tmp_path, store):
    """mcap + mcap-ros2-support: nothing but the schemas inside the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    _write(tmp_path / "bag", store, n=40)
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        decoded = [(c.topic, m) for _, c, _, m in reader.iter_decoded_messages()]
        channels = reader.get_summary().channels
    assert header.profile == "ros2"
    truth = [m for t, m in decoded if t == "/truth"]
    scans = [m for t, m in decoded if t == "/photon_scan"]
    assert [m.point.x for m in truth] == [float(i) for i in range(40)]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in truth] == \
        [i * 1_000_000 for i in range(40)]
    assert [list(m.counts) for m in scans[:2]] == [list(range(15)), list(range(2, 17))]
    meta = {c.topic: c.metadata for c in channels.values()}
    assert meta["/truth"]["topic_type_hash"] == store.hash_rihs01(PS)
    assert yaml.safe_load(meta["/truth"]["offered_qos_profiles"])[0]["depth"] == 1000


def test_info_prints_what_ros2_bag_info_prints(tmp_path, store):
    _write(tmp_path / "bag", store, n=100)
    text = format_info(tmp_path / "bag")
    assert "Files:             bag_0.mcap" in text
    assert "Storage id:        mcap" in text
    assert "Duration:          0.099000000s" in text
    assert "Messages:          150" in text
    assert "Topic: /truth       | Type: geometry_msgs/msg/PointStamped | Count: 100 |" in text


def test_truncated_bag_names_the_file_and_the_problem(tmp_path, store):
    _write(tmp_path / "bag", store)
    mcap = tmp_path / "bag" / "bag_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagError, match=r"bag_0\.mcap.*truncated.*recover") as err:
        BagReader(tmp_path / "bag")
    assert err.value.path == mcap


def test_corrupt_chunk_is_reported_with_the_file(tmp_path, store):
    _write(tmp_path / "bag", store, chunk_size_bytes=4096)
    mcap = tmp_path / "bag" / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    data[len(data) // 3] ^= 0xFF           # inside a chunk's message data
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"bag_0\.mcap") as err:
        with BagReader(tmp_path / "bag") as bag:
            list(bag.messages())
    assert "crc" in str(err.value).lower() or "corrupt" in str(err.value).lower()


def test_missing_bag_and_metadata_are_clear(tmp_path, store):
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "nothing")
    _write(tmp_path / "bag", store, n=10)
    (tmp_path / "bag" / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"no metadata\.yaml.*interrupted.*recover"):
        BagReader(tmp_path / "bag")
    (tmp_path / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2")
    with pytest.raises(BagError, match=r"metadata\.yaml: invalid metadata"):
        BagReader(tmp_path / "bag")
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "bag")


KILLED_WRITER = textwrap.dedent("""
    import os, sys
    sys.path[:0] = [{src!r}]
    from dh_tracker_bag.core import BagWriter, make_typestore
    store = make_typestore()
    w = BagWriter(sys.argv[1], typestore=store, chunk_size_bytes=8192, chunk_interval_s=0)
    c = w.add_topic("/n", "std_msgs/msg/UInt32")
    cls = store.types["std_msgs/msg/UInt32"]
    for i in range(int(sys.argv[2])):
        w.write(c, 1000 * i, store.serialize_cdr(cls(data=i), "std_msgs/msg/UInt32"))
    print(w.messages_flushed, w.messages_written, flush=True)
    os.kill(os.getpid(), 9)
""")


def test_sigkill_then_recover_keeps_every_completed_chunk(tmp_path, store):
    script = tmp_path / "writer.py"
    script.write_text(KILLED_WRITER.format(src=str(ROOT / "src/dh_tracker_bag")))
    out = subprocess.run([sys.executable, str(script), str(tmp_path / "bag"), "3000"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == -9
    flushed, written = map(int, out.stdout.split())
    assert 0 < flushed < written == 3000
    with pytest.raises(BagError, match="recover"):
        BagReader(tmp_path / "bag")
    result = recover(tmp_path / "bag")
    assert result.messages == flushed and result.backup.exists()
    with BagReader(tmp_path / "bag") as bag:
        values = [bag.decode(m).data for m in bag.messages()]
        assert values == list(range(flushed))
        assert bag.topics()[0].msgtype == "std_msgs/msg/UInt32"
    with pytest.raises(BagError, match="nothing to recover"):
        recover(tmp_path / "bag")
