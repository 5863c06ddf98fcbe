"""Real multi-process runs: an embedded Zenoh router, a recorder and one OS process per robot."""

from __future__ import annotations

import threading

import pytest
import zenoh

from analysis import log
from node.launcher import RunOptions, free_port, launch
from node.scenario import load
from node.transport.zenoh_bus import make_config

pytestmark = pytest.mark.zenoh


def _tokens(session, key: str, count: int, timeout_s: float = 120) -> set[str]:
    """The liveliness tokens under ``key`` (those there already, and new ones) once ``count`` of
    them have been seen, or ``timeout_s`` passed."""
    seen: set[str] = set()
    enough = threading.Event()

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            seen.add(str(sample.key_expr))
            if len(seen) >= count:
                enough.set()

    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    try:
        enough.wait(timeout_s)
    finally:
        sub.undeclare()
    return seen


def _comparable(summary: dict) -> list[dict]:
    return summary["per_round"]


def test_eight_processes_match_inproc_exactly(tmp_path, scenario_file):
    sc = load(scenario_file("line.toml", rounds=1))
    assert sc.n >= 8
    z = launch(sc, RunOptions(out=tmp_path / "zenoh", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "inproc", transport="inproc"))
    assert z["dead"] == [] and z["exit_codes"] == {str(k): 0 for k in range(sc.n)}
    assert z["recorder_exit_code"] == 0
    r0 = z["per_round"][0]
    assert r0["nodes_complete"] == sc.n and r0["agree"]
    assert _comparable(z) == _comparable(i)
    # the same receptions, tick by tick and node by node, in both recordings
    rz, ri = log.receptions(tmp_path / "zenoh" / "run.mcap"), log.receptions(tmp_path / "inproc" / "run.mcap")
    assert set(rz) == set(range(sc.n))
    assert rz == ri
    assert sum(1 for entries in rz.values() for _, kind, _ in entries if kind == 1) > 0
    # results recorded by the recorder equal what the launcher summarised
    recorded = {r["node"]: r for r in log.json_messages(tmp_path / "zenoh" / "run.mcap", "result")}
    assert sorted(recorded) == list(range(sc.n))
    meta = log.metadata(tmp_path / "zenoh" / "run.mcap")["run"]
    assert meta["seed"] == str(sc.seed) and meta["robots"] == str(sc.n) and "[chaos]" in meta["scenario_toml"]


def test_demo_25_processes_complete_and_agree(tmp_path):
    sc = load("scenarios/demo.toml").with_overrides(seed=5)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == []
    assert all(r["nodes_complete"] == 25 and r["agree"] for r in z["per_round"])
    assert _comparable(z) == _comparable(i)
    assert (tmp_path / "z" / "summary.json").exists() and (tmp_path / "z" / "run.mcap").stat().st_size > 0


def test_killed_robot_neither_hangs_nor_crashes_the_others(tmp_path, scenario_file):
    sc = load(scenario_file("line.toml", rounds=3))
    victim = 3
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", kill={victim: 1}))
    assert z["dead"] == [victim]
    assert z["exit_codes"][str(victim)] != 0
    survivors = [k for k in range(sc.n) if k != victim]
    assert z["survivors"] == survivors
    assert all(z["exit_codes"][str(k)] == 0 for k in survivors)
    # round 0 ran before the kill: everyone completed it
    assert z["per_round"][0]["nodes_complete"] == sc.n - 1 and z["per_round"][0]["agree"]
    # on a line the dead robot cuts the network: nobody can complete rounds 1 and 2, but every
    # survivor still reports them (radio-on time and all)
    for r in z["per_round"][1:]:
        assert r["nodes_complete"] == 0
        assert sorted(map(int, r["radio_on_s"])) == survivors
    recorded = {r["node"] for r in log.json_messages(tmp_path / "z" / "run.mcap", "result")}
    assert recorded == set(survivors)
    lost = [e for e in log.json_messages(tmp_path / "z" / "run.mcap", "event") if e["kind"] == "neighbour_lost"]
    assert {e["neighbour"] for e in lost} == {victim}
    assert {e["node"] for e in lost} >= {victim - 1, victim + 1}


