"""The offline optimum (analysis.bound): OR-Tools against brute force, the lower bound, the CLI."""

from __future__ import annotations

import json
import random

import pytest
from typer.testing import CliRunner

from analysis import bound, replay
from node.cli import app
from node.launcher import RunOptions, launch
from node.scenario import load
from node.tasks import Task


def _instance(seed: int, releases: bool):
    rng = random.Random(seed)
    m, n = rng.choice([2, 3]), rng.choice([4, 5, 6])
    starts = [(rng.uniform(0, 50), rng.uniform(0, 50)) for _ in range(m)]
    tasks = [Task(i, rng.uniform(0, 300), rng.uniform(0, 300),
                  rng.choice([0, 20_000_000, 90_000_000]) if releases else 0) for i in range(n)]
    return starts, tasks


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("releases", [False, True])
def test_ortools_finds_the_true_optimum_of_small_instances(seed, releases):
    # (a fixed amount of search, not of time: the same result on a loaded machine)
    starts, tasks = _instance(seed, releases)
    opt, routes = bound.brute_force(starts, tasks, 1.0)
    b = bound.solve(starts, tasks, 1.0, time_limit_s=120, solutions=500, exhaustive_upto=0)
    assert b.method.startswith("ortools")
    assert b.optimal_makespan_s == pytest.approx(opt, abs=1e-6), (b, opt, routes)
    assert b.lower_bound_s <= opt + 1e-9 and b.greedy_makespan_s >= opt - 1e-9
    # the routes it reports are an assignment of every task once, timed by the executor's rule
    assert sorted(t for r in b.routes for t in r) == [t.id for t in tasks]
    by = {t.id: t for t in tasks}
    assert bound.makespan_s(starts, [[by[t] for t in r] for r in b.routes], 1.0) == pytest.approx(opt)


def test_small_instances_are_solved_exactly_by_enumeration():
    starts, tasks = _instance(4, True)  # one that OR-Tools' search leaves 4 % above the optimum
    opt, _ = bound.brute_force(starts, tasks, 1.0)
    b = bound.solve(starts, tasks, 1.0)
    assert b.method == "exhaustive" and b.optimal_makespan_s == b.lower_bound_s == pytest.approx(opt)


def test_release_times_are_honoured_as_the_executor_does():
    # one robot, one task 10 m away, released at 100 s: it sets out at 100 s, done at 110 s
    starts, tasks = [(0.0, 0.0)], [Task(0, 10.0, 0.0, 100_000_000)]
    assert bound.route_finish_s(starts[0], tasks, 1.0) == pytest.approx(110.0)
    b = bound.solve(starts, tasks, 1.0, time_limit_s=0.2)
    assert b.optimal_makespan_s == pytest.approx(110.0) and b.lower_bound_s == pytest.approx(110.0)


def test_the_lower_bound_is_below_every_assignment():
    rng = random.Random(9)
    for _ in range(20):
        starts, tasks = _instance(rng.randrange(1000), rng.random() < 0.5)
        lb = bound.lower_bound(starts, tasks, 1.0)
        for _ in range(20):
            routes = [[] for _ in starts]
            for t in rng.sample(tasks, len(tasks)):
                routes[rng.randrange(len(starts))].append(t)
            assert lb <= bound.makespan_s(starts, routes, 1.0) + 1e-9


def test_mrta_bound_prints_the_optimum_and_refuses_a_run_without_tasks():
    res = CliRunner().invoke(app, ["bound", "scenarios/paper-static.toml", "--robots", "3", "--tasks", "6",
                                   "--time-limit", "0.5", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["tasks"] == 6 and out["robots"] == 3 and out["lower_bound_s"] <= out["optimal_makespan_s"]
    assert sorted(t for r in out["routes"] for t in r) == list(range(6))
    bad = CliRunner().invoke(app, ["bound", "scenarios/demo.toml"])
    assert bad.exit_code == 2 and "no tasks" in bad.output


def test_an_allocation_run_reports_its_route_gap_to_the_optimum(tmp_path):
    sc = load("scenarios/paper-static.toml").with_overrides(robots=6, tasks=10, strategy="aata")
    s = launch(sc, RunOptions(out=tmp_path, transport="inproc", bound_s=1.0))
    b = s["bound"]
    assert b["lower_bound_s"] <= b["optimal_makespan_s"] <= s["route_makespan_s"] <= s["makespan_s"]
    assert b["route_gap_pct"] == pytest.approx(100 * (s["route_makespan_s"] / b["optimal_makespan_s"] - 1), abs=1e-2)
    v = replay.verify(tmp_path / "run.mcap")  # the bound is beside the run, not replayed
    assert v.ok, (v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])
