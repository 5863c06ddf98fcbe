"""Errors for people: a bus that cannot be reached, a login refused, a port in use, a missing
--connect: one line naming what to do, exit code 2 (never a traceback)."""

from __future__ import annotations

import json
import socket
import subprocess
from pathlib import Path

import pytest
import zenoh

from node.launcher import free_port
from node.transport.zenoh_bus import make_config

from .hosts import mrta_argv, run_mrta


def _one_line_error(p: subprocess.CompletedProcess, says: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr[-800:])
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: ") and says in lines[-1], p.stderr[-800:]
    assert "Traceback" not in p.stderr


def test_a_robot_without_connect_is_told_to_give_one():
    _one_line_error(run_mrta("node", "--id", "0", "scenarios/demo.toml"), "give --connect tcp/HOST:PORT")


def test_a_robot_whose_router_is_not_there_is_told_so():
    port = free_port()
    _one_line_error(run_mrta("node", "--id", "0", "scenarios/demo.toml", "--connect", f"tcp/127.0.0.1:{port}",
                             "--connect-timeout", "1"), f"no router answers at tcp/127.0.0.1:{port}")


def test_a_router_whose_port_is_taken_is_told_so():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        _one_line_error(run_mrta("router", "--listen", f"tcp/127.0.0.1:{port}"), "the port is in use")


