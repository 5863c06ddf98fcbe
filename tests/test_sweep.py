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
