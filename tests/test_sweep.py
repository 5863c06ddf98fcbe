"""The sweep is resumable (every cell exactly once) and its table makes the paper's figures."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from analysis import sweep
from node.cli import app
from node.launcher import free_port
from typer.testing import CliRunner

from .hosts import ENV, REPO, Hosts, mrta_argv, netns_available, start


def small_grid():
    return sweep.grid(["dbta", "ibta", "aata"], ["static", "spiking"], [6, 12], [1, 2], robots=9)


class Interrupt(Exception):
    pass


def test_an_interrupted_sweep_restarted_finishes_every_cell_exactly_once(tmp_path):
    out = tmp_path / "results.csv"
    cells = small_grid()

    def stop_after_5(k, n, row):
        if k == 5:
            raise Interrupt()

    with pytest.raises(Interrupt):
        sweep.sweep(cells, out, jobs=2, on_row=stop_after_5)
    first = sweep.read(out)
    assert 5 <= len(first) < len(cells)
    with open(out, "a") as f:  # a row half-written when the sweep was killed
        f.write("chaos,dbta,static,6,9,")
    ran, skipped = sweep.sweep(cells, out, jobs=2)
    assert skipped == len(first) and ran == len(cells) - len(first)
    rows = sweep.read(out)
    keys = [tuple(str(r[k]) for k in sweep.KEY) for r in rows]
    assert sorted(keys) == sorted(c.key() for c in cells)  # every cell, exactly once
    assert all(r["makespan_s"] > 0 and r["unallocated"] == 0 for r in rows)
    again = sweep.sweep(cells, out, jobs=2)
    assert again == (0, len(cells))
    with open(out) as f:
        assert next(csv.reader(f)) == list(sweep.COLUMNS)


def test_a_cell_is_the_same_run_as_mrta_run(tmp_path):
    from node.launcher import RunOptions, launch
    from node.scenario import load

    cell = sweep.Cell("chaos", "dbta", "continuous", 8, 9, 3)
    row = sweep.run_cell(cell)
    sc = load("scenarios/paper-continuous.toml").with_overrides(strategy="dbta", tasks=8, robots=9, seed=3)
    s = launch(sc, RunOptions(out=tmp_path / "r", transport="inproc"))
    for m in ("makespan_s", "convergence_s", "radio_on_s", "conflicts", "energy_mj"):
        assert row[m] == s[m]
    # the cell runs without the watch rounds that mrta run keeps up to the end (nobody dies in
    # the sweep's grid): the same rounds but those
    assert s["watch_rounds"] > 0 and row["rounds"] == s["rounds"] - s["watch_rounds"]


def test_figures_from_a_sweep_table(tmp_path):
    out = tmp_path / "results.csv"
    sweep.sweep(small_grid() + sweep.grid(["dbta2", "dbta3", "ibta"], ["continuous"], [12], [1, 2], robots=10),
                out, jobs=2)
    res = CliRunner().invoke(app, ["figures", str(out), "-o", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == sorted(f"{n}.{e}" for n in ("makespan", "convergence", "radio_on", "bids") for e in ("png", "svg"))
    for p in (tmp_path / "fig").iterdir():
        data = p.read_bytes()
        assert len(data) > 5000
        assert data.startswith(b"\x89PNG") if p.suffix == ".png" else b"<svg" in data[:2000]
    assert CliRunner().invoke(app, ["figures", str(tmp_path / "missing.csv")]).exit_code == 2
    # what it draws no figure of, it says (the table has no netflood rows)
    assert "left out: no netflood rows: no syn_vs_asyn figure" in res.output, res.output


def test_figures_say_which_rows_they_leave_out(tmp_path):
    from analysis import figures

    out = tmp_path / "results.csv"
    sweep.sweep(sweep.grid(["dbta", "pdbta"], ["static"], [6], [1], robots=9), out, jobs=2)
    notes: list[str] = []
    figures.make(out, tmp_path / "fig", notes)
    assert any("['pdbta']" in n and "DBTA, IBTA and AATA only" in n for n in notes), notes
    assert any("no 10-robot rows" in n for n in notes), notes


def test_a_table_from_before_the_mobility_columns_is_upgraded_and_resumed(tmp_path):
    # rows written before the mobility and range columns existed are the fixed, scenario-range
    # cells: the table gets the new header, and they are not run again
    out = tmp_path / "old.csv"
    old_cell = sweep.Cell("chaos", "dbta", "static", 6, 9, 1)
    row = sweep.run_cell(old_cell)
    old_cols = [c for c in sweep.COLUMNS if c not in ("mobility", "range_m", "rounds_partitioned")]
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old_cols)
        w.writeheader()
        w.writerow({c: row[c] for c in old_cols})
    moving = sweep.grid(["dbta"], ["static"], [6], [1], 9, mobility=["follow"], ranges=[25, 300])
    ran, skipped = sweep.sweep([old_cell] + moving, out, jobs=1)
    assert (ran, skipped) == (2, 1)
    with open(out) as f:
        assert next(csv.reader(f)) == list(sweep.COLUMNS)
    rows = {(r["mobility"], r["range_m"]): r for r in sweep.read(out)}
    assert set(rows) == {("fixed", ""), ("follow", "25"), ("follow", "300")}
    assert rows[("fixed", "")]["makespan_s"] == row["makespan_s"]
    assert all(isinstance(r["rounds_partitioned"], int) for k, r in rows.items() if k[0] == "follow")


@pytest.mark.parametrize("args, says", [
    (["--mobility", "teleport"], "--mobility: unknown mobility 'teleport'"),
    (["--ranges", "25,far"], "--ranges: expected metres"),
    (["--ranges", "-5"], "--ranges: expected distances > 0 m"),
    (["--mobility", "follow", "--protocols", "netflood", "--strategies", "dbta"], "moving radios are built for Chaos"),
    (["--strategies", "dbta,xyz"], "--strategies: unknown strategy 'xyz'"),
])
def test_bad_sweep_axes_get_one_line_errors(tmp_path, args, says):
    res = CliRunner().invoke(app, ["sweep", "-o", str(tmp_path / "x.csv"), *args])
    assert res.exit_code == 2 and says in res.output, res.output
    assert not (tmp_path / "x.csv").exists()


def test_paper_table_shows_its_progress(capsys, tmp_path):
    from analysis import paper_table

    paper_table.main(["--seeds", "1", "--tasks", "3", "--robots", "4", "--out", str(tmp_path / "pt")])
    out, err = capsys.readouterr()
    lines = [x for x in err.splitlines() if x.startswith("[")]
    assert len(lines) == 9 and lines[0].startswith("[1/9] dbta, 4 robots") and lines[-1].startswith("[9/9] aata, 10")
    assert sum(1 for x in out.splitlines() if x.startswith("| ")) >= 10  # the table itself, on stdout


# --- sweeps on a Dask distributed cluster -------------------------------------------------

DASK_GRID = dict(strategies=["dbta", "ibta"], patterns=["static", "continuous"], tasks=[6, 12], seeds=[1, 2],
                 robots=9)


def _rows(path):
    """The table's rows by cell, without the one column that differs between runs (wall time)."""
    return {tuple(str(r[k]) for k in sweep.KEY): {k: v for k, v in r.items() if k != "wall_s"}
            for r in sweep.read(path)}


