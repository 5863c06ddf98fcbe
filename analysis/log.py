"""Reading run logs (MCAP) back: messages by topic and robot, decoded.

The reader streams the file record by record, so a log whose recorder was killed mid-write is
read up to the last complete record: :class:`Log` says where it stopped (``truncated``) instead
of raising. Checksums are checked: a chunk's, so a damaged file stops at the damage (``damaged``
says why) rather than yielding altered messages, and the data section's (the recorder writes it),
which also covers the run's metadata.
"""

from __future__ import annotations

import io
import logging
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.exceptions import EndOfFile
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
    damaged: str | None = None  # why bytes are not what was written (a checksum, a length), if they are not

    @classmethod
    def read(cls, path: str | Path) -> "Log":
        out = cls(Path(path))
        channels: dict[int, tuple[str, int]] = {}
        with open(path, "rb") as f:
            raw = f.read()
        try:
            for rec in StreamReader(io.BytesIO(raw), record_size_limit=1 << 28, validate_crcs=True).records:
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
            # (a checksum, a length, a compressed chunk; or the end reached early in a file whose
            # footer is there: not a recorder killed mid-write, which leaves no footer)
            if not isinstance(e, EndOfFile) or _footer(raw) is not None:
                out.damaged = out.truncated
            log.warning("%s: log ends early (%s); read %d messages", path, out.truncated, len(out.messages))
        else:
            out.damaged = _data_section_damage(raw)
            if out.damaged:
                log.warning("%s: %s", path, out.damaged)
        return out


MCAP0_MAGIC = b"\x89MCAP0\r\n"  # (the file's first and last 8 bytes)
_FOOTER = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, summary CRC
_DATA_END = 1 + 8 + 4  # opcode, length, data section CRC


def _footer(raw: bytes) -> int | None:
    """Where a complete MCAP file's footer record starts (None: the file does not end with one)."""
    footer = len(raw) - 8 - _FOOTER
    if footer < 8 or raw[-8:] != MCAP0_MAGIC or raw[footer] != 0x02:
        return None
    return footer


def _data_section_damage(raw: bytes) -> str | None:
    """Why the data section's bytes differ from those written (its CRC-32 in the DataEnd record,
    which the recorder writes), or None: they match, or the file has no such checksum. This covers
    what chunks' own checksums do not: the run's metadata and the records between chunks."""
    footer = _footer(raw)
    if footer is None:
        return None
    summary_start = int.from_bytes(raw[footer + 9:footer + 17], "little")
    data_end = (summary_start or footer) - _DATA_END
    if not 8 <= data_end < footer or raw[data_end] != 0x0F:
        return None
    crc = int.from_bytes(raw[data_end + 9:data_end + 13], "little")
    if crc and zlib.crc32(raw[:data_end]) != crc:
        return "the data section's checksum differs from the one written (the metadata or a record was altered)"
    return None


def check_output(out: Path, log_path: str | Path, option: str) -> None:
    """ValueError when ``out`` may not be written from the log at ``log_path``: it is the log
    itself, or something other than a file (``option`` names where it was given)."""
    if out.exists() and (not out.is_file() or out.samefile(log_path)):
        raise ValueError(f"{out}: " + ("that is the run log itself" if out.is_file() else "expected a file to write")
                         + f"; give another {option}")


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
