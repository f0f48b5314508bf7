"""The cardiotwin_msgs .msg files as (type, name) field lists, for peers that build their
types from the definitions rather than from anything cardiotwin generates."""
import pathlib

PACKAGE = "cardiotwin_msgs"


def load(msg_dir):
    """{"EcgBlock": [("cardiotwin_msgs/Header", "header"), ("float64", "sample_rate_hz"), ...]}"""
    defs = {}
    for path in sorted(pathlib.Path(msg_dir).glob("*.msg")):
        fields = []
        for line in path.read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            type_, name = line.split()[:2]
            if "=" in name:
                continue
            fields.append((type_, name))
        defs[path.stem] = fields
    return defs


def texts(msg_dir):
    """{"cardiotwin_msgs/msg/EcgBlock": ".msg text", ...}"""
    return {f"{PACKAGE}/msg/{p.stem}": p.read_text() for p in pathlib.Path(msg_dir).glob("*.msg")}
