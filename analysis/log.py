"""Reading run logs (MCAP) back: messages by topic and robot, decoded.

The reader streams the file record by record, so a log whose recorder was killed mid-write is
read up to the last complete record: :class:`Log` says where it stopped (``truncated``) instead
of raising. A file without MCAP's footer that stops inside a record, or between two, is such a
log, wherever it was cut; anything else that does not read (a checksum, a length, a record whose
fields run past it, a compressed chunk) is damage (``damaged`` says why). Checksums are checked:
a chunk's, so a damaged file stops at the damage rather than yielding altered messages, the data
section's (the recorder writes it), which also covers the run's metadata, and the summary
section's (the footer's), whose channels and index indexed readers (Foxglove) go by; its channels
are also checked against the data section's.
"""

from __future__ import annotations

import io
import logging
import os
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from node.wire import decode_json, decode_rx

log = logging.getLogger(__name__)


class LogMessage(NamedTuple):
    topic: str
    node: int
    data: bytes
    log_time_ns: int
    publish_time_ns: int


class _Damaged(Exception):
    """Bytes that are not what a writer writes (as opposed to a file that ends early)."""


class _Reader(StreamReader):
    """The SDK's stream reader, with a record that does not fit in its length counted as damage
    (the SDK reads on into the next record, or, at the end of a file, calls it a short read)."""

    def _read_record(self, opcode: int, length: int):
        start = self._stream.count
        try:
            rec = super()._read_record(opcode, length)
        except (EndOfFile, struct.error, UnicodeDecodeError) as e:
            raise _Damaged(f"a record (opcode 0x{opcode:02x}) whose fields do not fit in its length "
                           f"({type(e).__name__}: {e})".replace(": )", ")")) from None
        if self._stream.count - start > length:
            raise _Damaged(f"a record (opcode 0x{opcode:02x}) whose fields run past its length")
        return rec


def robot_of(node: str) -> int:
    """The robot a topic's last part names (``air/3``: 3), or -1: not a robot's number as the
    recorder writes it (ASCII digits, no leading zero, no sign, not thousands of digits)."""
    if node.isascii() and node.isdigit() and len(node) <= 18 and (node == "0" or node[0] != "0"):
        return int(node)
    return -1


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
        if not (raw.startswith(MCAP0_MAGIC) or MCAP0_MAGIC.startswith(raw)):
            out.truncated = out.damaged = NOT_MCAP  # (the tools say so: scenario_of, publish)
            return out
        footer = _footer(raw)
        # a file without a footer is read up to the end of its last whole record: what comes
        # after it is a record the writer did not finish (a recorder killed mid-write)
        whole, garbage = (len(raw), None) if footer is not None else _whole(raw)
        data: dict[str, dict[int, object]] = {"channel": {}, "schema": {}}
        summary: dict[str, dict[int, object]] = {"channel": {}, "schema": {}}
        where = data
        try:
            for rec in _Reader(io.BytesIO(raw[:whole]), emit_chunks=True, record_size_limit=RECORD_LIMIT,
                               validate_crcs=True).records:
                if isinstance(rec, Chunk):
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception as e:  # (a checksum, the decompression, a record in it cut short)
                        raise _Damaged(f"a chunk: {type(e).__name__}: {e}".rstrip(": ")) from None
                else:
                    inner = (rec,)
                for r in inner:
                    if isinstance(r, Channel):
                        where["channel"][r.id] = r
                        if where is data:
                            topic, _, node = r.topic.partition("/")
                            channels[r.id] = (topic, robot_of(node))
                    elif isinstance(r, Schema):
                        where["schema"][r.id] = r
                    elif isinstance(r, Message):
                        topic, node = channels.get(r.channel_id, ("?", -1))
                        out.messages.append(LogMessage(topic, node, r.data, r.log_time, r.publish_time))
                    elif isinstance(r, Metadata):
                        if where is data:
                            out.metadata[r.name] = dict(r.metadata)
                    elif isinstance(r, DataEnd):
                        where = summary  # (what follows repeats the data section's channels, and indexes them)
        except Exception as e:
            why = str(e) if isinstance(e, _Damaged) else f"{type(e).__name__}: {e}".rstrip(": ")
            if footer is None and isinstance(e, (EndOfFile, struct.error)):
                # a short read outside every whole record: the file ends there (its footer, which a
                # writer writes last, is not there either)
                out.truncated = _where_cut(raw, whole)
                if garbage:  # (the end is not an end: a length or a record boundary damaged)
                    out.truncated = out.damaged = garbage
            else:  # (a checksum, a length, a compressed chunk; or the end reached early in a file
                # whose footer is there: not a recorder killed mid-write, which leaves no footer)
                out.truncated = out.damaged = why
            log.warning("%s: log ends early (%s); read %d messages", path, out.truncated, len(out.messages))
        else:
            out.damaged = _data_section_damage(raw) or _summary_damage(raw) or _summary_differs(data, summary)
            if out.damaged:
                log.warning("%s: %s", path, out.damaged)
        return out


MCAP0_MAGIC = b"\x89MCAP0\r\n"  # (the file's first and last 8 bytes)
NOT_MCAP = "not an MCAP file (it does not start with MCAP's magic bytes)"
_FOOTER = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, summary CRC
_DATA_END = 1 + 8 + 4  # opcode, length, data section CRC
RECORD_LIMIT = 1 << 28  # the longest record read (a recorder's chunks are 16 KiB)


