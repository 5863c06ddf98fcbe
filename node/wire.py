"""The only module that turns records into bytes and bytes into records.

Air record (topic ``mrta/<run>/air/<node>``), a msgpack array::

    [version, node, tick, horizon, action, frame, x_m, y_m, tx_power_dbm]

``action`` is OFF (0), LISTEN (1) or TX (2) during ``tick``; ``frame`` is the 802.15.4 PSDU
when transmitting, else nil. ``horizon`` (> tick) promises that the node does not transmit in
any tick t with tick < t < horizon: one record covers [tick, horizon). (What the node does in
those later ticks, listen or sleep, is its own business: its reception report says when it
listened.)

Reception report (topic ``rx``), a msgpack array ``[version, node, [[tick, kind, [senders]], ...]]``
in tick order: what the node decoded in every tick it listened (kind per :class:`radio.Rx`).

Plan (topic ``plan``, mobility "follow" only), a msgpack array
``[version, node, done, [[round, x_m, y_m], ...]]``: where the node's radio is during those
rounds (a promise, as a record is), and ``done`` once the node has finished.

Events and results (topics ``event``, ``result``) are JSON objects, so that they can be read
by people and shown by MCAP tools with a JSON Schema.

Anything malformed raises :class:`Malformed`, which callers count and drop (a remote error).
"""

from __future__ import annotations

import json
import math
from typing import Any, NamedTuple

import msgpack

from .radio import MAX_FRAME_BYTES, Rx

VERSION = 1
OFF, LISTEN, TX = 0, 1, 2
ACTION_NAMES = {OFF: "off", LISTEN: "listen", TX: "tx"}
HORIZON_END = (1 << 62)  # "covers every tick from here on": a node that has finished
MAX_LOG_TIME_NS = (1 << 63) - 1  # the latest log time an MCAP reader takes (a tick's time is clamped to it)


class Malformed(ValueError):
    """Bytes from the bus that are not a valid record (the peer misbehaved)."""


class AirRecord(NamedTuple):
    node: int
    tick: int
    horizon: int
    action: int
    frame: bytes | None
    x_m: float
    y_m: float
    tx_power_dbm: float


_pack = msgpack.Packer(use_bin_type=True).pack
_unpackb = msgpack.unpackb
_record = tuple.__new__  # _record(AirRecord, fields): an AirRecord without the Python-level __new__


def encode_air(r: AirRecord) -> bytes:
    return _pack([VERSION, r.node, r.tick, r.horizon, r.action, r.frame, r.x_m, r.y_m, r.tx_power_dbm])


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def decode_air(data: bytes, expect_node: int | None = None) -> AirRecord:
    try:
        v = _unpackb(data, raw=False, use_list=False)
    except Exception as e:  # msgpack raises several types for garbage
        raise Malformed(f"not msgpack: {e}") from None
    if type(v) is not tuple or len(v) != 9 or v[0] != VERSION:
        raise Malformed("not an air record of version 1")
    _, node, tick, horizon, action, frame, x, y, p = v
    if not (type(node) is int and type(tick) is int and type(horizon) is int):
        raise Malformed("node, tick and horizon must be integers")
    if tick < 0 or horizon <= tick or node < 0:
        raise Malformed(f"bad tick/horizon {tick}/{horizon}")
    if expect_node is not None and node != expect_node:
        raise Malformed(f"record of node {node} published under node {expect_node}")
    if type(action) is not int or action not in ACTION_NAMES:
        raise Malformed(f"unknown action {action!r}")
    if action == TX:
        if not isinstance(frame, bytes) or not frame or len(frame) > MAX_FRAME_BYTES:
            raise Malformed("TX record without a valid frame")
    elif frame is not None:
        raise Malformed("frame on a non-TX record")
    if type(x) is float and type(y) is float and type(p) is float:  # (what robots send: one check)
        if -1e7 <= x <= 1e7 and -1e7 <= y <= 1e7 and -100.0 <= p <= 100.0:  # (False for nan)
            return _record(AirRecord, v[1:])  # (= AirRecord(node, tick, ..., p))
    if not (_num(x) and _num(y) and _num(p)):
        raise Malformed("position and power must be numbers")
    if abs(x) > 1e7 or abs(y) > 1e7 or not -100.0 <= p <= 100.0:
        raise Malformed("position beyond 10,000 km or power outside -100..100 dBm")
    return AirRecord(node, tick, horizon, action, frame, float(x), float(y), float(p))


def air_tick(data: bytes) -> int:
    """The tick of an encoded air record (for the recorder's log time), or -1."""
    try:
        v = msgpack.unpackb(data, raw=False)
        return int(v[2])
    except Exception:
        return -1