def test_malformed_air_records_are_counted_and_dropped(tmp_path, scenario_file):
    from .hosts import mrta_argv, start, summary_from_log, wait_all

    path = scenario_file("line.toml", rounds=2)
    sc = load(path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "malformed-test"
    target = 2
    mcap = tmp_path / "run.mcap"
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    robots = [start(mrta_argv(["mrta", "node", "--id", str(k), str(path), "--connect", endpoint, "--run", run_id]),
                    log=tmp_path / f"robot-{k}.log") for k in range(sc.n)]
    procs = list(robots)
    try:
        # a rogue client: once every robot is up (and so subscribed), garbage on robot 2's air
        # key; only then the recorder, without which no robot starts: the junk arrives first
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as rogue:
            up = _tokens(rogue, f"mrta/{run_id}/alive/robot/*", sc.n)
            assert len(up) == sc.n, f"only {len(up)} robots came up"
            for junk in (b"garbage", b"\x93\x01\x02\x03", b"\xc1", b""):
                rogue.put(f"mrta/{run_id}/air/{target}", junk, congestion_control=zenoh.CongestionControl.BLOCK)
        procs.append(start(mrta_argv(["mrta", "record", str(path), "--connect", endpoint, "--run", run_id,
                                      "--out", str(mcap)]), log=tmp_path / "recorder.log"))
        codes = wait_all(procs)
    finally:
        router.terminate()
        wait_all([router], 30)
    assert codes == [0] * (sc.n + 1)
    z = summary_from_log(mcap)
    assert z["malformed"] > 0
    assert all(r["nodes_complete"] == sc.n and r["agree"] for r in z["per_round"])
    events = [e for e in log.json_messages(mcap, "event") if e["kind"] == "malformed"]
    assert events and {e["sender"] for e in events} == {target}
    assert {e["node"] for e in events} <= {target - 1, target + 1, target - 2, target + 2}


@pytest.mark.parametrize("strategy", ["dbta", "aata", "pdbta", "rdbta"])
def test_allocation_over_processes_equals_inproc(tmp_path, strategy):
    sc = load("scenarios/paper-continuous.toml").with_overrides(strategy=strategy, tasks=14, robots=9, seed=4)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and z["exit_codes"] == {str(k): 0 for k in range(sc.n)}
    assert z["queues"] == i["queues"]
    assert z["tasks_allocated"] == 14 and z["conflicts"] == 0 and z["unallocated"] == 0
    for key in ("makespan_s", "convergence_s", "radio_on_s", "energy_mj", "per_round"):
        assert z[key] == i[key], key
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")


# --- membership and faults over real processes ---------------------------------------------

def _same_run(z: dict, i: dict, tmp_path) -> None:
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")
    for key in ("per_round", "faults", "queues", "makespan_s", "convergence_s", "radio_on_s", "watch_radio_on_s",
                "tasks_completed", "tasks_lost", "tasks_reallocated", "duplicated_tasks", "killed"):
        assert z.get(key) == i.get(key), key


def test_scripted_kills_over_25_processes_equal_inproc(tmp_path):
    # the five kills at round 2 (the survivors fall into two halves of 10)
    sc = load("scenarios/paper-static-kill5.toml")
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0}  # scripted deaths: processes end well
    assert z["tasks_completed"] == 140 and z["tasks_lost"] == 0
    assert all(f["rounds_to_recover"] <= 3 for f in z["faults"])
    _same_run(z, i, tmp_path)


def test_kill_restart_partition_heal_on_the_line_over_processes_equal_inproc(tmp_path):
    sc = load("scenarios/line-faults.toml")
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and z["tasks_lost"] == 0
    _same_run(z, i, tmp_path)
    from analysis import replay

    v = replay.verify(tmp_path / "z" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])


def test_a_robot_dead_before_the_start_barrier_does_not_hold_the_others(tmp_path):
    sc = load("scenarios/demo.toml")
    victim = 24
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", kill={victim: -1}))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc", kill={victim: -1}))
    assert z["dead"] == [victim] and z["exit_codes"][str(victim)] != 0
    assert all(c == 0 for k, c in z["exit_codes"].items() if k != str(victim))
    # (waiting for it at the start barrier would have ended every robot with the start
    # timeout's exit code 3, not 0)
    assert z["per_round"][-1]["nodes_complete"] == sc.n - 1 and z["per_round"][-1]["agree"]
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")
    assert z["per_round"] == i["per_round"]


