"""One robot: radio shim + Chaos + application, independent of any transport.

A transport (Zenoh, or the in-process bus) hands the robot the bytes published by its
interference neighbours (:meth:`Robot.receive_air`) and the news that one died
(:meth:`Robot.peer_gone`), calls :meth:`Robot.advance`, and publishes the ``(topic, bytes)``
pairs it returns. Everything the robot decides follows from those inputs alone, so the same
scenario and seed give the same receptions and results under every transport.

Topics, relative to ``mrta/<run>/``: ``air/<id>`` (air records), ``rx/<id>`` (reception
reports, batched), ``event/<id>`` (protocol state changes), ``result/<id>`` (final statistics).
A malformed record on the air is a remote error: counted, reported once as an event, dropped.
"""

from __future__ import annotations

import bisect
import logging

from . import rng
from .apps import make_app
from .chaos import Chaos
from .scenario import Scenario
from .shim import Action, RadioShim
from .wire import OFF, Malformed, decode_air, decode_plan, encode_air, encode_json, encode_plan, encode_rx

log = logging.getLogger(__name__)

RX_BATCH = 256
# mobility: how often a robot's position goes to every robot (node.mobility). Every 4 rounds
# sent a quarter of the plans but started 78 % more watches and ran 12 % fewer ticks per
# second (bench-mobile, 25 robots, zenoh): looser bounds cost more than plans do.
PLAN_EVERY_ROUNDS = 1


class Lives:
    """The slot protocol of a robot with scripted deaths and restarts (node.runtime.faults).

    While the robot is alive the protocol of its current incarnation decides; when it is dead
    the radio is off; a restart builds a fresh protocol and application (no memory). The
    incarnation's last round is closed at its death (``why = "killed"``)."""

    def __init__(self, lives: list[tuple[int, int]], make):
        self.lives, self.make = lives, make
        self.k = -1
        self.current = None
        self.past: list[tuple[int, int, object, object]] = []  # (start, end, protocol, app)
        self.app = None
        self.events: list[dict] = []
        self.round_of = None

    def _life(self, tick: int) -> int | None:
        for k, (a, b) in enumerate(self.lives):
            if a <= tick < b:
                return k
        return None

    def _retire(self, tick: int) -> None:
        cur = self.current
        if cur is None:
            return
        st = getattr(cur, "st", None)
        if st is not None and st.off_slot is None:
            cur._finish(tick, "killed")
        self.events.extend(cur.events)
        cur.events = []
        a, b = self.lives[self.k]
        self.past.append((a, b, cur, self.app))
        self.current = None

    @property
    def results(self) -> list[dict]:
        out = []
        for k, (_a, _b, proto, _app) in enumerate(self.past):
            out += [{**r, "life": k} for r in proto.results]
        if self.current is not None:
            out += [{**r, "life": self.k} for r in self.current.results]
        return out

    def incarnations(self) -> list[tuple[int, int, object]]:
        """(start tick, end tick, application) of every life so far."""
        out = [(a, b, app) for a, b, _p, app in self.past]
        if self.current is not None:
            a, b = self.lives[self.k]
            out.append((a, b, self.app))
        return out

    def on_tick(self, tick: int) -> Action:
        k = self._life(tick)
        if k != self.k and self.current is not None:
            self._retire(tick)
        if k is None:
            later = [a for a, _ in self.lives if a > tick]
            self.k = -1
            return Action(OFF, until=min(later) if later else (1 << 62))
        if k != self.k:
            self.k = k
            self.current, self.app = self.make(k)
        a = self.current.on_tick(tick)
        self.events.extend(self.current.events)
        self.current.events = []
        end = self.lives[k][1]
        if a.kind == OFF and a.until > end:
            a = a._replace(until=end)
        return a

    def on_reception(self, tick: int, outcome) -> None:
        if self.current is not None:
            self.current.on_reception(tick, outcome)
            self.events.extend(self.current.events)
            self.current.events = []


