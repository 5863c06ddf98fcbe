"""netflood over CSMA, the asynchronous baseline, as a sans-I/O protocol on 320 us ticks.

netflood (Contiki, core/net/rime/netflood.c) on top of ipolite and a CSMA MAC:
- Header: originator, originator's sequence number, hops. A packet is dropped if it comes from
  the last originator this node forwarded with a sequence number not newer than the last one;
  otherwise it is handed to the application and, if hops < HOPS_MAX (16), forwarded with
  hops + 1, and only then remembered. netflood remembers only the last, so a stale copy arriving
  after another originator's packet is taken and forwarded again (part of why AT is slow).
- Forwarding goes through ipolite: after interval/2 + random(interval/2); a queued copy is
  cancelled when the same packet (originator and seqno) is heard meanwhile (dups = 1); ipolite
  holds one packet, a new one replaces the one waiting. The originator sends at once.
- CSMA: a packet to send waits a random backoff of 0..2^BE - 1 units (BE from ``min_be``),
  then checks the channel (CCA over the last 128 us: the previous tick); busy means another
  backoff with BE + 1 (up to ``max_be``), at most ``max_backoffs`` times, then the packet is
  dropped. Broadcasts get no acknowledgement and no retransmission.
- Lookahead: a node promises no transmission before its next backoff expiry, its queued
  packet's due time, the soonest a packet heard from now on could be forwarded (interval/2 + 1
  and the least of the next forward delays, read ahead: :meth:`Netflood._reception_lead`,
  counted from the first tick in which a frame could be decoded, which the shim gives from
  the neighbours' records), or the next period; so idle ticks cost neighbours no waiting. An
  idle listener's promise ends on a multiple of interval/2 + the shortest frame's airtime, so
  that neighbours' promises end together. ``on_tick`` is also called at
  every tick in which the node acts by itself (the period's last tick, the radio going off),
  so what it does never depends on how far it could promise (a test calls it every tick).

The application (:class:`FloodApp`) gives each node's own packet per period (or none) and
takes what arrives.
"""

from __future__ import annotations

import random
import struct
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

from .asyncradio import frame_ticks
from .radio import Outcome, Rx
from .shim import Action
from .wire import LISTEN, OFF, TX

FRAME_TYPE = 0x4E
READ_AHEAD = 32  # forward delays a listener reads ahead at most (with the defaults 26 can matter)
_HDR = struct.Struct(">BHBB")  # type, originator, seqno, hops
HEADER_BYTES = _HDR.size


