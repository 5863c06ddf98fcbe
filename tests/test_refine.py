"""Route refinement (node.refine) and RDBTA, the strategy built on it (node.allocapp.RdbtaApp)."""

from __future__ import annotations

import json
import random
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis import bound, replay
from node import refine
from node.launcher import RunOptions, launch
from node.scenario import load
from node.tasks import Task


def _random(seed: int, m: int, n: int):
    rng = random.Random(seed)
    starts = [(rng.uniform(0, 50), rng.uniform(0, 50)) for _ in range(m)]
    tasks = [Task(i, rng.uniform(0, 300), rng.uniform(0, 300), 0) for i in range(n)]
    return starts, tasks


def _inst(starts, tasks, free=None):
    return refine.Instance(free or [0] * len(starts), starts, {t.id: (t.x_m, t.y_m) for t in tasks}, 1.0)


def _key(inst: refine.Instance, routes) -> tuple[int, int]:
    costs = [inst.cost(k, [inst.index[t] for t in r]) for k, r in enumerate(routes)]
    return (max(costs, default=0), sum(costs))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), m=st.integers(0, 6), n=st.integers(0, 25), iterations=st.integers(0, 20),
       data=st.data())
def test_refinement_keeps_every_task_once_and_never_makes_the_routes_worse(seed, m, n, iterations, data):
    n = n if m else 0  # (no robot: nothing to route)
    starts, tasks = _random(seed, m, n)
    free = data.draw(st.lists(st.integers(0, 10**8), min_size=m, max_size=m))
    owner = data.draw(st.lists(st.integers(0, max(0, m - 1)), min_size=n, max_size=n))
    routes = [[t.id for t in tasks if owner[t.id] == k] for k in range(m)]
    inst = _inst(starts, tasks, free)
    out = refine.refine(inst, routes, iterations=iterations, seed=seed)
    assert len(out) == m
    assert sorted(t for r in out for t in r) == list(range(n))
    assert _key(inst, out) <= _key(inst, routes)


def test_refinement_finds_the_true_optimum_of_small_instances():
    # 40 instances of 2-3 robots and 4-6 tasks, against enumeration (measured: all 40)
    for seed in range(40):
        rng = random.Random(seed)
        starts, tasks = _random(seed, rng.choice([2, 3]), rng.choice([4, 5, 6]))
        opt, _ = bound.brute_force(starts, tasks, 1.0)
        greedy = bound.greedy(starts, tasks, 1.0)
        out = refine.refine(_inst(starts, tasks), [[t.id for t in r] for r in greedy], iterations=100)
        by = {t.id: t for t in tasks}
        assert bound.makespan_s(starts, [[by[t] for t in r] for r in out], 1.0) == pytest.approx(opt, abs=1e-5), seed