class Robot:
    def __init__(self, scenario: Scenario, node: int, positions=None, neighbours=None, bid_override=None):
        if not 0 <= node < scenario.n:
            raise ValueError(f"robot id {node} is outside 0..{scenario.n - 1}")
        self.scenario, self.id = scenario, node
        starts = positions or scenario.positions()
        pos = starts[node]
        self.mobile = scenario.radio.mobility == "follow"
        if self.mobile:  # anyone may come in reach: the shim watches whom it must (node.mobility)
            self.neighbours = [j for j in range(scenario.n) if j != node]
        else:
            self.neighbours = list(neighbours[node] if neighbours else scenario.interferers_of(node))
        cfg = scenario.chaos
        self._frozen = pos  # mobility: where the robot was last seen alive (a dead robot stays there)
        self._located: tuple[int, tuple[float, float]] = (-1, pos)  # mobility: (round, its position)
        self.app = make_app(scenario, node, pos, bid_override)
        cuts = []
        if scenario.protocol == "netflood":
            from .netflood import ChaosAppFlood, Netflood

            from .netflood import DbtaFlood

            origins = set(scenario.netflood.originators) or None
            if cfg.app == "alloc":
                if scenario.allocation.kind in ("aata", "pdbta", "rdbta"):
                    raise ValueError(f"{scenario.allocation.kind.upper()} over netflood is not built: use dbta or ibta "
                                     "with --protocol netflood")
                flood = DbtaFlood(self.app, scenario.n)
            else:
                flood = ChaosAppFlood(self.app, origins)
            self.protocol = Netflood(node, scenario.n, scenario.netflood_config(), flood,
                                     rng.stream(scenario.seed, "netflood", node))
        else:
            plan = scenario.fault_plan()
            lives = plan.lives(node)
            if lives == [(0, cfg.end_tick)]:
                self.protocol = Chaos(node, scenario.n, cfg, self.app, rng.stream(scenario.seed, "chaos", node),
                                      scenario.membership)
            else:
                def make(k: int):
                    # a restarted robot starts where it stopped, if radios follow the robots
                    app = self.app if k == 0 else make_app(scenario, node, self._frozen if self.mobile else pos,
                                                           bid_override)
                    stream = rng.stream(scenario.seed, "chaos", node) if k == 0 else \
                        rng.stream(scenario.seed, "chaos", node, "life", k)
                    return Chaos(node, scenario.n, cfg, app, stream, scenario.membership), app

                self.protocol = Lives(lives, make)
                self.protocol.round_of = cfg.round_of
            cuts = plan.cuts_for(node)
        self.shim = RadioShim(node, pos, scenario.radio.tx_power_dbm, [] if self.mobile else self.neighbours,
                              scenario.radio, scenario.seed, cfg.slot_us, cfg.end_tick, self.protocol,
                              bucket_of=self.protocol.round_of)
        if self.mobile:
            from .mobility import Fixes, reach_m

            speed = scenario.allocation.speed_mps if cfg.app == "alloc" else 0.0
            reach = reach_m(scenario.radio, scenario.seed, scenario.n, scenario.radio.tx_power_dbm)
            self.speed = speed
            # watched from two rounds before it can be in reach (both robots moving), dropped
            # beyond twice that (1 m more against churn from rounding)
            margin = 2.0 * speed * cfg.period_us / 1e6 + 1.0
            self.shim.follow(Fixes(node, starts, speed, reach, cfg.round_start_tick, cfg.slot_us, margin),
                             self._locate, cfg.round_of, cfg.round_start_tick, self.neighbours)
            self.plan_done_sent = False
            self._plan_round = -PLAN_EVERY_ROUNDS  # the round of the last fix a plan sent
        if scenario.protocol == "chaos" and cuts:
            self.shim.cuts = cuts
        self.malformed = 0
        self.lost: dict[int, int] = {}  # neighbour -> first tick it was no longer heard
        self._events: list[dict] = []
        self._rx_sent = 0
        self.result_sent = False
        self.progressed = False
        self.sent_air: list[tuple[int, int, bytes]] = []  # (tick, horizon, bytes) of every air record published
        self.received = {"air": 0, "plan": 0}  # messages handed to this robot (cost per tick, see mrta bench)
        self.hold_result = False  # realtime: the result waits until the robot has driven its queue
        self.extra_result: dict = {}

    def _locate(self, tick: int) -> tuple[float, float]:
        """Mobility: where this robot is during the round of ``tick`` (at its first tick) by its executor;
        a dead robot stays where it stopped. A real robot's pose is taken at most as far as the
        speed bound allows since the last position (the bound the others' lookahead rests on)."""
        cfg = self.scenario.chaos
        r = cfg.round_of(tick)
        if r == self._located[0]:  # one position per round, however often asked
            return self._located[1]
        proto = self.protocol
        app = (proto.app if proto.current is not None else None) if isinstance(proto, Lives) else self.app
        ex = getattr(app, "exec", None)
        if ex is None:
            self._located = (r, self._frozen)
            return self._frozen
        x, y = ex.position_at(cfg.round_start_tick(r) * cfg.slot_us)
        if not hasattr(ex, "_plan"):  # a real robot: clamp to the speed bound
            fx, fy = self._frozen
            d = ((x - fx) ** 2 + (y - fy) ** 2) ** 0.5
            step = self.speed * cfg.period_us / 1e6
            if d > step > 0:
                x, y = fx + (x - fx) * step / d, fy + (y - fy) * step / d
        self._frozen = (x, y)
        self._located = (r, (x, y))
        return (x, y)

    # --- input ------------------------------------------------------------------------------
    def receive_plan(self, sender: int, data: bytes) -> None:
        """Mobility: where ``sender`` says it is in the coming rounds (node.mobility)."""
        fixes = self.shim.fixes
        if fixes is None:
            return
        self.received["plan"] += 1
        try:
            node, done, entries = decode_plan(data, expect_node=sender)
            if node not in fixes.known:
                raise Malformed(f"plan of robot {node}, not in this fleet")
        except Malformed as e:
            self.malformed += 1
            if self.malformed == 1:
                log.warning("robot %d dropped a malformed plan from %s: %s", self.id, sender, e)
                self._events.append({"node": self.id, "tick": self.shim.tick, "kind": "malformed",
                                     "round": None, "sender": sender, "why": str(e)})
            return
        for e, x, y in entries:
            fixes.note(node, e, x, y)
        if done:
            fixes.done.add(node)

    def receive_air(self, sender: int, data: bytes) -> None:
        self.received["air"] += 1
        try:
            why = self.shim.offer(decode_air(data, expect_node=sender))
        except Malformed as e:
            why = str(e)
        if why is not None:
            self.malformed += 1
            if self.malformed == 1:
                log.warning("robot %d dropped a malformed air record from %s: %s", self.id, sender, why)
                self._events.append({"node": self.id, "tick": self.shim.tick, "kind": "malformed",
                                     "round": None, "sender": sender, "why": why})

    def history(self, from_tick: int) -> list[bytes]:
        """The air records this robot published that cover ``from_tick`` or later (a gap)."""
        # (no copy of the whole list: served from Zenoh's thread while the loop appends, and in
        # process on every pass while a gap lasts; a slice is a snapshot)
        sent = self.sent_air
        k = bisect.bisect_right(sent, from_tick, key=lambda r: r[1])  # horizons only grow
        return [d for _t, _h, d in sent[k:]]

    def peer_back(self, j: int, fresh: bool = True) -> int | None:
        """Neighbour ``j`` (lost before) runs again: take it back from the next unresolved tick.
        Returns that tick, or None if this robot is done (it can take nobody back).
        ``fresh``: a new process of ``j`` (False: the same one, which took this one back late;
        said in the event, for replay's re-execution)."""
        if j not in self.shim.cover or j in self.shim.live:
            return None
        if self.shim.done:
            self._events.append({"node": self.id, "tick": self.shim.tick, "kind": "neighbour_back", "round": None,
                                 "neighbour": j, "refused": True})
            return None
        tick = self.shim.tick
        self.shim.back(j, tick)
        self.lost.pop(j, None)
        self._events.append({"node": self.id, "tick": tick, "kind": "neighbour_back", "round": None,
                             "neighbour": j, **({} if fresh else {"fresh": False})})
        return tick

    def note(self, event: dict) -> None:
        """An event of the transport's (a rejoin, say), published with the robot's next ones."""
        self._events.append(event)

    def peer_gone(self, j: int) -> None:
        """Neighbour ``j``'s liveliness ended. If it had not finished, it crashed."""
        if j not in self.shim.live:
            return
        covered = self.shim.cover.get(j, self.shim.tick)  # (mobility: not watched, not needed so far)
        if covered < self.shim.end_tick:
            self.lost[j] = covered
            self._events.append({"node": self.id, "tick": covered, "kind": "neighbour_lost",
                                 "round": None, "neighbour": j})
        self.shim.lost(j)

    # --- state ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.shim.done

    @property
    def blocked(self) -> bool:
        return not self.shim.done and self.shim.blocked_on is not None

    def neighbours_finished(self) -> bool:
        return all(self.shim.finished(j) for j in self.neighbours)

    # --- output -----------------------------------------------------------------------------
    def advance(self) -> list[tuple[str, bytes]]:
        shim = self.shim
        self.progressed = shim.step()
        out = []
        for r in shim.drain():
            data = encode_air(r)
            self.sent_air.append((r.tick, r.horizon, data))
            out.append(("air", data))
        if self.mobile:
            out += self._plan(shim)
        ended = bool(self.protocol.events)
        events = ()
        if ended or self._events:  # (most passes have none: no lists made for them)
            events, self._events, self.protocol.events = self._events + self.protocol.events, [], []
        pending = shim.rx_log
        if len(pending) >= RX_BATCH or (pending and (ended or shim.done)):
            out.append(("rx", encode_rx(self.id, pending)))
            self._rx_sent += len(pending)
            pending.clear()
        if events:
            out.extend(("event", encode_json(e)) for e in events)
        if shim.done and not self.result_sent and not self.hold_result:
            out.append(("result", encode_json(self.result())))
            self.result_sent = True
        return out

    def _plan(self, shim) -> list[tuple[str, bytes]]:
        """Mobility: this robot's position for everyone (node.mobility), every PLAN_EVERY_ROUNDS
        rounds (robots that watch it have its records, which are fixes too; for the others the
        bound only loosens in between), at once for a stretch of future rounds it has promised,
        and a last plan when done. Only the newest past fix is sent: it supersedes older ones.
        A robot that never moves sends no positions: everyone knows them from the start."""
        done = shim.done and not self.plan_done_sent
        if not shim.plan_out and not done:  # (the common case: nothing new since the last call)
            return []
        pending = shim.plan_out if self.speed > 0.0 else []
        now = shim.round_of(shim.tick)
        past = [p for p in pending if p[0] <= now][-1:]
        future = [p for p in pending if p[0] > now]
        if not (future or done or (past and past[0][0] >= self._plan_round + PLAN_EVERY_ROUNDS)):
            shim.plan_out = past  # not due: keep the newest
            return []
        shim.plan_out = []
        entries = past + future
        if entries:
            self._plan_round = entries[-1][0]
        self.plan_done_sent = self.plan_done_sent or shim.done
        return [("plan", encode_plan(self.id, entries, shim.done))]

    def result(self) -> dict:
        rounds = []
        seen: set[int] = set()
        for r in self.protocol.results:
            s = self.shim.stats.get(r["round"]) if r["round"] not in seen else None
            seen.add(r["round"])  # a round split by a death and a restart: the radio's stats once
            stats = dict(s.__dict__) if s else {}
            if stats:
                bits = stats.pop("heard_from")
                stats["heard_from"] = [j for j in range(bits.bit_length()) if bits >> j & 1]
            rounds.append({**r, **stats})
        if isinstance(self.protocol, Lives):
            extra = _lives_summary(self.protocol, self.scenario.chaos.slot_us)
        else:
            extra = self.app.summary() if hasattr(self.app, "summary") else {}
        if self.mobile:
            extra["track"] = [list(p) for p in self.shim.track]
            extra["watched"] = {"started": self.shim.watch_counts[0], "stopped": self.shim.watch_counts[1]}
        return {"node": self.id, "rounds": rounds, "malformed": self.malformed, **extra, **self.extra_result,
                "neighbours": self.neighbours, "lost_neighbours": {str(k): v for k, v in self.lost.items()},
                "end_tick": self.shim.end_tick, "rx_entries": self._rx_sent, "received": dict(self.received),
                "duplicates": self.shim.duplicates}


