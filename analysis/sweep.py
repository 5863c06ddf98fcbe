"""``mrta sweep``: the paper's experiment grid, resumable, one CSV row per run.

Grid: strategies x patterns x task counts x seeds (paper defaults: DBTA, IBTA, AATA; static,
spiking, continuous; 10..140 tasks; 15 seeds; 25 robots), and optionally x radio mobility
(``fixed``, the paper's, or ``follow``: radios move with the robots) x radio range (the
scenario's, or metres; the interference range scales with it), each cell one run of the
``scenarios/paper-<pattern>.toml`` scenario with the in-process transport (the same robot code
as the Zenoh processes) on a pool of worker processes, one per core. Each finished cell is
appended to the CSV at once, so an interrupted sweep restarted with the same arguments runs
only the cells that are missing, and every cell ends up exactly once.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import os
from pathlib import Path
from typing import Callable, Iterable, NamedTuple

KEY = ("protocol", "strategy", "pattern", "tasks", "robots", "seed", "mobility", "range_m")
METRICS = ("makespan_s", "route_makespan_s", "convergence_s", "radio_on_s", "energy_mj", "rounds", "rounds_with_allocation",
           "conflicts", "unallocated", "tasks_allocated", "tasks_total", "rounds_partitioned", "wall_s")
DEFAULTS = {"mobility": "fixed", "range_m": "", "rounds_partitioned": "", "route_makespan_s": ""}  # tables from before these columns
COLUMNS = KEY + METRICS

PAPER_STRATEGIES = ("dbta", "ibta", "aata")
PAPER_PATTERNS = ("static", "spiking", "continuous")
PAPER_TASKS = tuple(range(10, 141, 10))


class Cell(NamedTuple):
    protocol: str
    strategy: str
    pattern: str
    tasks: int
    robots: int
    seed: int
    mobility: str = "fixed"
    range_m: str = ""  # metres, or "" for the scenario's range

    def key(self) -> tuple[str, ...]:
        return tuple(str(x) for x in self)


def grid(strategies: Iterable[str], patterns: Iterable[str], tasks: Iterable[int], seeds: Iterable[int],
         robots: int, protocol: str = "chaos", mobility: Iterable[str] = ("fixed",),
         ranges: Iterable[float | None] = (None,)) -> list[Cell]:
    rs = ["" if r is None else f"{float(r):g}" for r in ranges]
    return [Cell(protocol, s, p, t, robots, seed, m, r) for m in mobility for r in rs for s in strategies
            for p in patterns for t in tasks for seed in seeds]


def scenario_path(pattern: str) -> Path:
    return Path(__file__).resolve().parent.parent / "scenarios" / f"paper-{pattern}.toml"


def run_cell(cell: Cell) -> dict:
    """One run (in a worker process). Returns the CSV row."""
    from node.launcher import RunOptions, launch
    from node.scenario import load

    from dataclasses import replace

    sc = load(scenario_path(cell.pattern)).with_overrides(
        strategy=cell.strategy, tasks=cell.tasks, robots=cell.robots, seed=cell.seed, protocol=cell.protocol,
        mobility=cell.mobility, range_m=float(cell.range_m) if cell.range_m else None)
    if not sc.faults:
        # nobody dies in the paper's grid: watch rounds (membership upkeep once allocation is
        # over) change none of its metrics and cost 5.8x the wall time of a run
        sc = replace(sc, membership=replace(sc.membership, watch_every_rounds=0))
    s = launch(sc, RunOptions(transport="inproc", record=False))
    row = {k: getattr(cell, k) for k in KEY}
    row.update({m: s.get(m) for m in METRICS})
    return row


def _done(path: Path) -> set[tuple[str, ...]]:
    """Keys of the rows already in the CSV; a half-written last line (a killed sweep) is cut off."""
    if not path.exists():
        return set()
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames or []
    if header and list(header) != list(COLUMNS):  # a table from before the mobility columns: add them
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({c: r.get(c, DEFAULTS.get(c, "")) for c in COLUMNS})
        rows = [{c: r.get(c, DEFAULTS.get(c, "")) for c in COLUMNS} for r in rows]
    return {tuple(r[k] for k in KEY) for r in rows if all(r.get(c) not in (None,) for c in COLUMNS)}


def sweep(cells: list[Cell], out: Path, jobs: int | None = None,
          on_row: Callable[[int, int, dict], None] | None = None) -> tuple[int, int]:
    """Run the cells missing from ``out``; returns (ran, skipped)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    done = _done(out)
    todo = [c for c in cells if c.key() not in done]
    skipped = len(cells) - len(todo)
    new = not out.exists() or out.stat().st_size == 0
    jobs = jobs or os.cpu_count() or 1
    with open(out, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            w.writeheader()
            f.flush()
        ctx = mp.get_context("spawn")  # never fork (DESIGN.md section 10)
        with ctx.Pool(jobs) as pool:
            for k, row in enumerate(pool.imap_unordered(run_cell, todo), 1):
                w.writerow(row)
                f.flush()
                if on_row:
                    on_row(k, len(todo), row)
    return len(todo), skipped


def read(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        row = {**DEFAULTS, **{k: v for k, v in r.items() if v is not None}}
        for k in ("tasks", "robots", "seed", "rounds", "rounds_with_allocation", "conflicts", "unallocated",
                  "tasks_allocated", "tasks_total", "rounds_partitioned"):
            row[k] = int(row[k]) if row.get(k) not in (None, "") else None
        for k in ("makespan_s", "convergence_s", "radio_on_s", "energy_mj", "wall_s"):
            row[k] = float(row[k]) if row.get(k) not in (None, "") else None
        out.append(row)
    return out
