"""--realtime: ticks paced to a clock, poses in and motion goals out (no wall-time assertions)."""

from __future__ import annotations

import json

import pytest
import zenoh

from node.launcher import free_port
from node.realtime import Pacer, RealExecutor
from node.scenario import parse
from node.tasks import Task
from node.transport.zenoh_bus import make_config


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.slept = []

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.slept.append(dt)
        self.t += dt


def test_pacer_waits_for_each_ticks_wall_time_and_reports_overruns():
    clock = FakeClock()
    p = Pacer(4000, clock=clock, sleep=clock.sleep)
    p.start()
    p(0)
    p(1)  # due 4 ms after the epoch: it sleeps 4 ms
    assert len(clock.slept) == 1 and abs(clock.slept[0] - 0.004) < 1e-9
    p(10)  # due at +40 ms
    assert abs(clock.t - 100.040) < 1e-9
    clock.t += 0.020  # the robot fell 20 ms behind: tick 11 was due at +44 ms
    p(11)
    s = p.stats()
    assert s["overruns"] == 1 and abs(s["max_lag_ms"] - 16.0) < 1e-6
    clock.t += 0.002  # back within one tick of tolerance: not an overrun
    p(16)
    assert p.stats()["overruns"] == 1 and p.stats()["ticks"] == 5


def test_real_executor_sends_goals_and_follows_poses():
    sent = []
    ex = RealExecutor(2, (0.0, 0.0), 1.0, arrive_m=1.0, send=sent.append)
    a, b, c = Task(0, 10.0, 0.0, 0), Task(1, 10.0, 10.0, 0), Task(2, 0.0, 10.0, 0)
    assert ex.completion_s(a, 0) == 10.0
    ex.assign(a, 0)
    ex.assign(b, 0)
    assert sent[-1]["goal"] == {"task": 0, "x_m": 10.0, "y_m": 0.0} and [q["task"] for q in sent[-1]["queue"]] == [0, 1]
    assert ex.completion_s(c, 0) == 10.0 + 10.0 + 10.0  # through its queue from the pose
    assert ex.drop(0, 1) is False  # already driving there
    ex.on_pose(5.0, 0.0, 2_000_000)
    assert ex.done == [] and len(sent) == 2  # not there yet: nothing new to say
    ex.on_pose(9.5, 0.2, 5_000_000)
    assert ex.done == [(0, 0, 5_000_000)] and sent[-1]["goal"]["task"] == 1
    assert ex.drop(1, 5_000_001) is False
    ex.assign(c, 6_000_000)
    assert ex.drop(2, 6_000_001) is True and [q["task"] for q in sent[-1]["queue"]] == [1]
    ex.on_pose(10.0, 10.0, 9_000_000)
    assert ex.idle and sent[-1]["goal"] is None and [t for t, _s, _f in ex.done] == [0, 1]


SCENARIO = """
[scenario]
name = "robocars"
seed = 5
[robots]
layout = "explicit"
positions_m = [[0.0, 0.0], [20.0, 0.0], [40.0, 0.0]]
[chaos]
slot_us = 4500
period_ms = 500
max_slots = 60
[tasks]
pattern = "explicit"
positions_m = [[30.0, 5.0], [60.0, 0.0], [0.0, 40.0], [15.0, 15.0]]
[allocation]
strategy = "dbta"
[membership]
# no watch rounds: a watching robocar stays on the bus for max_rounds x period (300 s here)
watch_every_rounds = 0
"""


@pytest.mark.parametrize("mobility", ["fixed", "follow"])
def test_robocars_receive_goals_and_report_arrivals(tmp_path, mobility):
    # follow: the radios go where the cars report they are (no farther per round than the
    # speed bound: these cars "arrive" at once)
    from .hosts import mrta_argv, start, summary_from_log, wait_all

    text = SCENARIO.replace("[chaos]", f"[radio]\nmobility = \"{mobility}\"\n[chaos]")
    path = tmp_path / "robocars.toml"
    path.write_text(text)
    sc = parse(text, str(path))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "robocars"
    mcap = tmp_path / "run.mcap"
    goals: list[dict] = []
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    try:
        # a stand-in for the cars' drivers, listening before any robot exists: on every goal it
        # "arrives" at once by publishing the goal as the car's pose
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            def on_cmd(sample):
                msg = json.loads(sample.payload.to_bytes())
                goals.append(msg)
                if msg["goal"] is not None:
                    g = msg["goal"]
                    s.put(f"mrta/{run_id}/pose/{msg['node']}", json.dumps({"x_m": g["x_m"], "y_m": g["y_m"]}))

            sub = s.declare_subscriber(f"mrta/{run_id}/cmd/*", on_cmd)
            procs = [start(mrta_argv(["mrta", "record", str(path), "--connect", endpoint, "--run", run_id,
                                      "--out", str(mcap)]), log=tmp_path / "recorder.log")]
            procs += [start(mrta_argv(["mrta", "node", "--id", str(k), str(path), "--connect", endpoint,
                                       "--run", run_id, "--realtime"]), log=tmp_path / f"robot-{k}.log")
                      for k in range(sc.n)]
            codes = wait_all(procs)
            sub.undeclare()
    finally:
        router.terminate()
        wait_all([router], 30)
    assert codes == [0] * (sc.n + 1), (tmp_path / "robot-0.log").read_text()[-500:]
    z = summary_from_log(mcap)
    assert z["tasks_allocated"] == 4 and z["conflicts"] == 0 and z["unallocated"] == 0
    reached = sorted(t for q in z["queues"].values() for t in q)
    assert reached == [0, 1, 2, 3]  # every task driven to (the queues hold only reached tasks)
    for k, q in z["queues"].items():
        mine = [m for m in goals if str(m["node"]) == k and m["goal"] is not None]
        assert [m["goal"]["task"] for m in mine] == q  # the goals went out in queue order
    rt = z["realtime"]
    assert set(rt) == {"0", "1", "2"} and all(r["ticks"] > 0 for r in rt.values())
    if mobility == "follow":
        step = sc.allocation.speed_mps * sc.chaos.period_us / 1e6
        for k, track in z["tracks"].items():
            assert track[0][1:] == list(sc.positions()[int(k)])
            for (r0, x0, y0), (r1, x1, y1) in zip(track, track[1:]):
                assert ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 <= step * (r1 - r0) + 1e-6
        assert any(len(t) > 1 for t in z["tracks"].values())  # they did move
    # replay checks every reception; it cannot re-execute robots whose allocation followed the
    # poses their cars reported (not in the log), and says so instead of failing
    from analysis import replay

    v = replay.verify(mcap, summary_path=None)
    assert v.receptions > 0 and v.ok, (v.mismatches[:3], [str(d) for d in v.divergences[:3]])
    assert any("realtime allocation run" in w for w in v.incomplete), v.incomplete