def test_a_wrong_password_is_told_apart_from_an_absent_router(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("robot0:right\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = make_config("router", listen=[endpoint])
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
    with zenoh.open(conf):
        p = run_mrta("node", "--id", "0", "scenarios/demo.toml", "--connect", endpoint, "--connect-timeout", "2",
                     "--user", "robot0", "--password", "wrong")
        _one_line_error(p, "refused the session: wrong --user/--password")
        p = run_mrta("record", "scenarios/demo.toml", "--connect", endpoint, "--connect-timeout", "2",
                     "--run", "x", "--out", str(tmp_path / "x.mcap"))
        _one_line_error(p, "refused the session: it wants a login")


def test_replay_publish_without_connect_says_what_to_give(tmp_path):
    from node.launcher import RunOptions, launch
    from node.scenario import load

    launch(load("scenarios/line.toml"), RunOptions(out=tmp_path, transport="inproc"))
    _one_line_error(run_mrta("replay", str(tmp_path / "run.mcap"), "--publish"), "--connect tcp/HOST:PORT")


def test_a_kill_that_would_never_happen_is_refused():
    from typer.testing import CliRunner

    from node.cli import app

    for arg, says in [("3@5", "expected a round of the run (0..1)"), ("99@1", "expected a robot id in 0..7"),
                      ("2@-1", "expected ROBOT@ROUND or ROBOT@start")]:
        res = CliRunner().invoke(app, ["run", "scenarios/line.toml", "--transport", "inproc", "--kill", arg])
        assert res.exit_code == 2 and says in res.output, res.output


def test_a_robot_that_dies_unasked_fails_the_run_beside_a_kill(tmp_path, monkeypatch):
    # --kill 1@1 asked for robot 1's death, not for robot 5's: exit 1 all the same (it was 0)
    from typer.testing import CliRunner

    from node import launcher
    from node.cli import app

    real = launcher.launch

    def launch(sc, opts):
        s = real(sc, opts)
        assert s["dead"] == [1]
        s["dead"] = [1, 5]  # (as if robot 5's process had died on its own)
        return s

    monkeypatch.setattr(launcher, "launch", launch)
    args = ["run", "scenarios/line.toml", "--transport", "inproc", "--quiet", "--bound", "0", "--kill", "1@1"]
    res = CliRunner().invoke(app, args + ["--out", str(tmp_path / "a")])
    assert res.exit_code == 1 and "robot(s) [5] died without being asked to" in res.output, res.output
    monkeypatch.setattr(launcher, "launch", real)
    assert CliRunner().invoke(app, args + ["--out", str(tmp_path / "b")]).exit_code == 0


def test_a_recorder_that_failed_does_not_hide_a_robot_that_died_unasked(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from node import launcher
    from node.cli import app

    real = launcher.launch

    def launch(sc, opts):
        s = real(sc, opts)
        s["dead"], s["recorder_exit_code"] = [5], 6  # (as if robot 5 had died, and the recorder with code 6)
        return s

    monkeypatch.setattr(launcher, "launch", launch)
    res = CliRunner().invoke(app, ["run", "scenarios/line.toml", "--transport", "inproc", "--quiet", "--out",
                                   str(tmp_path / "a")])
    text = " ".join(res.output.split())  # (rich wraps lines)
    assert res.exit_code == 1 and "the recorder ended with exit code 6" in text, res.output
    assert "robot(s) [5] died without being asked to" in text, res.output


def test_a_robot_that_gave_up_fails_the_run(tmp_path, monkeypatch):
    # `mrta run --realtime` with tasks and no pose driver: every robot gave up (exit code 5,
    # its result sent, its tasks lost) and the run exited 0 (found by a tester: 127 s of wall
    # clock, so the summary's exit codes are set here as that run's were)
    from typer.testing import CliRunner

    from node import launcher
    from node.cli import app

    real = launcher.launch

    def launch(sc, opts):
        s = real(sc, opts)
        s["exit_codes"] = {str(k): 5 if k in (1, 2) else 0 for k in range(sc.n)}
        return s

    monkeypatch.setattr(launcher, "launch", launch)
    res = CliRunner().invoke(app, ["run", "scenarios/line.toml", "--transport", "inproc", "--quiet", "--out",
                                   str(tmp_path / "a"), "--kill", "3@1"])
    text = " ".join(res.output.split())
    assert res.exit_code == 1 and "robot(s) 1 (exit code 5), 2 (exit code 5) gave up" in text, res.output
    assert "died without being asked" not in text  # (robot 3 was asked to)


def test_runs_never_replace_a_run_silently(tmp_path, monkeypatch):
    from pathlib import Path

    from typer.testing import CliRunner

    from node.cli import app

    scenario = str(Path("scenarios/line.toml").resolve())
    monkeypatch.chdir(tmp_path)
    # no --out: a fresh folder each time, out/latest the newest
    for _ in range(2):
        res = CliRunner().invoke(app, ["run", scenario, "--transport", "inproc", "--quiet"])
        assert res.exit_code == 0, res.output
    assert "next: mrta report" in res.output  # what to do with it
    runs = sorted(p for p in (tmp_path / "out").iterdir() if not p.is_symlink())
    assert len(runs) == 2 and all((p / "run.mcap").exists() for p in runs)
    assert (tmp_path / "out" / "latest").resolve() == runs[-1].resolve()
    # an explicit --out that holds a run: refused in one line, unless --force
    res = CliRunner().invoke(app, ["run", scenario, "--transport", "inproc", "--quiet", "--out", str(runs[0])])
    assert res.exit_code == 2 and "already holds a run" in res.output and "--force" in res.output
    before = (runs[0] / "summary.json").stat().st_mtime_ns
    res = CliRunner().invoke(app, ["run", scenario, "--transport", "inproc", "--quiet", "--out", str(runs[0]), "--force"])
    assert res.exit_code == 0 and (runs[0] / "summary.json").stat().st_mtime_ns != before
    # a run refused (a restart needs the zenoh transport) replaces nothing, --force or not
    kept = (runs[0] / "summary.json").read_bytes()
    res = CliRunner().invoke(app, ["run", scenario, "--transport", "inproc", "--quiet", "--out", str(runs[0]), "--force",
                                   "--kill", "1@0", "--restart", "1@1"])
    assert res.exit_code == 2 and "needs the zenoh transport" in res.output, res.output
    assert (runs[0] / "summary.json").read_bytes() == kept and (runs[0] / "run.mcap").exists()
    # an --out that is a file: one line, not a traceback
    (tmp_path / "a-file").write_text("x")
    res = CliRunner().invoke(app, ["run", scenario, "--transport", "inproc", "--out", str(tmp_path / "a-file")])
    assert res.exit_code == 2 and "expected a folder" in res.output and "Traceback" not in res.output
    # compose prints; -o writes, and will not replace a different file without --force
    res = CliRunner().invoke(app, ["compose", "--robots", "2"])
    assert res.exit_code == 0 and "services:" in res.output
    target = tmp_path / "docker-compose.yml"
    target.write_text("mine\n")
    res = CliRunner().invoke(app, ["compose", "--robots", "2", "-o", str(target)])
    assert res.exit_code == 2 and target.read_text() == "mine\n"
    assert CliRunner().invoke(app, ["compose", "--robots", "2", "-o", str(target), "--force"]).exit_code == 0
    assert "services:" in target.read_text()


@pytest.fixture
def sigint_handled():
    """Children of this process get SIGINT's default: a suite started in the background by a
    shell without job control ignores SIGINT, and every process it starts inherits that (a
    Python started so never turns Ctrl-C into KeyboardInterrupt). A handled signal is reset to
    its default in a child at exec, so this process handles it while the test runs."""
    import signal

    old = signal.getsignal(signal.SIGINT)
    if old == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.mark.usefixtures("sigint_handled")
def test_ctrl_c_ends_a_robot_with_one_line_not_a_traceback():
    import signal
    import threading

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint])) as router:
        up = threading.Event()
        # the robot is waiting at the start barrier once its liveliness token is there
        sub = router.liveliness().declare_subscriber("mrta/ctrl-c/alive/robot/0", lambda s: up.set(), history=True)
        p = subprocess.Popen(mrta_argv(["mrta", "node", "--id", "0", "scenarios/line.toml", "--connect", endpoint,
                                        "--run", "ctrl-c"]), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert up.wait(60), "the robot never came up"
            p.send_signal(signal.SIGINT)
            _out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        sub.undeclare()
    assert p.returncode == 130 and "Traceback" not in err and err.strip().splitlines()[-1] == "node: interrupted", err


def _to_a_zenoh_thread(pid: int, sig: int) -> str:
    """Send ``sig`` to one of Zenoh's threads in process ``pid`` (tgkill), as the kernel may hand
    a signal sent to the whole process to any thread that does not block it. Returns its name."""
    import ctypes
    import os

    threads = {int(t): open(f"/proc/{pid}/task/{t}/comm").read().strip() for t in os.listdir(f"/proc/{pid}/task")}
    tid, name = next((t, n) for t, n in sorted(threads.items()) if t != pid and n.split("-")[0] in ZENOH_THREADS)
    assert ctypes.CDLL(None, use_errno=True).tgkill(pid, tid, sig) == 0
    return name


ZENOH_THREADS = {"app", "acc", "net", "rx", "tx"}  # (Zenoh's runtimes name their worker threads so)


@pytest.mark.usefixtures("sigint_handled")
def test_a_signal_that_lands_on_one_of_zenohs_threads_still_ends_a_robot_and_a_router(tmp_path):
    """A robot waiting at its start barrier (300 s allowed) and a router stop on a SIGINT, a
    SIGTERM, handed to one of their Zenoh threads rather than the main thread: the main thread
    runs Python's handler once it wakes, and it never sleeps long (zenoh_bus.SIGNALS_EVERY_S).
    Before, the robot sat out its whole wait, and the router never stopped."""
    import signal
    import threading

    from .hosts import start, wait_all

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    try:
        up = threading.Event()
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as s:
            sub = s.liveliness().declare_subscriber("mrta/zsig/alive/robot/0", lambda x: up.set(), history=True)
            p = subprocess.Popen(mrta_argv(["mrta", "node", "--id", "0", "scenarios/line.toml", "--connect", endpoint,
                                            "--run", "zsig", "--start-timeout", "300"]),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                assert up.wait(60), "the robot never came up"
                _to_a_zenoh_thread(p.pid, signal.SIGINT)
                _out, err = p.communicate(timeout=60)
            finally:
                if p.poll() is None:
                    p.kill()
            sub.undeclare()
        assert p.returncode == 130 and err.strip().splitlines()[-1] == "node: interrupted", err
        _to_a_zenoh_thread(router.pid, signal.SIGTERM)
        assert router.wait(timeout=60) == 0
    finally:
        if router.poll() is None:
            router.kill()
        wait_all([router], 30)


def test_every_command_has_help_with_h_and_the_app_a_version():
    from typer.testing import CliRunner

    from node import __version__
    from node.cli import app

    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"mrta {__version__}"
    names = [c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands]
    assert {"run", "node", "record", "router", "replay", "bound", "report"} <= set(names)
    for name in names:
        res = CliRunner().invoke(app, [name, "-h"])
        assert res.exit_code == 0 and "usage" in res.output.lower(), (name, res.output[-300:])
        assert "<bool>" not in res.output, (name, res.output)  # flags take no value: no type shown
    # every option and argument of every command says what it is for
    import typer.main

    group = typer.main.get_command(app)
    for name, cmd in group.commands.items():
        for p in cmd.params:
            assert (getattr(p, "help", None) or "").strip(), (name, p.name)


def test_usage_errors_of_any_command_are_one_line():
    _one_line_error(run_mrta("node", "--robots", "x"), "mrta node: Invalid value for '--robots'")
    _one_line_error(run_mrta("record", "scenarios/line.toml"), "mrta record: Missing option '--out'")
    _one_line_error(run_mrta("nosuch"), "No such command 'nosuch'")
    _one_line_error(run_mrta("run", "scenarios/line.toml", "--transport", "bogus"), "--transport: expected one of")


def test_process_commands_have_the_apps_help_style_and_the_launchers_fast_path_the_same_options():
    # `mrta node -h` is the typer app's (as every command's); the launcher's children parse the
    # same option table with argparse (python -m node.proc), which skips typer's import
    from node import proc

    typer_help = run_mrta("node", "-h").stdout
    assert "Usage: mrta node" in typer_help and "Robot id, 0-based." in typer_help and "$MRTA_ID" in typer_help
    import sys

    fast = subprocess.run([sys.executable, "-m", "node.proc", "node", "-h"], capture_output=True, text=True,
                          timeout=60).stdout
    for o in proc.OPTIONS["node"]:
        if o.flag:
            assert o.flag in typer_help and o.flag in fast, o.flag


@pytest.mark.parametrize("args, says", [
    (["bench", "--repeat", "0"], "--repeat: expected at least 1 run"),
    (["bench", "--transport", "pigeon"], "--transport: expected one of"),
    (["bench", "--replay", "no-such.mcap"], "no-such.mcap: no such file"),
    (["compose", "--robots", "1000000"], "--robots: expected an integer in 1..4096"),
    (["compose", "--run", "a/b#c"], "--run 'a/b#c': expected a run id without '#' '/'"),
    (["sweep", "--jobs", "-1"], "--jobs: expected at least 1 worker process"),
    (["run", "scenarios/line.toml", "--bound", "inf"], "--bound: expected seconds in 0..86400"),
    (["run", "scenarios/line.toml", "--kill", "1@1", "--kill", "1@2"], "--kill: robot 1 given twice"),
    (["run", "scenarios/paper-static.toml", "--tasks", "0", "--transport", "inproc"], "--tasks 0 (with "),
    (["run", "scenarios/line.toml", "--seed", "-1"], "--seed: scenario.seed: expected an integer >= 0"),
    # (a scenario without an allocation strategy has no tasks for --tasks to count: it was ignored)
    (["run", "scenarios/demo.toml", "--tasks", "10"], "--tasks 10 (with scenarios/demo.toml): this scenario "
                                                      "allocates no tasks"),
    (["bound", "scenarios/paper-static.toml", "--time-limit", "nan"], "--time-limit: expected seconds > 0"),
    (["report", "scenarios/line.toml", "-o", "/dev/null"], "expected a file to write"),
])
def test_options_out_of_range_are_one_line_errors(args, says):
    _one_line_error(run_mrta(*args), says)


def test_a_sweep_cell_that_cannot_run_is_refused_before_any_runs(tmp_path):
    from analysis import sweep

    out = tmp_path / "t.csv"
    cells = sweep.grid(["dbta"], ["static"], [4], [1], 4) + sweep.grid(["aata"], ["static"], [3], [1], 60)
    with pytest.raises(sweep.SweepError, match=r"cell chaos/aata/static/3/60/1/fixed/ cannot run: .*at most 53 robots"):
        sweep.sweep(cells, out, jobs=1)
    assert not out.exists() or out.read_text().count("\n") <= 1  # (nothing ran)


def test_a_scenario_name_a_key_cannot_hold_still_runs_over_zenoh(tmp_path):
    text = open("scenarios/line.toml").read().replace('name = "line"', 'name = "line #2? $x"')
    text = text.replace("count = 8", "count = 3").replace("rounds = 2", "rounds = 1")
    path = tmp_path / "odd.toml"
    path.write_text(text)
    p = run_mrta("run", str(path), "--out", str(tmp_path / "run"), "--quiet")
    assert p.returncode == 0, p.stderr[-800:]
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["per_round"][0]["nodes_complete"] == 3 and "#" not in s["run_id"] and "$" not in s["run_id"]


def test_a_bound_that_fails_leaves_the_run_and_its_summary(tmp_path, monkeypatch):
    from node import launcher
    from node.scenario import load

    def no_bound(*a, **k):
        raise OverflowError("an instance OR-Tools cannot take")

    monkeypatch.setattr(launcher, "_bound", no_bound)
    sc = load("scenarios/paper-static.toml").with_overrides(robots=4, tasks=4)
    s = launcher.launch(sc, launcher.RunOptions(out=tmp_path, transport="inproc", bound_s=1.0))
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["bound"] == {"error": "OverflowError: an instance OR-Tools cannot take"} == s["bound"]
    assert on_disk["tasks_allocated"] == 4 and (tmp_path / "run.mcap").exists()


@pytest.mark.parametrize("args, says", [
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "foo"], "--connect foo: Zenoh refuses it (Endpoints must"),
    (["router", "--listen", "tcp/"], "--listen tcp/: Zenoh refuses it"),
    (["router", "--config", "no-such.json5"], "--config no-such.json5: no such file"),
    (["router", "--config", "README.md"], "--config README.md: not a Zenoh JSON5 config Zenoh accepts"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--connect-timeout", "-1"],
     "--connect-timeout: expected seconds > 0 and <= 3600"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--start-timeout", "nan"],
     "--start-timeout: expected seconds > 0"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--stall-timeout", "-1"],
     "--stall-timeout: expected seconds > 0"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--mode", "router"],
     "--mode: expected one of client, peer"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--user", "robot0"],
     "--user without --password"),
    (["node", "scenarios/line.toml", "--id", "0", "--connect", "tcp/127.0.0.1:9", "--range-m", "nan"],
     "--range-m: radio.range_m"),
    (["record", "scenarios/line.toml", "--connect", "tcp/127.0.0.1:9", "--out", "scenarios"],
     "--out scenarios: expected an MCAP file to write"),
    (["replay", "scenarios/line.toml", "--publish", "--connect", "tcp/127.0.0.1:9"], "no 'run' metadata record"),
    (["replay", "scenarios/line.toml", "--publish", "--connect", "tcp/127.0.0.1:9", "--speed", "nan"], "--speed: expected"),
    (["secure-config", "--robots", "100000", "-o", "/nonexistent-mrta"], "--robots: expected an integer in 1..4096"),
    (["secure-config", "--listen", "tls/", "-o", "/nonexistent-mrta"], "--listen: expected a tls/HOST:PORT endpoint"),
    (["secure-config", "-o", "scenarios"], "-o scenarios: the folder holds other files"),
])
def test_process_commands_and_their_configs_refuse_bad_values_in_one_line(args, says):
    _one_line_error(run_mrta(*args), says)