@pytest.mark.parametrize("unseen,secure,killed", [("", False, 2), ("4", False, 2), ("", True, 2), ("", False, -1)])
def test_a_killed_robot_process_started_again_rejoins(tmp_path, scenario_file, monkeypatch, unseen, secure, killed):
    # unseen "4": the rejoining process takes neighbour 4 as not alive (as the liveliness
    # history once did on a loaded machine); 4's grant, arriving anyway, must take it back all
    # the same. secure: through the access control of --secure (which once kept the grants out).
    # killed -1: before the start (its first process published nothing: replay once re-executed
    # the new one from tick 0)
    monkeypatch.setenv("MRTA_TEST_REJOIN_UNSEEN", unseen)
    # robots paced to the wall clock (as robocars are), so that the fleet is still running when
    # the new process is up: `mrta node --rejoin`, started by the launcher at round 3. Its
    # start-up took about 1 s here; the fleet runs 18 s more, a margin for a loaded machine.
    path = scenario_file("line.toml", rounds=40, period_ms=500, max_slots=100)
    sc = load(path)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", kill={3: killed}, restart={3: 3}, realtime=True,
                              secure=secure))
    rejoined_log = (tmp_path / "z" / "logs" / "robot-3-rejoined.log").read_text(errors="replace")
    assert z["restarted"] == {"3": {"killed_exit_code": -9}}, rejoined_log
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0}, (z["exit_codes"], rejoined_log)
    rows = z["per_round"]
    back = [r["round"] for r in rows if r["nodes_complete"] == sc.n and [v["members"] for v in r["views"]] == [list(range(sc.n))]]
    # after the rejoin every robot completes with the full view again
    assert back and back[0] > 3, ([(r["round"], r["nodes_complete"], [v["members"] for v in r["views"]]) for r in rows],
                                  rejoined_log)
    assert rows[-1]["round"] in back
    events = log.json_messages(tmp_path / "z" / "run.mcap", "event")
    assert {e["node"] for e in events if e["kind"] == "neighbour_back" and e["neighbour"] == 3} >= {2, 4}
    from analysis import replay

    v = replay.verify(tmp_path / "z" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])


def test_a_rejoining_robot_asks_the_router_who_is_alive():
    # a run's recorder and 24 robots (all but 3; on the line, robot 3 hears 1, 2, 4 and 5),
    # each token from a client session of its own as in a run, there before the new process
    # asks: it must know them all, every time (taking the liveliness subscriber's history up to
    # the recorder's token, the code before, missed some in 8 of 100 tries here), wait for its
    # neighbours' grants, and say so when none comes; with no recorder there is no run to rejoin
    from .hosts import run_mrta

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robots = [k for k in range(25) if k != 3]

    def rejoin(run_id: str):
        return run_mrta("node", "--id", "3", "scenarios/line.toml", "--connect", endpoint, "--run", run_id,
                        "--rejoin", "--start-timeout", "1")

    with zenoh.open(make_config("router", listen=[endpoint])):
        clients = [zenoh.open(make_config("client", connect=[endpoint])) for _ in range(1 + len(robots))]
        tokens = [c.liveliness().declare_token(f"mrta/r/alive/{who}")
                  for c, who in zip(clients, ["recorder"] + [f"robot/{k}" for k in robots])]
        for _ in range(4):
            p = rejoin("r")
            assert p.returncode == 3, p.stderr[-800:]
            assert f"robots alive: {robots}; neighbours to take it back: [1, 2, 4, 5]" in p.stderr, p.stderr[-800:]
            for j in (1, 2, 4, 5):
                assert f"neighbour {j} did not take it back within 1 s" in p.stderr, p.stderr[-800:]
            assert f"no neighbour of robot 3 took it back (alive: {robots}): nothing to rejoin" in p.stderr, \
                p.stderr[-800:]
        tokens.append(clients[1].liveliness().declare_token("mrta/q/alive/robot/2"))
        p = rejoin("q")
        assert p.returncode == 3 and "no recorder on the bus within 1 s: nothing to rejoin" in p.stderr, p.stderr[-800:]
        for t in tokens:
            t.undeclare()
        for c in clients:
            c.close()


def test_moving_radios_over_processes_equal_inproc(tmp_path):
    # radio positions follow the robots (subscriptions follow whom each robot watches, plans go
    # to everyone); a robot dies at round 20 where it stands
    sc = load("scenarios/mobile-small.toml")
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0} and z["malformed"] == 0
    assert z["mobility"] == "follow" and z["rounds_partitioned"] > 0  # the fleet spread and split
    _same_run(z, i, tmp_path)
    assert z["tracks"] == i["tracks"]
    from analysis import replay

    v = replay.verify(tmp_path / "z" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])


