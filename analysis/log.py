"""Reading run logs (MCAP) back: messages by topic and robot, decoded.

The reader streams the file record by record, so a log whose recorder was killed mid-write is
read up to the last complete record: :class:`Log` says where it stopped (``truncated``) instead
of raising.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from node.wire import decode_json, decode_rx

log = logging.getLogger(__name__)


class LogMessage(NamedTuple):
    topic: str
    node: int
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class Log:
    """Everything a run log holds, in file order."""
    path: Path
    messages: list[LogMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: str | None = None  # why reading stopped early, if it did

    @classmethod
    def read(cls, path: str | Path) -> "Log":
        out = cls(Path(path))
        channels: dict[int, tuple[str, int]] = {}
        with open(path, "rb") as f:
            try:
                for rec in StreamReader(f, record_size_limit=1 << 28).records:
                    if isinstance(rec, Channel):
                        topic, _, node = rec.topic.partition("/")
                        channels[rec.id] = (topic, int(node) if node.isdigit() else -1)
                    elif isinstance(rec, Message):
                        topic, node = channels.get(rec.channel_id, ("?", -1))
                        out.messages.append(LogMessage(topic, node, rec.data, rec.log_time, rec.publish_time))
                    elif isinstance(rec, Metadata):
                        out.metadata[rec.name] = dict(rec.metadata)
            except Exception as e:  # a truncated or damaged tail: keep what was read
                out.truncated = f"{type(e).__name__}: {e}".strip()
                log.warning("%s: log ends early (%s); read %d messages", path, out.truncated, len(out.messages))
        return out


def messages(path: str | Path) -> Iterator[LogMessage]:
    yield from Log.read(path).messages


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    return Log.read(path).metadata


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