def test_a_recorder_never_writes_over_a_log(tmp_path):
    # (once it is connected: see the test after the next)
    import signal

    from .hosts import start, wait_all

    log = tmp_path / "run.mcap"
    log.write_bytes(b"an earlier run's log")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start(mrta_argv(["mrta", "router", "--listen", endpoint]), log=tmp_path / "router.log")
    rec = subprocess.Popen(mrta_argv(["mrta", "record", "scenarios/line.toml", "--connect", endpoint, "--run", "r",
                                      "--out", str(log)]), stderr=subprocess.PIPE, text=True)
    try:
        said = rec.stderr.readline()
        while said and "kept as" not in said:  # (it waits for robots that never come)
            said = rec.stderr.readline()
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(60) == 0
    finally:
        for p in (rec, router):
            if p.poll() is None:
                p.kill()
        router.terminate()
        wait_all([router], 30)
    assert f"kept as {log}.1" in said
    assert (tmp_path / "run.mcap.1").read_bytes() == b"an earlier run's log"
    assert log.read_bytes()[:8] == b"\x89MCAP0\r\n"  # (its own log, closed)


@pytest.mark.parametrize("study, args, says", [
    ("fault_study", ["--seeds", "0"], "--seeds: expected an integer in 1..10000"),
    ("optimum_study", ["-o", "/nonexistent-mrta/o.csv", "--time-limit", "nan"], "--time-limit: expected seconds > 0"),
    ("optimum_study", ["-o", "/nonexistent-mrta/o.csv", "--tasks", "abc"], "--tasks: expected integers"),
    ("agreement_study", ["--cases", "1", "--strategies", "bogus"], "allocation.strategy: expected one of"),
    ("paper_table", ["--pattern", "bogus"], "--pattern: expected one of static, spiking, continuous"),
    ("hostile", ["--robots", "0"], "--robots: expected an integer in 1..4096"),
    ("scenario_fuzz", ["--wide", "--perfect"], "not allowed with argument"),
    ("log_fuzz", ["--cases", "0"], "--cases: expected an integer in 1..1000000"),
    ("log_fuzz", ["--log", "/nonexistent-mrta/run.mcap"], "--log: /nonexistent-mrta/run.mcap: no such file"),
])
def test_the_study_scripts_refuse_bad_options_in_one_line(study, args, says):
    import sys

    from .hosts import REPO

    p = subprocess.run([sys.executable, "-m", f"analysis.{study}", *args], capture_output=True, text=True, timeout=120,
                       cwd=REPO)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-800:]
    assert says in p.stderr.strip().splitlines()[-1], p.stderr[-800:]


