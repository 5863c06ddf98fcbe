"""Run logs with messages changed at random, through the tools that read them.

``python -m analysis.log_fuzz [--log RUN.mcap] [--cases 200] [--first 0] [--keep DIR]`` copies
a run log (default: a fresh in-process run of ``scenarios/line.toml`` with DBTA) once per case,
with 1 to 30 of its messages changed (a field of the record replaced by a value of another type
or range, dropped or added; the message cut short or a bit flipped) and now and then a field of
its metadata, and hands each copy to ``mrta replay --verify``, ``mrta report`` and ``mrta
export-foxglove``, as a user would. It lists:

- **crash**: a command that raised (a traceback) or exited with a code other than 0, 1 or 2;
- **unnoticed**: a copy that verified clean although one of its changed messages decodes to
  something other than the original (a changed value nothing checks);

and counts the rest: **flagged** (verification failed, or the file was refused in one line),
**inert** (verified clean, and every changed message decodes to what it held: 0 for 0.0, a
version ``true`` for 1, a float written another way) and **unchecked** (verified clean, and
what changed is only whether a record that sends nothing listens or sleeps in its tick, or a
field of the metadata that verification does not read: ``transport``, ``version``,
``run_id``). Neither is checked, on purpose: a robot's listening is what its reception reports
say (the radio-on time is counted from them, and each is re-executed), and the records between
two frames are cut where the transport let the robot publish (one a tick over Zenoh, longer in
process), so no re-executed record need start at a logged one's tick.

Case ``i`` is the same copy on every machine for the same log (its changes are seeded with
``i``). Found with it on 2026-12-23: a reception report at a negative tick crashed
export-foxglove, and listening records moved or given another power verified clean
(docs/security.md, "Files and options", the fifth review).
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import traceback
from pathlib import Path

from .studies import cases, count

NASTY = (None, -1, 0, 2**31, 2**64 - 1, -2**63, 1e308, float("nan"), float("inf"), "x", "", True, [], {}, [1, 2],
         b"\x00" * 3, 0.5, {"a": 1}, [[1, 2, [3]]])


def _change(rng: random.Random, v):
    """``v`` with one element somewhere inside it changed, or a value in its place."""
    if isinstance(v, (list, dict)) and v and rng.random() < 0.8:
        v = list(v) if isinstance(v, list) else dict(v)
        key = rng.randrange(len(v)) if isinstance(v, list) else rng.choice(list(v))
        r = rng.random()
        if r < 0.15:
            del v[key]
        elif r < 0.25 and isinstance(v, list):
            v.append(rng.choice(NASTY))
        else:
            v[key] = _change(rng, v[key]) if rng.random() < 0.5 else rng.choice(NASTY)
        return v
    return rng.choice(NASTY)


def _json(v) -> bytes:
    return json.dumps(v, default=lambda x: x.hex() if isinstance(x, bytes) else str(x)).encode()


def changed(rng: random.Random, data: bytes, encoding: str) -> bytes:
    """A message's bytes changed: cut short, a bit flipped, or a field of what it decodes to."""
    import msgpack

    r = rng.random()
    if r < 0.1:
        return data[: rng.randrange(len(data) + 1)]
    if r < 0.15 and data:
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    try:
        v = msgpack.unpackb(data) if encoding == "msgpack" else json.loads(data)
    except ValueError:
        return data[::-1]
    v = _change(rng, v)
    if encoding != "msgpack":
        return _json(v)
    try:
        return msgpack.packb(v)
    except (TypeError, ValueError):  # (an integer msgpack cannot hold: as JSON, which is garbage here)
        return _json(v)