@pytest.fixture(scope="module")
def local_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "local.csv"
    sweep.sweep(sweep.grid(**DASK_GRID), out, jobs=2)
    return out


def _dask(*args):
    return [str(Path(sys.executable).parent / "dask"), *args]


def _started(argv, log, netns=None, ready=None):
    """A process in its own session (killed as a group), after ``ready`` appears in its output."""
    if netns:
        argv = ["ip", "netns", "exec", netns] + argv
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=ENV, cwd=REPO,
                         start_new_session=True)
    seen = []
    for line in p.stdout:  # until the line that says it is up (or its end, if it died)
        seen.append(line)
        if ready and ready in line:
            break
    log.write_text("".join(seen))
    assert p.poll() is None, "".join(seen)[-2000:]
    threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()  # keep draining
    return p


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=60)


def test_a_sweep_on_a_dask_cluster_equals_the_local_pool_and_survives_a_lost_worker(tmp_path, local_table):
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client

    addr = f"tcp://127.0.0.1:{free_port()}"
    port = addr.rsplit(":", 1)[1]
    procs = [_started(_dask("scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"),
                      tmp_path / "scheduler.log", ready="Scheduler at")]
    try:
        for name in ("a", "b"):
            procs.append(_started(_dask("worker", addr, "--name", name, "--nthreads", "1", "--nworkers", "1",
                                        "--no-dashboard", "--memory-limit", "0"), tmp_path / f"worker-{name}.log",
                                  ready="Registered to"))
        with Client(addr, timeout=60) as watcher:
            watcher.wait_for_workers(2, timeout=120)
            addr_b = next(a for a, w in watcher.scheduler_info()["workers"].items() if w["name"] == "b")
            lost = {}

            def kill_b_after_the_first_row(k, n, row):
                if k == 1:  # worker b is lost mid-sweep, with the cells it was running
                    lost["cells"] = list(watcher.processing(workers=[addr_b]).get(addr_b, []))
                    _stop([procs[2]])

            out = tmp_path / "cluster.csv"
            ran, skipped = sweep.sweep(sweep.grid(**DASK_GRID), out, on_row=kill_b_after_the_first_row,
                                       scheduler=addr)
            assert procs[2].poll() is not None and addr_b not in watcher.scheduler_info()["workers"]
        cells = sweep.grid(**DASK_GRID)
        assert (ran, skipped) == (len(cells), 0)
        assert lost["cells"], "worker b was running nothing when it was killed"
        # every cell exactly once, the lost worker's among them, each the same run as on the local pool
        keys = [tuple(str(r[k]) for k in sweep.KEY) for r in sweep.read(out)]
        assert sorted(keys) == sorted(c.key() for c in cells)
        assert _rows(out) == _rows(local_table)
    finally:
        _stop(procs)