def test_force_removes_all_of_the_old_run_and_nothing_of_the_users(tmp_path):
    from typer.testing import CliRunner

    from node.cli import app
    from node.secure import write_material

    out = tmp_path / "run"
    # an earlier (zenoh, --secure, 10-robot) run's folder, and files of the user's own in it
    ours = ["run.mcap", "summary.json", "scenario.toml", "logs/recorder.log", "logs/robot-9.log",
            "logs/robot-3-rejoined.log"]
    for f in ours:
        (out / f).parent.mkdir(parents=True, exist_ok=True)
        (out / f).write_text("old run\n")
    write_material(out / "secure", 10)
    mine = ["notes.txt", "report.html", "logs/mine.txt", "secure/README"]
    for f in mine:
        (out / f).write_text("mine\n")
    res = CliRunner().invoke(app, ["run", "scenarios/line.toml", "--transport", "inproc", "--quiet", "--out", str(out),
                                   "--force"])
    assert res.exit_code == 0, res.output
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert left == sorted(["run.mcap", "summary.json", *mine]), left  # (inproc writes no scenario.toml, no logs)
    assert "old run" not in (out / "summary.json").read_text()
    # the folders a run writes go when nothing of the user's is in them
    for f in mine[2:]:
        (out / f).unlink()
    res = CliRunner().invoke(app, ["run", "scenarios/line.toml", "--transport", "inproc", "--quiet", "--out", str(out),
                                   "--force"])
    assert res.exit_code == 0 and not (out / "logs").exists() and not (out / "secure").exists(), res.output
    # the scenario being run is never removed, even where a run writes its copy
    (out / "scenario.toml").write_text(Path("scenarios/line.toml").read_text())
    res = CliRunner().invoke(app, ["run", str(out / "scenario.toml"), "--transport", "inproc", "--quiet", "--out",
                                   str(out), "--force"])
    assert res.exit_code == 0 and (out / "scenario.toml").is_file(), res.output


