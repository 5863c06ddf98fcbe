"""Re-execution: every robot of a logged run run again, and its every output checked bit for bit.

The robots are sans-I/O and deterministic (:mod:`node.robot`): what one does follows from the
scenario, its seed and the air records of its neighbours alone. So a log can be checked not
only for what the robots heard (:func:`analysis.replay.verify` recomputes every reception) but
for what they *did*: each robot is built again from the run's scenario and fed, as a transport
would, its neighbours' recorded air records, and everything it outputs is compared with what
the log holds under its name:

- every frame it transmitted (tick, bytes, position, power): a frame the robot did not send, or
  one it sent differently, is a forgery or a fault;
- the position and power of every record, listening or off too, against where the robot's
  radio was at that tick (replay recomputes each reception from the listener's logged
  position; record boundaries may differ between transports, positions at a tick may not);
- every reception it reported (tick, outcome, senders);
- every protocol event (round starts, ends, allocations...), in order;
- its final result, field by field (fields describing the transport, such as how many
  messages it was handed, are left out: :data:`TRANSPORT_FIELDS`).

A robot process killed mid-run is re-executed up to where its records stop, and one started
again (``mrta node --rejoin``) from the tick it joined at. What the transport told a robot
(a neighbour lost, taken back) is in the robot's own events; they are replayed at the ticks
they name: a neighbour lost at tick ``a`` is fed up to ``a`` and then declared gone, one taken
back at ``b`` is waited for from ``b`` on. Where the log lacks records a robot needs, the
re-execution of that robot stops there: a divergence, unless the log itself ends early.
Reported with its tick, per robot: the first difference in its frames, in its receptions and in
its events, each logged result that differs, and every record under its name that does not
follow on from its others (see :func:`processes_of`).
"""

from __future__ import annotations

import bisect
import json
import multiprocessing
import os
import sys
from dataclasses import dataclass, field

from node.robot import Robot
from node.scenario import Scenario
from node.wire import HORIZON_END, OFF, TX, AirRecord, decode_air, decode_event, decode_result, decode_rx

# events a robot's transport makes (not its protocol): inputs to the re-execution, not outputs
TRANSPORT_EVENTS = frozenset({"neighbour_lost", "neighbour_back", "malformed", "sigkill", "rejoined"})
# result fields that count what the transport did (messages handed, duplicates, subscriptions),
# not what the robot decided
_FOREIGN = ("a record of ticks [{}, {}) that does not follow on from the robot's others: not published by it "
            "in this order (forged or replayed)")
FEED_AHEAD = 1 << 16  # ticks of a neighbour's records offered at a time past the tick needed
TRANSPORT_FIELDS = frozenset({"malformed", "received", "duplicates", "watched", "realtime", "lost_neighbours"})


@dataclass
class Divergence:
    tick: int
    node: int
    what: str

    def __str__(self) -> str:
        return f"tick {self.tick} robot {self.node}: {self.what}"


@dataclass
class Process:
    """One OS process of a robot, as its log shows it."""
    node: int
    records: list[AirRecord] = field(default_factory=list)  # in log order, each starting where the last ended
    foreign: list[tuple[int, AirRecord]] = field(default_factory=list)  # (log index, record) under its name that do not follow on
    rx: list[tuple[int, int, tuple[int, ...]]] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    join: int | None = None  # a rejoined process: the tick it joined at

    @property
    def reach(self) -> int:
        return max((r.horizon for r in self.records), default=0)

    @property
    def finished(self) -> bool:
        return any(r.horizon >= HORIZON_END for r in self.records)


class _Source:
    """A process's air records in tick order (the first of two with the same tick, as a shim takes it)."""

    def __init__(self, records: list[AirRecord]):
        seen: dict[int, AirRecord] = {}
        for r in records:
            seen.setdefault(r.tick, r)
        self.records = sorted(seen.values(), key=lambda r: r.tick)
        self.ticks = [r.tick for r in self.records]

    def start(self, cover: int) -> int:
        """Index of the first record that covers ``cover`` or starts after it."""
        i = bisect.bisect_right(self.ticks, cover) - 1
        return i + 1 if i < 0 or self.records[i].horizon <= cover else i


