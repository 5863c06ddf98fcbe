"""The in-process transport: every robot in one process, an in-memory bus between them.

The bus delivers each published air record to the robots whose interference range holds the
sender, exactly the subscriptions the Zenoh transport declares, and hands every message to the
sink (the recorder) as the Zenoh recorder would receive it. Robots are stepped round-robin until
all are done; since a robot's decisions depend only on the records it holds, the order of
stepping cannot change any reception.
"""

from __future__ import annotations

import json
from typing import Callable

from ..robot import Robot
from ..scenario import Scenario

Sink = Callable[[str, int, bytes], None]  # (topic, node, payload)


class Deadlock(RuntimeError):
    pass


def run(scenario: Scenario, sink: Sink | None = None, crash: dict[int, int] | None = None,
        on_progress: Callable[[int], None] | None = None, bid_override=None,
        kill: dict[int, int] | None = None, killed: dict[int, int] | None = None) -> list[Robot]:
    """Run all robots to the end. ``crash`` maps robot -> tick at which it dies (fault injection).
    ``kill`` maps robot -> round R (``mrta run --kill K@R``, as the Zenoh launcher does it): the
    robot dies once it has started round R, or the first round after R that it starts (none:
    it lives); ``killed`` is filled with robot -> the round it died in."""
    positions = scenario.positions()
    neighbours = scenario.interference_neighbours()
    robots = [Robot(scenario, k, positions, neighbours, bid_override) for k in range(scenario.n)]
    mobile = scenario.radio.mobility == "follow"
    # who receives robot j's air records: its interference neighbours, or (mobility) the robots
    # that watch it now, as the Zenoh transport's subscriptions would follow them
    listeners: list[list[Robot]] = [[] for _ in robots]
    for r in robots:
        for j in r.neighbours if not mobile else ():
            listeners[j].append(r)
    crash = dict(crash or {})
    kill = dict(kill or {})
    alive = set(range(scenario.n))
    for r in robots if mobile else ():  # the subscriptions of the start, before anyone publishes
        _follow(r, robots, listeners, alive)
    while any(not robots[k].done for k in alive):
        progressed = False
        for k in sorted(alive):
            r = robots[k]
            if r.done:
                continue
            if k in crash and r.shim.tick >= crash[k]:
                alive.discard(k)
                for other in (listeners[k] if not mobile else robots):
                    other.peer_gone(k)
                progressed = True
                continue
            out = r.advance()
            if k in kill and k not in crash:
                _started_round(k, out, kill, crash, r.shim.tick, killed)
            for topic, data in out:
                if topic == "air":
                    for other in listeners[k]:
                        other.receive_air(k, data)
                elif topic == "plan":
                    for other in robots:
                        if other is not r:
                            other.receive_plan(k, data)
                if sink is not None:
                    sink(topic, k, data)
            if mobile and _follow(r, robots, listeners, alive):
                progressed = True
            progressed = progressed or bool(out) or r.progressed
        if on_progress is not None:
            on_progress(min(robots[k].shim.tick for k in alive) if alive else 0)
        if not progressed:
            waiting = {k: robots[k].shim.blocked_on for k in sorted(alive) if not robots[k].done}
            raise Deadlock(f"no robot can advance; waiting on: {waiting}")
    return robots


def _started_round(k: int, out, kill: dict[int, int], crash: dict[int, int], tick: int,
                   killed: dict[int, int] | None) -> None:
    """Robot ``k`` to be killed at round ``kill[k]``: if these outputs start that round or a
    later one, it dies before its next step (what it published so far stands, as a process
    publishes until the SIGKILL lands)."""
    for topic, data in out:
        if topic == "event":
            ev = json.loads(data)
            if ev.get("kind") == "round_start" and type(ev.get("round")) is int and ev["round"] >= kill[k]:
                crash[k] = tick
                if killed is not None:
                    killed[k] = ev["round"]
                return


def _follow(r: Robot, robots: list[Robot], listeners: list[list[Robot]], alive: set[int]) -> bool:
    """Mobility: ``r``'s subscriptions follow whom its shim watches; a robot it starts to watch
    hands over its earlier records (what the Zenoh transport's history query does)."""
    shim = r.shim
    if shim.watch_changed:
        shim.watch_changed = False
        watched = shim.watched
        for j, ls in enumerate(listeners):
            if (j in watched) != (r in ls):
                (ls.append if j in watched else ls.remove)(r)
    handed = False
    for j, start in list(shim.gaps.items()):
        if j in alive:
            for data in robots[j].history(start):
                r.receive_air(j, data)
                handed = True
    return handed