def copy(src: Path, dst: Path, rng: random.Random) -> list[tuple[str, bytes, bytes]]:
    """A copy of the log at ``src`` with some messages changed; returns (topic, before, after) of each."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
        metadata = list(reader.iter_metadata())
    picked = set(rng.sample(range(len(messages)), min(rng.choice([1, 1, 2, 5, 30]), len(messages))))
    out = []
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        for md in metadata:
            d = dict(md.metadata)
            if d and rng.random() < 0.15:
                key = rng.choice(list(d))
                before = d[key]
                if rng.random() < 0.3:
                    del d[key]
                else:
                    d[key] = str(rng.choice(NASTY))
                out.append((f"metadata {md.name}.{key}", before.encode(), d.get(key, "").encode()))
            w.add_metadata(md.name, d)
        channels, schemas = {}, {}
        for i, (schema, channel, m) in enumerate(messages):
            if channel.id not in channels:
                sid = 0
                if schema is not None:
                    if schema.id not in schemas:
                        schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schemas[schema.id]
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
            data = m.data
            if i in picked:
                data = changed(rng, m.data, channel.message_encoding)
                out.append((channel.topic, m.data, data))
            w.add_message(channels[channel.id], log_time=m.log_time, data=data, publish_time=m.publish_time)
        w.finish()
    return out


def _decoded(topic: str, data: bytes):
    from node import wire

    kind = topic.split("/")[0]
    try:
        if kind == "air":
            return tuple(wire.decode_air(data))
        if kind == "rx":
            return wire.decode_rx(data)
        return json.loads(data)
    except ValueError:
        return "malformed"


UNREAD_METADATA = ("metadata run.transport", "metadata run.version", "metadata run.run_id")


def inert(changes: list[tuple[str, bytes, bytes]]) -> bool:
    """Does every changed message decode to what it held (and no metadata field changed)?"""
    return all(not topic.startswith("metadata") and _decoded(topic, a) == _decoded(topic, b)
               for topic, a, b in changes)


def unchecked(changes: list[tuple[str, bytes, bytes]]) -> bool:
    """Is every change inert, a record that sends nothing switched between listening and
    sleeping, or a metadata field verification does not read?"""
    from node.wire import TX

    def one(topic: str, a: bytes, b: bytes) -> bool:
        if topic in UNREAD_METADATA or inert([(topic, a, b)]):
            return True
        x, y = _decoded(topic, a), _decoded(topic, b)
        return (topic.startswith("air") and isinstance(x, tuple) and isinstance(y, tuple) and TX not in (x[3], y[3])
                and x[:3] + x[4:] == y[:3] + y[4:])

    return all(one(*c) for c in changes)


def check(i: int, log: Path, folder: Path) -> tuple[str, str]:
    """(outcome, detail) of case ``i``: "crash", "unnoticed", "flagged", "inert" or "unchecked"."""
    from typer.testing import CliRunner

    from node.cli import app

    rng = random.Random(i)
    dst = folder / f"case{i}.mcap"
    changes = copy(log, dst, rng)
    verified = None
    for cmd in (["replay", dst, "--verify"], ["report", dst, "-o", folder / f"case{i}.html"],
                ["export-foxglove", dst, folder / f"case{i}-foxglove.mcap"]):
        res = CliRunner().invoke(app, [str(a) for a in cmd])
        if (res.exception is not None and not isinstance(res.exception, SystemExit)) or res.exit_code not in (0, 1, 2):
            tb = "".join(traceback.format_exception(res.exception)) if res.exception is not None else res.output
            return "crash", f"{cmd[0]} exited {res.exit_code}: {tb[-1500:]}"
        if verified is None:
            verified = res.exit_code == 0
    if not verified:
        return "flagged", ""
    if inert(changes):
        return "inert", ""
    if unchecked(changes):
        return "unchecked", ""
    shown = "; ".join(f"{t}: {a[:60]!r} -> {b[:60]!r}" for t, a, b in changes[:3])
    return "unnoticed", f"verified clean with {len(changes)} change(s): {shown}"


def _a_file(text: str) -> Path:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return Path(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.log_fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", type=_a_file, help="the run log to change (default: a fresh run of scenarios/line.toml)")
    ap.add_argument("--cases", type=count(1, 1_000_000), default=200)
    ap.add_argument("--first", type=count(0, 10**9), default=0, help="the first case number")
    ap.add_argument("--keep", type=Path, help="write the copies here (default: a temporary folder)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        log = args.log or base_log(folder / "base")
        tally = cases(args.first, args.cases, lambda i: check(i, log, folder), lambda what: what in ("crash", "unnoticed"),
                      lambda i: folder / f"case{i}.mcap")
    return 1 if tally.get("crash") or tally.get("unnoticed") else 0


def base_log(out: Path) -> Path:
    """A small allocation run's log: DBTA on the 8-robot line, in process."""
    from node.launcher import RunOptions, launch
    from node.scenario import load

    launch(load("scenarios/line.toml").with_overrides(strategy="dbta", tasks=6), RunOptions(out=out, transport="inproc"))
    return out / "run.mcap"


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