@pytest.mark.skipif(netns_available() is not None, reason=str(netns_available()))
def test_mrta_sweep_on_a_cluster_of_network_namespace_hosts(tmp_path, local_table):
    pytest.importorskip("dask.distributed")
    with Hosts(["scheduler", "worker-a", "worker-b", "client"]) as hosts:
        ip = hosts.addr["scheduler"]
        addr = f"tcp://{ip}:8786"
        procs = [_started(_dask("scheduler", "--host", ip, "--port", "8786", "--no-dashboard"),
                          tmp_path / "scheduler.log", netns=hosts.ns["scheduler"], ready="Scheduler at")]
        try:
            for name in ("worker-a", "worker-b"):
                procs.append(_started(_dask("worker", addr, "--host", hosts.addr[name], "--nthreads", "1",
                                            "--nworkers", "1", "--no-dashboard", "--memory-limit", "0"),
                                      tmp_path / f"{name}.log", netns=hosts.ns[name], ready="Registered to"))
            out = tmp_path / "cluster.csv"
            g = DASK_GRID
            cli = start(mrta_argv(["mrta", "sweep", "-o", str(out), "--scheduler", addr,
                                   "--strategies", ",".join(g["strategies"]), "--patterns", ",".join(g["patterns"]),
                                   "--tasks", ",".join(map(str, g["tasks"])), "--seeds", ",".join(map(str, g["seeds"])),
                                   "--robots", str(g["robots"])]), netns=hosts.ns["client"], log=tmp_path / "cli.log")
            assert cli.wait(timeout=600) == 0, (tmp_path / "cli.log").read_text()[-2000:]
            said = " ".join((tmp_path / "cli.log").read_text().split())  # rich wraps long lines
            assert f"{len(sweep.grid(**g))} cells run, 0 already in" in said and f"(on {addr})" in said
            assert _rows(out) == _rows(local_table)
        finally:
            _stop(procs)


