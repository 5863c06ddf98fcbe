"""Scenario files: TOML with named, unit-suffixed, validated fields.

A scenario says where the robots are, how the radio behaves and how Chaos is run. Every
field has a unit suffix (``_m``, ``_us``, ``_ms``, ``_dbm``, ``_db``) and a default; an unknown
or ill-typed field is an error that names the file, the field and what was expected
(:class:`ScenarioError`, exit code 2 in the CLI). Paper defaults: DESIGN.md section 6;
Chaos defaults from the original code (a2-synchrotron: 4 ms slots, 127 slots per round
under Cooja; olafland/chaos: N_TX_COMPLETE = 5, 3..7-slot timeout, 2 s period).
"""

from __future__ import annotations

import functools
import json
import math
import tomllib
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

from .protocols.membership import MembershipConfig
from .mobility import MOBILITY
from .radio import MODELS, RadioModel, interferes, link
from .runtime.faults import Fault, FaultPlan, check_fit, parse_faults
from .tasks import PATTERNS, TasksConfig, load_task_file, read_side_file

STRATEGIES = ("none", "dbta", "ibta", "aata", "dbta1", "dbta2", "dbta3", "dbta4", "dbta5",
              "pdbta", "pdbta1", "pdbta2", "pdbta3", "pdbta4", "pdbta5",
              "rdbta", "rdbta1", "rdbta2", "rdbta3", "rdbta4", "rdbta5")
LAYOUT_NAMES = ("2x103", "20x13")
PDBTA_BIDS = 5  # bids per robot of pdbta (pdbta1..pdbta5: as many as the name says)


