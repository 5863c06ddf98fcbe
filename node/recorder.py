"""The recorder: every message of a run into one MCAP file.

Channels are named ``<topic>/<robot>`` (``air/3``, ``rx/3``, ``event/3``, ``result/3``).
Air records and reception reports are stored as their exact wire bytes (message encoding
``msgpack``, a registered MCAP encoding, no schema); events and results are JSON with a JSON
Schema so that MCAP tools can show them. ``log_time`` is virtual time in ns (the tick's start),
``publish_time`` the wall time in ns at which the recorder received the message; both are
always passed explicitly. A metadata record ``run`` holds the scenario text, seed, transport
and software version.

Chunks are small (16 KiB before compression), zstd-compressed (MCAP chunk compression: every MCAP
reader decompresses them), flushed as they fill, and :meth:`McapRecorder.finish` runs on
SIGTERM and SIGINT, so that a killed recorder leaves a file readable up to the last chunk.
"""

from __future__ import annotations

import json
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from . import __version__
from .scenario import Scenario
from .wire import MAX_LOG_TIME_NS, air_tick, decode_json, decode_rx, Malformed

TOPICS = ("air", "rx", "event", "result")

_EVENT_SCHEMA = {
    "type": "object", "title": "mrta.event",
    "properties": {"node": {"type": "integer"}, "tick": {"type": "integer"}, "kind": {"type": "string"},
                   "round": {"type": ["integer", "null"]}},
    "required": ["node", "tick", "kind"],
}
_RESULT_SCHEMA = {
    "type": "object", "title": "mrta.result",
    "properties": {"node": {"type": "integer"}, "rounds": {"type": "array"}, "malformed": {"type": "integer"}},
    "required": ["node", "rounds"],
}


class McapRecorder:
    def __init__(self, out: str | BinaryIO, scenario: Scenario, meta: dict[str, str], chunk_size: int = 16 * 1024,
                 compression: CompressionType = CompressionType.ZSTD):
        self._own = isinstance(out, str)
        self._f = open(out, "wb") if isinstance(out, str) else out
        # (enable_data_crcs: a checksum of the whole data section, metadata included, which replay checks)
        self.w = Writer(self._f, chunk_size=chunk_size, compression=compression, enable_data_crcs=True)
        self.w.start(profile="", library=f"mrta {__version__}")
        self.tick_ns = scenario.tick_us * 1000
        self.w.add_metadata("run", {
            "scenario_name": scenario.name, "scenario_source": scenario.source, "scenario_toml": scenario.text,
            "seed": str(scenario.seed), "robots": str(scenario.n), "tick_us": str(scenario.tick_us),
            "version": __version__,
            # what turned the TOML into this run's scenario (the CLI overrides), for replay
            "overrides": json.dumps({"robots": scenario.n, "seed": scenario.seed,
                                     "strategy": scenario.allocation.strategy, "tasks": scenario.tasks.count,
                                     "pattern": scenario.tasks.pattern, "protocol": scenario.protocol,
                                     "mobility": scenario.radio.mobility}),
            **{k: str(v) for k, v in meta.items()},
        })
        self._schemas = {
            "event": self.w.register_schema("mrta.event", "jsonschema", json.dumps(_EVENT_SCHEMA).encode()),
            "result": self.w.register_schema("mrta.result", "jsonschema", json.dumps(_RESULT_SCHEMA).encode()),
        }
        self._channels: dict[tuple[str, int], int] = {}
        self.count = 0
        self.finished = False

    def _channel(self, topic: str, node: int) -> int:
        key = (topic, node)
        cid = self._channels.get(key)
        if cid is None:
            if topic in self._schemas:
                cid = self.w.register_channel(f"{topic}/{node}", "json", self._schemas[topic])
            else:
                cid = self.w.register_channel(f"{topic}/{node}", "msgpack", 0)
            self._channels[key] = cid
        return cid

    def log_time_ns(self, topic: str, data: bytes) -> int:
        """Virtual time of a message, from its own content (0 if it has none)."""
        try:
            if topic == "air":
                tick = air_tick(data)
            elif topic == "rx":
                entries = decode_rx(data)[1]
                tick = entries[0][0] if entries else 0
            else:
                obj = decode_json(data)
                tick = obj.get("tick", obj.get("end_tick", 0))
        except Malformed:
            tick = 0
        if not isinstance(tick, int) or isinstance(tick, bool):
            return 0
        return min(max(0, tick) * self.tick_ns, MAX_LOG_TIME_NS)

    def write(self, topic: str, node: int, data: bytes, publish_time_ns: int) -> None:
        if topic not in TOPICS:
            return
        self.w.add_message(self._channel(topic, node), log_time=self.log_time_ns(topic, data), data=data,
                           publish_time=publish_time_ns, sequence=self.count)
        self.count += 1

    def finish(self) -> None:
        if self.finished:
            return
        self.finished = True
        self.w.finish()
        if self._own:
            self._f.close()
