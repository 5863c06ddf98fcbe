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
import io
import math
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


def cell_scenario(cell: Cell, base=None):
    """The scenario a cell runs (``base``: its pattern's scenario file, already loaded);
    ScenarioError when the cell's values do not make one."""
    from node.scenario import load

    base = base if base is not None else load(scenario_path(cell.pattern))
    return base.with_overrides(
        strategy=cell.strategy, tasks=cell.tasks, robots=cell.robots, seed=cell.seed, protocol=cell.protocol,
        mobility=cell.mobility, range_m=float(cell.range_m) if cell.range_m else None)


def check(cells: Iterable[Cell]) -> None:
    """Every cell's scenario made before any runs (a cell that cannot run would stop the pool
    midway): SweepError naming the first that cannot, and why."""
    from node.scenario import ScenarioError, load

    bases: dict[str, object] = {}
    for c in cells:
        try:
            if c.pattern not in bases:
                bases[c.pattern] = load(scenario_path(c.pattern))
            cell_scenario(c, bases[c.pattern])
        except ScenarioError as e:
            raise SweepError(f"cell {'/'.join(c.key())} cannot run: {e}") from None


def run_cell(cell: Cell, transport: str = "inproc") -> dict:
    """One run (in a worker process). Returns the CSV row."""
    from node.launcher import RunOptions, launch

    from dataclasses import replace

    sc = cell_scenario(cell)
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


INTS = ("tasks", "robots", "seed", "rounds", "rounds_with_allocation", "conflicts", "unallocated", "tasks_allocated",
        "tasks_total", "rounds_partitioned")
FLOATS = ("makespan_s", "route_makespan_s", "convergence_s", "radio_on_s", "energy_mj", "wall_s")


def _rows(n: int) -> str:
    return f"{n} row" + ("s" if n != 1 else "")


def _row_problem(r: dict) -> str | None:
    """Why ``r`` (a CSV row read by column) is not a row a sweep writes, or None."""
    for c in COLUMNS:
        v = r.get(c)
        if v is None:
            return f"no {c} (a row cut short)"
        if c in ("protocol", "strategy", "pattern", "mobility"):
            if not v:
                return f"an empty {c}"
        elif c in INTS:
            if v == "" and c not in ("tasks", "robots", "seed"):
                continue  # (a metric the run did not have)
            if not (v.lstrip("-").isdigit() and str(int(v)) == v):
                return f"{c} {v!r} is not an integer"
        elif c in FLOATS or c == "range_m":
            if v != "":
                try:
                    ok = math.isfinite(float(v))
                except ValueError:
                    ok = False
                if not ok:
                    return f"{c} {v!r} is not a finite number"
    if None in r:  # (DictReader's key for fields beyond the header)
        return "more fields than the header"
    return None


def _table(path: Path) -> tuple[bytes, list[str], list[tuple[int, dict]]]:
    """The bytes, the header and the (line, row) pairs of a sweep CSV; ValueError when it is not
    one (not a file, not UTF-8, or columns a sweep does not write)."""
    if not path.is_file():
        raise ValueError(f"{path}: expected a sweep's CSV file, and that is not a file")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")  # (a BOM: a table saved by a spreadsheet)
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: expected a sweep's CSV table, and it is not UTF-8 text ({e.reason} at byte "
                         f"{e.start})") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = [(reader.line_num, r) for r in reader]
    header = list(reader.fieldnames or [])
    if header:
        missing = [c for c in COLUMNS if c not in header and c not in DEFAULTS]
        extra = [c for c in header if c not in COLUMNS]
        if missing or extra:
            raise ValueError(f"{path}: expected a sweep's CSV table, and its header "
                             + "; ".join(x for x in (f"lacks {', '.join(missing)}" if missing else "",
                                                     f"has {', '.join(extra)}" if extra else "") if x))
    return data, header, rows


def _done(path: Path, notes: list[str] | None = None) -> set[tuple[str, ...]]:
    """Keys of the rows already in the CSV. A half-written last line (a killed sweep) is cut off;
    a table from before the newer columns gets them (rewritten whole, then renamed over it); a
    row that is not one a sweep writes is left as it is and its cell runs again. What was done
    is appended to ``notes``."""
    if not path.exists():
        return set()
    try:
        data, header, rows = _table(path)
    except ValueError as e:  # (before anything in it is changed)
        raise SweepError(f"{e}; give another -o, or move it away (nothing in it was changed)") from None
    if data and not data.endswith(b"\n"):
        cut = data[data.rfind(b"\n") + 1:]
        with open(path, "r+b") as f:
            f.truncate(len(data) - len(cut))
        if rows and rows[-1][1] and cut.strip():
            rows.pop()
        if notes is not None and cut.strip():
            notes.append(f"{path}: cut off a half-written last line ({len(cut)} bytes: {cut[:60]!r}); its cell runs "
                         "again")
    if header and header != list(COLUMNS):  # a table from before the newer columns, or reordered: rewrite it
        upgraded = [(line, {c: r.get(c, DEFAULTS.get(c, "")) for c in COLUMNS}) for line, r in rows]
        part = path.with_name(f".{path.name}.{os.getpid()}.part")
        with open(part, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            for _line, r in upgraded:
                w.writerow(r)
        os.replace(part, path)
        rows = upgraded
    done = set()
    bad = []
    for line, r in rows:
        why = _row_problem(r)
        if why is None:
            done.add(tuple(r[k] for k in KEY))
        else:
            bad.append(f"line {line}: {why}")
    if bad and notes is not None:
        notes.append(f"{path}: {_rows(len(bad))} not as a sweep writes them, left as they are; their cells run again "
                     f"({'; '.join(bad[:5])}{' ...' if len(bad) > 5 else ''})")
    return done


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
          transport: str = "inproc", retries: int = 2, notes: list[str] | None = None) -> tuple[int, int]:
    """Run the cells missing from ``out``, on the local pool or the Dask cluster at ``scheduler``;
    returns (ran, skipped). What resuming did to the table is appended to ``notes``."""
    if transport not in TRANSPORTS:
        raise SweepError(f"transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    done = _done(out, notes)
    todo = [c for c in cells if c.key() not in done]
    check(todo)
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


def read(path: str | Path, notes: list[str] | None = None) -> list[dict]:
    """The rows of a sweep table, typed (numbers as int and float, "" as None). A row that is not
    one a sweep writes, and a second row of a cell already read, are left out and said in
    ``notes``. ValueError when the file is not a sweep's table."""
    _data, _header, rows = _table(Path(path))
    out = []
    seen: set[tuple] = set()
    bad, twice = [], []
    for line, r in rows:
        row = {**DEFAULTS, **{k: v for k, v in r.items() if v is not None and k is not None}}
        why = _row_problem(row)
        if why is not None:
            bad.append(f"line {line}: {why}")
            continue
        key = tuple(row[k] for k in KEY)
        if key in seen:
            twice.append(line)
            continue
        seen.add(key)
        for k in INTS:
            row[k] = int(row[k]) if row.get(k) not in (None, "") else None
        for k in FLOATS:
            row[k] = float(row[k]) if row.get(k) not in (None, "") else None
        out.append(row)
    if notes is not None:
        if bad:
            notes.append(f"{_rows(len(bad))} not as a sweep writes them ({'; '.join(bad[:5])}"
                         f"{' ...' if len(bad) > 5 else ''})")
        if twice:
            notes.append(f"{_rows(len(twice))} of a cell read before (line {', '.join(map(str, twice[:10]))}"
                         f"{' ...' if len(twice) > 10 else ''}): the first row of each cell is used")
    return out