def test_a_hostile_client_on_the_bus_crashes_nothing_and_changes_nothing(tmp_path, scenario_file):
    # once every robot and the recorder are up (their subscriptions are in place), a client
    # throws malformed events, results and air records at the run (the ones that crashed the
    # launcher or silenced robots before); the run must equal the clean in-process run
    import json

    import msgpack

    path = scenario_file("line.toml", rounds=10)
    sc = load(path)
    # the hostile session listens before the run exists and the run's router connects to it:
    # a client connecting to the router instead retries every 1, 2, 4 s while the router is
    # not up yet, and a run of 10 rounds can be over before its next try (seen in CI)
    hostile_at = f"tcp/127.0.0.1:{free_port()}"
    router_file = tmp_path / "router.json5"
    router_file.write_text(json.dumps({"mode": "router", "scouting": {"multicast": {"enabled": False}},
                                       "connect": {"endpoints": [hostile_at]}}))
    run_id = "hostile"
    prefix = f"mrta/{run_id}"
    bad_events = [b"\xff\x00 not json", json.dumps({"node": 0, "kind": "off", "round": "x"}).encode(),
                  json.dumps({"node": [0], "kind": "round_start", "round": 0}).encode(),
                  json.dumps({"node": 0, "kind": "round_start", "round": [0]}).encode(),
                  json.dumps({"node": 0, "kind": "off", "round": 1, "allocated": "many"}).encode(),
                  json.dumps({"node": 5, "kind": "off", "round": 1}).encode()]  # under robot 0's key
    bad_results = [b"\x00garbage", json.dumps({"node": 3}).encode(),
                   json.dumps({"node": 5, "rounds": []}).encode(),  # another robot's, under robot 3's key
                   json.dumps({"node": 3, "rounds": [{"round": "x"}]}).encode()]

    def record(node, tick, horizon, action=1, frame=None):
        return msgpack.packb([1, node, tick, horizon, action, frame, 500.0, 500.0, 0.0], use_bin_type=True)

    bad_air = [record(2, 0, 10 ** 9), record(2, 0, 2 ** 63), record(99, 5, 6, 2, b"forged")]
    sent = threading.Event()

    def hostile():
        want = {f"{prefix}/alive/robot/{k}" for k in range(sc.n)} | {f"{prefix}/alive/recorder"}
        seen: set[str] = set()
        with zenoh.open(make_config("peer", listen=[hostile_at])) as s:
            up = threading.Event()

            def on_token(sample):
                seen.add(str(sample.key_expr))
                if want <= seen:
                    up.set()

            tok = s.liveliness().declare_subscriber(f"{prefix}/alive/**", on_token, history=True)
            opened.set()
            assert up.wait(120), sorted(want - seen)
            for data in bad_events:
                s.put(f"{prefix}/event/0", data)
            for data in bad_results:
                s.put(f"{prefix}/result/3", data)
            s.put(f"{prefix}/event/99", json.dumps({"node": 0, "kind": "off", "round": 1}).encode())  # no such robot
            s.put(f"{prefix}/air/2", bad_air[0])
            s.put(f"{prefix}/air/2", bad_air[1])
            s.put(f"{prefix}/air/99", bad_air[2])
            tok.undeclare()
        sent.set()

    opened = threading.Event()
    t = threading.Thread(target=hostile, daemon=True)
    t.start()
    assert opened.wait(60)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", run_id=run_id, router_config=router_file))
    t.join(60)
    assert sent.is_set()
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0} and z["recorder_exit_code"] == 0
    assert z["bus_rejects"]["event"] == {"0": len(bad_events), "99": 1}
    assert z["bus_rejects"]["result"] == {"3": len(bad_results)}
    assert z["malformed"] >= 1  # robot 2's neighbours dropped the records promising past the run's end
    assert z["per_round"] == i["per_round"]
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")
    from analysis import replay

    v = replay.verify(tmp_path / "z" / "run.mcap")
    assert v.receptions and v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])
    assert v.malformed >= len(bad_events) + len(bad_results)  # recorded, and dropped by the verifier too