def test_a_cell_over_zenoh_is_the_same_row_as_in_process(tmp_path):
    cells = [sweep.Cell("chaos", "dbta", "static", 6, 9, 1)]
    sweep.sweep(cells, tmp_path / "z.csv", jobs=1, transport="zenoh")
    sweep.sweep(cells, tmp_path / "i.csv", jobs=1)
    assert _rows(tmp_path / "z.csv") == _rows(tmp_path / "i.csv")
    res = CliRunner().invoke(app, ["sweep", "-o", str(tmp_path / "x.csv"), "--transport", "bogus"])
    assert res.exit_code == 2 and "--transport: expected one of inproc, zenoh" in res.output
    res = CliRunner().invoke(app, ["sweep", "-o", str(tmp_path / "x.csv"), "--tasks", "6", "--seeds", "1",
                                   "--strategies", "dbta", "--patterns", "static", "--robots", "9",
                                   "--scheduler", "tcp://127.0.0.1:1"])
    assert res.exit_code == 2 and "cannot reach a Dask scheduler" in res.output, res.output


def test_robot_processes_get_every_override_or_the_run_is_refused():
    from dataclasses import replace

    from node.launcher import _child_args
    from node.proc import namespace, parser, scenario_of
    from node.scenario import load

    path = sweep.scenario_path("static")
    sc = load(path).with_overrides(strategy="ibta", tasks=6, robots=9, range_m=60)
    sc = replace(sc, membership=replace(sc.membership, watch_every_rounds=0))
    args = _child_args(path, sc)
    # what a robot process makes of those arguments is the scenario the launcher meant
    got = scenario_of(parser().parse_args(["node", "--id", "0", *args]))
    assert got == sc and namespace("node", {"range_m": 60.0}).range_m == 60.0
    with pytest.raises(ValueError, match="differs from this file in more than the overrides"):
        _child_args(path, replace(sc, chaos=replace(sc.chaos, rounds=3)))


# --- options and tables are untrusted input -------------------------------------------------

TINY = ["--strategies", "dbta", "--patterns", "static", "--robots", "4", "--jobs", "1"]
HEADER = ",".join(sweep.COLUMNS)
ROW_1 = "chaos,dbta,static,4,4,1,fixed,,1217.403756,1217.178756,2.106,2.277,127.7,4,2,0,0,4,4,0,0.085"
ROW_2 = "chaos,dbta,static,4,4,2,fixed,,1110.371734,1110.232234,2.1645,2.376,133.286,4,2,0,0,4,4,0,0.046"
OLD = [c for c in sweep.COLUMNS if c not in ("route_makespan_s", "rounds_partitioned")]  # (a table from before them)


def _old(row: str) -> str:
    values = dict(zip(sweep.COLUMNS, row.split(",")))
    return ",".join(values[c] for c in OLD)


def _sweep_cli(out, *args):
    return CliRunner().invoke(app, ["sweep", "-o", str(out), *TINY, *args])


