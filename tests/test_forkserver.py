"""The fork server the launcher starts its robots from (node.forkserver)."""

from __future__ import annotations

import signal
import subprocess
import threading

import pytest
import zenoh

from node.bench import RobotMemory
from node.forkserver import ForkServer
from node.launcher import RunOptions, free_port, launch
from node.scenario import load
from node.transport.zenoh_bus import make_config

from .hosts import ENV, REPO, mrta_argv, start, wait_all


def test_a_forked_child_reports_its_exit_code_and_its_output_goes_to_its_log(tmp_path):
    server = ForkServer({**ENV})
    try:
        bad = server.spawn(["node", "--id", "x", str(REPO / "scenarios" / "line.toml")], tmp_path / "bad.log")
        assert bad.pid > 0 and bad.wait(timeout=60) == 2 and bad.poll() == 2
        assert "--id: expected an integer, got 'x'" in (tmp_path / "bad.log").read_text()
        assert bad.cpu_s is not None and bad.cpu_s > 0  # (what it ran: argument parsing, from wait4)
    finally:
        server.close()
    assert server.proc.returncode == 0  # it ended once its input closed and its children had


def test_a_forked_robot_runs_is_measured_as_a_robot_and_can_be_killed(tmp_path):
    # a robot at the start barrier (it waits for 7 others that never come) stays up: until the
    # test sees its liveliness token, measures it and kills it
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    server = ForkServer({**ENV})
    try:
        up = threading.Event()
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            sub = s.liveliness().declare_subscriber(
                "mrta/fork-test/alive/robot/3", lambda x: up.set() if x.kind == zenoh.SampleKind.PUT else None,
                history=True)
            robot = server.spawn(["node", "--id", "3", str(REPO / "scenarios" / "line.toml"), "--connect", endpoint,
                                  "--run", "fork-test", "--start-timeout", "300"], tmp_path / "robot-3.log")
            assert up.wait(120), (tmp_path / "robot-3.log").read_text()
            sub.undeclare()
        with pytest.raises(subprocess.TimeoutExpired):
            robot.wait(timeout=0.01)
        assert robot.poll() is None
        m = RobotMemory()
        m._sample()
        f = m.figures()
        assert f["robot_processes"] == 1 and 1 < f["robot_private_mb"] <= f["robot_rss_mb"], f
        assert robot.cpu_s is None  # (known once it has ended)
        robot.send_signal(signal.SIGKILL)
        assert robot.wait(timeout=60) == -signal.SIGKILL
        assert robot.cpu_s > 0  # a killed child's CPU is reported too
    finally:
        server.close()
        router.terminate()
        wait_all([router], 30)
    assert server.cpu_s() == round(robot.cpu_s, 3)


def test_robots_started_without_the_fork_server_run_the_same(tmp_path, monkeypatch):
    # MRTA_FORKSERVER=0: one subprocess per robot, as before; the run is the same reception for
    # reception as the forked one and the in-process one
    from analysis import log

    sc = load("scenarios/line.toml")
    forked = launch(sc, RunOptions(out=tmp_path / "f", transport="zenoh"))
    monkeypatch.setenv("MRTA_FORKSERVER", "0")
    plain = launch(sc, RunOptions(out=tmp_path / "p", transport="zenoh"))
    inproc = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert forked["exit_codes"] == plain["exit_codes"] == {str(k): 0 for k in range(sc.n)}
    assert log.receptions(tmp_path / "f" / "run.mcap") == log.receptions(tmp_path / "p" / "run.mcap") \
        == log.receptions(tmp_path / "i" / "run.mcap")
    assert forked["per_round"] == plain["per_round"] == inproc["per_round"]