def _lives_summary(lives: Lives, slot_us: int) -> dict:
    """A robot's work over its lives: what a dead incarnation finished before it died counts,
    the rest of its queue was never done (``unfinished``)."""
    out: dict = {"queue": [], "repairs": [], "repooled": [], "lives": []}
    for start, end, app in lives.incarnations():
        if not hasattr(app, "summary"):
            continue
        s = app.summary()
        killed = end < app.scenario.chaos.end_tick if hasattr(app, "scenario") else False
        end_us = end * slot_us
        done = [q for q in s["queue"] if not killed or q[2] <= end_us]
        out["queue"] += done
        out["repairs"] += s.get("repairs", [])
        out["repooled"] += s.get("repooled", [])
        unfinished = [q[0] for q in s["queue"] if killed and q[2] > end_us]
        if killed:  # and what it held but had not yet put in its route (RDBTA: wins not yet refined)
            routed = {q[0] for q in s["queue"]}
            unfinished += sorted(int(t) for t, w in s.get("view", {}).items()
                                 if w == getattr(app, "node", None) and int(t) not in routed)
        out["lives"].append({"from_tick": start, "to_tick": end, "killed": killed,
                             "queue": [q[0] for q in done], "unfinished": unfinished})
        for key, value in s.items():
            if key not in ("queue", "repairs", "repooled"):
                out[key] = value  # the last life's view
    return out