@dataclass
class Reexecution:
    processes: int = 0
    divergences: list[Divergence] = field(default_factory=list)
    results: dict[int, dict] = field(default_factory=dict)  # re-executed results of robots that finished
    checked: dict[str, int] = field(default_factory=lambda: {"frames": 0, "positions": 0, "receptions": 0, "events": 0,
                                                             "results": 0})
    incomplete: list[str] = field(default_factory=list)  # robots the log let re-execute only in part
    foreign: set[int] = field(default_factory=set)  # log indices of records that do not follow on from their robot's others
    decoded: list = field(default_factory=list)  # every log message decoded (None: malformed), by index


def decode_all(sc: Scenario, messages) -> list:
    """Every log message decoded and checked as the robots and the launcher check them: air
    records (:func:`node.wire.decode_air`, under their robot's key), reception reports (of the
    robot whose key they are under), events and results (:func:`node.wire.decode_event`,
    :func:`~node.wire.decode_result`). None where a message does not decode, is not of these
    topics, or is under a robot not in the run or not its own."""
    n, rounds = sc.n, sc.chaos.rounds
    decoded: list = [None] * len(messages)
    for i, m in enumerate(messages):
        if not 0 <= m.node < n:
            continue
        try:
            if m.topic == "air":
                decoded[i] = decode_air(m.data, expect_node=m.node)
            elif m.topic == "rx":
                rx = decode_rx(m.data)
                if rx[0] == m.node:
                    decoded[i] = rx
            elif m.topic == "event":
                decoded[i] = decode_event(m.data, n, m.node)
            elif m.topic == "result":
                decoded[i] = decode_result(m.data, n, rounds, m.node)
        except (ValueError, TypeError):
            pass
    return decoded


def processes_of(messages, sc: Scenario) -> tuple[dict[int, list[Process]], dict[int, list[dict]], list]:
    """Split each robot's messages into its processes; results apart, per robot; and every
    message decoded (None where it is not: malformed), for the verifier's own pass.

    A robot's records, in the order it published them, tile its ticks: each starts where the
    one before ended. A record that does not is foreign (kept apart, flagged), except the first
    of a rejoined process: the silence it promises from tick 0 on (``join_at(start, 0)``),
    followed by a record from ``start`` on. Reception reports and events belong to the process
    that was running when they were logged. Events and results are checked as the launcher
    checks them (:func:`node.wire.decode_event`, :func:`~node.wire.decode_result`)."""
    n, end_tick = sc.n, sc.chaos.end_tick
    air: dict[int, list] = {k: [] for k in range(n)}
    rx: dict[int, list] = {k: [] for k in range(n)}
    events: dict[int, list] = {k: [] for k in range(n)}
    results: dict[int, list[dict]] = {}
    decoded = decode_all(sc, messages)
    for i, m in enumerate(messages):
        d = decoded[i]
        if d is None:
            continue  # malformed: counted by the verifier's own pass
        if m.topic == "air":
            if d.horizon <= end_tick or d.horizon == HORIZON_END:  # (else malformed: no robot took it)
                air[m.node].append((i, d))
        elif m.topic == "rx":
            rx[m.node].append((i, [(t, int(k), tuple(s)) for t, k, s in d[1]]))
        elif m.topic == "event":
            events[m.node].append((i, d))
        elif m.topic == "result":
            results.setdefault(m.node, []).append(d)
    procs: dict[int, list[Process]] = {}
    for k in range(n):
        cur = Process(k)
        ps, starts = [cur], [0]
        expected = 0
        recs = air[k]
        # (a process killed before the start published nothing: its successor's silence from
        # tick 0 is then its first record, told apart by the event it published as it joined)
        joins = {ev.get("tick") for _i, ev in events[k] if ev.get("kind") == "rejoined"}
        for x, (i, rec) in enumerate(recs):
            if x == 0 and rec.tick == 0 and rec.action == OFF and rec.horizon in joins:
                cur.join = rec.horizon
            if rec.tick == expected:
                cur.records.append(rec)
                expected = rec.horizon
            elif rec.tick == 0 and rec.action == OFF and cur.records and \
                    (x + 1 == len(recs) or recs[x + 1][1].tick == rec.horizon):
                cur = Process(k, join=rec.horizon)  # a new process, silent over [0, start)
                cur.records.append(rec)
                ps.append(cur)
                starts.append(i)
                expected = rec.horizon
            else:
                cur.foreign.append((i, rec))
        for i, entries in rx[k]:
            ps[bisect.bisect_right(starts, i) - 1].rx.extend(entries)
        for i, ev in events[k]:
            ps[bisect.bisect_right(starts, i) - 1].events.append(ev)
        procs[k] = ps
    return procs, results, decoded