@pytest.mark.parametrize("args, says", [
    (["--tasks", "4", "--seeds", "1..100000000000"], "--seeds: '1..100000000000' is 100,000,000,000 values, and a "
                                                     "sweep takes at most 10,000 per axis"),
    (["--tasks", "1..10000000000000000000000000000", "--seeds", "1"], "--tasks: '1..1000"),
    (["--tasks", "4", "--seeds", "1..9:0"], "--seeds: expected a STEP of at least 1"),
    (["--tasks", "4..1", "--seeds", "1"], "--tasks: expected at least one value"),
    (["--tasks", "4", "--seeds", ""], "--seeds: expected at least one value"),
], ids=["seeds", "tasks", "step", "lo>hi", "none"])
def test_an_axis_too_long_or_empty_is_one_line_before_anything_is_made(tmp_path, args, says):
    res = _sweep_cli(tmp_path / "x.csv", *args)
    assert res.exit_code == 2 and says in " ".join(res.output.split()), res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert not (tmp_path / "x.csv").exists()


def test_a_grid_is_counted_before_it_is_made():
    with pytest.raises(sweep.SweepError, match=r"the grid is 1,000,000 cells \(--strategies 1 x --patterns 1 x "
                                               r"--tasks 1,000 x --seeds 1,000 x --mobility 1 x --ranges 1\), and a "
                                               r"sweep takes at most 100,000"):
        sweep.grid(["dbta"], ["static"], range(1000), range(1000), 4)
    assert sweep.values("1..100:10", "--tasks") == list(range(1, 101, 10))
    assert sweep.values("3,1,3", "--seeds") == [3, 1]
    assert len(sweep.values(f"1..{sweep.MAX_VALUES}", "--seeds")) == sweep.MAX_VALUES


def test_a_value_given_twice_is_one_cell_run_once(tmp_path):
    out = tmp_path / "t.csv"
    res = _sweep_cli(out, "--tasks", "4,4", "--seeds", "1,1", "--strategies", "dbta,dbta")
    assert res.exit_code == 0, res.output
    assert "1 cells run, 0 already in" in " ".join(res.output.split())
    assert len(out.read_text().splitlines()) == 2  # the header and one row
    cell = sweep.Cell("chaos", "dbta", "static", 4, 4, 1)
    assert sweep.sweep([cell, cell], out, jobs=1) == (0, 1)
    with pytest.raises(sweep.SweepError, match="the grid is empty"):
        sweep.sweep([], out, jobs=1)


def test_workers_are_at_most_one_per_cell(tmp_path, monkeypatch):
    started = []

    def in_process(todo, run, jobs):  # (the pool, without processes: how many it was asked for)
        started.append(jobs)
        yield from map(run, todo)

    monkeypatch.setattr(sweep, "_local", in_process)
    notes: list[str] = []
    assert sweep.sweep([sweep.Cell("chaos", "dbta", "static", 4, 4, 1)], tmp_path / "t.csv", jobs=100_000,
                       notes=notes) == (1, 0)
    assert started == [1]
    assert any("--jobs 100000: 1 worker process (at most" in n for n in notes), notes
    assert sweep._workers(100_000, 10**6, None) == sweep.JOBS_PER_CORE * (os.cpu_count() or 1)


def test_an_out_path_under_a_file_is_one_line(tmp_path):
    (tmp_path / "mine.csv").write_text("keep me\n")
    res = _sweep_cli(tmp_path / "mine.csv" / "x.csv", "--tasks", "4", "--seeds", "1")
    assert res.exit_code == 2, res.output
    assert f"-o {tmp_path}/mine.csv/x.csv: {tmp_path}/mine.csv is a file, not a folder" in " ".join(res.output.split())
    assert (tmp_path / "mine.csv").read_text() == "keep me\n"


@pytest.mark.parametrize("content", ["\nname,value,notes\nalpha,1,keep me\n", "\n", f"\n{HEADER}\n{ROW_1}\n"],
                         ids=["other table", "a newline", "sweep table"])
def test_a_file_whose_first_line_is_blank_is_not_a_sweep_table(tmp_path, content):
    path = tmp_path / "mine.csv"
    path.write_text(content)
    res = _sweep_cli(path, "--tasks", "4", "--seeds", "1")
    assert res.exit_code == 2 and "expected a sweep's CSV table, and its first line is blank" in res.output, res.output
    assert path.read_text() == content
    with pytest.raises(ValueError, match="first line is blank"):
        sweep.read(path)