@pytest.mark.parametrize("realtime", [True, False])
def test_robots_and_recorder_stop_when_their_launcher_dies(tmp_path, scenario_file, realtime):
    # the launcher (and the router it embeds) is SIGKILLed during the run: the robots and the
    # recorder notice its liveliness token go and stop (exit code 6) instead of lingering until
    # their start or stall timeouts (120 s); the recorder closes a complete log. Robots in
    # lockstep (not realtime) had lost every neighbour at once, run their remaining rounds
    # alone in a moment and ended "finished" with exit code 0.
    import os
    import select
    import signal
    import subprocess
    import sys

    from analysis.log import Log
    from node.transport.zenoh_bus import LAUNCHER_GONE

    path = scenario_file("line.toml", rounds=400, period_ms=500, max_slots=100)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "run"
    code = (f"from node.launcher import RunOptions, launch; from node.scenario import load; "
            f"launch(load({str(path)!r}), RunOptions(out={str(out)!r}, transport='zenoh', run_id='orphans', "
            f"listen={endpoint!r}, realtime={realtime}))")
    launcher = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        started = threading.Event()
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            sub = s.declare_subscriber("mrta/orphans/event/*", lambda sample: started.set())
            assert started.wait(120), "the run never started"
            sub.undeclare()
        def kids(pid: int) -> list[int]:
            return [int(p) for p in subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)],
                                                   capture_output=True, text=True).stdout.split()]

        # the recorder, the fork server and its 8 robots (MRTA_FORKSERVER=0: the robots directly)
        children = kids(launcher.pid)
        children += [k for c in children for k in kids(c)]
        assert len(children) == (9 if os.environ.get("MRTA_FORKSERVER") == "0" else 10)
        fds = [os.pidfd_open(pid) for pid in children]
        launcher.send_signal(signal.SIGKILL)
        launcher.wait()
        poller = select.poll()
        for fd in fds:
            poller.register(fd, select.POLLIN)
        ended: set[int] = set()
        while len(ended) < len(fds):
            ready = poller.poll(60_000)  # (their own timeouts would take 120 s)
            assert ready, f"{len(fds) - len(ended)} processes still running"
            for fd, _ev in ready:
                ended.add(fd)
                poller.unregister(fd)
        for fd in fds:
            os.close(fd)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    logs = sorted((out / "logs").glob("*.log"))
    assert len(logs) == 9
    for f in logs:
        text = f.read_text(errors="replace")
        assert LAUNCHER_GONE in text, f.name
        assert "exit code 0" not in text and "complete at slot" not in text.split(LAUNCHER_GONE)[-1], f.name
    log_ = Log.read(out / "run.mcap")
    assert not log_.truncated and any(m.topic == "air" for m in log_.messages)


def test_robots_in_lockstep_stop_when_a_deployments_router_goes(tmp_path, scenario_file):
    # `mrta router`, `mrta node` per robot and `mrta record`, no launcher; the router is stopped
    # mid-run and started again. Every token of the run had vanished at once, and each robot in
    # lockstep took that for the deaths of all its neighbours: it ran its remaining rounds alone,
    # "complete", and ended with exit code 0; the recorder's robots were all gone, so it closed a
    # log without a result and exit code 0. Now the robots stop (exit code 6, the reason in
    # their logs), and the recorder waits for the router, then for robots that come back, and
    # ends with exit code 6: what was sent meanwhile is missing from its log.
    import signal

    from node.transport.zenoh_bus import ROUTER_GONE

    from .hosts import mrta_argv, start, wait_all

    path = scenario_file("line.toml", rounds=400, period_ms=500, max_slots=100)
    sc = load(path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "router-goes"

    def router(name: str):
        return start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / name)

    first = router("router-1.log")
    procs = [start(mrta_argv(["mrta", "node", "--id", str(k), str(path), "--connect", endpoint, "--run", run_id]),
                   log=tmp_path / f"robot-{k}.log") for k in range(sc.n)]
    procs.append(start(mrta_argv(["mrta", "record", str(path), "--connect", endpoint, "--run", run_id,
                                  "--out", str(tmp_path / "run.mcap")]), log=tmp_path / "recorder.log"))
    second = None
    try:
        started = threading.Event()
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            sub = s.declare_subscriber(f"mrta/{run_id}/event/*", lambda sample: started.set())
            assert started.wait(120), "the run never started"
            sub.undeclare()
        first.send_signal(signal.SIGTERM)
        assert wait_all([first], 30) == [0]
        second = router("router-2.log")
        codes = wait_all(procs, 120)
    finally:
        for p in procs + [first] + ([second] if second else []):
            if p.poll() is None:
                p.kill()
        wait_all(procs + [first] + ([second] if second else []), 30)
    assert codes == [6] * (sc.n + 1)
    for k in range(sc.n):
        text = (tmp_path / f"robot-{k}.log").read_text(errors="replace")
        assert ROUTER_GONE in text and "exit code 6" in text, k
    assert "went away during the run" in (tmp_path / "recorder.log").read_text(errors="replace")