def test_refinement_is_the_same_in_another_process():
    # what every robot relies on: a fresh interpreter (another hash seed) computes the same routes
    starts, tasks = _random(7, 5, 30)
    routes = [[t.id for t in tasks if t.id % 5 == k] for k in range(5)]
    here = refine.refine(_inst(starts, tasks), routes, iterations=15, seed=11)
    code = ("import json, sys; from node import refine; a = json.loads(sys.stdin.read()); "
            "inst = refine.Instance([0] * len(a['s']), [tuple(p) for p in a['s']], "
            "{int(k): tuple(v) for k, v in a['t'].items()}, 1.0); "
            "print(json.dumps(refine.refine(inst, a['r'], iterations=15, seed=11)))")
    arg = json.dumps({"s": starts, "t": {t.id: (t.x_m, t.y_m) for t in tasks}, "r": routes})
    there = subprocess.run([sys.executable, "-c", code], input=arg, capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": "123", "PATH": ""}, cwd=Path(__file__).resolve().parent.parent)
    assert json.loads(there.stdout) == here


# --- RDBTA ----------------------------------------------------------------------------------------

@settings(max_examples=8, deadline=None, derandomize=True)
@given(robots=st.integers(2, 9), tasks=st.integers(1, 30), seed=st.integers(0, 10_000),
       pattern=st.sampled_from(["static", "continuous", "spiking"]), bids=st.sampled_from(["rdbta", "rdbta1", "rdbta3"]))
def test_rdbta_allocates_every_task_exactly_once_on_a_perfect_channel(robots, tasks, seed, pattern, bids):
    sc = load(f"scenarios/paper-{pattern}.toml").with_overrides(robots=robots, tasks=tasks, seed=seed, strategy=bids)
    sc = replace(sc, membership=replace(sc.membership, watch_every_rounds=0),
                 allocation=replace(sc.allocation, refine_iterations=10))
    s = launch(sc, RunOptions(transport="inproc", record=False))
    assert s["tasks_completed"] == s["tasks_total"] == tasks
    assert s["conflicts"] == 0 and s["duplicated_tasks"] == 0 and s["unallocated"] == 0 and s["tasks_lost"] == 0
    assert sorted(t for q in s["queues"].values() for t in q) == list(range(tasks))


def test_rdbta_does_its_wins_when_the_allocation_ends_before_a_refinement():
    # tasks arrive until the last round (4 every 2 s for 20 rounds): no round comes back empty,
    # so nobody refines. The robots waited for a refinement, and none of the 74 allocated tasks
    # was done; now each robot does its own wins at the end, in the best order it finds alone
    sc = load("scenarios/paper-continuous.toml").with_overrides(strategy="rdbta", tasks=80, robots=9, seed=3)
    sc = replace(sc, allocation=replace(sc.allocation, max_rounds=20, refine_iterations=10),
                 chaos=replace(sc.chaos, rounds=20))
    s = launch(sc, RunOptions(transport="inproc", record=False))
    ref = launch(replace(sc, allocation=replace(sc.allocation, strategy="dbta")),
                 RunOptions(transport="inproc", record=False))
    assert s["tasks_allocated"] == ref["tasks_allocated"] > 60  # DBTA's allocation: most, not all, arrived in time
    assert s["tasks_completed"] == s["tasks_allocated"]
    assert s["conflicts"] == 0 and s["duplicated_tasks"] == 0
    assert sorted(t for q in s["queues"].values() for t in q) == sorted(t for q in ref["queues"].values() for t in q)


def test_rdbta_refines_dbta_routes_toward_the_optimum_and_replays(tmp_path):
    sc = load("scenarios/paper-static.toml").with_overrides(robots=9, tasks=40, seed=3)
    r = launch(sc.with_overrides(strategy="rdbta"), RunOptions(out=tmp_path / "r", transport="inproc"))
    d = launch(sc.with_overrides(strategy="dbta"), RunOptions(out=tmp_path / "d", transport="inproc"))
    assert r["strategy"] == "rdbta2" and r["refine_iterations"] == 100
    # the same Chaos rounds and radio (the refinement costs computation, not air time)
    assert r["radio_on_s"] == d["radio_on_s"] and r["rounds"] == d["rounds"]
    b = bound.of_scenario(sc, time_limit_s=2.0)
    assert r["route_makespan_s"] < d["route_makespan_s"]
    assert r["route_makespan_s"] <= 1.05 * b.optimal_makespan_s, (r["route_makespan_s"], b.optimal_makespan_s)
    # every robot refined once, after the last allocating round, and moved tasks: that round allocates
    from analysis import log

    results = list(log.json_messages(tmp_path / "r" / "run.mcap", "result"))
    refs = [x["refined"] for res in results for x in res["rounds"] if x.get("refined")]
    assert len(refs) == 9 and len({json.dumps(x, sort_keys=True) for x in refs}) == 1
    assert refs[0]["moved"] > 0 and refs[0]["longest_after_s"] < refs[0]["longest_before_s"]
    v = replay.verify(tmp_path / "r" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(x) for x in v.divergences[:3]])


@pytest.mark.parametrize("scenario,tasks", [("line-faults.toml", None), ("paper-static-partition.toml", 60)])
def test_rdbta_after_a_heal_or_a_restart_keeps_every_task(tmp_path, scenario, tasks):
    # a robot back in the view (a healed partition, a restarted robot) does not know the others'
    # plans: nobody refines across robots any more, each orders its own tasks; none is lost
    from analysis import log

    sc = load(f"scenarios/{scenario}").with_overrides(strategy="rdbta", tasks=tasks)
    s = launch(sc, RunOptions(transport="inproc", out=tmp_path, baseline=False))
    assert s["tasks_completed"] == s["tasks_total"] and s["tasks_lost"] == 0, s["lost"]
    assert s["duplicated_tasks"] == s["conflicts"]
    results = list(log.json_messages(tmp_path / "run.mcap", "result"))
    assert len(results) == sc.n
    for res in results:  # each robot's last refinement was its own tasks alone
        assert res["refinements"] and res["refinements"][-1]["robots"] == 0, (res["node"], res["refinements"])