def test_bound_needs_tasks_not_an_allocation_strategy():
    from typer.testing import CliRunner

    from node.cli import app

    res = CliRunner().invoke(app, ["bound", "scenarios/demo.toml", "--tasks", "3", "--time-limit", "0.5", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["tasks"] == 3, res.output
    res = CliRunner().invoke(app, ["bound", "scenarios/demo.toml"])
    assert res.exit_code == 2 and "give --tasks N" in res.output and "strategy" not in res.output, res.output


def test_a_process_waiting_for_its_router_says_so_and_replay_takes_connect_timeout(tmp_path):
    from node.launcher import RunOptions, launch
    from node.scenario import load

    port = free_port()
    p = run_mrta("node", "--id", "0", "scenarios/line.toml", "--connect", f"tcp/127.0.0.1:{port}",
                 "--connect-timeout", "1")
    lines = p.stderr.strip().splitlines()
    assert lines[0] == f"node: waiting up to 1 s for a router at tcp/127.0.0.1:{port} (--connect-timeout)", p.stderr
    _one_line_error(p, f"no router answers at tcp/127.0.0.1:{port}")
    launch(load("scenarios/line.toml"), RunOptions(out=tmp_path, transport="inproc"))
    p = run_mrta("replay", str(tmp_path / "run.mcap"), "--publish", "--connect", f"tcp/127.0.0.1:{port}",
                 "--connect-timeout", "1")
    assert p.stderr.startswith(f"replay: waiting up to 1 s for a router at tcp/127.0.0.1:{port}"), p.stderr
    _one_line_error(p, "check the address and --connect-timeout")
    _one_line_error(run_mrta("replay", str(tmp_path / "run.mcap"), "--publish", "--connect", f"tcp/127.0.0.1:{port}",
                             "--connect-timeout", "0"), "--connect-timeout: expected seconds > 0")


@pytest.mark.usefixtures("sigint_handled")
def test_ctrl_c_on_a_command_of_the_app_is_one_line_naming_the_partial_run(tmp_path):
    long = tmp_path / "long.toml"  # (a run of hours: it is interrupted long before its end)
    long.write_text(Path("scenarios/line.toml").read_text().replace("rounds = 2", "rounds = 100000"))
    out = tmp_path / "run"
    p = subprocess.Popen(mrta_argv(["mrta", "run", str(long), "--transport", "inproc", "--quiet", "--out", str(out)]),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def started() -> None:  # (its first line, which comes once the run's folder is known)
        assert p.stderr.readline().startswith("line: 8 robots"), p.communicate()

    _ctrl_c_once(p, started, f"run: interrupted; the partial run is in {out}")


def _ctrl_c_once(p: subprocess.Popen, wait, last_line: str) -> None:
    """Ctrl-C (SIGINT to the process group of ``p``, started with start_new_session) once
    ``wait()`` has returned (it blocks until what it waits for has happened), then ``p`` ends
    with exit code 130 and ``last_line``."""
    import os
    import signal

    try:
        wait()
        os.killpg(p.pid, signal.SIGINT)  # (what Ctrl-C does: the whole foreground group)
        _out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    assert p.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == last_line, err


def test_the_bench_table_reads_whole_at_80_columns(monkeypatch):
    from typer.testing import CliRunner

    from node import bench
    from node.cli import app

    row = {"transport": "zenoh", **dict.fromkeys((  # (what run_bench's rows hold)
        "runs", "active_ticks", "active_ticks_per_s", "robot_ticks_per_s", "wall_s", "startup_s", "virtual_s",
        "wall_per_virtual_s", "messages_per_robot_tick", "launcher_cpu_s", "launcher_cpu_us_per_message",
        "robot_cpu_us_per_robot_tick", "launcher_cpu_us_per_robot_tick", "recorder_cpu_us_per_robot_tick",
        "robot_cpu_us_per_on_tick", "records_per_on_tick", "robot_rss_mb", "robot_pss_mb", "robot_private_mb",
        "robot_threads", "machine_rise_mb"), 123.456)}
    monkeypatch.setattr(bench, "run_bench", lambda sc, **kw: [row, {**row, "transport": "inproc",
                                                                    "robot_rss_mb": None}])
    res = CliRunner().invoke(app, ["bench", "scenarios/line.toml", "--repeat", "1"], env={"COLUMNS": "80"})
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert max(map(len, lines)) <= 80 and "…" not in res.output, res.output
    for label, _key, _fmt in bench.FIGURES:  # every figure named whole, on one line
        assert any(label in ln for ln in lines), (label, res.output)
    assert any("zenoh" in ln and "inproc" in ln for ln in lines), res.output


@pytest.mark.usefixtures("sigint_handled")
@pytest.mark.parametrize("command", ["node", "record"])
def test_ctrl_c_while_a_process_waits_for_its_router_ends_it(tmp_path, command):
    # opening the session retried the endpoint for the whole --connect-timeout inside Zenoh,
    # without returning to Python: Ctrl-C was acted on only when it gave up (here 300 s)

    import socket

    port = free_port()
    argv = ["mrta", command, "scenarios/line.toml", "--connect", f"tcp/127.0.0.1:{port}", "--connect-timeout", "300"]
    argv += ["--id", "0"] if command == "node" else ["--run", "r", "--out", str(tmp_path / "r.mcap")]
    p = subprocess.Popen(mrta_argv(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    first = p.stderr.readline()  # (it says it waits, then opens the session)
    assert first.startswith(f"{command}: waiting up to 300 s for a router"), first

    with socket.create_server(("127.0.0.1", port)) as mute:  # accepts, never answers as a router
        mute.settimeout(60)

        def opening() -> None:  # (zenoh.open retries the endpoint: it is inside it once it connects)
            mute.accept()[0].close()

        _ctrl_c_once(p, opening, f"{command}: interrupted")


def test_a_recorder_that_cannot_connect_leaves_the_log_at_its_out_as_it_was(tmp_path):
    # it used to keep the log aside (y.mcap.1) before it tried the router, then fail, leaving an
    # empty log in its place: a compose recorder restarting in a loop pushed the run's log away
    log_ = tmp_path / "y.mcap"
    log_.write_bytes(b"the run's log")
    for _ in range(2):
        p = run_mrta("record", "scenarios/line.toml", "--connect", f"tcp/127.0.0.1:{free_port()}",
                     "--connect-timeout", "1", "--run", "r", "--out", str(log_))
        _one_line_error(p, "no router answers at")
    assert log_.read_bytes() == b"the run's log"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["y.mcap"]
