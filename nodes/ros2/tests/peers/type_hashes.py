"""ROS 2's own type hashes for cardiotwin_msgs: rosidl_adapter turns each .msg into .idl, then
rosidl_generator_type_description (the generator ROS 2 builds run) writes the REP-2016
description and RIHS01 hash. Prints {"cardiotwin_msgs/msg/X": "RIHS01_...", ...} as JSON.

usage: type_hashes.py MSG_DIR
"""
import contextlib
import io
import json
import pathlib
import sys
import tempfile

from rosidl_adapter.msg import convert_msg_to_idl
from rosidl_generator_type_description import generate_type_hash

PACKAGE = "cardiotwin_msgs"


def hashes(msg_dir):
    """{"cardiotwin_msgs/msg/X": "RIHS01_...", ...} for every .msg in MSG_DIR."""
    msg_dir = pathlib.Path(msg_dir).resolve()
    package_dir = msg_dir.parent
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        idl_dir = tmp / "idl" / "msg"
        idl_dir.mkdir(parents=True)
        idl_tuples = []
        # The generators narrate every file; stdout carries only the JSON answer.
        with contextlib.redirect_stdout(io.StringIO()):
            for msg in sorted(msg_dir.glob("*.msg")):
                convert_msg_to_idl(package_dir, PACKAGE, msg.relative_to(package_dir), idl_dir)
                idl_tuples.append(f"{tmp / 'idl'}:msg/{msg.stem}.idl")
            args = tmp / "args.json"
            out = tmp / "out"
            args.write_text(json.dumps({
                "package_name": PACKAGE,
                "output_dir": str(out),
                "idl_tuples": idl_tuples,
                "include_paths": [],
            }))
            files = generate_type_hash(str(args))
        found = {}
        for f in files:
            content = json.loads(pathlib.Path(f).read_text())
            top = content["type_hashes"][0]
            found[top["type_name"]] = top["hash_string"]
    return found


def main(msg_dir):
    print(json.dumps(hashes(msg_dir), sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1])