def encode_rx(node: int, entries: list[tuple[int, int, tuple[int, ...]]]) -> bytes:
    return _pack([VERSION, node, [[t, int(k), list(s)] for t, k, s in entries]])


def _id(v: Any) -> bool:
    return type(v) is int and 0 <= v < HORIZON_END


def decode_rx(data: bytes) -> tuple[int, list[tuple[int, Rx, tuple[int, ...]]]]:
    """A reception report; ticks, node and senders are integers from 0 (below HORIZON_END)."""
    try:
        ver, node, entries = msgpack.unpackb(data, raw=False)
        if ver != VERSION or not isinstance(entries, list):
            raise ValueError("not a report of version 1")
        out = []
        for t, k, s in entries:
            if not (_id(t) and type(k) is int and isinstance(s, list) and all(_id(x) for x in s)):
                raise ValueError(f"entry {[t, k, s]!r} is not [tick, kind, [senders]] of integers from 0")
            out.append((t, Rx(k), tuple(s)))
        if not _id(node):
            raise ValueError(f"node {node!r}")
        return node, out
    except Exception as e:
        raise Malformed(f"bad reception report: {e}") from None


def encode_plan(node: int, entries: list[tuple[int, float, float]], done: bool) -> bytes:
    return _pack([VERSION, node, done, [[e, x, y] for e, x, y in entries]])


def decode_plan(data: bytes, expect_node: int | None = None) -> tuple[int, bool, list[tuple[int, float, float]]]:
    try:
        v = msgpack.unpackb(data, raw=False, use_list=True)
    except Exception as e:
        raise Malformed(f"not msgpack: {e}") from None
    if not isinstance(v, list) or len(v) != 4 or v[0] != VERSION:
        raise Malformed("not a plan of version 1")
    _, node, done, entries = v
    if type(node) is not int or node < 0 or (expect_node is not None and node != expect_node):
        raise Malformed(f"plan of node {node!r} published under node {expect_node}")
    if type(done) is not bool or not isinstance(entries, list):
        raise Malformed("plan: done must be a boolean and entries a list")
    out = []
    for e in entries:
        if not (isinstance(e, list) and len(e) == 3 and type(e[0]) is int and e[0] >= 0 and _num(e[1]) and _num(e[2])
                and abs(e[1]) <= 1e7 and abs(e[2]) <= 1e7):
            raise Malformed(f"plan entry {e!r} is not [round, x_m, y_m]")
        out.append((e[0], float(e[1]), float(e[2])))
    return node, done, out


def encode_json(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":"), sort_keys=True).encode()


