"""The radio physics: one pure function decides what a receiver decodes in a tick.

Everything that asks "who heard whom" (the Zenoh shim, the in-process transport, replay
verification and the tests) calls :func:`resolve`. Its answer depends only on its arguments:
the transmissions in the receiver's interference range, the receiver, the radio model and an
RNG draw named by (run seed, tick, receiver). Never on the order records arrived in.

Rules (DESIGN.md section 3; CC2420 / IEEE 802.15.4 figures):
- ``udg``: a frame is decodable within ``range_m``; a sender within ``interference_range_m``
  adds interference. Signal strength still follows the log-distance law so that capture can
  compare powers.
- ``logdistance``: P_rx = P_tx - PL(d0) - 10 n log10(d / d0) + shadowing (a fixed, seeded,
  symmetric offset per link). Decodable at or above ``sensitivity_dbm`` (CC2420: -95 dBm);
  senders below ``interference_floor_dbm`` are ignored altogether.
- Constructive interference: byte-identical frames in the same tick add up as one signal,
  optionally less reliable the more transmitters there are (``ci_loss_per_extra_tx``).
- Capture: with differing frames, the strongest signal is decoded if it beats the sum of the
  others plus noise by ``capture_db`` (3 dB, as in Cooja's MRM) and is strictly the strongest.
  Otherwise nothing is decoded. Noise counts only in ``logdistance``: ``udg`` decodes a lone
  frame anywhere within ``range_m``.
- At most one frame is decoded per receiver per tick; a transmitting node hears nothing.
- 802.15.4 frames are at most 127 bytes; airtime is 32 us per byte at 250 kbps, plus the
  6-byte synchronisation header and length field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import NamedTuple, Sequence

from . import rng

MAX_FRAME_BYTES = 127
PHY_OVERHEAD_BYTES = 6  # preamble (4) + SFD (1) + PHR length byte (1)
US_PER_BYTE = 32  # 250 kbps
BACKOFF_UNIT_US = 320
CCA_US = 128

MODELS = ("udg", "logdistance")


class FrameTooLong(ValueError):
    """A protocol asked to send more than an 802.15.4 frame holds (a local misuse)."""


def airtime_us(frame_bytes: int) -> int:
    """Time on air of a frame with ``frame_bytes`` of PSDU."""
    return (frame_bytes + PHY_OVERHEAD_BYTES) * US_PER_BYTE


def check_frame(frame: bytes) -> None:
    if len(frame) > MAX_FRAME_BYTES:
        raise FrameTooLong(f"frame of {len(frame)} bytes exceeds the {MAX_FRAME_BYTES}-byte 802.15.4 limit")


@dataclass(frozen=True, slots=True)
class RadioModel:
    model: str = "udg"
    range_m: float = 25.0
    interference_range_m: float = 35.0
    tx_power_dbm: float = 0.0
    sensitivity_dbm: float = -95.0
    noise_floor_dbm: float = -100.0
    interference_floor_dbm: float = -100.0
    capture_db: float = 3.0
    pathloss_exponent: float = 3.0
    pathloss_d0_db: float = 40.0
    d0_m: float = 1.0
    shadowing_sigma_db: float = 0.0
    ci_loss_per_extra_tx: float = 0.0
    loss_prob: float = 0.0
    # "fixed": radios stay where the robots started; "follow": they move with the robots
    # (node.mobility). Not physics: left out of the link cache's key.
    mobility: str = field(default="fixed", compare=False)
    # the model is a key of the link cache, looked up for every sender of every tick: hash once
    _hash: int = field(default=0, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_hash", hash(tuple(getattr(self, f.name) for f in fields(self) if f.compare)))

    def __hash__(self) -> int:
        return self._hash


class Tx(NamedTuple):
    """One transmission heard in a tick (what an air record says)."""

    sender: int
    x_m: float
    y_m: float
    power_dbm: float
    frame: bytes


class Rx(IntEnum):
    SILENCE = 0  # no energy from any sender in interference range
    RX = 1  # one frame decoded (possibly from several identical transmitters)
    COLLISION = 2  # differing frames, none strong enough to capture
    LOST = 3  # one frame present but not decodable (range, sensitivity, random loss)
    BUSY = 4  # asynchronous traffic: locked onto a frame still on the air


class Outcome(NamedTuple):
    kind: Rx
    senders: tuple[int, ...] = ()  # the decoded group, ascending ids
    frame: bytes = b""
    captured: bool = False  # decoded although a differing frame was on the air


SILENCE = Outcome(Rx.SILENCE)


def _dbm_to_mw(dbm: float) -> float:
    return 10.0 ** (dbm / 10.0)


def _shadowing_db(model: RadioModel, seed: int, a: int, b: int) -> float:
    if model.shadowing_sigma_db <= 0.0:
        return 0.0
    lo, hi = (a, b) if a <= b else (b, a)
    u1 = max(rng.uniform(seed, "shadow", lo, hi, 1), 1e-12)
    u2 = rng.uniform(seed, "shadow", lo, hi, 2)
    return model.shadowing_sigma_db * math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


LINK_CACHE_MAX = 1 << 16
_link_caches: dict[tuple[RadioModel, int], dict] = {}


def _links(model: RadioModel, seed: int) -> dict:
    """The memo of :func:`link` for one model and seed, keyed by the pair's ids, positions and
    power (hashing the model once per reception instead of once per transmission: the model's
    hash and equality were a tenth of a replay's time)."""
    c = _link_caches.get((model, seed))
    if c is None or len(c) > LINK_CACHE_MAX:
        if c is None and len(_link_caches) >= 4:  # (a sweep runs many seeds in one process)
            _link_caches.clear()
        c = _link_caches[(model, seed)] = {}
    return c


def link(model: RadioModel, seed: int, sender: int, sx: float, sy: float, power_dbm: float,
         receiver: int, rx: float, ry: float) -> tuple[float, bool, bool]:
    """(received power in dBm, decodable, interferes) for one sender-receiver pair."""
    c = _links(model, seed)
    key = (sender, sx, sy, power_dbm, receiver, rx, ry)
    v = c.get(key)
    if v is None:
        v = c[key] = _link(model, seed, sender, sx, sy, power_dbm, receiver, rx, ry)
    return v


def _link(model: RadioModel, seed: int, sender: int, sx: float, sy: float, power_dbm: float,
          receiver: int, rx: float, ry: float) -> tuple[float, bool, bool]:
    d = max(math.hypot(sx - rx, sy - ry), 1e-3)
    p = (power_dbm - model.pathloss_d0_db
         - 10.0 * model.pathloss_exponent * math.log10(max(d, model.d0_m) / model.d0_m)
         + _shadowing_db(model, seed, sender, receiver))
    if model.model == "udg":
        return p, d <= model.range_m, d <= model.interference_range_m
    return p, p >= model.sensitivity_dbm, p >= model.interference_floor_dbm


def interferes(model: RadioModel, seed: int, sender: int, spos: tuple[float, float], power_dbm: float,
               receiver: int, rpos: tuple[float, float]) -> bool:
    """True if ``sender`` can affect reception at ``receiver`` (so the receiver must wait for it)."""
    return link(model, seed, sender, spos[0], spos[1], power_dbm, receiver, rpos[0], rpos[1])[2]


def resolve(model: RadioModel, seed: int, tick: int, receiver: int, rpos: tuple[float, float],
            txs: Sequence[Tx]) -> Outcome:
    """What ``receiver`` at ``rpos``, listening during ``tick``, decodes from ``txs``."""
    groups: dict[bytes, list] = {}  # frame -> [power mW, decodable, decodable senders, other senders]
    rx_, ry_ = rpos
    links = _links(model, seed)
    for tx in txs:
        if tx.sender == receiver:
            continue
        key = (tx.sender, tx.x_m, tx.y_m, tx.power_dbm, receiver, rx_, ry_)
        v = links.get(key)
        if v is None:
            v = links[key] = _link(model, seed, tx.sender, tx.x_m, tx.y_m, tx.power_dbm, receiver, rx_, ry_)
        p, ok, inter = v
        if not inter:
            continue
        g = groups.get(tx.frame)
        if g is None:
            g = groups[tx.frame] = [0.0, False, [], []]
        g[0] += _dbm_to_mw(p)
        g[1] = g[1] or ok
        (g[2] if ok else g[3]).append(tx.sender)
    if not groups:
        return SILENCE
    # strongest signal first; equal powers ordered by the frame bytes (a total, arrival-free order)
    ranked = sorted(groups.items(), key=lambda kv: (-kv[1][0], kv[0]))
    frame, (p_mw, decodable, heard, weak) = ranked[0]
    many = len(ranked) > 1
    failed = Outcome(Rx.COLLISION) if many else Outcome(Rx.LOST)
    if not decodable:
        return failed
    if model.model == "logdistance" and p_mw < _dbm_to_mw(model.sensitivity_dbm):
        return failed
    others_mw = sum(g[0] for _, g in ranked[1:])
    # udg decides decodability by distance alone, so noise only matters to logdistance
    noise_mw = _dbm_to_mw(model.noise_floor_dbm) if model.model == "logdistance" else 0.0
    if others_mw + noise_mw > 0.0:
        if p_mw <= others_mw or 10.0 * math.log10(p_mw / (noise_mw + others_mw)) < model.capture_db:
            return failed  # (with capture_db = 0, equal powers still capture nothing)
    # who was heard: the group's members that are decodable on their own (in logdistance a
    # frame may only clear the sensitivity as the sum of several weak copies: then all of them)
    senders = heard or weak
    n_tx = len(heard) + len(weak)
    reliability = (1.0 - model.loss_prob) * max(0.0, 1.0 - model.ci_loss_per_extra_tx * (n_tx - 1))
    if reliability < 1.0 and rng.uniform(seed, "rx", tick, receiver) >= reliability:
        return failed
    return Outcome(Rx.RX, tuple(sorted(senders)), frame, many)