@dataclass(frozen=True)
class NetfloodConfig:
    tick_us: int = 320
    period_ms: int = 2000
    rounds: int = 3
    interval_ms: int = 32  # queue_time (CLOCK_SECOND/32 in Contiki's example): delay interval/2 + random(interval/2)
    hops_max: int = 16
    min_be: int = 3
    max_be: int = 5
    max_backoffs: int = 4
    cca_threshold_dbm: float = -90.0  # Contiki's CC2420_CONF_CCA_THRESH -45 + RSSI offset -45
    spread_ms: int = 500  # own packets go out at a random time in the first spread_ms of a period
    quiet_ms: int = 200  # after the send window, radio off after this long with nothing heard or sent

    @property
    def period_ticks(self) -> int:
        return self.period_ms * 1000 // self.tick_us

    def ticks(self, ms: float) -> int:
        return max(1, int(ms * 1000 // self.tick_us))


class FloodApp(Protocol):
    def own_packet(self, round_no: int, now_us: int) -> bytes | None: ...
    def deliver(self, originator: int, payload: bytes, tick: int) -> None: ...


@dataclass
class Queued:
    originator: int
    seqno: int
    hops: int
    payload: bytes
    due: int  # tick at which the MAC gets it

    def frame(self) -> bytes:
        return _HDR.pack(FRAME_TYPE, self.originator, self.seqno & 0xFF, self.hops) + self.payload


@dataclass
class Mac:
    packet: Queued
    until: int  # backoff expires
    nb: int = 0
    be: int = 3


@dataclass
class RoundStats:
    round: int
    start: int
    heard: set = field(default_factory=set)
    last_new_tick: int | None = None
    forwarded: int = 0
    dropped_busy: int = 0
    cancelled: int = 0
    stale_reforwards: int = 0
    first_rx_tick: int | None = None  # when this node first heard anything (a flood's arrival)


class Netflood:
    asynchronous = True
    # a silent tick while listening only clears the channel-busy flag (on_channel) and
    # on_reception ignores it: the shim may take silent stretches at once (RadioShim._silent_stretch)
    quiet_listening = True

    def __init__(self, node: int, n_nodes: int, cfg: NetfloodConfig, app: FloodApp, rng: random.Random):
        self.node, self.n, self.cfg, self.app, self.rng = node, n_nodes, cfg, app, rng
        self._period = cfg.period_ticks
        self._half = cfg.ticks(cfg.interval_ms / 2)
        # ipolite's forward delays come from a stream of their own, so that the next ones can be
        # read ahead (_reception_lead): the shortest frame that is forwarded, and how many of
        # the next delays can matter (a reception that many frames later comes too late)
        self._lmin = self.min_frame_ticks = frame_ticks(HEADER_BYTES, cfg.tick_us)
        # the least lead from the tick a frame may start to a forward of what it carries (the
        # frame's last tick, then 1 + interval/2): promises end on multiples of it (on_tick)
        self._grid = self._half + self._lmin
        self._delays = random.Random(rng.getrandbits(64))
        self._next_delays: deque[int] = deque(self._delays.randint(0, self._half)
                                              for _ in range(min(READ_AHEAD, self._half // self._lmin + 1)))
        self.queued: Queued | None = None  # ipolite's one slot (forwards)
        self.own: Queued | None = None  # this node's own packet, due at its send time
        self.macq: list[Queued] = []  # handed to the MAC, waiting for it
        self.mac: Mac | None = None  # the packet in backoff
        self.last: tuple[int, int] | None = None  # the last (originator, seqno) taken
        self.seen: set[tuple[int, int]] = set()  # (bookkeeping only: which packets were ever taken)
        self.seqno = 0
        self.busy_prev = False  # CCA: was the channel busy in the previous tick?
        self.quiet_since = 0
        self.round: int | None = None
        self._lead: int | None = None  # (see _reception_lead; None: to be worked out again)
        self.stats: RoundStats | None = None
        self.events: list[dict] = []
        self.results: list[dict] = []

    def _delay(self) -> int:
        """The next forward's delay after interval/2: random(interval/2)."""
        ahead = self._next_delays
        ahead.append(self._delays.randint(0, self._half))
        self._lead = None
        return ahead.popleft()

    def _reception_lead(self) -> int:
        """The fewest ticks from a tick ``t`` to the transmission of a packet heard from ``t`` on,
        given the forward delays drawn next: the m-th reception from ``t`` on that is forwarded
        takes the m-th, and is decoded at least (m - 1) x Lmin ticks after ``t`` (a frame starts
        after the one before was decoded, and one that is forwarded is at least a header
        long); it is due 1 + interval/2 + its delay after that, and the MAC's backoff can only
        add. Later receptions than those read ahead come too late to matter."""
        if self._lead is None:
            lmin = self._lmin
            soonest = len(self._next_delays) * lmin
            for m, d in enumerate(self._next_delays):
                if m * lmin + d < soonest:
                    soonest = m * lmin + d
            self._lead = 1 + self._half + soonest
        return self._lead

    # --- time -------------------------------------------------------------------------------
    def round_of(self, tick: int) -> int:
        return tick // self._period

    def _start_round(self, r: int, tick: int) -> None:
        self.round = r
        self.stats = RoundStats(r, tick)
        self.quiet_since = tick
        payload = self.app.own_packet(r, tick * self.cfg.tick_us)
        if payload is not None:
            self.seqno = (self.seqno + 1) & 0xFF
            due = tick + self.rng.randint(0, self.cfg.ticks(self.cfg.spread_ms))  # the app's send time
            self.own = Queued(self.node, self.seqno, 0, payload, due)  # sent at once then (ipolite interval 0)
            self.stats.heard.add(self.node)
        self.events.append({"node": self.node, "tick": tick, "kind": "round_start", "round": r, "slot": 0})

    def _finish(self, tick: int) -> None:
        st = self.stats
        complete = len(st.heard) == self.n
        value = getattr(self.app, "value", None)
        self.results.append({
            "round": st.round, "complete": complete, "first_rx_tick": st.first_rx_tick,
            "complete_slot": (st.last_new_tick - st.start) if complete and st.last_new_tick is not None else None,
            "off_slot": tick - st.start, "off_tick": tick - st.start, "flags_set": len(st.heard),
            "value": value, "bad_frames": 0, "forwarded": st.forwarded, "dropped_busy": st.dropped_busy,
            "cancelled": st.cancelled, "stale_reforwards": st.stale_reforwards,
        })
        finish = getattr(self.app, "finish_round", None)
        extra = {}
        if finish is not None:
            self.results[-1].update(finish(st.round, complete, tick * self.cfg.tick_us))
            if "allocation" in self.results[-1]:
                extra = {"allocated": len(self.results[-1]["allocation"])}
            known = getattr(getattr(self.app, "app", None), "allocated", None)
            if isinstance(known, dict):  # (the tasks allocated in this robot's view so far)
                extra["known"] = len(known)
        self.events.append({"node": self.node, "tick": tick, "kind": "off", "round": st.round,
                            "slot": tick - st.start, "complete": complete, **extra})
        self.stats = None

    def _end_round(self, tick: int) -> None:
        """The round's results, and nothing left to send: the radio is off for the rest of the
        period."""
        self._finish(tick)
        self.mac = self.queued = self.own = None
        self.macq = []

    # --- the protocol -------------------------------------------------------------------------
    def on_tick(self, tick: int, first_decode: int | None = None) -> Action:
        cfg = self.cfg
        r = self.round_of(tick)
        next_round = (r + 1) * self._period
        if r >= cfg.rounds:
            return Action(OFF, until=tick + 1)
        if self.round != r:
            done = getattr(self.app, "finished", None)
            if done is not None and done(tick * cfg.tick_us):
                return Action(OFF, until=cfg.rounds * self._period)
            self._start_round(r, tick)
        if self.own is not None and self.own.due <= tick:
            self.macq.append(self.own)
            self.own = None
        if self.queued is not None and self.queued.due <= tick:
            self.macq.append(self.queued)
            self.queued = None
        if self.mac is None and self.macq:
            self.mac = Mac(self.macq.pop(0), tick + self.rng.randint(0, (1 << cfg.min_be) - 1), 0, cfg.min_be)
        if self.mac is not None and self.mac.until <= tick:
            m = self.mac
            if not self.busy_prev:
                self.mac = None
                self.quiet_since = tick
                if m.packet.originator != self.node:
                    self.stats.forwarded += 1
                frame = m.packet.frame()
                if tick + frame_ticks(len(frame), cfg.tick_us) >= next_round:
                    self._end_round(tick)  # the period's last tick goes by in this frame
                return Action(TX, frame)
            m.nb += 1
            if m.nb > cfg.max_backoffs:
                self.mac = None
                self.stats.dropped_busy += 1
            else:
                m.be = min(m.be + 1, cfg.max_be)
                m.until = tick + 1 + self.rng.randint(0, (1 << m.be) - 1)
        # radio off once the window in which robots send their own packets is over and nothing
        # has been heard or sent for quiet_ms
        idle = self.mac is None and self.queued is None and self.own is None and not self.macq
        if self.stats is not None:
            goes_quiet = max(self.stats.start + cfg.ticks(cfg.spread_ms), self.quiet_since + cfg.ticks(cfg.quiet_ms))
            if (idle and tick >= goes_quiet) or tick + 1 >= next_round:
                self._end_round(tick)  # radio off for the rest of the period
        if self.stats is None:
            return Action(OFF, until=next_round)
        # the earliest this node could transmit: its backoff, its queued packet, or a packet heard
        # from now on (_reception_lead), or the next period; and no later than the next tick in
        # which this node acts by itself (the round's last tick, the radio going off when it
        # stays quiet, the MAC taking the next packet after one it gave up on), so that what it
        # does never depends on how far it could promise
        # A packet is heard in the last tick of its frame: no sooner than first_decode, which
        # the shim works out from the neighbours' records (None: this tick). The promise is cut
        # down to a multiple of the least lead (_grid): idle listeners then promise up to the
        # same ticks and publish together, so that a robot gets its neighbours' records of an
        # exchange at once (over Zenoh, with one wake-up rather than one for each)
        until = (tick if first_decode is None else max(tick, first_decode)) + self._reception_lead()
        if until - until % self._grid > tick:
            until -= until % self._grid
        until = min(next_round, until)
        if self.mac is not None:
            until = min(until, self.mac.until)
        elif self.macq:
            until = tick + 1
        for q in (self.queued, self.own):
            if q is not None:
                until = min(until, q.due)
        if tick + 1 < next_round:
            until = min(until, next_round - 1)
        if self.mac is None and self.own is None and not self.macq:
            # idle, or idle but for a forward that a packet heard would cancel (ipolite): then
            # the radio goes off by itself at goes_quiet (never sooner than now, receptions
            # only put it off), however far the shim could have let the node promise
            until = min(until, goes_quiet)
        return Action(LISTEN, until=max(until, tick + 1))

    def on_channel(self, tick: int, busy: bool) -> None:
        self.busy_prev = busy
        if busy:
            self.quiet_since = tick

    def on_reception(self, tick: int, out: Outcome) -> None:
        if out.kind != Rx.RX or self.stats is None or len(out.frame) < HEADER_BYTES:
            return
        typ, orig, seqno, hops = _HDR.unpack_from(out.frame)
        if typ != FRAME_TYPE or orig >= self.n:
            return
        key = (orig, seqno)
        q = self.queued
        if q is not None and (q.originator, q.seqno) == key:  # ipolite, dups = 1: heard it, drop ours
            self.queued = None
            self.stats.cancelled += 1
        if self.last is not None and orig == self.last[0] and seqno <= self.last[1]:
            return  # the last packet taken, or older from the same originator
        stale = key in self.seen
        self.seen.add(key)
        if orig not in self.stats.heard:
            self.stats.heard.add(orig)
            self.stats.last_new_tick = tick
        if self.stats.first_rx_tick is None:
            self.stats.first_rx_tick = tick - self.stats.start
        self.app.deliver(orig, out.frame[HEADER_BYTES:], tick)
        if hops < self.cfg.hops_max:  # forwarded (and only then remembered) with hops + 1
            if stale:
                self.stats.stale_reforwards += 1
            self.last = key
            due = tick + 1 + self._half + self._delay()
            self.queued = Queued(orig, seqno, hops + 1, out.frame[HEADER_BYTES:], due)


class ChaosAppFlood:
    """Any Chaos application over netflood: every robot (or only ``originators``) floods its own
    value once per period, and each robot merges what arrives with the application's operator.
    For the max application that is all-to-all by N floods, the AT way."""

    def __init__(self, app, originators: set[int] | None = None):
        self.app, self.originators = app, originators
        self.value = None

    def own_packet(self, round_no: int, now_us: int) -> bytes | None:
        self.value = self.app.initial(round_no, now_us)
        if self.originators is not None and self.app.node not in self.originators:
            return None
        return self.app.encode(self.value)

    def deliver(self, originator: int, payload: bytes, tick: int) -> None:
        try:
            self.value = self.app.merge(self.value, self.app.decode(payload))
        except ValueError:
            pass


class DbtaFlood:
    """asyn-DBTA: every period each robot floods its own DBTA bids (its i best, Algorithm 1 on
    an empty packet) once; when the period ends it allocates with Algorithm 2 on everything that
    arrived. There is no "complete" to wait for: lost floods show up as conflicts or as tasks
    left for later periods (DESIGN.md section 4)."""

    def __init__(self, app, n_nodes: int):
        from . import alloc

        self.alloc, self.app = alloc, app
        self.capacity = n_nodes * app.i
        self.value: tuple = ()
        self.bad = 0  # payloads of this period that were not a table of this run

    def finished(self, now_us: int) -> bool:
        return self.app.stopped

    def own_packet(self, round_no: int, now_us: int) -> bytes | None:
        a = self.app
        a._prefs = a._my_prefs(now_us)
        own, a._placed = self.alloc.place_bids((), a.node, a._prefs, a.i, a.i, a.dynamic)
        self.value, self.bad = own, 0
        return a.layout.encode(own) if own else None

    def deliver(self, originator: int, payload: bytes, tick: int) -> None:
        try:
            table = self.app.check_entries(self.app.layout.decode(payload))
        except ValueError:
            self.bad += 1
            return
        self.value = self.app._defend(self.alloc.merge(self.value, table, self.capacity))

    def finish_round(self, round_no: int, complete: bool, now_us: int) -> dict:
        out = self.app.finish(round_no, self.value, True, now_us)
        out["heard_all"], out["bad_frames"] = complete, self.bad
        return out