def decode_json(data: bytes) -> dict:
    try:
        obj = json.loads(data)
    except Exception as e:
        raise Malformed(f"not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise Malformed("JSON record is not an object")
    return obj


# --- what may arrive on event/<k> and result/<k> (anyone on the bus can publish there) ----------

def _int(v: Any, lo: int = 0, hi: int | None = None) -> bool:
    return type(v) is int and v >= lo and (hi is None or v < hi)


def _ints(v: Any, lo: int = 0, hi: int | None = None) -> bool:
    return isinstance(v, list) and all(_int(x, lo, hi) for x in v)


EVENT_INTS = ("tick", "slot", "allocated", "known", "neighbour")  # optional fields: non-negative integers


def _whose(obj: Any, n: int, sender: int | None, what: str) -> str | None:
    """An object naming a robot of the run, the one whose key it came under."""
    if not isinstance(obj, dict):
        return "not an object"
    node = obj.get("node")
    if not _int(node, 0, n):
        return f"node {node!r} is not a robot id of this run"
    if sender is not None and node != sender:
        return f"{what} of robot {node} published under robot {sender}"
    return None


def check_event(ev: Any, n: int, sender: int | None = None) -> str | None:
    """Why ``ev`` (a decoded event/<sender> message) is not an event a robot of an ``n``-robot
    run could have sent, or None. Only the shape is checked: what every reader relies on."""
    why = _whose(ev, n, sender, "event")
    if why is not None:
        return why
    if not isinstance(ev.get("kind"), str):
        return "kind is not a string"
    if "round" in ev and ev["round"] is not None and not _int(ev["round"]):
        return f"round {ev['round']!r} is not a round number"
    for key in EVENT_INTS:
        if key in ev and ev[key] is not None and not _int(ev[key]):
            return f"{key} {ev[key]!r} is not a non-negative integer"
    if "neighbour" in ev and ev["neighbour"] is not None and not _int(ev["neighbour"], 0, n):
        return f"neighbour {ev['neighbour']!r} is not a robot id of this run"
    if "members" in ev and not _ints(ev["members"], 0, n):
        return "members is not a list of robot ids"
    return None


ROUND_INTS = ("off_slot", "off_tick", "flags_set", "bad_frames", "radio_on_us", "tx_us", "frames_sent", "rx_ok",
              "collisions", "captures", "lost", "silence")


def check_result(r: Any, n: int, rounds: int, sender: int | None = None) -> str | None:
    """Why ``r`` (a decoded result/<sender> message) is not a result the summary can read, or None."""
    why = _whose(r, n, sender, "result")
    if why is not None:
        return why
    rows = r.get("rounds")
    if not isinstance(rows, list):
        return "rounds is not a list"
    for x in rows:
        if not isinstance(x, dict) or not _int(x.get("round"), 0, rounds):
            return "a round without a round number of this run"
        if type(x.get("complete")) is not bool:
            return f"round {x['round']}: complete is not a boolean"
        if x.get("complete_slot") is not None and not _int(x["complete_slot"]):
            return f"round {x['round']}: complete_slot is not a slot"
        if not _int(x.get("off_slot")):
            return f"round {x['round']}: off_slot is not a slot"
        for key in ROUND_INTS:
            if key in x and not _int(x[key]):
                return f"round {x['round']}: {key} is not a non-negative integer"
        for key in ("members", "heard_from"):
            if key in x and x[key] is not None and not _ints(x[key], 0, n):
                return f"round {x['round']}: {key} is not a list of robot ids"
        alloc = x.get("allocation")
        if alloc is not None and not (isinstance(alloc, dict) and all(
                isinstance(t, str) and t.isdigit() and _int(w, 0, n) for t, w in alloc.items())):
            return f"round {x['round']}: allocation is not task -> robot"
    queue = r.get("queue", [])
    if not (isinstance(queue, list) and all(_ints(q) and len(q) == 3 for q in queue)):
        return "queue is not a list of [task, start_us, finish_us]"
    for key in ("malformed", "end_tick", "rx_entries", "duplicates"):
        if key in r and not _int(r[key]):
            return f"{key} is not a non-negative integer"
    for key in ("repairs", "repooled", "lives", "handed_over"):
        if key in r and not (isinstance(r[key], list) and all(isinstance(d, dict) for d in r[key])):
            return f"{key} is not a list of objects"
    for key in ("view", "received", "lost_neighbours", "realtime", "watched"):
        if key in r and not isinstance(r[key], dict):
            return f"{key} is not an object"
    return None


def decode_event(data: bytes, n: int, sender: int | None = None) -> dict:
    """An event/<sender> message, decoded and checked (:func:`check_event`); raises Malformed."""
    ev = decode_json(data)
    why = check_event(ev, n, sender)
    if why is not None:
        raise Malformed(why)
    return ev


def decode_result(data: bytes, n: int, rounds: int, sender: int | None = None) -> dict:
    """A result/<sender> message, decoded and checked (:func:`check_result`); raises Malformed."""
    r = decode_json(data)
    why = check_result(r, n, rounds, sender)
    if why is not None:
        raise Malformed(why)
    return r


def key_robot(key: str) -> int | None:
    """The robot id a key ends in (``mrta/<run>/<topic>/<k>``), or None."""
    tail = key.rsplit("/", 1)[-1]
    return int(tail) if tail.isdigit() else None


RUN_ID_FORBIDDEN = frozenset("/*$#? \t\r\n")  # (Zenoh's key expression syntax: a run id is one chunk of a key)


def run_id_problem(run_id: str) -> str | None:
    """Why ``run_id`` cannot be a run id (one chunk of every key: ``mrta/<run>/...``), or None."""
    if not run_id:
        return "a run id that is not empty"
    bad = sorted(set(run_id) & RUN_ID_FORBIDDEN)
    if bad:
        return f"a run id without {' '.join(repr(c) for c in bad)} (Zenoh key syntax)"
    return None


def run_id_of(name: str) -> str:
    """A run id made from a scenario name: every character a key cannot hold replaced by '-'."""
    return "".join("-" if c in RUN_ID_FORBIDDEN else c for c in name) or "run"


def decode_pose(data: bytes) -> tuple[float, float]:
    """A pose/<k> message (JSON ``{"x_m": X, "y_m": Y}``, from a car's driver): two finite numbers
    within the scenario's coordinate bounds; raises Malformed."""
    from .scenario import MAX_COORD_M

    pose = decode_json(data)
    if not isinstance(pose, dict):
        raise Malformed("a pose is a JSON object {x_m, y_m}")
    xy = pose.get("x_m"), pose.get("y_m")
    if not all(type(v) in (int, float) and math.isfinite(v) and abs(v) <= MAX_COORD_M for v in xy):
        raise Malformed(f"a pose's x_m and y_m are numbers within {MAX_COORD_M:g} m of the origin, got {xy!r}")
    return float(xy[0]), float(xy[1])