def _footer(raw: bytes) -> int | None:
    """Where a complete MCAP file's footer record starts (None: the file does not end with one)."""
    footer = len(raw) - 8 - _FOOTER
    if footer < 8 or raw[-8:] != MCAP0_MAGIC or raw[footer] != 0x02:
        return None
    return footer


def _whole(raw: bytes) -> tuple[int, str | None]:
    """Where the last whole record of an MCAP file that may end early ends (its footer's, if it
    has one, and the magic after it is cut): the records as a reader frames them, by their
    lengths. And why the record the file ends in is not one a writer wrote, if it is not (an
    opcode MCAP does not have, or a length no record of a run log has: damage, not an end)."""
    at = len(MCAP0_MAGIC)
    while len(raw) - at >= 9:
        opcode, length = raw[at], int.from_bytes(raw[at + 1:at + 9], "little")
        if at + 9 + length > len(raw):
            if not 0x01 <= opcode <= 0x0F or length > RECORD_LIMIT:
                return at, (f"the record at byte {at:,} (opcode 0x{opcode:02x}, {length:,} bytes) is not one a "
                            "writer writes")
            break
        at += 9 + length
        if opcode == 0x02:  # the footer: only the magic comes after it
            break
    return min(at, len(raw)), None


def _where_cut(raw: bytes, whole: int) -> str:
    """Where a file that ends early stops (``whole``: where its last whole record ends)."""
    into = len(raw) - whole
    if len(raw) < len(MCAP0_MAGIC):
        where = ", in MCAP's opening magic"
    elif whole >= 8 + _FOOTER and raw[whole - _FOOTER] == 0x02:  # (the footer is whole, its magic is cut)
        return f"it stops at byte {len(raw):,}, " + (f"{into} bytes into" if into else "before") + \
            " MCAP's closing magic"
    else:
        where = f", {into:,} bytes into a record" if into else ", between two records"
    return f"it stops at byte {len(raw):,}{where}, without MCAP's footer"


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


def _summary_damage(raw: bytes) -> str | None:
    """Why the summary section (channels, schemas, statistics, the chunk index: what indexed
    readers such as Foxglove go by) differs from the one written: the footer's CRC-32 of it (from
    the summary's start to the footer's own CRC field), or None: it matches, or there is none."""
    footer = _footer(raw)
    if footer is None:
        return None
    summary_start = int.from_bytes(raw[footer + 9:footer + 17], "little")
    crc = int.from_bytes(raw[footer + 25:footer + 29], "little")
    if not summary_start or not crc:
        return None
    if not 8 <= summary_start <= footer:
        return f"the footer says the summary section starts at byte {summary_start:,}, outside the file"
    if zlib.crc32(raw[summary_start:footer + 25]) != crc:
        return ("the summary section's checksum differs from the one written (the channels or the index "
                "that indexed readers, such as Foxglove, go by were altered)")
    return None


def _summary_differs(data: dict, summary: dict) -> str | None:
    """The first channel or schema that the summary section gives otherwise than the data section
    (an indexed reader would attribute the channel's messages to it as the summary says), or None."""
    for kind in ("channel", "schema"):
        for id_, rec in summary[kind].items():
            mine = data[kind].get(id_)
            if mine is not None and mine != rec:
                name = mine.topic if isinstance(mine, Channel) else mine.name
                return (f"the summary section's {kind} {id_} differs from the data section's ({name!r}): indexed "
                        "readers, such as Foxglove, would read its messages otherwise")
        if summary[kind]:
            missing = sorted(set(data[kind]) - set(summary[kind]))
            if missing:
                return f"the summary section lacks the data section's {kind} {missing[0]}"
    return None


def input_problem(path: str | Path, what: str = "a run's MCAP log") -> str | None:
    """Why ``path`` cannot be read as ``what`` (one line, naming it), or None: it is a file."""
    path = Path(path)
    if path.is_file():
        return None
    if path.is_dir():
        return f"{path}: is a folder; expected {what}"
    if os.path.lexists(path):
        return f"{path}: not a regular file (a device, a pipe or a broken link); expected {what}"
    return f"{path}: no such file"


def check_output(out: Path, log_path: str | Path, option: str) -> None:
    """ValueError when ``out`` may not be written from the log at ``log_path``: it is the log
    itself or the summary.json beside it (which verification reads), something other than a
    file, or inside a file (``option`` names where it was given). Symbolic links are followed."""
    out = Path(out)
    for parent in out.parents:  # (the nearest folder that exists must be one)
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{out}: {parent} is a file, not a folder; give another {option}")
            break
    if not out.exists():
        return
    if not out.is_file():
        raise ValueError(f"{out}: " + ("is a folder" if out.is_dir() else "not a regular file")
                         + f"; expected a file to write, give another {option}")
    log_path = Path(log_path)
    for what, p in (("the run log itself", log_path),
                    ("the run's summary.json, which verification reads", log_path.with_name("summary.json"))):
        if p.exists() and out.samefile(p):
            raise ValueError(f"{out}: that is {what}; give another {option}")


def part_file(out: Path) -> Path:
    """A new, empty file beside ``out`` to write it in full before it is renamed over ``out``;
    OSError naming ``out`` (not the part file) when its folder cannot be made or written in."""
    out = Path(out)
    part = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        part.open("wb").close()
    except OSError as e:
        raise OSError(e.errno, f"cannot write a file there ({e.strerror or e})", str(out)) from None
    return part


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
