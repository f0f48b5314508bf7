"""A Zenoh peer (eclipse-zenoh 1.x) subscribing the way an rmw_zenoh subscriber matches: on the
exact key `<domain>/<topic>/<dds type>/<RIHS01 hash>`, with the hash ROS 2's own generator
computes from the .msg files (type_hashes.py). It reads the graph from the liveliness tokens,
checks each sample's 33-byte attachment, and decodes the CDR payloads with rosbags, an
independent CDR implementation, from the same .msg definitions.

usage: zenoh_peer.py MSG_DIR ENDPOINT TIMEOUT_S
Prints READY once subscribed and the publishers' tokens are seen, then one JSON line.
"""
import json
import math
import os
import struct
import sys
import threading
import time

import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

import msgdefs
import type_hashes

DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", "0"))
TOPICS = {"ecg": "EcgBlock", "diagnosis": "Diagnosis"}


def plain(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    if hasattr(v, "tolist"):
        return plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if hasattr(v, "__dataclass_fields__"):
        return {k: plain(getattr(v, k)) for k in v.__dataclass_fields__ if k != "__msgtype__"}
    return v


def main(msg_dir, endpoint, timeout_s):
    hashes = type_hashes.hashes(msg_dir)
    store = get_typestore(Stores.EMPTY)
    for name, text in msgdefs.texts(msg_dir).items():
        store.register(get_types_from_msg(text, name))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    lock = threading.Lock()
    samples = {k: [] for k in TOPICS}
    keys = {}
    subs = []
    for topic, type_name in TOPICS.items():
        key = (
            f"{DOMAIN}/cardiotwin/{topic}/cardiotwin_msgs::msg::dds_::{type_name}_/"
            f"{hashes[f'cardiotwin_msgs/msg/{type_name}']}"
        )
        keys[topic] = key

        def on_sample(s, topic=topic):
            att = s.attachment.to_bytes() if s.attachment is not None else b""
            with lock:
                samples[topic].append((bytes(s.payload.to_bytes()), att))

        subs.append(session.declare_subscriber(key, on_sample))
    deadline = time.time() + timeout_s
    tokens = []
    while time.time() < deadline:
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{DOMAIN}/**") if r.ok]
        if all(any(f"/MP/" in k and f"%cardiotwin%{t}/" in k for k in tokens) for t in TOPICS):
            break
        time.sleep(0.2)
    print("READY", flush=True)
    final = False
    while time.time() < deadline and not final:
        time.sleep(0.1)
        with lock:
            for payload, _ in samples["ecg"]:
                if store.deserialize_cdr(payload, "cardiotwin_msgs/msg/EcgBlock").final_block:
                    final = True
    time.sleep(1.0)  # the last diagnoses follow the last block
    with lock:
        got = {k: list(v) for k, v in samples.items()}
    out = {"keys": keys, "tokens": sorted(tokens)}
    for topic, type_name in TOPICS.items():
        msgs, atts = [], []
        for payload, att in got[topic]:
            msgs.append(store.deserialize_cdr(payload, f"cardiotwin_msgs/msg/{type_name}"))
            if len(att) == 33:
                seq, ts, n = struct.unpack("<qqB", att[:17])
                atts.append({"seq": seq, "ts": ts, "gid_len": n, "gid": att[17:].hex()})
            else:
                atts.append({"len": len(att)})
        first = plain(msgs[0]) if msgs else None
        if first and "samples" in first:
            first["samples_len"] = len(first["samples"])
            first["samples"] = first["samples"][:24]
        out[topic] = {"count": len(msgs), "attachments": atts, "first": first}
    out["ecg_final"] = final
    # A transient-local subscriber joining now, long after the electrodes were published,
    # gets them from the advanced publisher's cache, as an rmw_zenoh subscriber would.
    late = []
    key = (
        f"{DOMAIN}/cardiotwin/electrodes/cardiotwin_msgs::msg::dds_::ElectrodeSets_/"
        f"{hashes['cardiotwin_msgs/msg/ElectrodeSets']}"
    )
    sub = zenoh.ext.declare_advanced_subscriber(
        session,
        key,
        lambda s: late.append(bytes(s.payload.to_bytes())),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )
    late_deadline = time.time() + 10
    while not late and time.time() < late_deadline:
        time.sleep(0.1)
    out["late_electrode_sets"] = (
        len(store.deserialize_cdr(late[0], "cardiotwin_msgs/msg/ElectrodeSets").sets)
        if late else 0
    )
    sub.undeclare()
    print(json.dumps(out), flush=True)
    session.close()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
