"""``mrta sweep``: the paper's experiment grid, resumable, one CSV row per run.

Grid: strategies x patterns x task counts x seeds (paper defaults: DBTA, IBTA, AATA; static,
spiking, continuous; 10..140 tasks; 15 seeds; 25 robots), and optionally x radio mobility
(``fixed``, the paper's, or ``follow``: radios move with the robots) x radio range (the
scenario's, or metres; the interference range scales with it), each cell one run of the
``scenarios/paper-<pattern>.toml`` scenario with the in-process transport (the same robot code
as the Zenoh processes; ``transport="zenoh"`` runs a cell as processes over Zenoh, for spot
checks) on a pool of worker processes, one per core, or on a Dask distributed cluster
(``scheduler="tcp://HOST:8786"``: each cell is one Dask task that runs :func:`run_cell` on a
worker, exactly as the local pool does; a worker lost mid-sweep costs only the cells it was
running, which the scheduler gives to another worker). Each finished cell is appended to the CSV
at once, so an interrupted sweep restarted with the same arguments runs only the cells that are
missing, and every cell ends up exactly once.
"""

from __future__ import annotations

import csv
import functools
import multiprocessing as mp
import os
import socket
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Iterator, NamedTuple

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


TRANSPORTS = ("inproc", "zenoh")


class SweepError(Exception):
    """A sweep that cannot start (a missing library, a scheduler that cannot be reached)."""


def run_cell(cell: Cell, transport: str = "inproc") -> dict:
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
    if transport == "inproc":
        s = launch(sc, RunOptions(transport="inproc", record=False))
    else:  # processes over Zenoh record their run; the log is not kept
        with tempfile.TemporaryDirectory(prefix="mrta-cell-") as d:
            s = launch(sc, RunOptions(transport=transport, out=Path(d)))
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


def _local(todo: list[Cell], run, jobs: int) -> Iterator[dict]:
    ctx = mp.get_context("spawn")  # never fork (DESIGN.md section 10)
    with ctx.Pool(jobs) as pool:
        yield from pool.imap_unordered(run, todo)


def _dask(todo: list[Cell], run, scheduler: str, retries: int) -> Iterator[dict]:
    """The cells as Dask tasks on the cluster at ``scheduler``, rows as they finish. A worker that
    dies takes its running tasks with it and the scheduler reruns them elsewhere (Dask's own
    bookkeeping: ``distributed.scheduler.allowed-failures`` worker deaths per task); ``retries``
    reruns a cell whose run raised."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise SweepError("--scheduler needs Dask's distributed scheduler: pip install 'mrta[cluster]' "
                         "(or 'dask[distributed]')") from None
    host, _, port = scheduler.removeprefix("tcp://").rpartition(":")
    try:  # a refused connection is known at once; Dask's own connect retries for its whole timeout
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
        client = Client(scheduler, timeout=30)
    except ValueError:
        raise SweepError(f"--scheduler {scheduler}: expected tcp://HOST:PORT") from None
    except (OSError, TimeoutError) as e:
        raise SweepError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({e})") from None
    with client:
        keys = ["mrta-cell-" + "-".join(c.key()) for c in todo]
        futures = client.map(run, todo, key=keys, pure=False, retries=retries)
        cell_of = dict(zip(keys, todo))
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as e:  # the rows so far are in the table; a rerun does the rest
                raise SweepError(f"cell {cell_of[fut.key]} failed on the cluster: {type(e).__name__}: {e}") from e


def sweep(cells: list[Cell], out: Path, jobs: int | None = None,
          on_row: Callable[[int, int, dict], None] | None = None, *, scheduler: str | None = None,
          transport: str = "inproc", retries: int = 2) -> tuple[int, int]:
    """Run the cells missing from ``out``, on the local pool or the Dask cluster at ``scheduler``;
    returns (ran, skipped)."""
    if transport not in TRANSPORTS:
        raise SweepError(f"transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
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
        run = functools.partial(run_cell, transport=transport)
        rows = _dask(todo, run, scheduler, retries) if scheduler else _local(todo, run, jobs)
        for k, row in enumerate(rows, 1):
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
