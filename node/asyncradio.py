"""Reception of asynchronous (CSMA) traffic: frames that last several ticks and overlap partly.

The rules (DESIGN.md section 3), on 320 us ticks (the 802.15.4 backoff unit):
- A frame of n bytes occupies ceil((n + 6) x 32 us / tick) ticks from the tick it starts in.
- A receiver that is not locked onto a frame locks onto a frame that starts now if it is
  decodable and beats everything else on the air (noise, other frames starting now, frames
  already under way) by ``capture_db``. Byte-identical frames starting in the same tick add up
  (constructive interference, as in the slotted case).
- A frame that starts while the receiver is locked cannot take the lock: the lock would have to
  move within the locked frame's preamble (160 us), and frames start on tick boundaries 320 us
  apart. It only adds interference. (EMANE keeps the earliest lock the same way; Cooja's MRM
  lets the newest win, which is wrong.)
- The locked frame survives if in every tick of its length its SINR clears ``capture_db``;
  otherwise it is lost in that tick (a collision). It is decoded in its last tick.
- Transmitting (half duplex) ends any lock.

:class:`AsyncReceiver` is deterministic: its answer for a tick depends only on the transmissions
on the air so far, so the shim, replay and tests all get the same receptions.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from . import radio
from .radio import Outcome, RadioModel, Rx


class AirFrame(NamedTuple):
    sender: int
    x_m: float
    y_m: float
    power_dbm: float
    frame: bytes
    start: int
    end: int  # first tick after the frame


def frame_ticks(frame_bytes: int, tick_us: int) -> int:
    return max(1, -(-radio.airtime_us(frame_bytes) // tick_us))


RECEIVING = Outcome(Rx.BUSY)


class AsyncReceiver:
    def __init__(self, model: RadioModel, seed: int, receiver: int, pos: tuple[float, float]):
        self.model, self.seed, self.receiver, self.pos = model, seed, receiver, pos
        self.lock: tuple[bytes, int, int, tuple[int, ...]] | None = None  # frame, start, end, senders
        self.interfered = False

    def _power(self, f: AirFrame) -> tuple[float, bool, bool]:
        return radio.link(self.model, self.seed, f.sender, f.x_m, f.y_m, f.power_dbm, self.receiver, *self.pos)

    def transmitting(self) -> None:
        self.lock = None

    def busy(self, active: list[AirFrame], threshold_dbm: float) -> bool:
        """Clear-channel assessment: energy from any frame on the air above the threshold."""
        for f in active:
            p, _ok, inter = self._power(f)
            if inter and p >= threshold_dbm:
                return True
        return False

    def step(self, tick: int, active: list[AirFrame]) -> Outcome:
        """What the receiver makes of ``tick``, given every frame on the air in it."""
        groups: dict[tuple[bytes, int], list] = {}  # (frame, start) -> [mW, decodable, heard, weak]
        for f in active:
            if f.sender == self.receiver:
                continue
            p, ok, inter = self._power(f)
            if not inter:
                continue
            g = groups.setdefault((f.frame, f.start), [0.0, False, [], []])
            g[0] += 10.0 ** (p / 10.0)
            g[1] = g[1] or ok
            (g[2] if ok else g[3]).append(f.sender)
        noise = 10.0 ** (self.model.noise_floor_dbm / 10.0) if self.model.model == "logdistance" else 0.0
        total = sum(g[0] for g in groups.values())

        def clears(key) -> bool:
            p = groups[key][0]
            rest = total - p + noise
            return rest <= 0.0 or (p > total - p and 10.0 * math.log10(p / rest) >= self.model.capture_db)

        if self.lock is not None:
            frame, start, end, senders = self.lock
            key = (frame, start)
            if key not in groups or not clears(key):
                self.lock = None
                return Outcome(Rx.COLLISION)
            self.interfered = self.interfered or len(groups) > 1
            if tick + 1 >= end:
                self.lock = None
                return Outcome(Rx.RX, senders, frame, self.interfered)
            return RECEIVING
        if not groups:
            return radio.SILENCE
        starting = [k for k in groups if k[1] == tick]
        if not starting:
            return Outcome(Rx.LOST)  # energy on the air, but no frame start to lock onto
        best = max(starting, key=lambda k: (groups[k][0], k[0]))
        g = groups[best]
        if not g[1] or (self.model.model == "logdistance"
                        and g[0] < 10.0 ** (self.model.sensitivity_dbm / 10.0)) or not clears(best):
            return Outcome(Rx.COLLISION) if len(groups) > 1 else Outcome(Rx.LOST)
        frame, start = best
        end = max(f.end for f in active if f.frame == frame and f.start == start)
        senders = tuple(sorted(g[2] or g[3]))
        self.interfered = len(groups) > 1
        if tick + 1 >= end:
            return Outcome(Rx.RX, senders, frame, self.interfered)
        self.lock = (frame, start, end, senders)
        return RECEIVING
