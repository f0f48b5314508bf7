"""An Eclipse Cyclone DDS participant (the cyclonedds wheel, its own C library) that subscribes
to the ros2 node's topics by their ROS 2 DDS names and types, built here from the .msg files.

usage: cyclone_peer.py MSG_DIR TIMEOUT_S
Prints READY once it has matched the ECG and diagnosis publishers, then one JSON line with
what it decoded once the final ECG block has arrived (or the time is up), and the ROS 2 nodes
it saw announced on ros_discovery_info.
Loopback only: CYCLONEDDS_URI is set to the lo interface with 127.0.0.1 as the only peer.
"""
import json
import math
import os
import sys
import time

os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='lo'/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<Peers><Peer Address='127.0.0.1'/></Peers><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>60</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>"
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import make_idl_struct  # noqa: E402
from cyclonedds.idl import types as t  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

import msgdefs  # noqa: E402

PRIMITIVES = {
    "bool": bool, "uint8": t.uint8, "uint32": t.uint32, "int32": t.int32, "uint64": t.uint64,
    "int64": t.int64, "float32": t.float32, "float64": t.float64, "string": str,
}


def build_types(msg_dir):
    defs = msgdefs.load(msg_dir)
    built = {}

    def build(name):
        if name in built:
            return built[name]
        fields = {}
        for type_, field in defs[name]:
            base, _, array = type_.partition("[")
            if base in PRIMITIVES:
                py = PRIMITIVES[base]
            else:
                py = build(base.split("/")[-1])
            if array == "]":
                py = t.sequence[py]
            elif array:
                py = t.array[py, int(array.rstrip("]"))]
            fields[field] = py
        cls = make_idl_struct(name, f"cardiotwin_msgs::msg::dds_::{name}_", fields)
        built[name] = cls
        return cls

    for name in defs:
        build(name)
    return built


def discovery_type():
    """rmw_dds_common/msg/ParticipantEntitiesInfo (Jazzy and later: 16-byte GIDs), the topic
    every ROS 2 participant announces its nodes on."""
    gid = make_idl_struct("Gid", "rmw_dds_common::msg::dds_::Gid_", {"data": t.array[t.uint8, 16]})
    node = make_idl_struct(
        "NodeEntitiesInfo",
        "rmw_dds_common::msg::dds_::NodeEntitiesInfo_",
        {
            "node_namespace": str,
            "node_name": str,
            "reader_gid_seq": t.sequence[gid],
            "writer_gid_seq": t.sequence[gid],
        },
    )
    return make_idl_struct(
        "ParticipantEntitiesInfo",
        "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_",
        {"gid": gid, "node_entities_info_seq": t.sequence[node]},
    )


def plain(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__dataclass_fields__"):
        return {k: plain(getattr(v, k)) for k in v.__dataclass_fields__}
    return v


def main(msg_dir, timeout_s):
    types = build_types(msg_dir)
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    dp = DomainParticipant(domain)
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepAll)
    latched = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
    )
    readers = {
        "ecg": DataReader(dp, Topic(dp, "rt/cardiotwin/ecg", types["EcgBlock"]), qos=reliable),
        "diagnosis": DataReader(
            dp, Topic(dp, "rt/cardiotwin/diagnosis", types["Diagnosis"]), qos=reliable
        ),
        "electrodes": DataReader(
            dp, Topic(dp, "rt/cardiotwin/electrodes", types["ElectrodeSets"]), qos=latched
        ),
    }
    graph = DataReader(
        dp,
        Topic(dp, "ros_discovery_info", discovery_type()),
        qos=Qos(
            Policy.Reliability.Reliable(duration(seconds=1)),
            Policy.Durability.TransientLocal,
            Policy.History.KeepLast(50),
        ),
    )
    ros_nodes = set()
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if readers["ecg"].get_matched_publications() and readers["diagnosis"].get_matched_publications():
            break
        time.sleep(0.1)
    print("READY", flush=True)
    got = {k: [] for k in readers}
    final = False
    while time.time() < deadline and not (final and got["diagnosis"] and got["electrodes"]):
        for info in graph.take(N=100):
            for n in info.node_entities_info_seq:
                ros_nodes.add(f"{n.node_namespace}/{n.node_name}")
        for k, r in readers.items():
            for s in r.take(N=100):
                got[k].append(s)
                if k == "ecg" and s.final_block:
                    final = True
        time.sleep(0.05)
    ecg = got["ecg"]
    summary = {
        "ecg_blocks": len(ecg),
        "ecg_final": final,
        "ecg_sequences": [int(s.header.sequence) for s in ecg],
        "ecg_first": plain(ecg[0]) if ecg else None,
        "diagnoses": len(got["diagnosis"]),
        "diagnosis_first": plain(got["diagnosis"][0]) if got["diagnosis"] else None,
        "electrode_sets": len(got["electrodes"][0].sets) if got["electrodes"] else 0,
        "ros_nodes": sorted(ros_nodes),
    }
    if summary["ecg_first"]:
        # Samples are long; their count and a few values say enough.
        samples = summary["ecg_first"]["samples"]
        summary["ecg_first"]["samples"] = samples[:24]
        summary["ecg_first"]["samples_len"] = len(samples)
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