def reexecute(sc: Scenario, messages, *, truncated: bool = False, workers: int | None = None,
              realtime: bool = False) -> Reexecution:
    """Re-execute every robot process of a log of scenario ``sc``; see the module's docstring.
    ``workers``: processes to spread the robots over (default: one per core; each robot's
    re-execution is independent of the others'). ``realtime``: the robots were ``--realtime``
    (with an allocation, driving real robots: not re-executable)."""
    procs, results, decoded = processes_of(messages, sc)
    realtime, note = _realtime_claims(sc, results, realtime)
    out = _reexecute(sc, procs, results, truncated, workers, realtime)
    out.decoded = decoded
    out.incomplete += note
    # every record that does not follow on from its robot's others, flagged however well it is
    # made (a forged frame, a forged "finished", a replayed record)
    for k, ps in procs.items():
        for p in ps:
            for i, r in p.foreign:
                out.foreign.add(i)
                out.divergences.append(Divergence(r.tick, k, _FOREIGN.format(r.tick, r.horizon)))
    out.divergences.sort(key=lambda d: (d.node, d.tick))
    return out


def _realtime_claims(sc: Scenario, results: dict[int, list[dict]], said: bool) -> tuple[bool, list[str]]:
    """Whether the log is of a realtime allocation run, which is not re-executable. The robots'
    results decide (each robot of such a run reports its pacing in ``realtime``): all of them
    must say so, so that one edited field cannot switch re-execution off. The run's metadata
    (``said``) decides only where the log holds no result. Returns the decision and a note when
    the metadata disagrees with the results."""
    if sc.chaos.app != "alloc":
        return False, []
    claims = [any("realtime" in r for r in rs) for rs in results.values()]
    if not claims:
        return said, []
    decided = all(claims)
    if decided == said:
        return decided, []
    return decided, [f"the run's metadata says the robots were {'' if said else 'not '}--realtime, "
                     f"{sum(claims)} of the {len(claims)} robots' results say they were: taken from the results"]


def _reexecute(sc: Scenario, procs, results, truncated: bool, workers: int | None, realtime: bool) -> Reexecution:
    n = sc.n
    if sc.chaos.app == "alloc" and realtime:
        # robots that drove real robots: their allocation followed the poses the robots
        # reported (pose/<k>, wall-clock timed), which are not in the log
        return Reexecution(incomplete=["not re-executed: a realtime allocation run (each robot's application "
                                       "followed its real robot's poses, which the log does not hold)"])
    sources = {j: [_Source(p.records) for p in ps] for j, ps in procs.items()}
    workers = min(workers or os.cpu_count() or 1, n)
    # (forked workers share the decoded log; never fork a process that holds a Zenoh session)
    if workers > 1 and "zenoh" not in sys.modules and "fork" in multiprocessing.get_all_start_methods() \
            and not multiprocessing.current_process().daemon:  # (a pool's worker may not have children)
        global _SHARED
        _SHARED = (sc, procs, results, sources, truncated)
        try:
            with multiprocessing.get_context("fork").Pool(workers) as pool:
                parts = pool.map(_robots, [range(w, n, workers) for w in range(workers)])
        finally:
            _SHARED = None
        out = Reexecution()
        for part in parts:
            out.processes += part.processes
            out.divergences += part.divergences
            out.results.update(part.results)
            out.incomplete += part.incomplete
            for key, c in part.checked.items():
                out.checked[key] += c
        return out
    return _robots(range(n), (sc, procs, results, sources, truncated))


_SHARED = None  # what forked workers re-execute from


def _robots(nodes, shared=None) -> Reexecution:
    sc, procs, results, sources, truncated = shared or _SHARED
    out = Reexecution()
    positions, neighbours = sc.positions(), sc.interference_neighbours()
    for k in nodes:
        for i, p in enumerate(procs[k]):
            if not p.records and not p.events and i == 0 and not results.get(k):
                out.incomplete.append(f"robot {k}: nothing in the log")
                continue
            out.processes += 1
            last = i == len(procs[k]) - 1
            _Run(sc, k, p, sources, positions, neighbours, out, truncated,
                 results.get(k, []) if last else [], last).go()
    return out


