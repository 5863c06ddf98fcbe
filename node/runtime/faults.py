"""Scripted faults: part of the scenario, so every transport gives the same receptions.

A scenario lists ``[[faults]]``, each one of:

- ``kind = "kill"``, ``robot``, ``at_s`` or ``at_round``: the robot dies. Its radio is off from
  then on and it does no more work: what it had finished is done, the rest is not.
- ``kind = "restart"``, ``robot``, ``at_s`` or ``at_round``: a killed robot comes back with no
  memory (a rebooted unit carried back to base, or a replacement with the same id): at its start
  position, knowing only the scenario. It must follow a kill of the same robot.
- ``kind = "partition"``, ``groups = [[...], [...], ...]``, ``from_s``/``from_round`` and
  optionally ``to_s``/``to_round`` (the heal; without it the cut lasts to the end): no frame
  crosses between robots of different groups in that interval (robots in no group keep every
  link). The robots still hear that a frame was sent (their lockstep is the emulator's, not the
  radio's): the cut is a property of the links, applied by the reception function.

Times are virtual: ``at_s`` seconds (rounded up to the next tick) or the first tick of round
``at_round``. The emulator applies them; protocols never see them (a robot learns of a death
only by not hearing the dead robot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

KINDS = ("kill", "restart", "partition")


@dataclass(frozen=True)
class Fault:
    kind: str
    robot: int = -1
    groups: tuple[tuple[int, ...], ...] = ()
    at_s: float | None = None  # kill/restart: when; partition: from
    at_round: int | None = None
    to_s: float | None = None  # partition: heal
    to_round: int | None = None

    def describe(self) -> str:
        when = f"{self.at_s:g} s" if self.at_s is not None else f"round {self.at_round}"
        if self.kind == "partition":
            heal = (f"{self.to_s:g} s" if self.to_s is not None else
                    f"round {self.to_round}" if self.to_round is not None else "never")
            return f"partition {'|'.join(','.join(map(str, g)) for g in self.groups)} from {when}, heal {heal}"
        return f"{self.kind} robot {self.robot} at {when}"


def _tick(chaos, at_s: float | None, at_round: int | None) -> int:
    if at_s is not None:
        return math.ceil(round(at_s * 1e6) / chaos.slot_us)
    return chaos.round_start_tick(at_round)


class FaultPlan:
    """The faults of a scenario in ticks: each robot's lives, and which links are cut when."""

    def __init__(self, faults: tuple[Fault, ...], chaos, n: int):
        self.faults = faults
        self.end = chaos.end_tick
        self.ticks = [(_tick(chaos, f.at_s, f.at_round),
                       (_tick(chaos, f.to_s, f.to_round) if (f.to_s is not None or f.to_round is not None)
                        else None)) for f in faults]
        self._lives: dict[int, list[tuple[int, int]]] = {}
        for k in range(n):
            lives, start = [], 0
            for f, (t, _) in sorted(((f, t) for f, t in zip(faults, self.ticks) if f.robot == k),
                                    key=lambda ft: ft[1][0]):
                if f.kind == "kill" and start is not None:
                    lives.append((start, t))
                    start = None
                elif f.kind == "restart" and start is None:
                    start = t
            if start is not None:
                lives.append((start, self.end))
            self._lives[k] = lives
        self.cuts = []  # (from tick, to tick, group of each robot in it)
        for f, (t0, t1) in zip(faults, self.ticks):
            if f.kind == "partition":
                side = {k: g for g, members in enumerate(f.groups) for k in members}
                self.cuts.append((t0, self.end if t1 is None else t1, side))

    def lives(self, robot: int) -> list[tuple[int, int]]:
        """[start, end) tick intervals in which ``robot`` is alive (one per incarnation)."""
        return self._lives.get(robot, [(0, self.end)])

    def alive(self, robot: int, tick: int) -> bool:
        return any(a <= tick < b for a, b in self.lives(robot))

    def cut(self, tick: int, sender: int, receiver: int) -> bool:
        """True if the link sender -> receiver is cut at ``tick``."""
        for t0, t1, side in self.cuts:
            if t0 <= tick < t1:
                a, b = side.get(sender), side.get(receiver)
                if a is not None and b is not None and a != b:
                    return True
        return False

    def cuts_for(self, receiver: int) -> list[tuple[int, int, frozenset[int]]]:
        """For one receiver: (from, to, senders cut off) intervals."""
        out = []
        for t0, t1, side in self.cuts:
            g = side.get(receiver)
            if g is not None:
                out.append((t0, t1, frozenset(k for k, h in side.items() if h != g)))
        return out


# --- parsing (called by node.scenario, which names the file in every error) -------------------

FIELDS = ("kind", "robot", "groups", "at_s", "at_round", "from_s", "from_round", "to_s", "to_round")


