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
missing, and every cell ends up exactly once (a value or cell given twice is one).

The table is the user's file, read as untrusted input: a file that is not a sweep's table is
refused untouched; a row that is not one a sweep writes (cut short, more fields than the header,
a name the sweep does not run, a number that is not one or out of its range) is left as it is,
said by line, and its cell runs again. A grid is counted before it is made: at most MAX_VALUES
values on an axis and MAX_CELLS cells.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import multiprocessing as mp
import os
import re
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


class SweepError(Exception):
    """A sweep that cannot start (options it cannot take, a table it cannot resume, a missing
    library, a scheduler that cannot be reached)."""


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


MAX_VALUES = 10_000  # values on one axis of a sweep (the paper's: 14 task counts, 15 seeds)
MAX_CELLS = 100_000  # cells in one sweep (the paper's grid: 1,890; 100,000 would take days even on a cluster)
JOBS_PER_CORE = 4  # local worker processes at most (the cells are CPU-bound: more only share the cores)


def _unique(xs: Iterable) -> list:
    return list(dict.fromkeys(xs))  # (each once, the first place it appears)


def values(text: str, opt: str) -> list[int]:
    """The integers of an axis option: ``N``, ``N,M,...`` or ``LO..HI[:STEP]``, each once, in
    order. SweepError naming ``opt`` for another text, no values, or more than MAX_VALUES (a
    range is counted, not made)."""
    form = "N, N,M,... or LO..HI[:STEP]"
    try:
        if ".." in text:
            lo_text, rest = text.split("..")
            hi_text, _, step_text = rest.partition(":")
            lo, hi, step = int(lo_text), int(hi_text), int(step_text or 1)
            if step < 1:
                raise SweepError(f"{opt}: expected a STEP of at least 1 in LO..HI:STEP, got {text!r}")
            n = (hi - lo) // step + 1 if hi >= lo else 0
            if n > MAX_VALUES:
                raise SweepError(f"{opt}: {text!r} is {n:,} values, and a sweep takes at most {MAX_VALUES:,} per "
                                 "axis: run the study as several sweeps into the same -o table")
            xs = list(range(lo, hi + 1, step))
        else:
            xs = _unique(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SweepError(f"{opt}: expected {form}, got {text!r}") from None
    if not xs:
        raise SweepError(f"{opt}: expected at least one value ({form}" + (", LO <= HI" if ".." in text else "")
                         + f"), got {text!r}")
    if len(xs) > MAX_VALUES:
        raise SweepError(f"{opt}: {len(xs):,} values, and a sweep takes at most {MAX_VALUES:,} per axis: run the "
                         "study as several sweeps into the same -o table")
    return xs


def _too_many(n: int, axes: dict[str, list] | None = None) -> str:
    sizes = f" ({' x '.join(f'{opt} {len(xs):,}' for opt, xs in axes.items())})" if axes else ""
    return (f"the grid is {n:,} cells{sizes}, and a sweep takes at most {MAX_CELLS:,} (the paper's grid is 1,890): "
            "run the study as several sweeps into the same -o table")


def _range_text(r: float | None) -> str:
    """A cell's range_m: "" for the scenario's; ``:g`` as the tables have it, unless that would
    change the value (more than 6 digits)."""
    if r is None:
        return ""
    text = f"{float(r):g}"
    return text if float(text) == float(r) else repr(float(r))


def grid(strategies: Iterable[str], patterns: Iterable[str], tasks: Iterable[int], seeds: Iterable[int],
         robots: int, protocol: str = "chaos", mobility: Iterable[str] = ("fixed",),
         ranges: Iterable[float | None] = (None,)) -> list[Cell]:
    """The cells, each once (a value given twice is one value), in the order given. SweepError
    for an axis without values or more than MAX_CELLS cells (counted before any is made)."""
    axes = {"--strategies": _unique(strategies), "--patterns": _unique(patterns), "--tasks": _unique(tasks),
            "--seeds": _unique(seeds), "--mobility": _unique(mobility), "--ranges": _unique(map(_range_text, ranges))}
    for opt, xs in axes.items():
        if not xs:
            raise SweepError(f"{opt}: expected at least one value; the grid has no cells")
    n = math.prod(len(xs) for xs in axes.values())
    if n > MAX_CELLS:
        raise SweepError(_too_many(n, axes))
    ss, ps, ts, seeds_, ms, rs = axes.values()
    return [Cell(protocol, s, p, t, robots, seed, m, r) for m in ms for r in rs for s in ss for p in ps for t in ts
            for seed in seeds_]


def scenario_path(pattern: str) -> Path:
    return Path(__file__).resolve().parent.parent / "scenarios" / f"paper-{pattern}.toml"


TRANSPORTS = ("inproc", "zenoh")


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
MAX_METRIC = 1e15  # s, mJ or a count: no run comes near it (a makespan of 30 million years); more is damage
INT_TEXT = re.compile(r"0|-?[1-9][0-9]{0,24}")  # (as str(int) writes one; ASCII, so int() always takes it)


def _n(n: int, what: str, plural: str = "s") -> str:
    return f"{n:,} {what}" + (plural if n != 1 else "")


def _rows(n: int) -> str:
    return _n(n, "row")


@functools.cache
def _cell_fields() -> tuple[dict, dict]:
    """What a row's cell can be: the names the sweep offers (a pattern with its paper scenario)
    and the scenario file's bounds of its numbers."""
    from node.mobility import MOBILITY
    from node.scenario import PATTERNS, PROTOCOLS, SCHEMA, STRATEGIES

    names = {"protocol": PROTOCOLS, "strategy": STRATEGIES, "mobility": MOBILITY,
             "pattern": tuple(p for p in PATTERNS if scenario_path(p).is_file())}
    bounds = {"tasks": SCHEMA["tasks"]["count"], "robots": SCHEMA["robots"]["count"],
              "seed": SCHEMA["scenario"]["seed"], "range_m": SCHEMA["radio"]["range_m"]}
    return names, bounds


def _show(v: str) -> str:
    return repr(v if len(v) <= 40 else v[:40] + "...")


def _row_problem(r: dict) -> str | None:
    """Why ``r`` (a CSV row read by column, DEFAULTS in the columns its table lacks) is not a
    row a sweep writes, or None: a field missing, more fields than the header, a name the sweep
    does not run, a number that is not one or out of its range."""
    names, bounds = _cell_fields()
    for c in COLUMNS:
        v = r.get(c)
        if v is None:
            return f"no {c} (a row cut short)"
        if c in names:
            if v not in names[c]:
                return f"{c} {_show(v)} is not one a sweep runs (expected one of {', '.join(names[c])})" if v else \
                    f"an empty {c}"
        elif c in INTS:
            if v == "" and c not in bounds:
                continue  # (a metric the run did not have)
            if not INT_TEXT.fullmatch(v):
                return f"{c} {_show(v)} is not an integer"
            if (why := _out_of_range(c, v, int(v), bounds)):
                return why
        elif c in FLOATS or c == "range_m":
            if v == "":
                continue  # (a metric the run did not have; range_m: the scenario's)
            try:
                x = float(v)
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                return f"{c} {_show(v)} is not a finite number"
            if (why := _out_of_range(c, v, x, bounds)):
                return why
    if None in r:  # (DictReader's key for fields beyond the header)
        return "more fields than the header"
    return None


def _out_of_range(c: str, v: str, x: float, bounds: dict) -> str | None:
    """Why column ``c``'s value ``x`` (written ``v``) is out of its range, or None: the scenario
    file's bounds for a cell's numbers, 0..MAX_METRIC for a metric."""
    if c in bounds:
        try:
            bounds[c](x)
        except ValueError as e:
            return f"{c} {_show(v)} is out of range (expected {e})"
    elif not 0 <= x <= MAX_METRIC:
        return f"{c} {_show(v)} is out of range (expected 0 to {MAX_METRIC:g})"
    return None


def _in_table(header: list[str], r: dict) -> dict:
    """A row of a table with ``header``: DEFAULTS in the columns the table lacks (a table from
    before them), and nowhere else (a field the row lacks stays missing)."""
    return {**{c: v for c, v in DEFAULTS.items() if c not in header}, **r}


NOT_A_TABLE = "expected a sweep's CSV table, and"


def _parse(path: Path, data: bytes) -> tuple[list[str], list[tuple[int, dict]]]:
    """The header and the (line, row) pairs of a sweep CSV's bytes; ValueError when they are not
    one (not UTF-8, no header on the first line, or columns a sweep does not write)."""
    try:
        text = data.decode("utf-8-sig")  # (a BOM: a table saved by a spreadsheet)
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: {NOT_A_TABLE} it is not UTF-8 text ({e.reason} at byte {e.start})") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        rows = [(reader.line_num, r) for r in reader]
    except csv.Error as e:  # (a field longer than the csv module takes: 128 KiB)
        raise ValueError(f"{path}: {NOT_A_TABLE} line {reader.line_num} is not a CSV row ({e})") from None
    header = list(reader.fieldnames or [])
    if text and not header:  # (DictReader's fieldnames for a blank first line: [])
        raise ValueError(f"{path}: {NOT_A_TABLE} its first line is blank (a sweep's table starts with its header)")
    if header:
        missing = [c for c in COLUMNS if c not in header and c not in DEFAULTS]
        extra = [c for c in header if c not in COLUMNS]
        twice = sorted({c for c in header if header.count(c) > 1})
        if missing or extra or twice:
            raise ValueError(f"{path}: {NOT_A_TABLE} its header "
                             + "; ".join(x for x in (f"lacks {', '.join(missing)}" if missing else "",
                                                     f"has {', '.join(extra)}" if extra else "",
                                                     f"has {', '.join(twice)} twice" if twice else "") if x))
    return header, rows


def _table(path: Path) -> tuple[bytes, list[str], list[tuple[int, dict]]]:
    """The bytes, the header and the (line, row) pairs of a sweep CSV; ValueError when it is not
    one (not a file, or see :func:`_parse`)."""
    if not path.is_file():
        raise ValueError(f"{path}: expected a sweep's CSV file, and that is not a file")
    data = path.read_bytes()
    return (data, *_parse(path, data))


def _fields(r: dict) -> list[str]:
    """A DictReader row's fields as they stood in the file."""
    return [v for k, v in r.items() if k is not None and v is not None] + r.get(None, [])


def _line_end(data: bytes) -> str:
    """The table's line end: its header's (LF for a table saved so), else CSV's CRLF."""
    first = data[:data.find(b"\n") + 1]
    return "\n" if first and not first.endswith(b"\r\n") else "\r\n"


def _last_line(path: Path, data: bytes, header: list[str], rows: list[tuple[int, dict]],
               notes: list[str]) -> bytes:
    """The table's bytes with a last line that has no line end settled: a row cut short by a
    killed sweep (fewer fields than the header, or its last field empty) is cut off; anything
    else is kept and gets its line end, so that the next row starts a line of its own."""
    start = data.rfind(b"\n") + 1
    last = data[start:]
    if not last.strip(b" \t"):
        return data[:start]  # (blanks, no row)
    eol = _line_end(data).encode()
    if start == 0 or last.endswith(b"\r") or not rows:  # the header; a line ended by CR; no row of it
        return data + (b"\n" if last.endswith(b"\r") else eol)
    r = rows[-1][1]
    whole = _fields(r)
    alone = next(csv.reader(io.StringIO(last.decode("utf-8", "replace"), newline="")), [])
    half = len(whole) < len(header) or (len(whole) == len(header) and whole[-1] == "")
    if alone != whole or not half:  # (a row on more than this line is not one a sweep writes: kept)
        return data + eol
    notes.append(f"{path}: cut off a half-written last line ({len(last)} bytes: {last[:60]!r}); its cell runs again")
    return data[:start]


def _upgraded(header: list[str], r: dict) -> list[str] | None:
    """A row of a table from before the newer columns, as fields of COLUMNS: the same value in
    each column, DEFAULTS in the new ones; a row cut short stays cut short (after its last
    field), fields beyond the header stay beyond it. None when a row cut short cannot be (its
    fields and the new columns in another order)."""
    if None in r:
        return [r[c] if c in header else DEFAULTS[c] for c in COLUMNS] + r[None]
    out = []
    for c in COLUMNS:
        if c not in header:
            out.append(DEFAULTS[c])
        elif r[c] is None:
            break
        else:
            out.append(r[c])
    if any(r[c] is not None for c in COLUMNS[len(out):] if c in header):
        return None
    return out


class _Resume(NamedTuple):
    done: set[tuple[str, ...]]  # the keys of the rows already in the table
    header: list[str]  # its columns ([]: a new or empty file, which gets COLUMNS)
    eol: str  # its line end
    write: Callable[[], None]  # what makes it resumable (nothing, a line end, a cut, the new columns)
    notes: list[str]  # what that does, and the rows left as they are


def _resume(path: Path) -> _Resume:
    """What resuming the table at ``path`` takes, nothing written yet. A half-written last line
    (a killed sweep) is cut off; a table from before the newer columns gets them (rewritten
    whole, each row's values kept, then renamed over it); a row that is not one a sweep writes
    is left as it is, recognisably so, and its cell runs again. SweepError, before anything is
    changed, for a file that is not a sweep's table or one that cannot be carried over."""
    nothing = _Resume(set(), [], "\r\n", lambda: None, [])
    if not path.exists():
        return nothing
    try:
        data, header, rows = _table(path)
    except ValueError as e:
        raise SweepError(f"{e}; give another -o, or move it away (nothing in it was changed)") from None
    notes: list[str] = []
    fixed = data
    if header and not data.endswith(b"\n"):  # (no header: an empty file, or a BOM alone)
        fixed = _last_line(path, data, header, rows, notes)
        if fixed != data:
            header, rows = _parse(path, fixed)
    new = [c for c in COLUMNS if c not in header]
    if header and new:  # a table from before the newer columns: rewrite it with them
        buf = io.StringIO(newline="")
        w = csv.writer(buf, lineterminator=_line_end(data))
        w.writerow(COLUMNS)
        for line, r in rows:
            fields = _upgraded(header, r)
            if fields is None:
                raise SweepError(
                    f"{path}: line {line}: {_row_problem(_in_table(header, r))}, in a table from before the columns "
                    f"{', '.join(new)} whose columns are in another order: the table is rewritten with them before "
                    "a row is added, and that row could not be carried over as it is; complete or delete that line, "
                    "or give another -o (nothing in the file was changed)")
            w.writerow(fields)
        fixed = buf.getvalue().encode("utf-8")
        notes.append(f"{path}: a table from before the columns {', '.join(new)}: rewritten with them "
                     f"({_rows(len(rows))}, each with its own values; "
                     + ", ".join(f"{c} {DEFAULTS[c]!r}" for c in new) + " in the new columns)")
        header, rows = _parse(path, fixed)
    done, bad = set(), []
    for line, r in rows:
        why = _row_problem(_in_table(header, r))
        if why is None:
            done.add(tuple(r[k] for k in KEY))
        else:
            bad.append(f"line {line}: {why}")
    if bad:
        notes.append(f"{path}: {_rows(len(bad))} not as a sweep writes them, left as they are; their cells run "
                     f"again ({'; '.join(bad[:5])}{' ...' if len(bad) > 5 else ''})")

    def write() -> None:
        if fixed == data:
            return
        if new and header:
            part = path.with_name(f".{path.name}.{os.getpid()}.part")
            try:
                part.write_bytes(fixed)
                os.replace(part, path)
            finally:
                part.unlink(missing_ok=True)
        elif fixed.startswith(data):
            with open(path, "ab") as f:
                f.write(fixed[len(data):])
        else:
            with open(path, "r+b") as f:
                f.truncate(len(fixed))

    return _Resume(done, header, _line_end(data), write, notes)


def _workers(jobs: int | None, cells: int, notes: list[str] | None) -> int:
    """Local worker processes: ``jobs`` (default one per core), at most JOBS_PER_CORE per core
    (said in ``notes``) and one per cell."""
    cores = os.cpu_count() or 1
    workers = max(1, min(jobs or cores, JOBS_PER_CORE * cores, cells))
    if jobs and jobs > JOBS_PER_CORE * cores and notes is not None:
        notes.append(f"--jobs {jobs}: {_n(workers, 'worker process', 'es')} (at most {JOBS_PER_CORE} per core, the "
                     "cells being CPU-bound, and one per cell)")
    return workers


def _folder(out: Path) -> None:
    """The folder of ``out``, made if need be; SweepError naming the path and why not."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        up = next((p for p in (out.parent, *out.parent.parents) if p.exists()), None)
        if up is not None and not up.is_dir():
            raise SweepError(f"-o {out}: {up} is a file, not a folder (expected the path of a CSV file in a "
                             "folder)") from None
        raise SweepError(f"-o {out}: cannot make its folder {out.parent} ({e.strerror or e})") from None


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
    returns (ran, skipped). A cell given twice runs once. What resuming did to the table is
    appended to ``notes``. SweepError, before anything runs, for cells or a table it cannot take."""
    if transport not in TRANSPORTS:
        raise SweepError(f"transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
    if jobs is not None and jobs < 1:
        raise SweepError(f"--jobs: expected at least 1 worker process, got {jobs}")
    cells = _unique(cells)
    if not cells:
        raise SweepError("no cells to run: the grid is empty (an axis without values)")
    if len(cells) > MAX_CELLS:
        raise SweepError(_too_many(len(cells)))
    _folder(out)
    resume = _resume(out)
    todo = [c for c in cells if c.key() not in resume.done]
    check(todo)
    resume.write()
    if notes is not None:
        notes += resume.notes
    skipped = len(cells) - len(todo)
    workers = _workers(jobs, len(todo), notes) if scheduler is None else 0
    with open(out, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=resume.header or COLUMNS, lineterminator=resume.eol)  # (as the table has them)
        if not resume.header:
            w.writeheader()
            f.flush()
        run = functools.partial(run_cell, transport=transport)
        rows = (_dask(todo, run, scheduler, retries) if scheduler else _local(todo, run, workers)) if todo else ()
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
    _data, header, rows = _table(Path(path))
    out = []
    seen: set[tuple] = set()
    bad, twice = [], []
    for line, r in rows:
        row = _in_table(header, r)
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