class _Run:
    def __init__(self, sc, k, proc: Process, sources, positions, neighbours, out: Reexecution, truncated: bool,
                 recorded_results: list[dict], last: bool = True):
        self.sc, self.k, self.proc, self.out, self.truncated = sc, k, proc, out, truncated
        self.recorded_results, self.last = recorded_results, last  # (last: the robot's last process)
        self.robot = Robot(sc, k, positions, neighbours)
        shim, drain = self.robot.shim, self.robot.shim.drain
        self.tx: list[tuple] = []
        self.where: list[tuple] = []  # (tick, x, y, power) of every record: where the radio was from that tick

        def drained() -> list[AirRecord]:  # the robot's own records, before they are encoded
            recs = drain()
            self.tx += [(r.tick, r.frame, r.x_m, r.y_m, r.tx_power_dbm) for r in recs if r.action == TX]
            self.where += [(r.tick, r.x_m, r.y_m, r.tx_power_dbm) for r in recs]
            return recs

        shim.drain = drained
        if proc.join is not None:
            self.robot.shim.join_at(proc.join, 0)
        # which process of each neighbour feeds this one: the one running when it started
        start = proc.join or 0
        self.src: dict[int, int] = {}
        for j in self.robot.neighbours:
            ps = sources[j]
            self.src[j] = next((x for x, s in enumerate(ps) if s.records and s.records[-1].horizon > start), 0)
        self.sources = sources
        # what the transport told this robot about each neighbour, as stops in feeding it:
        # (tick fed up to, "gone" | "back", tick taken back at, a new process?)
        told: dict[int, list[tuple[str, int, bool]]] = {}
        for ev in proc.events:
            kind, j, t = ev.get("kind"), ev.get("neighbour"), ev.get("tick")
            if kind in ("neighbour_lost", "neighbour_back") and type(j) is int and type(t) is int \
                    and not ev.get("refused") and j in self.src:
                told.setdefault(j, []).append((kind, t, ev.get("fresh", True)))
        self.stops: dict[int, list[tuple[int, str, int, bool]]] = {}
        for j, seq in told.items():
            stops = self.stops[j] = []
            x = 0
            while x < len(seq):
                kind, t, fresh = seq[x]
                if kind == "neighbour_lost" and x + 1 < len(seq) and seq[x + 1][0] == "neighbour_back":
                    # lost at t, back at b: fed up to the earlier (a robot behind takes it back
                    # before its records end), silent in between
                    b, fresh = seq[x + 1][1], seq[x + 1][2]
                    stops.append((min(t, b), "back", b, fresh))
                    x += 2
                else:
                    stops.append((t, "gone" if kind == "neighbour_lost" else "back", t, fresh))
                    x += 1
        self.rx: list[tuple] = []
        self.events: list[dict] = []
        self.result: dict | None = None

    # --- feeding, as a transport would -------------------------------------------------------
    def _feed(self, j: int, need: int) -> bool:
        """Offer neighbour ``j``'s records until they cover tick ``need`` (and some way beyond), never past the next
        thing the transport told this robot about ``j``, which is done once they reach it.
        Returns whether anything changed."""
        shim, stops = self.robot.shim, self.stops.get(j)
        cover = shim.cover.get(j, need)
        limit = stops[0][0] if stops else None
        if limit is not None and cover >= limit and need >= limit:  # (the robot got there: as it was told then)
            _at, kind, b, fresh = stops.pop(0)
            if kind == "gone":
                self.robot.peer_gone(j)
                return True
            if b > cover:  # dead from ``cover`` until taken back at ``b``: silent, for this robot
                x, y, p = self._last(j)
                shim.offer(AirRecord(j, cover, b, OFF, None, x, y, p))
            shim.back(j, b)
            self.robot.lost.pop(j, None)
            if fresh:  # taken back as a new process (not a late grant of the same one)
                self.src[j] = min(self.src[j] + 1, len(self.sources[j]) - 1)
            return True
        if j not in shim.live:
            return False
        s = self.sources[j][self.src[j]]
        i = s.start(cover)
        # (ahead of the need, in one go: a robot's step then runs as far as the others allow)
        upto = need + FEED_AHEAD
        while i < len(s.records) and shim.cover.get(j, need) <= upto:
            r = s.records[i]
            if limit is not None:
                if r.tick >= limit:
                    break
                if r.horizon > limit:
                    r = r._replace(horizon=limit)
            shim.offer(r)
            i += 1
        fed = shim.cover.get(j, need) != cover  # (a record the shim refused changes nothing)
        if limit is not None and shim.cover.get(j, need) >= limit and need >= limit:
            return self._feed(j, need) or fed
        return fed

    def _died_waiting(self, need: int, waiting: list[int]) -> bool:
        """Did the process die right here, waiting for what nobody sent? It stops within its
        last record (a tick it had decided to listen in), and the log holds nothing of those it
        waits for from ``need`` on: they died too, before it was told (the initiator and a
        neighbour killed in the same round)."""
        proc = self.proc
        if proc.finished or not proc.records or need < proc.records[-1].tick:
            return False
        return all(not s.records or s.records[-1].horizon <= need for j in waiting for s in self.sources[j])

    def _last(self, j: int) -> tuple[float, float, float]:
        s = self.sources[j][self.src[j]]
        r = s.records[-1] if s.records else None
        return (r.x_m, r.y_m, r.tx_power_dbm) if r else (0.0, 0.0, 0.0)

    def _collect(self, outputs) -> None:
        for topic, data in outputs:
            if topic == "rx":
                self.rx.extend((t, int(kd), tuple(s)) for t, kd, s in decode_rx(data)[1])
            elif topic == "event":
                ev = json.loads(data)
                if ev.get("kind") not in TRANSPORT_EVENTS:
                    self.events.append(ev)
            elif topic == "result":
                self.result = json.loads(data)

    def go(self) -> None:
        robot, shim, proc = self.robot, self.robot.shim, self.proc
        # a process that died stops where its records stop; one that ran to the end, at the end
        stop = None if proc.finished else proc.reach
        stalled = None
        while True:
            outputs = robot.advance()
            self._collect(outputs)
            if robot.done or (stop is not None and shim.tick >= stop):
                break
            if outputs or robot.progressed:
                continue
            need = shim.tick
            waiting = sorted(shim.waiting_for() | set(shim.gaps))
            if not any(self._feed(j, need) for j in waiting):
                if self._died_waiting(need, waiting):
                    break
                stalled = (need, waiting)
                break
        self._compare(stalled)

    # --- comparing ---------------------------------------------------------------------------
    def _flag(self, tick: int, what: str) -> None:
        self.out.divergences.append(Divergence(tick, self.k, what))

    def _compare(self, stalled) -> None:
        proc, robot, k = self.proc, self.robot, self.k
        reached = robot.shim.tick if not robot.done else HORIZON_END
        if stalled is not None:
            need, waiting = stalled
            why = (f"re-execution stops: it needs the records of robot(s) {waiting} for tick {need}, "
                   "which the log does not hold")
            if self.truncated:
                self.out.incomplete.append(f"robot {k}: {why} (the log ends early)")
            else:
                self._flag(need, why)
        # what both got to: everything a complete process did, else up to where either stopped
        upto = min(reached, proc.reach) if not (robot.done and proc.finished) else HORIZON_END
        rec_tx = [(r.tick, r.frame, r.x_m, r.y_m, r.tx_power_dbm) for r in proc.records if r.action == TX]
        mine = [t for t in self.tx if t[0] < upto]
        theirs = [t for t in rec_tx if t[0] < upto]
        self.out.checked["frames"] += len(theirs)
        if mine != theirs:
            _i, a, b, tick = _first_difference(mine, theirs, lambda t: t[0])
            if a is None or (b is not None and b[0] < a[0]):  # (a None: the robot sent no more)
                what = f"the log holds a frame the robot did not send ({len(b[1])} bytes)"
            elif b is None or a[0] < b[0]:  # (b None: the log holds no more)
                what = f"the robot sent a frame the log does not hold ({len(a[1])} bytes)"
            elif a[1] != b[1]:
                what = f"the logged frame differs from the one the robot sent (bytes {_first_diff(a[1], b[1])})"
            else:
                what = f"the logged frame's position or power differs: {b[2:]} logged, {a[2:]} re-executed"
            self._flag(tick, what)
        self._positions(upto)
        complete = robot.done and proc.finished
        self._prefix("reception", [e for e in self.rx if e[0] < upto], [e for e in proc.rx if e[0] < upto],
                     complete, lambda e: e[0], "receptions")
        rec_events = [e for e in proc.events if e.get("kind") not in TRANSPORT_EVENTS]
        mine_ev = self.events if complete else [e for e in self.events if _tick(e) < upto]
        theirs_ev = rec_events if complete else [e for e in rec_events if _tick(e) < upto]
        self._prefix("event", mine_ev, theirs_ev, complete, _tick, "events")
        if self.result is not None and complete:
            # (what the transport counted is the run's: taken from the result the launcher kept)
            kept = self.recorded_results[0] if self.recorded_results else {}
            self.out.results[k] = {**self.result, **{f: kept[f] for f in TRANSPORT_FIELDS if f in kept}}
        from .replay import _compare  # (replay imports this module)

        if self.result is not None and complete and self.last and not self.recorded_results:
            why = "the robot finished, and the log holds no result of it (removed, or one that does not decode)"
            if self.truncated:
                self.out.incomplete.append(f"robot {k}: {why} (the log ends early)")
            else:
                self._flag(robot.shim.end_tick, why)
        for r in self.recorded_results:
            self.out.checked["results"] += 1
            if self.result is None:
                self._flag(reached, "the log holds a result of a robot whose re-execution did not finish")
                continue
            diffs = _compare({a: b for a, b in r.items() if a not in TRANSPORT_FIELDS},
                             {a: b for a, b in self.result.items() if a not in TRANSPORT_FIELDS})
            if set(self.result) - set(r) - TRANSPORT_FIELDS:
                diffs.append(f"fields {sorted(set(self.result) - set(r) - TRANSPORT_FIELDS)} missing")
            if diffs:
                self._flag(robot.shim.end_tick, f"the logged result differs from the re-executed one: "
                                                f"{'; '.join(diffs[:3])}" + (" ..." if len(diffs) > 3 else ""))

    def _positions(self, upto: int) -> None:
        """Every logged record's position and power, listening or off too, against where the
        re-executed robot's radio was at its tick (a function of the tick alone: record
        boundaries may differ between transports, positions may not). Replay recomputes every
        reception from the listener's logged position; this is what checks it."""
        where = self.where
        starts = [w[0] for w in where]
        theirs = [r for r in self.proc.records if r.tick < upto]
        self.out.checked["positions"] += len(theirs)
        for r in theirs:
            i = bisect.bisect_right(starts, r.tick) - 1
            if i >= 0 and (r.x_m, r.y_m, r.tx_power_dbm) != where[i][1:]:
                self._flag(r.tick, f"the logged record's position or power differs: {(r.x_m, r.y_m, r.tx_power_dbm)} "
                                   f"logged, {where[i][1:]} re-executed")
                return

    def _prefix(self, what, mine, theirs, complete, tick_of, counter) -> None:
        """``theirs`` (logged) must equal ``mine`` (re-executed), or be a prefix of it where the
        logged process died or the log ends (its last batch was never published)."""
        self.out.checked[counter] += len(theirs)
        if mine == theirs or (not complete and mine[:len(theirs)] == theirs):
            return
        i, a, b, tick = _first_difference(mine, theirs, tick_of)
        self._flag(tick, f"{what} {i}: logged {_show(b)}, re-executed {_show(a)}")


def _first_difference(mine: list, theirs: list, tick_of) -> tuple[int, object, object, int]:
    """Where two different sequences first differ: (index, re-executed item, logged item, its
    tick); an item is None where one sequence ended."""
    i = next((x for x, (a, b) in enumerate(zip(mine, theirs)) if a != b), min(len(mine), len(theirs)))
    a = mine[i] if i < len(mine) else None
    b = theirs[i] if i < len(theirs) else None
    return i, a, b, min(tick_of(x) for x in (a, b) if x is not None)


def _tick(ev: dict) -> int:
    t = ev.get("tick")
    return t if type(t) is int else -1


def _show(x) -> str:
    if x is None:
        return "nothing"
    s = json.dumps(x, default=str) if isinstance(x, dict) else repr(x)
    return s if len(s) <= 160 else s[:157] + "..."


def _first_diff(a: bytes, b: bytes) -> str:
    i = next((x for x, (p, q) in enumerate(zip(a, b)) if p != q), min(len(a), len(b)))
    return f"from {i} of {len(b)} logged / {len(a)} sent"