@pytest.mark.parametrize("end", ["", "\r"], ids=["no line end", "CR"])
def test_a_complete_last_row_without_its_newline_is_kept(tmp_path, end):
    path = tmp_path / "t.csv"
    path.write_bytes(f"{HEADER}\r\n{ROW_1}\r\n{ROW_2}{end}".encode())
    notes: list[str] = []
    assert sweep.sweep(sweep.grid(["dbta"], ["static"], [4], [1, 2], 4), path, jobs=1, notes=notes) == (0, 2)
    assert path.read_bytes() == f"{HEADER}\r\n{ROW_1}\r\n{ROW_2}\r\n".encode() and not notes
    # a row cut short (after a separator) is still cut off, and its cell runs again
    half = ROW_2[:ROW_2.rindex(",") + 1]
    path.write_bytes(f"{HEADER}\r\n{ROW_1}\r\n{half}".encode())
    assert sweep.sweep(sweep.grid(["dbta"], ["static"], [4], [1, 2], 4), path, jobs=1, notes=notes) == (1, 1)
    assert any("cut off a half-written last line" in n for n in notes), notes
    assert half not in path.read_text().splitlines() and len(sweep.read(path)) == 2


def test_an_old_table_rewritten_keeps_a_row_cut_short_cut_short(tmp_path):
    path = tmp_path / "old.csv"
    cut = ",".join(_old(ROW_2).split(",")[:OLD.index("unallocated") + 1])  # (no tasks_allocated on)
    path.write_text(f"{','.join(OLD)}\n{_old(ROW_1)}\n{cut}\n")
    notes: list[str] = []
    assert sweep.sweep(sweep.grid(["dbta"], ["static"], [4], [1, 2], 4), path, jobs=1, notes=notes) == (1, 1)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER and len(lines) == 4
    rows = list(csv.DictReader(lines))
    assert rows[0]["makespan_s"] == "1217.403756" and rows[0]["route_makespan_s"] == ""  # its values, the new empty
    assert rows[1]["unallocated"] == "0" and rows[1]["tasks_allocated"] is None  # still cut short
    assert any("line 3: no tasks_allocated (a row cut short)" in n for n in notes), notes
    read_notes: list[str] = []
    second = [r for r in sweep.read(path, read_notes) if r["seed"] == 2]
    assert len(second) == 1 and second[0]["tasks_allocated"] == 4 and second[0]["wall_s"] is not None  # the rerun
    assert any("line 3" in n for n in read_notes) and not any("read before" in n for n in read_notes), read_notes


def test_fields_beyond_the_header_are_kept_on_resume(tmp_path):
    # a table in another order is appended to in its own order, and not rewritten
    swapped = list(sweep.COLUMNS)
    i, j = swapped.index("robots"), swapped.index("seed")
    swapped[i], swapped[j] = swapped[j], swapped[i]
    path = tmp_path / "mine.csv"
    mine = f"{','.join(swapped)}\nchaos,dbta,static,4,1,4,fixed,,{ROW_1.split(',fixed,,')[1]},my note\n"
    path.write_text(mine)
    notes: list[str] = []
    assert sweep.sweep([sweep.Cell("chaos", "dbta", "static", 4, 4, 1)], path, jobs=1, notes=notes) == (1, 0)
    assert path.read_text().startswith(mine)
    assert any("line 2: more fields than the header" in n for n in notes), notes
    (row,) = sweep.read(path)
    assert (row["robots"], row["seed"], row["makespan_s"]) == (4, 1, 1217.403756)
    # a table from before the newer columns is rewritten with them, the fields beyond the header kept beyond it
    path.write_text(f"{','.join(OLD)}\n{_old(ROW_1)},my note\n{_old(ROW_2)}\n")
    resume = sweep._resume(path)
    resume.write()
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER and lines[1].endswith(",0.085,my note") and len(lines[1].split(",")) == 22
    assert len(resume.done) == 1 and any("line 2: more fields than the header" in n for n in resume.notes)
    # a row cut short that cannot be carried into the new columns: the rewrite is refused, nothing changed
    order = [c for c in OLD if c != "wall_s"]
    order.insert(order.index("radio_on_s"), "wall_s")
    values = dict(zip(sweep.COLUMNS, ROW_1.split(",")))
    full = [values[c] for c in order]
    text = f"{','.join(order)}\n{','.join(full)}\n{','.join(full[:order.index('wall_s') + 1])}\n"
    path.write_text(text)
    with pytest.raises(sweep.SweepError, match=r"line 3: no radio_on_s .*\(nothing in the file was changed\)"):
        sweep.sweep([sweep.Cell("chaos", "dbta", "static", 4, 4, 2)], path, jobs=1)
    assert path.read_text() == text