@pytest.mark.parametrize("case", ["same id twice", "another scenario"])
def test_robots_refuse_a_run_with_two_processes_as_one_robot_or_two_scenarios(tmp_path, scenario_file, case):
    # a deployment given robot 2's --id twice, or robot 3 another scenario: both ran, without a
    # word (only replay --verify found the forged-looking records of the two robots 2; the other
    # scenario's robot stalled the others until their timeouts). Each robot now claims its id
    # with its process and the scenario's digest (node.transport.zenoh_bus._claim_problem), and
    # a run whose claims disagree is refused at the start barrier, in one line, exit code 2.
    from .hosts import mrta_argv, start, wait_all

    other = tmp_path / "other.toml"
    other.write_text(scenario_file("line.toml", rounds=3).read_text())
    path = scenario_file("line.toml", rounds=2)  # (the same file name: written after the other's copy)
    sc = load(path)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_id = "claims"
    ids = list(range(sc.n)) + ([2] if case == "same id twice" else [])
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    procs = [start(mrta_argv(["mrta", "node", "--id", str(k), str(other if case == "another scenario" and k == 3
                                                                  else path), "--connect", endpoint, "--run", run_id]),
                   log=tmp_path / f"robot-{i}.log") for i, k in enumerate(ids)]
    try:
        # the recorder, without which no robot starts, only once every claim is out
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            seen = _tokens(s, f"mrta/{run_id}/claim/**", len(ids))
            assert len(seen) == len(ids), f"{len(seen)} claims of {len(ids)}"
        recorder = start(mrta_argv(["mrta", "record", str(path), "--connect", endpoint, "--run", run_id,
                                    "--out", str(tmp_path / "run.mcap")]), log=tmp_path / "recorder.log")
        codes = wait_all(procs, 120)
        wait_all([recorder], 60)
    finally:
        for p in procs + [router]:
            if p.poll() is None:
                p.kill()
        router.terminate()
        wait_all([router], 30)
    # a robot watches the claims of its own id and of its neighbours: those that watch robot 2
    # (3) refuse, the others start without them (refused robots are dead from the start to them)
    odd = 2 if case == "same id twice" else 3
    watchers = {k for k in range(sc.n) if odd in {k, *sc.interferers_of(k)}}
    assert 0 < len(watchers) < sc.n
    for i, k in enumerate(ids):
        text = (tmp_path / f"robot-{i}.log").read_text(errors="replace")
        if k not in watchers:
            assert codes[i] == 0 and "claim robot" not in text and "another scenario" not in text, text
        elif case == "same id twice":
            assert codes[i] == 2 and "two processes claim robot 2" in text, text
        else:
            assert codes[i] == 2 and ("runs another scenario than this one" if k == 3 else
                                      "robot 3 runs another scenario") in text, text


def _marked(marker: str) -> list[int]:
    """Processes whose environment holds MRTA_TEST_MARK=marker."""
    import os

    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if f"MRTA_TEST_MARK={marker}".encode() in f.read().split(b"\0"):
                    found.append(int(pid))
        except OSError:
            pass
    return found