def parse_faults(raw: Any) -> tuple[Fault, ...]:
    """``raw``: the TOML array of tables. Raises ValueError((field, expected, got)) on bad input.
    Ranges that depend on the rest of the scenario are checked by :func:`check_fit`."""
    if not isinstance(raw, list):
        raise ValueError(("faults", "an array of tables ([[faults]])", raw))
    out = []
    n, rounds, horizon_s = 1 << 16, 1 << 31, 1e9  # (times past any run, finite in ticks; check_fit: the run's)
    for i, f in enumerate(raw):
        where = f"faults[{i}]"
        if not isinstance(f, dict):
            raise ValueError((where, "a table", f))
        for key in f:
            if key not in FIELDS:
                raise ValueError((f"{where}.{key}", f"one of the known fields ({', '.join(FIELDS)})", None))
        kind = f.get("kind")
        if kind not in KINDS:
            raise ValueError((f"{where}.kind", f"one of {', '.join(repr(k) for k in KINDS)}", kind))

        def robot_id(v: Any, field: str) -> int:
            if type(v) is not int or not 0 <= v < n:
                raise ValueError((field, "a robot id (an integer >= 0)", v))
            return v

        def when(prefix: str, required: bool) -> tuple[float | None, int | None]:
            s, r = f.get(f"{prefix}_s"), f.get(f"{prefix}_round")
            if s is not None and r is not None:
                raise ValueError((f"{where}.{prefix}_s", f"either {prefix}_s or {prefix}_round, not both", s))
            if s is not None:
                if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) \
                        or not 0 <= s < horizon_s:
                    raise ValueError((f"{where}.{prefix}_s", f"a time in seconds >= 0 and < {horizon_s:g}", s))
                return float(s), None
            if r is not None:
                if type(r) is not int or not 0 <= r < rounds:
                    raise ValueError((f"{where}.{prefix}_round", "a round number >= 0", r))
                return None, r
            if required:
                raise ValueError((f"{where}.{prefix}_s", f"a time ({prefix}_s or {prefix}_round)", None))
            return None, None

        if kind in ("kill", "restart"):
            if "groups" in f or any(k.startswith(("from_", "to_")) for k in f):
                raise ValueError((where, f"robot and at_s/at_round for a {kind} (no groups, from_, to_)", None))
            at_s, at_round = when("at", True)
            out.append(Fault(kind, robot_id(f.get("robot"), f"{where}.robot"), at_s=at_s, at_round=at_round))
        else:
            if "robot" in f or any(k.startswith("at_") for k in f):
                raise ValueError((where, "groups, from_s/from_round and optionally to_s/to_round for a partition", None))
            groups = f.get("groups")
            if not isinstance(groups, list) or len(groups) < 2:
                raise ValueError((f"{where}.groups", "at least two lists of robot ids", groups))
            seen: set[int] = set()
            gs = []
            for g in groups:
                if not isinstance(g, list) or not g:
                    raise ValueError((f"{where}.groups", "non-empty lists of robot ids", groups))
                ids = tuple(robot_id(k, f"{where}.groups") for k in g)
                if seen & set(ids) or len(set(ids)) != len(ids):
                    raise ValueError((f"{where}.groups", "groups with no robot in two of them", groups))
                seen |= set(ids)
                gs.append(ids)
            at_s, at_round = when("from", True)
            to_s, to_round = when("to", False)
            out.append(Fault(kind, groups=tuple(gs), at_s=at_s, at_round=at_round, to_s=to_s, to_round=to_round))
    return tuple(out)


def check_fit(faults: tuple[Fault, ...], chaos, n: int) -> None:
    """Robot ids below ``n``, times within the run; kills and restarts of one robot alternate
    (kill first); a heal comes after its cut. Raises ValueError((field, expected, got))."""
    end = chaos.end_tick
    for i, f in enumerate(faults):
        for k in ([f.robot] if f.kind != "partition" else [k for g in f.groups for k in g]):
            if k >= n:
                raise ValueError((f"faults[{i}].{'robot' if f.kind != 'partition' else 'groups'}",
                                  f"robot ids below robots.count ({n})", k))
        for prefix, s, r in (("at" if f.kind != "partition" else "from", f.at_s, f.at_round),
                             ("to", f.to_s, f.to_round)):
            if (s is not None or r is not None) and _tick(chaos, s, r) >= end:
                field = f"faults[{i}].{prefix}_s" if s is not None else f"faults[{i}].{prefix}_round"
                raise ValueError((field, f"a time within the run (before {end * chaos.slot_us / 1e6:g} s, "
                                  f"round {chaos.rounds})", s if s is not None else r))
    ticks = [(_tick(chaos, f.at_s, f.at_round), i, f) for i, f in enumerate(faults)]
    dead: dict[int, bool] = {}
    for t, i, f in sorted(ticks, key=lambda x: (x[0], x[1])):
        if f.kind == "kill":
            if dead.get(f.robot):
                raise ValueError((f"faults[{i}]", f"a kill of robot {f.robot} only while it is alive "
                                  "(a restart must come between two kills)", f.describe()))
            dead[f.robot] = True
        elif f.kind == "restart":
            if not dead.get(f.robot):
                raise ValueError((f"faults[{i}]", f"a restart of robot {f.robot} only after a kill of it",
                                  f.describe()))
            dead[f.robot] = False
        elif f.to_s is not None or f.to_round is not None:
            if _tick(chaos, f.to_s, f.to_round) <= t:
                raise ValueError((f"faults[{i}].to_s" if f.to_s is not None else f"faults[{i}].to_round",
                                  "a heal after the partition starts", f.describe()))