@pytest.mark.parametrize("row, says", [
    (ROW_1.replace("1217.403756", "1e308"), "line 2: makespan_s '1e308' is out of range (expected 0 to 1e+15)"),
    (ROW_1.replace(",4,4,1,", ",-4,4,1,"), "line 2: tasks '-4' is out of range"),
    (ROW_1.replace("dbta", "weird"), "line 2: strategy 'weird' is not one a sweep runs"),
    (ROW_1.replace("static", "nopattern"), "line 2: pattern 'nopattern' is not one a sweep runs"),
    (ROW_1.replace("fixed,", "follow,-3"), "line 2: range_m '-3' is out of range"),
    (ROW_1.replace("fixed", "wobbly"), "line 2: mobility 'wobbly' is not one a sweep runs"),
], ids=["1e308", "negative tasks", "strategy", "pattern", "negative range", "mobility"])
def test_figures_name_the_line_and_field_of_a_row_they_cannot_use(tmp_path, row, says):
    path = tmp_path / "t.csv"
    path.write_text(f"{HEADER}\n{row}\n")
    res = CliRunner().invoke(app, ["figures", str(path), "-o", str(tmp_path / "fig")])
    assert res.exit_code == 2 and "no finished rows (1 row not as a sweep writes them" in res.output, res.output
    assert says in " ".join(res.output.split()), res.output
    assert not (tmp_path / "fig").exists()


def test_figures_count_the_rows_they_leave_out_and_warn_nothing(tmp_path):
    import warnings

    from analysis import figures

    path = tmp_path / "t.csv"
    netflood = ROW_1.replace("chaos", "netflood")
    follow = ROW_1.replace("fixed,", "follow,")  # (radios that follow at the scenario's range: in no figure)
    bids = ROW_1.replace("dbta", "dbta3").replace(",4,4,1,", ",140,10,1,").replace("2.106", "")
    path.write_text("\n".join([HEADER, netflood, follow, bids]) + "\n")
    notes: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # (matplotlib's UserWarnings, among others)
        written = figures.make(path, tmp_path / "fig", notes)
    assert sorted(p.name for p in written) == ["bids.png", "bids.svg", "syn_vs_asyn.png", "syn_vs_asyn.svg"]
    assert not any("warning" in n for n in notes), notes
    assert any("in all, 1 of 3 finished rows are in no figure (chaos/dbta/static, 4 tasks, 4 robots, follow radios: 1)"
               in n for n in notes), notes
    assert any("bids: no dbta3 row with a convergence_s at 140 tasks: its bar is left empty" in n for n in notes), notes
    # nothing at all to draw: an error saying why, no folder
    path.write_text(f"{HEADER}\n{follow}\n")
    with pytest.raises(ValueError, match="no figure to draw from its 1 finished rows .*in no figure"):
        figures.make(path, tmp_path / "none")
    assert not (tmp_path / "none").exists()
