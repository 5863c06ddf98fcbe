"""Reading run logs (MCAP) back: messages by topic and robot, decoded."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.reader import make_reader

from node.wire import decode_json, decode_rx


class LogMessage(NamedTuple):
    topic: str
    node: int
    data: bytes
    log_time_ns: int
    publish_time_ns: int


def messages(path: str | Path) -> Iterator[LogMessage]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            topic, _, node = channel.topic.partition("/")
            yield LogMessage(topic, int(node), msg.data, msg.log_time, msg.publish_time)


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def receptions(path: str | Path) -> dict[int, list[tuple[int, int, tuple[int, ...]]]]:
    """Every robot's reported reception per listened tick: node -> [(tick, kind, senders)]."""
    out: dict[int, list] = defaultdict(list)
    for m in messages(path):
        if m.topic == "rx":
            node, entries = decode_rx(m.data)
            out[node].extend((t, int(k), s) for t, k, s in entries)
    return {k: sorted(v) for k, v in out.items()}


def json_messages(path: str | Path, topic: str) -> list[dict]:
    return [decode_json(m.data) for m in messages(path) if m.topic == topic]
