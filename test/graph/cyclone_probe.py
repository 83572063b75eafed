"""A Cyclone DDS participant on loopback (PyPI's ``cyclonedds``), as another vendor's tool
on the same machine would have it: it prints, as one JSON line, the remote participants and
publications it discovered (builtin topics DCPSParticipant and DCPSPublication) and the
photon_scan samples it received (topic rt/photon_scan, type
dh_tracker_msgs::msg::dds_::PhotonScan_, CDR).

    python cyclone_probe.py DOMAIN SECONDS [MIN_SAMPLES [TOPIC,... [READY_TOPIC,...]]]

It stops after SECONDS, or once it has MIN_SAMPLES scans and has discovered a publication
of every TOPIC named. It prints the line ``ready`` once it has discovered a publication of
every READY_TOPIC: its own reader has then been announced to the graph.

Run in a process of its own: Cyclone's library then shares no process with rclpy's Fast DDS.
"""

import json
import sys
import time
from dataclasses import dataclass

from cyclonedds.builtin import (
    BuiltinDataReader,
    BuiltinTopicDcpsParticipant,
    BuiltinTopicDcpsPublication,
)
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32, uint64
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

#: loopback only: the lo interface (no multicast on it), discovery by unicast to the
#: participant-index ports of 127.0.0.1, as a ROS 2 Cyclone user with
#: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on lo has it
CONFIG = ('<CycloneDDS><Domain Id="any"><General><Interfaces>'
          '<NetworkInterface name="lo"/></Interfaces><AllowMulticast>false</AllowMulticast>'
          '<DontRoute>true</DontRoute>'
          '</General><Discovery><ParticipantIndex>auto</ParticipantIndex>'
          '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>'
          '<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>')


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class PhotonScan(IdlStruct, typename="dh_tracker_msgs::msg::dds_::PhotonScan_"):
    header: Header
    scan_index: uint64
    episode_index: uint64
    centre: Point
    radius: float64
    angles: sequence[float64]
    counts: sequence[uint32]
    dwell_time: float64


def main(argv: list[str]) -> None:
    domain_id, seconds = int(argv[1]), float(argv[2])
    min_samples = int(argv[3]) if len(argv) > 3 else 50
    # topics whose publications must have been discovered before the probe stops
    wanted = set(argv[4].split(",")) if len(argv) > 4 else set()
    ready = set(argv[5].split(",")) if len(argv) > 5 else None
    domain = Domain(domain_id, CONFIG)
    participant = DomainParticipant(domain_id)
    own = str(participant.guid)
    participants = BuiltinDataReader(participant, BuiltinTopicDcpsParticipant)
    publications = BuiltinDataReader(participant, BuiltinTopicDcpsPublication)
    scans = DataReader(participant, Topic(participant, "rt/photon_scan", PhotonScan),
                       qos=Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1000)))
    found: dict[str, str] = {}
    topics: set[tuple[str, str]] = set()
    samples: list[dict] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end and (len(samples) < min_samples
                                      or not wanted <= {t for t, _ in topics}):
        for p in participants.take(N=100):
            if str(p.key) != own:
                user_data = p.qos[Policy.Userdata] if Policy.Userdata in p.qos else None
                found[str(p.key)] = bytes(user_data.data).decode(errors="replace") \
                    if user_data is not None else ""
        for w in publications.take(N=100):
            topics.add((w.topic_name, w.type_name))
        if ready is not None and ready <= {t for t, _ in topics}:
            print("ready", flush=True)
            ready = None
        for s in scans.take(N=1000):
            samples.append({"scan_index": int(s.scan_index), "counts": list(s.counts),
                            "angles": len(s.angles), "radius": s.radius,
                            "frame_id": s.header.frame_id})
        time.sleep(0.05)
    print(json.dumps({"participants": found, "publications": sorted(topics),
                      "samples": samples}), flush=True)
    del domain


if __name__ == "__main__":
    main(sys.argv)
