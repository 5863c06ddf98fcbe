"""The synchronized-slot radio shim of one node, sans-I/O.

Virtual time is an integer count of ticks (``tick_us`` microseconds each) since the run's epoch.
Each tick the node's protocol picks an action (TX a frame, LISTEN, or OFF). The shim turns it
into an air record for the node's neighbours and resolves what the node itself heard once it
holds records covering that tick from every *live node in its interference range*: conservative
(Chandy-Misra-Bryant) synchronisation with lookahead, so that far-apart nodes drift apart in
virtual time and idle stretches cost one record.

Rules (DESIGN.md section 3):
- One record per node per tick, or one for a whole stretch [tick, horizon) in which the node
  transmits at most in its first tick (radio off between rounds, listening with nothing to send
  yet, or a transmission followed by the slots the node already knows it will only listen).
  Records produced before the transport next publishes are merged that way.
- A node's records are contiguous: each starts where the previous one's horizon ended. One that
  arrives early (a gap before it) is held until the gap is filled; the transport asks the sender
  for the missing ones (see :attr:`RadioShim.gaps`); one already covered is a duplicate.
- Reception is :func:`radio.resolve` of the records' transmissions, never of arrival order,
  minus those of senders whose link to this node a scripted partition cuts at that tick.
- A neighbour that dies stops being waited for beyond the ticks its records already covered.
- Radio-on time is every tick spent in TX or LISTEN.
- An asynchronous protocol that declares ``min_frame_ticks`` (it acts only on frames at least
  that long) gets, with each ``on_tick``, the first tick in which it could decode such a frame:
  from the frames its neighbours' records hold and where those records end. It may promise
  from there on; what it does must not depend on how far it promises.
- With ``radio.mobility = "follow"`` (:meth:`RadioShim.follow`) the node's position is its
  robot's at the start of each round, records never span two rounds (an OFF stretch is cut into
  one record per round, each with that round's position), and the nodes it waits for in a
  round are those that could be in interference reach then (:mod:`node.mobility`): it watches
  them from its current tick on (:attr:`RadioShim.gaps` asks for their earlier records).

The shim never touches a clock, a socket or global state: a transport feeds it records with
:meth:`offer` and :meth:`lost`, calls :meth:`step`, and publishes what :meth:`drain` returns.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Callable, NamedTuple, Protocol

from . import radio
from .asyncradio import AirFrame, AsyncReceiver, frame_ticks
from .mobility import Fixes
from .radio import Outcome, RadioModel, Rx, Tx
from .wire import HORIZON_END, LISTEN, OFF, TX, AirRecord


MAX_AHEAD = 4096  # records held past a gap per neighbour before the excess counts as malformed


class Action(NamedTuple):
    kind: int  # wire.OFF / LISTEN / TX
    frame: bytes | None = None
    until: int = 0  # first tick after this action's stretch; <= tick means "one tick"


class SlotProtocol(Protocol):
    def on_tick(self, tick: int) -> Action: ...  # (asynchronous, with min_frame_ticks: (tick, first_decode))
    def on_reception(self, tick: int, outcome: Outcome) -> None: ...


@dataclass
class RadioStats:
    radio_on_us: int = 0
    tx_us: int = 0
    frames_sent: int = 0
    rx_ok: int = 0
    collisions: int = 0
    captures: int = 0
    lost: int = 0
    silence: int = 0
    heard_from: int = 0  # bitmask of the senders decoded (who heard whom, per round)


class RadioShim:
    def __init__(self, node: int, pos: tuple[float, float], tx_power_dbm: float, neighbours: list[int],
                 model: RadioModel, seed: int, tick_us: int, end_tick: int, protocol: SlotProtocol,
                 bucket_of: Callable[[int], int] = lambda t: 0):
        self.node, self.pos, self.power = node, pos, tx_power_dbm
        self.model, self.seed, self.tick_us, self.end_tick = model, seed, tick_us, end_tick
        self.protocol, self.bucket_of = protocol, bucket_of
        self.tick = 0
        self.cover = {j: 0 for j in neighbours}  # j's records cover every tick < cover[j]
        self._txq: dict[int, deque] = {j: deque() for j in neighbours}
        self.live = set(neighbours)
        self.stats: dict[int, RadioStats] = {}
        self.rx_log: list[tuple[int, int, tuple[int, ...]]] = []
        self.done = False
        self.blocked_on: int | None = None  # a neighbour we are waiting for, if blocked
        self._act: Action | None = None
        self._until = 0
        self._out: list[AirRecord] = []
        self._join_rec: AirRecord | None = None  # the silence a joining node promises (never extended)
        self.pace: Callable[[int], None] | None = None  # realtime: hold each tick until its wall time
        self.pace_pending = False  # step() returned to let the transport publish before pacing
        self.asynchronous = getattr(protocol, "asynchronous", False)  # CSMA: frames span ticks
        # (asynchronous: silent ticks while listening change nothing but on_channel(tick, False),
        # so the shim may take a stretch of them at once; False: tick by tick, as a check)
        self.quiet_listening = getattr(protocol, "quiet_listening", False)
        if self.asynchronous:
            self._rx = AsyncReceiver(model, seed, node, pos)
            self._frames: dict[int, list] = {j: [] for j in neighbours}  # neighbour -> AirFrames on air
            self.cca_threshold_dbm = getattr(getattr(protocol, "cfg", None), "cca_threshold_dbm", -77.0)
        # a protocol that only ever acts on frames of at least min_frame_ticks is told, with each
        # call of on_tick, the first tick in which it could decode one (_first_decode)
        self._min_frame = getattr(protocol, "min_frame_ticks", None) if self.asynchronous else None
        self._ahead: dict[int, dict[int, AirRecord]] = {}  # neighbour -> records past a gap, by tick
        self.gaps: dict[int, int] = {}  # neighbour -> first tick missing before records we hold
        self.duplicates = 0
        self.cuts: list[tuple[int, int, frozenset[int]]] = []  # scripted partitions: (from, to, senders cut)
        self.fixes: Fixes | None = None  # mobility "follow" (see follow())
        self._from: dict[int, int] = {}  # follow: watched node -> tick it is watched from
        self.watch_counts = [0, 0]  # follow: nodes started and stopped watching (subscriptions declared, dropped)

    def follow(self, fixes: Fixes, locate: Callable[[int], tuple[float, float]], round_of: Callable[[int], int],
               round_start: Callable[[int], int], others: list[int]) -> None:
        """Radio position follows the robot: ``locate(tick)`` is where it is at ``tick`` (called
        with the first tick of each round); ``others``: every node that may ever come in reach."""
        self.fixes, self.locate, self.round_of, self.round_start = fixes, locate, round_of, round_start
        self.live = set(others)
        for j in list(self.cover):
            self._unwatch(j)
        self._e = -1  # the round whose position self.pos is
        self._must: set[int] = set()
        self._planned = -1  # last round a plan entry went out for
        self.plan_out: list[tuple[int, float, float]] = []  # (round, x, y) to publish on plan/<id>
        self.track: list[tuple[int, float, float]] = []  # (round, x, y) where the position changed
        self.watch_changed = True
        self._enter(0)  # whom it watches from the start: subscribed before the run starts

    @property
    def watched(self) -> set[int]:
        return set(self.cover)

    def _watch(self, j: int, tick: int) -> None:
        self.watch_counts[0] += 1
        self.cover[j] = tick
        self._from[j] = tick
        self._txq[j] = deque()
        if tick > 0:  # its records from ``tick`` on were published before we listened: ask for them
            self.gaps[j] = tick
        self.watch_changed = True

    def _unwatch(self, j: int) -> None:
        if j in self.cover:
            self.watch_counts[1] += 1
        self.cover.pop(j, None)
        self._txq.pop(j, None)
        self._ahead.pop(j, None)
        self.gaps.pop(j, None)
        self._from.pop(j, None)
        self.watch_changed = True

    def _enter(self, tick: int) -> None:
        """First action of a round: where this node is, whom it must hear, whom it watches."""
        e = self.round_of(tick)
        if e == self._e:
            return
        self._e = e
        self.pos = self.locate(tick)
        if not self.track or self.track[-1][1:] != self.pos:
            self.track.append((e, *self.pos))
        must, want, far = self.fixes.classify(e, self.pos, self.live)
        self._must = must
        for j in want:
            if j not in self.cover:
                self._watch(j, tick)
        for j in far:
            if j in self.cover:
                self._unwatch(j)

    def waiting_for(self) -> set[int]:
        """The nodes whose records the current tick still needs."""
        t = self.tick
        if self.fixes is None:
            return {j for j in self.live if self.cover[j] <= t}
        return {j for j in self._must if j in self.live and self.cover.get(j, t) <= t}

    # --- input -------------------------------------------------------------------------------
    def offer(self, rec: AirRecord) -> str | None:
        """Take a neighbour's record; returns why it was rejected, or None."""
        j = rec.node
        if rec.horizon > self.end_tick and rec.horizon != HORIZON_END:
            # no protocol promises silence past the run's end but a finished node (HORIZON_END):
            # a record that did would silence its sender for its neighbours
            return f"record of node {j} promising ticks up to {rec.horizon}, past the run's end ({self.end_tick})"
        c = self.cover.get(j)
        if c is None:
            if self.fixes is not None and j in self.fixes.known:
                return None  # not watched (any more): it cannot be in reach, its records are not needed
            return f"node {j} is not in the interference range of node {self.node}"
        if j not in self.live:
            return None  # in flight when its crash was noticed: this node's view stops at the crash
        if rec.tick < c:
            if rec.horizon <= c:
                if rec.horizon > self._from.get(j, -1) if self.fixes is not None else True:
                    self.duplicates += 1  # already covered (a history reply overlapping live records)
                return None
            # partly covered (a neighbour taken back from tick c, or joined at c): only its
            # promise for [c, horizon) is news; a TX happens in a record's first tick only
            rec = rec._replace(tick=c, action=LISTEN if rec.action == TX else rec.action, frame=None)
        if rec.tick > c:
            # a record ahead of the ones we hold: keep it until the gap is filled (records lost
            # before a subscription had reached the publisher's router are fetched again)
            ahead = self._ahead.setdefault(j, {})
            if len(ahead) >= MAX_AHEAD:
                return f"more than {MAX_AHEAD} records of node {j} ahead of tick {c}"
            ahead[rec.tick] = rec
            self.gaps[j] = c
            return None
        self._take(rec)
        ahead = self._ahead.get(j)
        if ahead is None:  # (nearly always: records arrive in order)
            if self.gaps:
                self.gaps.pop(j, None)
            return None
        while ahead and self.cover[j] in ahead:
            self._take(ahead.pop(self.cover[j]))
        if not ahead:
            del self._ahead[j]
            self.gaps.pop(j, None)
        else:
            self.gaps[j] = self.cover[j]
        return None

    def _take(self, rec: AirRecord) -> None:
        j = rec.node
        self.cover[j] = rec.horizon
        if self.fixes is not None:
            self.fixes.note(j, self.round_of(rec.tick), rec.x_m, rec.y_m)
        if rec.action == TX:
            if self.asynchronous:
                end = rec.tick + frame_ticks(len(rec.frame), self.tick_us)
                self._frames[j].append(AirFrame(j, rec.x_m, rec.y_m, rec.tx_power_dbm, rec.frame, rec.tick, end))
            else:
                self._txq[j].append((rec.tick, Tx(j, rec.x_m, rec.y_m, rec.tx_power_dbm, rec.frame)))

    def lost(self, j: int) -> None:
        """Neighbour ``j`` died: stop waiting for it past what it already covered."""
        self.live.discard(j)

    def back(self, j: int, tick: int) -> None:
        """Neighbour ``j`` came back (a new process): wait for its records from ``tick`` on."""
        self.live.add(j)
        if self.fixes is not None and j not in self.cover:
            return  # not watched: watched from the tick it may come in reach
        self.cover[j] = tick
        self._txq[j].clear()
        self._ahead.pop(j, None)
        self.gaps.pop(j, None)
        if self.asynchronous:
            self._frames[j] = []

    def join_at(self, tick: int, since: int) -> None:
        """A fresh node joining a running fleet at ``tick``: its neighbours' earlier ticks are
        not its business, and it promises silence from ``since`` (where they took it back)."""
        self.tick = tick
        held = sorted((r for ahead in self._ahead.values() for r in ahead.values()), key=lambda r: r.tick)
        self._ahead, self.gaps = {}, {}
        for j in self.cover:
            self.cover[j] = tick
            self._txq[j].clear()
            if self.fixes is not None:
                self._from[j] = tick
        for r in held:  # records that arrived before: what they say from ``tick`` on still counts
            self.offer(r)
        if since < tick:
            x, y = self.pos
            # kept as it is: its end is the join tick, which a re-execution of the log reads from
            # it (analysis.reexec.processes_of); extended by a first listening slot, it said a tick late
            self._join_rec = AirRecord(self.node, since, tick, OFF, None, x, y, self.power)
            self._out.append(self._join_rec)

    def finished(self, j: int) -> bool:
        if self.fixes is not None and j in self.fixes.done:
            return True
        return self.cover.get(j, HORIZON_END) >= HORIZON_END or j not in self.live

    # --- output ------------------------------------------------------------------------------
    def drain(self) -> list[AirRecord]:
        out, self._out = self._out, []
        return out

    def _bucket(self, tick: int) -> RadioStats:
        b = self.bucket_of(tick)
        s = self.stats.get(b)
        if s is None:
            s = self.stats[b] = RadioStats()
        return s

    def _record(self, kind: int, frame: bytes | None, until: int) -> None:
        if self.fixes is not None:
            self._record_moving(kind, frame, until)
            return
        out = self._out
        if kind != TX and out and out[-1].horizon == self.tick and out[-1] is not self._join_rec:
            # Not yet published and nothing to transmit: the previous record's promise simply
            # extends (after a TX, the next slot's LISTEN rides on the TX record).
            out[-1] = out[-1]._replace(horizon=until)
            return
        x, y = self.pos
        out.append(AirRecord(self.node, self.tick, until, kind, frame, x, y, self.power))

    def _record_moving(self, kind: int, frame: bytes | None, until: int) -> None:
        """Records that never span two rounds: a stretch is cut at each round's start, each part
        with the position of its round (an OFF stretch has no callbacks, so the robot's plan
        cannot change during it: those positions are already known)."""
        out, t = self._out, self.tick
        while True:
            e = self.round_of(t)
            nxt = self.round_start(e + 1)
            end = until if until <= nxt or until >= HORIZON_END else nxt
            pos = self.pos if e == self._e else self.locate(t)
            if e > self._planned:
                self._planned = e
                self.plan_out.append((e, *pos))
                if e != self._e and (not self.track or self.track[-1][1:] != pos):
                    self.track.append((e, *pos))
            if kind != TX and out and out[-1].horizon == t and self.round_of(out[-1].tick) == e:
                out[-1] = out[-1]._replace(horizon=end)
            else:
                k = kind if t == self.tick else (LISTEN if kind == TX else kind)
                out.append(AirRecord(self.node, t, end, k, frame if t == self.tick else None, pos[0], pos[1],
                                     self.power))
            if end >= until:
                return
            t = end

    def _silent_stretch(self, t: int, quiet_until: int) -> int:
        """Asynchronous listening with nothing on the air from tick ``t``: take every tick up to
        the first in which a frame may start (one held, or beyond what a neighbour's records
        cover) at once, as many silent ticks. Returns how many (0: let the tick-by-tick path
        take ``t``). The protocol promised (``quiet_listening``) that a silent tick changes
        nothing but ``on_channel(tick, False)``, so one call for the stretch's last tick stands
        for all of them; the receiver, unlocked, stays as it is, and silence is not logged."""
        cover = self.cover
        end = min([quiet_until] + [cover[j] for j in self.live])
        if end <= t + 1 or self.bucket_of(end - 1) != self.bucket_of(t):
            return 0
        n = end - t
        s = self._bucket(t)
        s.radio_on_us += self.tick_us * n
        s.silence += n
        self.protocol.on_channel(end - 1, False)
        return n

    def _first_decode(self, t: int) -> int:
        """The first tick from ``t`` on in which this node could decode a frame of at least
        ``min_frame_ticks``: the last tick of a frame it holds (on the air, or starting later in
        a neighbour's records), or of one starting where a live neighbour's records end."""
        if self.fixes is not None:  # (moving radios: whom a node hears changes; not worked out)
            return t
        cover = self.cover
        first = min([cover[j] for j in self.live] or [HORIZON_END]) + self._min_frame - 1
        for frames in self._frames.values():
            for f in frames:
                if t < f.end <= first:
                    first = f.end - 1
        return max(t, first)

    # --- the loop ----------------------------------------------------------------------------
    def step(self) -> bool:
        """Advance as far as the records at hand allow; True if anything happened."""
        progressed = False
        self.blocked_on = None
        while True:
            if self._act is None:
                if self.tick >= self.end_tick:
                    if not self.done:
                        self._record(OFF, None, HORIZON_END)
                        self.done = True
                        progressed = True
                    return progressed
                if self.pace is not None:
                    if self._out and not self.pace_pending:
                        # publish what is decided before waiting for the wall clock: a neighbour
                        # may need this node's records to get on (an OFF record most of all)
                        self.pace_pending = True
                        return progressed
                    self.pace_pending = False
                    self.pace(self.tick)
                if self.fixes is not None:
                    self._enter(self.tick)
                if self._min_frame is not None:
                    a = self.protocol.on_tick(self.tick, self._first_decode(self.tick))
                else:
                    a = self.protocol.on_tick(self.tick)
                until = min(max(a.until, self.tick + 1), self.end_tick)
                if self.fixes is not None and a.kind != OFF:  # listening stays in its round
                    until = min(until, self.round_start(self._e + 1))
                if a.kind == TX:
                    radio.check_frame(a.frame)
                    if self.asynchronous:  # the frame occupies as many ticks as its airtime
                        until = self.tick + frame_ticks(len(a.frame), self.tick_us)
                    elif radio.airtime_us(len(a.frame)) > self.tick_us:
                        raise radio.FrameTooLong(
                            f"a {len(a.frame)}-byte frame takes {radio.airtime_us(len(a.frame))} us on air, "
                            f"more than a {self.tick_us} us slot")
                    else:
                        until = self.tick + 1
                self._record(a.kind, a.frame if a.kind == TX else None, until)
                self._act, self._until = a, until
                progressed = True
            a, t = self._act, self.tick
            if a.kind == LISTEN:
                cover = self.cover
                if self.fixes is None:
                    for j in self.live:
                        if cover[j] <= t:
                            self.blocked_on = j
                            return progressed
                else:
                    for j in self._must:
                        if j in self.live:
                            c = cover.get(j)
                            if c is None:  # came in reach unwatched (taken back, or newly live)
                                self._watch(j, t)
                                c = t
                            if c <= t:
                                self.blocked_on = j
                                return progressed
                if self.asynchronous:
                    active = []
                    quiet_until = self._until  # (no frame held starts before this)
                    for frames in self._frames.values():
                        while frames and frames[0].end <= t:
                            frames.pop(0)
                        for f in frames:  # (each sender's frames in the order they start)
                            if f.start > t:
                                quiet_until = min(quiet_until, f.start)
                                break
                            active.append(f)
                    if not active and self.quiet_listening and self._rx.lock is None:
                        n = self._silent_stretch(t, quiet_until)
                        if n:
                            self.tick = t + n
                            if self.tick >= self._until:
                                self._act = None
                            progressed = True
                            continue
                    out = self._rx.step(t, active)
                    self.protocol.on_channel(t, self._rx.busy(active, self.cca_threshold_dbm))
                else:
                    txs = []
                    for q in self._txq.values():
                        while q and q[0][0] < t:
                            q.popleft()
                        if q and q[0][0] == t:
                            txs.append(q.popleft()[1])
                    if txs and self.cuts:
                        txs = [x for x in txs if not any(a <= t < b and x.sender in s for a, b, s in self.cuts)]
                    out = radio.resolve(self.model, self.seed, t, self.node, self.pos, txs) if txs else radio.SILENCE
                s = self._bucket(t)
                s.radio_on_us += self.tick_us
                k = out.kind
                if k == Rx.RX:
                    s.rx_ok += 1
                    s.captures += out.captured
                    for j in out.senders:
                        s.heard_from |= 1 << j
                elif k == Rx.COLLISION:
                    s.collisions += 1
                elif k == Rx.LOST:
                    s.lost += 1
                elif k == Rx.SILENCE:
                    s.silence += 1
                if not (self.asynchronous and k == Rx.SILENCE):  # (asynchronous: silence is implied)
                    self.rx_log.append((t, int(k), out.senders))
                self.protocol.on_reception(t, out)
                self.tick = t + 1
                if self.tick >= self._until:
                    self._act = None
            elif a.kind == TX:
                s = self._bucket(t)
                s.radio_on_us += self.tick_us * (self._until - t)
                s.tx_us += radio.airtime_us(len(a.frame))
                s.frames_sent += 1
                if self.asynchronous:
                    self._rx.transmitting()
                self.tick = self._until
                self._act = None
            else:
                self.tick = self._until
                self._act = None
            progressed = True
