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


def _waiting_robot(server: ForkServer, tmp_path, name: str):
    """A child that stays up: a robot waiting for a router nobody runs (300 s)."""
    return server.spawn(["node", "--id", "0", str(REPO / "scenarios" / "line.toml"), "--connect",
                         f"tcp/127.0.0.1:{free_port()}", "--connect-timeout", "300"], tmp_path / name)


def test_a_spawn_interrupted_while_the_server_answers_leaves_no_child_behind(tmp_path, monkeypatch):
    # Ctrl-C in the launcher while it waited for the server's answer: the child was forked, but
    # its pid never read, so the launcher did not stop it and it ran on (until its own timeout,
    # 120 s, long after the launcher had gone). Now the interrupted spawn still takes the child,
    # and kill_all stops every child the server has.
    server = ForkServer({**ENV})
    try:
        calls = []
        real = server.cond.wait_for

        def interrupted(pred, timeout=None):
            calls.append(pred)
            if len(calls) == 1:
                raise KeyboardInterrupt
            return real(pred, timeout)

        monkeypatch.setattr(server.cond, "wait_for", interrupted)
        with pytest.raises(KeyboardInterrupt):
            _waiting_robot(server, tmp_path, "r.log")
        monkeypatch.setattr(server.cond, "wait_for", real)
        [child] = server._children.values()
        assert child.poll() is None
        server.kill_all()
        assert child.wait(timeout=60) == -signal.SIGKILL
    finally:
        server.close()
    assert server.proc.returncode == 0


def test_a_child_dies_with_the_fork_server(tmp_path):
    # nobody would report its exit: it used to run on, its parent pid 1
    import os
    import select

    server = ForkServer({**ENV})
    child = _waiting_robot(server, tmp_path, "r.log")
    fd = os.pidfd_open(child.pid)
    try:
        assert not select.select([fd], [], [], 0)[0], (tmp_path / "r.log").read_text()  # (up)
        server.proc.kill()
        server.proc.wait()
        assert select.select([fd], [], [], 60)[0], "the child outlived the server"
    finally:
        os.close(fd)
        try:
            os.kill(child.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
