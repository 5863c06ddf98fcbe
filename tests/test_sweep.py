"""The sweep is resumable (every cell exactly once) and its table makes the paper's figures."""

from __future__ import annotations

import csv

import pytest

from analysis import sweep
from node.cli import app
from typer.testing import CliRunner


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