@pytest.mark.parametrize("when", ["starting", "running"])
def test_sigterm_to_mrta_run_stops_every_process_and_closes_the_log(tmp_path, scenario_file, when):
    # SIGTERM (kill, systemd, docker stop) used to end the launcher at once: no word, and the
    # recorder and the robots forked during start-up ran on until their own timeouts (60-120 s).
    # Now it ends the run as Ctrl-C does: everything stops, the recorder closes its log.
    import signal
    import subprocess
    import sys

    from .hosts import ENV, REPO

    path = scenario_file("line.toml", rounds=400, period_ms=500, max_slots=100)
    out = tmp_path / "run"
    marker = f"sigterm-{when}-{tmp_path.name}"
    port = free_port()  # (the embedded router's: `mrta run` has no option for it)
    code = (f"import sys; import node.launcher; node.launcher.free_port = lambda: {port}; "
            f"sys.argv = ['mrta', 'run', {str(path)!r}, '--out', {str(out)!r}, '--quiet']; "
            "from node.entry import main; main()")
    proc = subprocess.Popen([sys.executable, "-c", code], env={**ENV, "MRTA_TEST_MARK": marker}, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # starting: a robot process is up (its token); running: a robot's event came
        with zenoh.open(make_config("client", connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_ms=60_000)) as s:
            if when == "starting":
                assert _tokens(s, "mrta/*/alive/robot/*", 1), "no robot came up"
            else:
                started = threading.Event()
                sub = s.declare_subscriber("mrta/*/event/*", lambda sample: started.set())
                assert started.wait(120), "the run never started"
                sub.undeclare()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err.decode()
    assert "Traceback" not in err.decode(), err.decode()
    left = _marked(marker)
    for pid in left:
        subprocess.run(["kill", "-9", str(pid)])
    assert not left, f"{len(left)} processes of the run left running"
    if when == "running":
        assert not log.Log.read(out / "run.mcap").truncated


def test_bench_reports_the_launchers_cpu_per_message(tmp_path):
    from node.bench import run_bench

    [row] = run_bench(load("scenarios/line.toml"), ["zenoh"], 1, tmp_path)
    assert row["launcher_cpu_s"] > 0 and row["messages_per_robot_tick"] > 0
    assert 0 < row["launcher_cpu_us_per_message"] < 1e6 * row["launcher_cpu_s"]
    # CPU per robot-tick: the robots' from the fork server, the recorder's from the children's rest
    assert row["robot_cpu_us_per_robot_tick"] > 0 and row["recorder_cpu_us_per_robot_tick"] > 0
    assert row["launcher_cpu_us_per_robot_tick"] == round(
        1e6 * row["launcher_cpu_s"] / (row["active_ticks"] * load("scenarios/line.toml").n), 1)
    # and per robot-tick with the radio on (robots whose round is over are off in some active ticks)
    assert row["robot_cpu_us_per_on_tick"] >= row["robot_cpu_us_per_robot_tick"]
    assert row["records_per_on_tick"] >= row["messages_per_robot_tick"] > 0


def test_bench_measures_the_memory_of_every_robot_process():
    import subprocess
    import sys

    from node.bench import RobotMemory

    # stand-ins for two robot processes (their command line says node.proc node, as the
    # launcher's children's does), up once they have loaded Zenoh and said so; and one other child
    up = "import sys, zenoh; print('up', flush=True); sys.stdin.read()"
    robots = [subprocess.Popen([sys.executable, "-c", up, "node.proc", "node", "--id", str(k)],
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE) for k in range(2)]
    other = subprocess.Popen([sys.executable, "-c", up], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        for p in robots + [other]:
            assert p.stdout.readline() == b"up\n"
        m = RobotMemory()
        m._sample()
        f = m.figures()
        assert f["robot_processes"] == 2  # the two robots, not the other child
        assert 1 < f["robot_private_mb"] <= f["robot_rss_mb"] and f["robot_threads"] >= 1
    finally:
        for p in robots + [other]:
            p.kill()
            p.wait()


def test_a_robot_loop_blocked_in_a_channel_wakes_for_control_and_its_wake_ups_stay_in_its_process(monkeypatch):
    from node.transport import zenoh_bus
    from node.transport.zenoh_bus import _Inbox

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    client = make_config("client", connect=[endpoint], connect_timeout_ms=30_000)
    with zenoh.open(make_config("router", listen=[endpoint])), zenoh.open(client) as a, zenoh.open(client) as b:
        other = b.declare_subscriber("mrta/t/air/3", zenoh.handlers.FifoChannel(16))  # another robot's
        monkeypatch.setattr(zenoh_bus, "HISTORY_RETRY_S", 3600.0)  # (no timer wake-up in this part)
        inbox = _Inbox(a, "mrta/t")
        inbox.watch(3)
        real = inbox.channels[3]
        blocked, woken = threading.Event(), threading.Event()

        class Spy:  # the channel, saying when the loop is about to block in it
            def recv(self):
                blocked.set()
                return real.recv()

            def try_recv(self):
                return real.try_recv()

        def wake() -> None:
            blocked.wait(30)
            inbox.control(("ack", None, None))
            if not woken.wait(30):  # the control message did not end the wait: a record does
                a.put("mrta/t/air/3", b"late")

        inbox.channels[3] = Spy()
        waker = threading.Thread(target=wake)
        waker.start()
        assert inbox.wait({3}, 3600.0)
        woken.set()
        waker.join()
        assert list(inbox.items) == [("ack", None, None)] and inbox.held is None  # (not "late")
        # nothing but the robot's own loop saw that wake-up: a record put after it (on the same
        # link to the router) is the first thing the other robot receives
        a.put("mrta/t/air/3", b"record")
        assert other.recv().payload.to_bytes() == b"record"
        taken: list = []
        assert inbox.drain(lambda j, data: taken.append((j, data))) == 1 and taken == [(3, b"record")]
        # an empty record from the bus is not a wake-up: it is taken (and a robot counts it malformed)
        inbox.items.clear()
        b.put("mrta/t/air/3", b"")
        b.put("mrta/t/air/3", b"after")
        assert inbox.wait({3}, 3600.0) and inbox.held == (3, b"")
        assert inbox.drain(lambda j, data: taken.append((j, data))) >= 1 and taken[1] == (3, b"")
        while len(taken) < 3:  # ("after" may not be in yet: the wait returns it)
            assert inbox.wait({3}, 3600.0)
            inbox.drain(lambda j, data: taken.append((j, data)))
        assert taken[1:] == [(3, b""), (3, b"after")]
        inbox.close()
        inbox.channels[3] = real
        real.undeclare()
        other.undeclare()

        monkeypatch.setattr(zenoh_bus, "HISTORY_RETRY_S", 0.05)
        quiet = _Inbox(a, "mrta/t")
        quiet.watch(4)
        assert not quiet.wait({4}, 0.1) and not quiet.ready()  # nothing comes: the timer ends the wait
        quiet.close()
        quiet.channels.pop(4).undeclare()


def test_sessions_use_small_batches_and_still_carry_big_messages_and_held_samples(tmp_path):
    from node.transport.zenoh_bus import BATCH_BYTES, RX_BUFFERS

    from .hosts import REPO

    conf = make_config("client")
    assert int(conf.get_json("transport/link/tx/batch_size")) == BATCH_BYTES < 65535
    assert int(conf.get_json("transport/link/rx/buffer_size")) == BATCH_BYTES * RX_BUFFERS
    own = tmp_path / "own.json5"  # a config file's own value wins
    own.write_text('{ mode: "client", transport: { link: { tx: { batch_size: 8192 } } } }')
    conf = make_config("client", file=own)
    assert int(conf.get_json("transport/link/tx/batch_size")) == 8192
    assert int(conf.get_json("transport/link/rx/buffer_size")) == BATCH_BYTES * RX_BUFFERS
    # zenohd (the compose fleet's router) reads its file without make_config: the same values
    docker = zenoh.Config.from_file(str(REPO / "broker-configs" / "docker.json5"))
    assert int(docker.get_json("transport/link/tx/batch_size")) == BATCH_BYTES
    assert int(docker.get_json("transport/link/rx/buffer_size")) == BATCH_BYTES * RX_BUFFERS

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    client = make_config("client", connect=[endpoint], connect_timeout_ms=30_000)
    with zenoh.open(make_config("router", listen=[endpoint])), zenoh.open(client) as a, zenoh.open(client) as b:
        # as a robot does: subscribe, then declare a token, which reaches the router after the
        # subscription; the publisher waits for the token
        up = threading.Event()
        seen = a.liveliness().declare_subscriber("mrta/t/alive/*", lambda s: up.set(), history=True)
        big = bytes(range(256)) * 1200  # 300 KB: many batches of 4 KB, reassembled
        sent = [b"r%d" % i for i in range(RX_BUFFERS * 4)] + [big, b"last"]
        kept, complete = [], threading.Event()  # the samples kept: each holds its receive buffer

        def on_sample(sample) -> None:
            kept.append(sample)
            if len(kept) == len(sent):
                complete.set()

        sub = b.declare_subscriber("mrta/t/air/1", on_sample)
        token = b.liveliness().declare_token("mrta/t/alive/1")
        assert up.wait(60)
        pub = a.declare_publisher("mrta/t/air/1", congestion_control=zenoh.CongestionControl.BLOCK)
        for data in sent:
            pub.put(data)
        assert complete.wait(60), f"{len(kept)} of {len(sent)} samples arrived"
        assert [x.payload.to_bytes() for x in kept] == sent
        for d in (token, seen, sub, pub):
            d.undeclare()


LINE5 = """[scenario]
name = "line5"
seed = 3
[robots]
count = 5
layout = "line"
spacing_m = 20.0
[radio]
model = "udg"
range_m = 25.0
interference_range_m = 45.0
[chaos]
slot_us = 4500
[tasks]
count = 12
pattern = "static"
area_m = [300.0, 300.0]
[allocation]
strategy = "dbta"
layout = "20x13"
max_rounds = 40
"""


def test_a_kill_at_a_round_that_is_not_run_lands_at_the_next_one_as_in_process(tmp_path):
    # allocation is over by round 10; then only the watch rounds 10, 20, 30 run. --kill 2@15 was
    # once never applied over Zenoh (no robot starts round 15), and its summary still reported a
    # recovery from it; in process robot 2 died at round 15's first tick. Now both kill it as
    # it starts round 20
    path = tmp_path / "line5.toml"
    path.write_text(LINE5)
    sc = load(path)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", kill={2: 15}))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc", kill={2: 15}))
    assert 15 not in [r["round"] for r in z["per_round"]]
    assert z["dead"] == i["dead"] == [2]
    assert z["killed_at_round"] == i["killed_at_round"] == {"2": 20}
    for s in (z, i):
        (f,) = s["external_faults"]
        assert f["applied"] and f["round"] == 20
    assert _comparable(z) == _comparable(i) and z["tasks_lost"] == i["tasks_lost"] > 0