@dataclass(frozen=True)
class AllocConfig:
    """How tasks are allocated: ``strategy`` none (plain Chaos app), dbta (DBTA_i with i = bids),
    dbta1..dbta5, ibta, aata, or this project's extensions: pdbta (DBTA in ``passes`` Chaos
    rounds per allocation, 5 bids; pdbta1..pdbta5: that many bids) and rdbta (DBTA_i, then every
    robot refines the agreed routes by the same deterministic search, ``refine_iterations``;
    rdbta1..rdbta5: that many bids)."""
    strategy: str = "none"
    bids: int = 2
    layout: str = "2x103"
    rule: str = "algorithm2"
    initiator_bids: int = 1  # Algorithm 1: the initiator starts with its best bid
    speed_mps: float = 1.0
    max_rounds: int = 600
    repool_rounds: int = 3  # a robot out of the view this many round starts in a row: its tasks go back
    passes: int = 2  # pdbta: Chaos rounds per allocation (node.allocapp.PdbtaApp)
    refine_iterations: int = 100  # rdbta: ruin-and-recreate iterations of the refinement (node.refine)
    confirm_rounds: int = 2  # aata with membership: rounds after an epoch's last page agreeing on its pages

    @property
    def kind(self) -> str:
        for k in ("dbta", "pdbta", "rdbta"):
            if self.strategy.startswith(k):
                return k
        return self.strategy

    @property
    def i(self) -> int:
        if self.strategy == "ibta":
            return 1
        if self.strategy[:4] in ("dbta", "rdbt") and self.strategy[-1].isdigit():
            return int(self.strategy[-1])
        if self.strategy.startswith("pdbta"):
            return int(self.strategy[5:]) if len(self.strategy) > 5 else PDBTA_BIDS
        return self.bids

    @property
    def packet_frames(self) -> int:
        """Frames a DBTA_i (IBTA, PDBTA, RDBTA) packet takes: at least i entries, more than one
        frame of some layouts holds."""
        from .alloc import LAYOUTS

        return -(-self.i // LAYOUTS[self.layout].entries_per_frame)


class ScenarioError(ValueError):
    """A scenario that cannot be used: names the file, the field and what was expected."""

    def __init__(self, source: str, field_name: str, expected: str, got: Any = None, *, has_got: bool = True):
        self.source, self.field, self.expected, self.got, self.has_got = source, field_name, expected, got, has_got
        msg = f"{source}: {field_name}: expected {expected}"
        if has_got:
            msg += f", got {got!r}"
        super().__init__(msg)

    def __reduce__(self):  # (pickled whole: a sweep's worker process raises it to the parent)
        return (functools.partial(ScenarioError, has_got=self.has_got), (self.source, self.field, self.expected, self.got))


@dataclass(frozen=True)
class Robots:
    count: int = 25
    layout: str = "grid"
    spacing_m: float = 20.0
    columns: int = 0  # 0: ceil(sqrt(count))
    origin_m: tuple[float, float] = (0.0, 0.0)
    jitter_m: float = 0.0
    positions_m: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class ChaosConfig:
    app: str = "max"
    slot_us: int = 4000
    period_ms: int = 2000
    rounds: int = 3
    max_slots: int = 127
    n_tx_complete: int = 5
    # the final flood lasts until a complete frame of another member was heard, too (this
    # project's addition: a node that completed alone stops only at max_slots otherwise)
    echo: bool = True
    timeout_min_slots: int = 3
    timeout_max_slots: int = 7
    initiator: int = 0

    @property
    def period_us(self) -> int:
        return self.period_ms * 1000

    def round_start_tick(self, r: int) -> int:
        """First slot of round ``r``: rounds start every period, on the next slot boundary."""
        starts = self._starts
        return starts[r] if 0 <= r < len(starts) else self._start(r)

    def _start(self, r: int) -> int:
        return -(-(r * self.period_us) // self.slot_us)

    @cached_property
    def _starts(self) -> list[int]:
        """The first tick of every round and of the two after the last (asked for several
        times a tick: a table once instead of the arithmetic each time)."""
        return [self._start(r) for r in range(self.rounds + 2)]

    def round_of(self, tick: int) -> int:
        """The round whose period holds ``tick``."""
        starts = self._starts
        if 0 <= tick < starts[-1]:
            return bisect_right(starts, tick) - 1  # (the last round starting at or before tick)
        r = tick * self.slot_us // self.period_us
        while self.round_start_tick(r + 1) <= tick:
            r += 1
        while r > 0 and self.round_start_tick(r) > tick:
            r -= 1
        return r

    @property
    def end_tick(self) -> int:
        return self.round_start_tick(self.rounds)


@dataclass(frozen=True)
class NetfloodSection:
    """[netflood]: the asynchronous baseline's parameters (see node.netflood)."""
    interval_ms: int = 32
    hops_max: int = 16
    min_be: int = 3
    max_be: int = 5
    max_backoffs: int = 4
    cca_threshold_dbm: float = -90.0
    spread_ms: int = 500
    quiet_ms: int = 200
    originators: tuple[int, ...] = ()  # empty: every robot floods its own packet each period


PROTOCOLS = ("chaos", "netflood")
NETFLOOD_TICK_US = 320  # the 802.15.4 backoff unit


@dataclass(frozen=True)
class Scenario:
    name: str = "unnamed"
    description: str = ""
    seed: int = 1
    protocol: str = "chaos"
    source: str = "<defaults>"
    robots: Robots = field(default_factory=Robots)
    radio: RadioModel = field(default_factory=RadioModel)
    chaos: ChaosConfig = field(default_factory=ChaosConfig)
    tasks: TasksConfig = field(default_factory=TasksConfig)
    allocation: AllocConfig = field(default_factory=AllocConfig)
    netflood: NetfloodSection = field(default_factory=NetfloodSection)
    membership: MembershipConfig = field(default_factory=MembershipConfig)
    faults: tuple[Fault, ...] = ()
    text: str = ""  # the TOML it was read from, recorded in the MCAP metadata
    auto_slot: bool = False  # the file left chaos.slot_us out: the slot fits the largest frame (_fit_slot)

    @property
    def n(self) -> int:
        return self.robots.count

    @property
    def tick_us(self) -> int:
        return self.chaos.slot_us

    def netflood_config(self):
        from .netflood import NetfloodConfig

        nf = self.netflood
        return NetfloodConfig(tick_us=self.chaos.slot_us, period_ms=self.chaos.period_ms, rounds=self.chaos.rounds,
                              interval_ms=nf.interval_ms, hops_max=nf.hops_max, min_be=nf.min_be, max_be=nf.max_be,
                              max_backoffs=nf.max_backoffs, cca_threshold_dbm=nf.cca_threshold_dbm,
                              spread_ms=nf.spread_ms, quiet_ms=nf.quiet_ms)

    def positions(self) -> list[tuple[float, float]]:
        return robot_positions(self.robots, self.seed)

    def fault_plan(self) -> FaultPlan:
        return FaultPlan(self.faults, self.chaos, self.n)

    def task_list(self):
        from .tasks import generate

        base = Path(self.source).parent if self.source and not self.source.startswith("<") else None
        return generate(self.tasks, self.seed, base)

    def with_overrides(self, robots: int | None = None, seed: int | None = None, strategy: str | None = None,
                       tasks: int | None = None, pattern: str | None = None,
                       protocol: str | None = None, mobility: str | None = None,
                       range_m: float | None = None, watch_every_rounds: int | None = None) -> "Scenario":
        """The scenario with command-line overrides. ``range_m`` sets the radio range and scales
        the interference range with it (their ratio stays the scenario's)."""
        s = self
        if watch_every_rounds is not None:
            try:
                value = SCHEMA["membership"]["watch_every_rounds"](watch_every_rounds)
            except ValueError as e:
                raise ScenarioError("--watch-every-rounds", "membership.watch_every_rounds", str(e),
                                    watch_every_rounds) from None
            s = replace(s, membership=replace(s.membership, watch_every_rounds=value))
        if mobility is not None:
            if mobility not in MOBILITY:
                raise ScenarioError("--mobility", "radio.mobility", f"one of {', '.join(MOBILITY)}", mobility)
            s = replace(s, radio=replace(s.radio, mobility=mobility))
        if range_m is not None:  # the bounds of the scenario file's fields, both ranges scaled
            k = s.radio.interference_range_m / s.radio.range_m
            values = {}
            for key, value in (("range_m", range_m), ("interference_range_m", range_m * k)):
                try:
                    values[key] = SCHEMA["radio"][key](value)
                except ValueError as e:
                    raise ScenarioError("--ranges", f"radio.{key}", str(e), value) from None
            s = replace(s, radio=replace(s.radio, **values))
        if protocol is not None:
            if protocol not in PROTOCOLS:
                raise ScenarioError("--protocol", "scenario.protocol", f"one of {', '.join(PROTOCOLS)}", protocol)
            s = replace(s, protocol=protocol)
        if strategy is not None:
            if strategy not in STRATEGIES:
                raise ScenarioError("--strategy", "allocation.strategy", f"one of {', '.join(STRATEGIES)}", strategy)
            if strategy == "none" and s.chaos.app == "alloc":
                raise ScenarioError(f"--strategy none (with {s.source})", "allocation.strategy",
                                    f"a strategy: this scenario allocates tasks ({s.allocation.strategy}); plain "
                                    "Chaos rounds take a scenario without one (scenarios/demo.toml)", has_got=False)
            s = replace(s, allocation=replace(s.allocation, strategy=strategy))
        if tasks is not None:
            s = replace(s, tasks=replace(s.tasks, count=_option("--tasks", "tasks", "count", tasks)))
        if pattern is not None:
            if pattern not in PATTERNS:
                raise ScenarioError("--pattern", "tasks.pattern", f"one of {', '.join(PATTERNS)}", pattern)
            s = replace(s, tasks=replace(s.tasks, pattern=pattern))
        if tasks is not None and s.tasks.pattern == self.tasks.pattern == "explicit" and tasks != self.tasks.count:
            # (it was dropped without a word: the file's own list ran; the same count is what
            # the launcher hands its robot processes, and is taken)
            raise ScenarioError(f"--tasks {tasks} (with {s.source})", "tasks.count",
                                f"{self.tasks.count}, the tasks that pattern = 'explicit' lists (or no --tasks)", tasks)
        s = _apply_allocation(s)
        if seed is not None:
            s = replace(s, seed=_option("--seed", "scenario", "seed", seed))
        if robots is not None:
            robots = _option("--robots", "robots", "count", robots)
            if s.robots.layout == "explicit" and robots != len(s.robots.positions_m):
                raise ScenarioError(s.source, "robots.count",
                                    f"{len(s.robots.positions_m)} (the number of explicit positions_m)", robots)
            s = replace(s, robots=replace(s.robots, count=robots))
        s = _fit_slot(s)
        try:
            _check_cross(s)
        except ScenarioError as e:  # (a limit the option's value broke: said of the option, not of the file)
            given = {"robots.count": ("--robots", robots), "tasks.count": ("--tasks", tasks),
                     "allocation.strategy": ("--strategy", strategy), "allocation.layout": ("--robots", robots),
                     "scenario.protocol": ("--protocol", protocol), "radio.mobility": ("--mobility", mobility)}
            opt, value = given.get(e.field, (None, None))
            if e.source != s.source:
                raise
            if value is not None:
                label = f"{opt} {value}"
            else:  # (a field the options change together, such as the slot that fits the frames)
                label = " ".join(f"{o} {v}" for o, v in (("--robots", robots), ("--tasks", tasks),
                                                          ("--strategy", strategy), ("--pattern", pattern),
                                                          ("--protocol", protocol), ("--mobility", mobility),
                                                          ("--ranges", range_m)) if v is not None)
                if not label:
                    raise
            raise ScenarioError(f"{label} (with {s.source})", e.field, e.expected, e.got,
                                has_got=e.has_got) from None
        return s

    # --- topology -------------------------------------------------------------------------
    def interference_neighbours(self) -> list[list[int]]:
        """For each node i, the nodes j whose transmissions can affect reception at i."""
        pos = self.positions()
        return [self.interferers_of(i, pos) for i in range(self.n)]

    def interferers_of(self, i: int, pos: list[tuple[float, float]] | None = None) -> list[int]:
        """The nodes whose transmissions can affect reception at node ``i``: what one robot
        process needs (n link computations, not the n x n of :meth:`interference_neighbours`;
        at 250 robots the whole table cost each process 20 MB of link memo and its start-up)."""
        pos, p, m, seed = pos or self.positions(), self.radio.tx_power_dbm, self.radio, self.seed
        return [j for j in range(self.n) if j != i and interferes(m, seed, j, pos[j], p, i, pos[i])]

    def comm_neighbours(self) -> list[list[int]]:
        pos, p, m, seed = self.positions(), self.radio.tx_power_dbm, self.radio, self.seed
        return [[j for j in range(self.n)
                 if j != i and link(m, seed, j, *pos[j], p, i, *pos[i])[1]] for i in range(self.n)]

    def warnings(self) -> list[str]:
        """Settings that load but that no channel can make work (docs/membership.md): said, not
        refused."""
        out = []
        c = self.chaos
        if self.protocol != "chaos" or self.n < 2:
            return out
        hops = self.hops()
        if hops is not None:
            # a robot's flag leaves it with its first frame, no sooner than its distance from the
            # initiator, and goes a hop a slot: robot u has v's flag after dist(i, v) + dist(v, u)
            # slots at the soonest
            i = c.initiator
            need = max(hops[i][v] + max(hops[v]) for v in range(self.n))
            if need > c.max_slots:
                where = " (at the start positions)" if self.radio.mobility == "follow" else ""
                out.append(f"chaos.max_slots = {c.max_slots}: a round that robot {i} initiates takes at least "
                           f"{need} slots to carry every robot's flag to every robot over this fleet{where}, so "
                           "some robots fail every such round")
        if self.chaos.app == "alloc":
            # a task must arrive by the start of the last round (an explicit list with later arrivals is
            # refused; a generated one is said); AATA's epoch takes a round more at the least
            # (measured: a task arriving after the start of the last round but one was lost)
            aata = self.allocation.kind == "aata"
            last = max(0, c.rounds - (2 if aata else 1))
            last_us = c.round_start_tick(last) * c.slot_us
            tasks = self.task_list()
            late = [t for t in tasks if t.arrival_us > last_us]
            if late:
                out.append(f"{len(late)} of {len(tasks)} tasks arrive after round {last} starts ({last_us / 1e6:g} s, "
                           f"allocation.max_rounds {c.rounds}): {'AATA' if aata else 'the robots'} cannot allocate them")
        if c.timeout_min_slots == c.timeout_max_slots:
            out.append(f"chaos.timeout_min_slots = timeout_max_slots = {c.timeout_min_slots}: robots that "
                       "retransmit on the same fixed timeout can collide round after round (Chaos draws it "
                       "at random to break that symmetry)")
        return out

    def hops(self) -> list[list[int]] | None:
        """Hops between every two robots over the communication graph; None if disconnected
        (computed once: `mrta run` asks for the diameter, the warnings and the summary's)."""
        return self._hops

    @cached_property
    def _hops(self) -> list[list[int]] | None:
        adj = self.comm_neighbours()
        out = []
        for s in range(self.n):
            dist = [-1] * self.n
            dist[s] = 0
            q = deque([s])
            while q:
                u = q.popleft()
                for v in adj[u]:
                    if dist[v] < 0:
                        dist[v] = dist[u] + 1
                        q.append(v)
            if min(dist) < 0:
                return None
            out.append(dist)
        return out

    def hop_diameter(self) -> int | None:
        """Longest shortest path in hops over the communication graph; None if disconnected."""
        hops = self.hops()
        return None if hops is None else max(max(row) for row in hops)


def robot_positions(r: Robots, seed: int) -> list[tuple[float, float]]:
    from . import rng

    ox, oy = r.origin_m
    if r.layout == "explicit":
        pts = list(r.positions_m)
    elif r.layout == "line":
        pts = [(ox + i * r.spacing_m, oy) for i in range(r.count)]
    else:  # grid
        cols = r.columns or math.ceil(math.sqrt(r.count))
        pts = [(ox + (i % cols) * r.spacing_m, oy + (i // cols) * r.spacing_m) for i in range(r.count)]
    if r.jitter_m > 0:
        pts = [(x + (rng.uniform(seed, "jitter", i, 0) * 2 - 1) * r.jitter_m,
                y + (rng.uniform(seed, "jitter", i, 1) * 2 - 1) * r.jitter_m) for i, (x, y) in enumerate(pts)]
    return [(float(x), float(y)) for x, y in pts]


# --- parsing and validation ------------------------------------------------------------------

Check = Callable[[Any], Any]  # returns the converted value or raises ValueError(expected)


def _int(lo: int | None = None, hi: int | None = None) -> Check:
    what = "an integer" + (f" >= {lo}" if lo is not None else "") + (" and" if lo is not None and hi is not None else "") \
        + (f" <= {hi}" if hi is not None else "")

    def check(v: Any) -> int:
        if type(v) is not int or (lo is not None and v < lo) or (hi is not None and v > hi):
            raise ValueError(what)
        return v
    return check


def _float(lo: float | None = None, hi: float | None = None, unit: str = "", strict: bool = False) -> Check:
    def num(x: float) -> str:
        return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else str(x)
    what = "a number" + (f" {'>' if strict else '>='} {num(lo)}" if lo is not None else "") + \
        (" and" if lo is not None and hi is not None else "") + (f" <= {num(hi)}" if hi is not None else "") + \
        (f" ({unit})" if unit else "")

    def check(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(what)
        if lo is not None and (v <= lo if strict else v < lo) or hi is not None and v > hi:
            raise ValueError(what)
        return float(v)
    return check


def _str(choices: tuple[str, ...] | None = None) -> Check:
    what = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"

    def check(v: Any) -> str:
        if not isinstance(v, str) or (choices and v not in choices):
            raise ValueError(what)
        return v
    return check


MAX_COORD_M = 1e6  # positions within 1000 km of the origin (the wire holds 10,000 km)


def _point(v: Any) -> tuple[float, float]:
    num = _float(-MAX_COORD_M, MAX_COORD_M)
    if not isinstance(v, list) or len(v) != 2:
        raise ValueError("a pair of numbers [x, y] (metres)")
    try:
        return (num(v[0]), num(v[1]))
    except ValueError:
        raise ValueError(f"a pair of numbers [x, y] (metres, within {MAX_COORD_M:g} of the origin)") from None


def _area(v: Any) -> tuple[float, float]:
    w, h = _point(v)
    if w <= 0 or h <= 0:
        raise ValueError("a pair of positive sizes [width, height] (metres)")
    return (w, h)


def _points(v: Any) -> tuple[tuple[float, float], ...]:
    if not isinstance(v, list) or not v:
        raise ValueError("a non-empty list of [x, y] pairs (metres)")
    out = []
    for i, p in enumerate(v):
        try:
            out.append(_point(p))
        except ValueError:
            raise ValueError(f"a list of [x, y] pairs (metres); item {i} is {p!r}") from None
    return tuple(out)


def _bool(v: Any) -> bool:
    if not isinstance(v, bool):
        raise ValueError("true or false")
    return v


def _list(v: Any) -> list:
    if not isinstance(v, list):
        raise ValueError("a list")
    return v


SCHEMA: dict[str, dict[str, Check]] = {
    "scenario": {"name": _str(), "description": _str(), "seed": _int(0, 2**64 - 1), "protocol": _str(PROTOCOLS)},
    "netflood": {
        "interval_ms": _int(1, 60_000), "hops_max": _int(1, 255), "min_be": _int(0, 8), "max_be": _int(0, 8),
        "max_backoffs": _int(0, 16), "cca_threshold_dbm": _float(-130, 0, "dBm"), "spread_ms": _int(0, 3_600_000),
        "quiet_ms": _int(1, 3_600_000), "originators": lambda v: tuple(_int(0)(x) for x in _list(v)),
    },
    "robots": {
        "count": _int(1, 4096), "layout": _str(("grid", "line", "explicit")),
        "spacing_m": _float(0, 1e5, unit="metres", strict=True), "columns": _int(0, 4096),
        "origin_m": _point, "jitter_m": _float(0, 1e5, unit="metres"), "positions_m": _points, "file": _str(),
    },
    "radio": {
        "model": _str(MODELS), "range_m": _float(0, 1e6, unit="metres", strict=True),
        "interference_range_m": _float(0, 1e6, unit="metres", strict=True),
        "tx_power_dbm": _float(-40, 20, "dBm"), "sensitivity_dbm": _float(-130, 0, "dBm"),
        "noise_floor_dbm": _float(-150, 0, "dBm"), "interference_floor_dbm": _float(-150, 0, "dBm"),
        "capture_db": _float(0, 60, "dB"), "pathloss_exponent": _float(1, 8),
        "pathloss_d0_db": _float(0, 200, "dB"), "d0_m": _float(0, unit="metres", strict=True),
        "shadowing_sigma_db": _float(0, 30, "dB"), "ci_loss_per_extra_tx": _float(0, 1),
        "loss_prob": _float(0, 1), "mobility": _str(MOBILITY),
    },
    "tasks": {
        "count": _int(0, 100_000), "pattern": _str(PATTERNS), "area_m": _area,
        "interval_ms": _int(1, 3_600_000), "per_interval": _int(1, 100_000), "spike": _int(1, 100_000),
        "positions_m": _points,
        "arrivals_s": lambda v: tuple(_float(0, 1e7, unit="seconds")(x) for x in _list(v)),
        "file": _str(),
    },
    "allocation": {
        "strategy": _str(STRATEGIES), "bids": _int(1, 5), "layout": _str(LAYOUT_NAMES),
        "rule": _str(("algorithm2", "all_wins")), "initiator_bids": _int(1, 5),
        "speed_mps": _float(0.001, 1000, unit="m/s"), "max_rounds": _int(1, 100_000),
        "repool_rounds": _int(1, 1000), "passes": _int(1, 8), "refine_iterations": _int(0, 100_000),
        "confirm_rounds": _int(0, 10),
    },
    "membership": {"enabled": _bool, "suspect_rounds": _int(1, 1000), "isolation_rounds": _int(1, 1000),
                   "watch_every_rounds": _int(0, 100_000)},
    "chaos": {
        "app": _str(("max", "alloc")), "slot_us": _int(500, 1_000_000), "period_ms": _int(1, 3_600_000),
        "rounds": _int(1, 100_000), "max_slots": _int(2, 65535), "n_tx_complete": _int(1, 255), "echo": _bool,
        "timeout_min_slots": _int(1, 1000), "timeout_max_slots": _int(1, 1000), "initiator": _int(0),
    },
}


def _option(option: str, section: str, key: str, value: Any) -> Any:
    """A command-line override checked as the scenario file's field would be."""
    try:
        return SCHEMA[section][key](value)
    except ValueError as e:
        raise ScenarioError(option, f"{section}.{key}", str(e), value) from None


def _section(source: str, data: dict, name: str) -> dict:
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise ScenarioError(source, name, "a table", raw)
    out = {}
    for key, value in raw.items():
        checks = SCHEMA[name]
        if key not in checks:
            raise ScenarioError(source, f"{name}.{key}", f"one of the known fields ({', '.join(checks)})",
                                has_got=False)
        try:
            out[key] = checks[key](value)
        except ValueError as e:
            raise ScenarioError(source, f"{name}.{key}", str(e), value) from None
    return out


def _apply_allocation(s: Scenario) -> Scenario:
    """An allocation strategy runs as the Chaos application ``alloc`` for up to max_rounds;
    netflood runs on the 802.15.4 backoff unit (320 us ticks) instead of Chaos slots."""
    if s.protocol == "netflood" and s.chaos.slot_us != NETFLOOD_TICK_US:
        s = replace(s, chaos=replace(s.chaos, slot_us=NETFLOOD_TICK_US,
                                     max_slots=min(s.chaos.max_slots, s.chaos.period_us // NETFLOOD_TICK_US - 1)))
    if s.allocation.strategy == "none":
        if s.chaos.app == "alloc":
            raise ScenarioError(s.source, "chaos.app", "'max' unless allocation.strategy is set", "alloc")
        return s
    return replace(s, chaos=replace(s.chaos, app="alloc", rounds=s.allocation.max_rounds))


def _check_cross(s: Scenario) -> None:
    src, r, c, radio = s.source, s.robots, s.chaos, s.radio
    if r.layout == "explicit":
        if not r.positions_m:
            raise ScenarioError(src, "robots.positions_m", "a list of [x, y] pairs when layout = 'explicit'",
                                has_got=False)
        if r.count != len(r.positions_m):
            raise ScenarioError(src, "robots.count", f"{len(r.positions_m)} (the number of positions_m)", r.count)
    elif r.positions_m:
        raise ScenarioError(src, "robots.positions_m", "no positions unless layout = 'explicit'", has_got=False)
    if radio.interference_range_m < radio.range_m:
        raise ScenarioError(src, "radio.interference_range_m", f"a range >= range_m ({radio.range_m} m)",
                            radio.interference_range_m)
    if c.timeout_max_slots < c.timeout_min_slots:
        raise ScenarioError(src, "chaos.timeout_max_slots", f"a value >= timeout_min_slots ({c.timeout_min_slots})",
                            c.timeout_max_slots)
    if c.initiator >= r.count:
        raise ScenarioError(src, "chaos.initiator", f"a robot id below robots.count ({r.count})", c.initiator)
    if s.allocation.strategy != "none":
        from .alloc import LAYOUTS

        layout = LAYOUTS[s.allocation.layout]
        if r.count > layout.max_robots:
            raise ScenarioError(src, "allocation.layout", f"a layout whose flags hold {r.count} robots", layout.name)
        if s.tasks.count == 0 and s.tasks.pattern != "explicit":
            raise ScenarioError(src, "tasks.count", "at least one task when allocation.strategy is set", 0)
        if s.tasks.pattern == "explicit" and not (s.tasks.positions_m or s.tasks.file):
            raise ScenarioError(src, "tasks.positions_m", "positions (or tasks.file) when pattern = 'explicit'",
                                has_got=False)
        if s.tasks.arrivals_s and len(s.tasks.arrivals_s) != len(s.tasks.positions_m):
            raise ScenarioError(src, "tasks.arrivals_s", f"{len(s.tasks.positions_m)} arrival times (one per position)",
                                len(s.tasks.arrivals_s))
        if s.tasks.pattern == "explicit":
            if s.tasks.count == 0:
                raise ScenarioError(src, "tasks.file" if s.tasks.file else "tasks.positions_m",
                                    "at least one task when allocation.strategy is set", 0)
            last_s = (c.round_start_tick(c.rounds - 1) * c.slot_us) / 1e6
            late = [t for t in s.task_list() if t.arrival_us / 1e6 > last_s]
            if late:
                raise ScenarioError(src, "tasks.file" if s.tasks.file else "tasks.arrivals_s",
                                    f"arrivals before the last round starts ({last_s:g} s: allocation.max_rounds "
                                    f"{c.rounds} of {c.period_ms} ms)", late[0].arrival_us / 1e6)
    if (s.tasks.positions_m or s.tasks.file) and s.tasks.pattern != "explicit":
        raise ScenarioError(src, "tasks.positions_m" if s.tasks.positions_m else "tasks.file",
                            "no positions or file unless pattern = 'explicit'", has_got=False)
    nf = s.netflood
    if s.protocol == "netflood" and nf.spread_ms >= c.period_ms:
        # (own packets go out at a random time in the first spread_ms of a period: most never did)
        raise ScenarioError(src, "netflood.spread_ms", f"less than chaos.period_ms ({c.period_ms} ms): a robot's "
                            "own packet goes out in the first spread_ms of each period", nf.spread_ms)
    if any(k >= r.count for k in nf.originators):
        raise ScenarioError(src, "netflood.originators", f"robot ids below robots.count ({r.count})",
                            list(nf.originators))
    if nf.max_be < nf.min_be:
        raise ScenarioError(src, "netflood.max_be", f"a value >= min_be ({nf.min_be})", nf.max_be)
    if s.protocol == "chaos":
        _check_frames(s)
    if s.faults:
        if s.protocol != "chaos":
            raise ScenarioError(src, "faults", "no [[faults]] with protocol netflood (scripted faults are built "
                                "for Chaos runs)", has_got=False)
        try:
            check_fit(s.faults, c, r.count)
        except ValueError as e:
            field_name, expected, got = e.args[0]
            raise ScenarioError(src, field_name, expected, got) from None
    if s.protocol == "netflood" and s.allocation.strategy != "none" and s.allocation.kind in ("aata", "pdbta", "rdbta"):
        raise ScenarioError(src, "allocation.strategy", "dbta or ibta with protocol netflood (asyn-DBTA: "
                            f"{s.allocation.kind.upper()} over netflood is not built)", s.allocation.strategy)
    if radio.mobility == "follow" and s.protocol != "chaos":
        raise ScenarioError(src, "radio.mobility", "'fixed' with protocol netflood (moving radios are built for "
                            "Chaos runs)", radio.mobility)
    period_slots = c.period_us // c.slot_us
    if period_slots <= 2:
        raise ScenarioError(src, "chaos.period_ms", f"a period of more than 2 slots of {c.slot_us} us "
                            f"(chaos.slot_us)", c.period_ms)
    fps = frames_per_packet(s) if s.protocol == "chaos" else 1
    if c.max_slots * fps >= period_slots:
        raise ScenarioError(src, "chaos.max_slots", f"fewer than the {period_slots} slots of one period" if fps == 1
                            else f"fewer than {-(-period_slots // fps)} slots: a packet of {s.allocation.strategy} on "
                            f"the {s.allocation.layout} layout takes {fps} frames, one a tick of {c.slot_us} us, and "
                            f"a round's slots fit in one period ({period_slots} ticks)", c.max_slots)


def frames_per_packet(s: Scenario) -> int:
    """Frames (one a tick) that a Chaos packet of the scenario's application takes: one, or
    :attr:`AllocConfig.packet_frames` for the DBTA family."""
    return 1 if s.chaos.app != "alloc" or s.allocation.kind == "aata" else s.allocation.packet_frames


def largest_frame(s: Scenario, n: int | None = None) -> int:
    """Bytes of the largest Chaos frame the scenario's application sends (``n`` robots)."""
    from .chaos import HEADER_BYTES

    n = s.n if n is None else n
    flags = (n + 7) // 8
    if s.chaos.app != "alloc":
        return HEADER_BYTES + flags + 4  # the max application's 32-bit value
    if s.allocation.kind == "aata":  # one task's bids of every robot per page, at least
        per_page = max(1, (127 - HEADER_BYTES - flags - 1) // (2 * n))
        return HEADER_BYTES + flags + 1 + 2 * n * per_page
    from .alloc import LAYOUTS

    layout = LAYOUTS[s.allocation.layout]  # a full table of the layout's entries
    return HEADER_BYTES + layout.flags_bytes + 1 + 5 * layout.entries_per_frame


DEFAULT_SLOT_US = ChaosConfig.slot_us


def _fit_slot(s: Scenario) -> Scenario:
    """A Chaos scenario that leaves ``chaos.slot_us`` out gets the default slot, or the least
    multiple of 500 us that carries its largest frame if that is longer (an allocation frame of
    the 20x13 or 2x103 layout, 126 bytes, takes 4224 us on air: 4500 us, the paper scenarios'
    slot). A slot the file sets is kept, and checked."""
    from .radio import MAX_FRAME_BYTES, airtime_us

    if not s.auto_slot or s.protocol != "chaos":
        return s
    frame = largest_frame(s)
    air = airtime_us(min(frame, MAX_FRAME_BYTES))  # (a frame too long is refused by _check_frames)
    slot = max(DEFAULT_SLOT_US, -(-air // 500) * 500)
    return s if slot == s.chaos.slot_us else replace(s, chaos=replace(s.chaos, slot_us=slot))


def _check_frames(s: Scenario) -> None:
    """Every frame fits 127 bytes and its slot: found at load, not mid-run."""
    from .radio import MAX_FRAME_BYTES, airtime_us

    src = s.source
    frame = largest_frame(s)
    if frame > MAX_FRAME_BYTES:
        most = max((n for n in range(1, s.n) if largest_frame(s, n) <= MAX_FRAME_BYTES), default=0)
        what = "AATA (every robot's bid for a task in one frame)" if s.allocation.kind == "aata" and \
            s.chaos.app == "alloc" else f"the '{s.chaos.app}' application (a flag bit per robot in each frame)"
        raise ScenarioError(src, "robots.count", f"at most {most} robots with {what}, in a 127-byte frame", s.n)
    air = airtime_us(frame)
    if air > s.chaos.slot_us:
        raise ScenarioError(src, "chaos.slot_us", f"at least {air} us: the largest frame ({frame} bytes) takes that "
                            "on air", s.chaos.slot_us)
    alloc = s.allocation
    if s.chaos.app == "alloc" and alloc.kind != "aata":
        from .alloc import LAYOUTS

        layout = LAYOUTS[alloc.layout]
        tasks = len(s.tasks.positions_m) if s.tasks.pattern == "explicit" and s.tasks.positions_m else s.tasks.count
        if tasks > layout.max_tasks:
            raise ScenarioError(src, "tasks.count", f"at most {layout.max_tasks} tasks with the {layout.name} "
                                "layout (the task id's bits)", tasks)
    elif s.chaos.app == "alloc" and s.tasks.count > 65535:
        raise ScenarioError(src, "tasks.count", "at most 65535 tasks with AATA (16-bit task ids)", s.tasks.count)


def _robot_file(source: str, name: str) -> tuple[tuple[float, float], ...]:
    """Robot start positions from JSON: [[x, y], ...] or {"robots": [...]}, relative to the scenario."""
    try:
        data = json.loads(read_side_file(_side_path(source, name)))
        if isinstance(data, dict):
            data = data["robots"]
        return _points(data)
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as e:
        raise ScenarioError(source, "robots.file", "a readable JSON list of [x, y] robot positions", str(e)) from None


def _side_path(source: str, name: str) -> Path:
    """A file a scenario names: relative to the scenario's own folder."""
    path = Path(name)
    if not path.is_absolute() and not source.startswith("<"):
        path = Path(source).parent / path
    return path


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)  # (a float's repr reads back as the same float; inf and nan are TOML's too)
    if isinstance(v, str):  # (JSON's escapes are TOML's; DEL must be escaped in TOML, not in JSON)
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


def _toml_key(k: str) -> str:
    return k if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k) else _toml_value(k)


def toml_text(data: dict, comment: str = "") -> str:
    """TOML for the data of a scenario file (sections of values, and [[faults]] tables)."""
    printable = "".join(c if c == "\t" or c >= " " and c != "\x7f" else "?" for c in comment)  # (TOML's comments)
    lines = [f"# {line}" for line in printable.splitlines()]
    for name, section in data.items():
        tables = section if isinstance(section, list) else [section]
        for table in tables:
            key = _toml_key(name)
            lines += ["", f"[[{key}]]" if isinstance(section, list) else f"[{key}]"]
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines).lstrip("\n") + "\n"


def _self_contained(s: Scenario, data: dict) -> Scenario:
    """The scenario with the text of a file that holds what robots.file and tasks.file held (what
    a run records, so that its log replays without them, and whatever becomes of them)."""
    data = {k: (list(v) if isinstance(v, list) else dict(v)) for k, v in data.items()}
    data.setdefault("scenario", {})["name"] = s.name
    if "file" in data.get("robots", {}):
        robots = data["robots"]
        del robots["file"]
        robots.setdefault("layout", "explicit")
        robots["positions_m"] = [list(p) for p in s.robots.positions_m]
    if "file" in data.get("tasks", {}):
        tasks = data["tasks"]
        del tasks["file"]
        tasks["positions_m"] = [list(p) for p in s.tasks.positions_m]
        tasks["arrivals_s"] = list(s.tasks.arrivals_s)
    note = f"{s.source}, with what its robots.file and tasks.file held written in"
    return replace(s, text=toml_text({"scenario": data.pop("scenario"), **data}, note))


def parse(text: str, source: str = "<string>", read_files: bool = True) -> Scenario:
    """A scenario from TOML text. ``read_files``: read the files it names (robots.file,
    tasks.file), relative to ``source``'s folder; False for the scenario a log recorded, which is
    untrusted and self-contained (a run records what those files held, see _self_contained)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(source, "(syntax)", f"valid TOML ({e})", has_got=False) from None
    for name in data:
        if name not in SCHEMA and name != "faults":
            raise ScenarioError(source, name, f"one of the sections [{'], ['.join(SCHEMA)}] or [[faults]]",
                                has_got=False)
    try:
        faults = parse_faults(data.get("faults", []))
    except ValueError as e:
        field_name, expected, got = e.args[0]
        raise ScenarioError(source, field_name, expected, got, has_got=got is not None) from None
    meta = _section(source, data, "scenario")
    robots = _section(source, data, "robots")
    for name in ("robots", "tasks"):
        if isinstance(data.get(name), dict) and "file" in data[name] and not read_files:
            raise ScenarioError(source, f"{name}.file", "no file named: a log's scenario holds what its files held "
                                "(a log recorded before 2026-12-24 did not, and this tool does not open files a log "
                                "names)", data[name]["file"])
    if "file" in robots:
        robots["positions_m"] = _robot_file(source, robots.pop("file"))
        robots.setdefault("layout", "explicit")
    s = Scenario(
        name=meta.get("name", Path(source).stem), description=meta.get("description", ""),
        seed=meta.get("seed", 1), source=source, text=text,
        robots=Robots(**robots),
        radio=RadioModel(**_section(source, data, "radio")),
        chaos=ChaosConfig(**_section(source, data, "chaos")),
        tasks=TasksConfig(**_section(source, data, "tasks")),
        allocation=AllocConfig(**_section(source, data, "allocation")),
        netflood=NetfloodSection(**_section(source, data, "netflood")),
        membership=MembershipConfig(**_section(source, data, "membership")),
        faults=faults,
        protocol=meta.get("protocol", "chaos"),
        auto_slot="slot_us" not in data.get("chaos", {}),
    )
    s = _apply_allocation(s)
    if "count" not in robots and s.robots.layout == "explicit":
        s = replace(s, robots=replace(s.robots, count=len(s.robots.positions_m)))
    if s.tasks.pattern == "explicit":
        if s.tasks.file:
            if s.tasks.positions_m or s.tasks.arrivals_s:
                raise ScenarioError(source, "tasks.file", "tasks.file or tasks.positions_m (and arrivals_s), "
                                    "not both", has_got=False)
            try:
                pos, arr = load_task_file(_side_path(source, s.tasks.file))
            except (OSError, ValueError, KeyError, TypeError, IndexError, RecursionError) as e:
                raise ScenarioError(source, "tasks.file", "a readable JSON list of [x, y] or [x, y, arrival_s] "
                                    "(or {\"tasks\": [{\"x_m\", \"y_m\", \"arrival_s\"}]})", str(e)) from None
            s = replace(s, tasks=replace(s.tasks, positions_m=tuple(pos), arrivals_s=tuple(arr)))
        s = replace(s, tasks=replace(s.tasks, count=len(s.task_list())))
    s = _fit_slot(s)
    _check_cross(s)
    if "file" in data.get("robots", {}) or "file" in data.get("tasks", {}):
        s = _self_contained(s, data)
    return s


def load(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        text = read_side_file(p)
    except OSError as e:
        raise ScenarioError(str(p), "(file)", "a readable TOML file", e.strerror, ) from None
    except ValueError as e:
        raise ScenarioError(str(p), "(file)", "a regular UTF-8 text file (TOML) of at most 64 MiB", str(e)) from None
    return parse(text, str(p))
