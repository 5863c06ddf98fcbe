"""``mrta export-foxglove``: the same run with JSON + JSON Schema channels that Foxglove shows.

msgpack is a registered MCAP message encoding, but Foxglove does not display it, so air
records become JSON objects (the frame as hex) and each reception report entry becomes its own
message at its tick's virtual time. Events and results are JSON already and are copied with
their schemas.
"""

from __future__ import annotations

import json
from pathlib import Path

from mcap.writer import CompressionType, Writer

from node.radio import Rx
from node.wire import ACTION_NAMES, Malformed, decode_air, decode_rx

from .log import Log
from .replay import scenario_of

SCHEMAS = {
    "air": {"type": "object", "title": "mrta.air", "properties": {
        "node": {"type": "integer"}, "tick": {"type": "integer"}, "horizon": {"type": "integer"},
        "action": {"type": "string", "enum": ["off", "listen", "tx"]}, "frame_hex": {"type": ["string", "null"]},
        "frame_bytes": {"type": "integer"}, "x_m": {"type": "number"}, "y_m": {"type": "number"},
        "tx_power_dbm": {"type": "number"}}},
    "rx": {"type": "object", "title": "mrta.rx", "properties": {
        "node": {"type": "integer"}, "tick": {"type": "integer"},
        "kind": {"type": "string", "enum": [k.name.lower() for k in Rx]},
        "senders": {"type": "array", "items": {"type": "integer"}}}},
    "event": {"type": "object", "title": "mrta.event"},
    "result": {"type": "object", "title": "mrta.result"},
}


def export(src: str | Path, dst: str | Path) -> dict[str, int]:
    log = Log.read(src)
    tick_ns = scenario_of(log).tick_us * 1000
    counts: dict[str, int] = {}
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="mrta export-foxglove")
        for name, meta in log.metadata.items():
            w.add_metadata(name, meta)
        schema_ids = {t: w.register_schema(s["title"], "jsonschema", json.dumps(s).encode()) for t, s in SCHEMAS.items()}
        channels: dict[str, int] = {}

        def put(topic: str, node: int, obj: dict, log_ns: int, pub_ns: int) -> None:
            name = f"/{topic}/{node}"
            if name not in channels:
                channels[name] = w.register_channel(name, "json", schema_ids[topic])
            w.add_message(channels[name], log_time=log_ns, publish_time=pub_ns,
                          data=json.dumps(obj, separators=(",", ":")).encode())
            counts[topic] = counts.get(topic, 0) + 1

        for m in log.messages:
            try:
                if m.topic == "air":
                    r = decode_air(m.data)
                    put("air", m.node, {"node": r.node, "tick": r.tick, "horizon": r.horizon,
                                        "action": ACTION_NAMES[r.action], "frame_hex": r.frame.hex() if r.frame else None,
                                        "frame_bytes": len(r.frame or b""), "x_m": r.x_m, "y_m": r.y_m,
                                        "tx_power_dbm": r.tx_power_dbm}, m.log_time_ns, m.publish_time_ns)
                elif m.topic == "rx":
                    node, entries = decode_rx(m.data)
                    for t, kind, senders in entries:
                        put("rx", node, {"node": node, "tick": t, "kind": Rx(kind).name.lower(),
                                         "senders": list(senders)}, t * tick_ns, m.publish_time_ns)
                elif m.topic in ("event", "result"):
                    put(m.topic, m.node, json.loads(m.data), m.log_time_ns, m.publish_time_ns)
            except (Malformed, ValueError):
                counts["skipped"] = counts.get("skipped", 0) + 1
        w.finish()
    return counts
