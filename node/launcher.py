"""``mrta run``: start a whole run, wait for it, summarise it.

With the ``zenoh`` transport the launcher opens an embedded Zenoh router (a zenoh-python
session in router mode), spawns the recorder and the robots (forked from a server that
imported their code once and never opens a Zenoh session, :mod:`node.forkserver`; or one fresh
interpreter each), and watches their events to show progress. It decides no reception and
relays no frame.
With ``inproc`` the very same robot code runs in this process over an in-memory bus.

Either way the run leaves ``OUT/run.mcap`` and ``OUT/summary.json``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

from analysis import summary as summary_mod

from .forkserver import Forked, ForkServer
from .recorder import McapRecorder
from .scenario import Scenario
from .wire import Malformed, decode_event, decode_json, decode_result, key_robot, run_id_of, run_id_problem

log = logging.getLogger(__name__)

TRANSPORTS = ("zenoh", "inproc")
REPO = Path(__file__).resolve().parent.parent
BROKER_CONFIGS = REPO / "broker-configs"


@dataclass
class Progress:
    """What the launcher knows while a run goes on (fed to a display callback)."""
    rounds: int
    robots: int
    tasks: int = 0  # allocation runs: progress is tasks allocated, not rounds
    started: int = 0  # robots whose process announced itself (zenoh) / all (inproc)
    offs: dict[int, int] = field(default_factory=dict)  # round -> robots done with it
    dead: set[int] = field(default_factory=set)
    known: int = 0  # tasks allocated in the view of the robot that knows most (each counted once)
    phase: str = "starting"
    live: object | None = None  # mrta run --foxglove: a node.live.LiveView fed every accepted event

    def __post_init__(self) -> None:
        if self.live is not None:
            self.live.dead = self.dead  # (the view greys the robots the launcher knows dead)

    @property
    def tasks_allocated(self) -> int:
        return min(self.tasks, self.known)

    @property
    def fraction(self) -> float:
        if self.tasks:
            return self.tasks_allocated / self.tasks
        done = sum(min(v, self.robots) for v in self.offs.values())
        return done / max(1, self.rounds * self.robots)


@dataclass
class RunOptions:
    out: Path = Path("out")
    transport: str = "zenoh"
    run_id: str | None = None
    router_config: Path | None = None
    listen: str | None = None  # the embedded router's endpoint (default: a free loopback port)
    users: Path | None = None  # user:password file: robot k logs in as robot<k>, the recorder as recorder
    bound_s: float = 0.0  # allocation runs: seconds of OR-Tools search for the optimum beside the run (0: none)
    live: object | None = None  # a node.live.LiveView (mrta run --foxglove): events served live to Foxglove
    secure: bool = False  # TLS, random passwords and per-robot access control, made in <out>/secure (node.secure)
    realtime: bool = False  # robots pace ticks to the wall clock (and drive: cmd/pose topics)
    kill: dict[int, int] = field(default_factory=dict)  # robot -> round at whose start it is SIGKILLed (-1: at once)
    restart: dict[int, int] = field(default_factory=dict)  # robot -> round at whose start it is started again (--rejoin)
    baseline: bool = True  # allocation runs with faults: also run the fault-free inproc reference
    robot_mode: str = "client"  # zenoh mode of robot processes: client (via the router) or peer
    start_timeout_s: float = 120.0
    finish_timeout_s: float = 600.0
    on_progress: Callable[[Progress], None] | None = None
    record: bool = True  # False (inproc only): no run.mcap or summary.json, for sweeps


class Rejects:
    """Messages from the bus that were dropped: counted per kind and claimed sender (the key's
    robot id), logged once per kind and sender."""

    def __init__(self) -> None:
        self.counts: dict[str, dict[str, int]] = {}

    def add(self, kind: str, key: str, why: str) -> None:
        sender = key.rsplit("/", 1)[-1]
        per = self.counts.setdefault(kind, {})
        if sender not in per:
            log.warning("dropped a bad %s message under %s: %s", kind, key, why)
        per[sender] = per.get(sender, 0) + 1


def _sender(key: str, n: int) -> int:
    k = key_robot(key)
    if k is None or k >= n:
        raise Malformed("published under a key of no robot of this run")
    return k


def _take_event(key: str, payload: bytes, n: int, rejects: Rejects) -> dict | None:
    try:
        return decode_event(payload, n, _sender(key, n))
    except Malformed as e:
        rejects.add("event", key, str(e))
        return None


def _take_result(key: str, payload: bytes, results: dict[int, dict], scenario: Scenario, rejects: Rejects) -> None:
    """A robot's result: well formed, under its own key, and the first one (a second differing
    result for the same robot is counted as a conflict and dropped)."""
    try:
        r = decode_result(payload, scenario.n, scenario.chaos.rounds, _sender(key, scenario.n))
    except Malformed as e:
        rejects.add("result", key, str(e))
        return
    if r["node"] in results and results[r["node"]] != r:
        rejects.add("result (conflicting)", key, "a second, different result for the same robot")
    else:
        results[r["node"]] = r


def _read_users(path: Path) -> dict[str, str]:
    users = {}
    for line in Path(path).read_text().splitlines():
        if ":" in line and not line.lstrip().startswith("#"):
            user, _, password = line.strip().partition(":")
            users[user] = password
    return users


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _timing(round_walls: dict[int, list[float]], t0: float, summary: dict) -> dict:
    walls = [(w[1] - w[0]) for r, w in sorted(round_walls.items()) if len(w) == 2]
    active = summary["active_ticks"]
    first = min((w[0] for w in round_walls.values()), default=None)
    # the wall time during which some round was running: rounds of robots far apart (in another
    # component, or beyond the lookahead) run at the same time, so their spans are merged
    busy, end = 0.0, None
    for a, b in sorted(tuple(w) for w in round_walls.values() if len(w) == 2):
        if end is None or a > end:
            busy += b - a
            end = b
        elif b > end:
            busy += b - end
            end = b
    # robot-ticks with the radio on (listening or sending): the lockstep's work, however many
    # robots are on in each active tick (a fleet split in components runs longer rounds)
    on = sum(sum(r["radio_on_s"].values()) for r in summary["per_round"]) * 1e6 / summary["tick_us"]
    return {
        "startup_s": round(first - t0, 3) if first is not None else None,
        "rounds_wall_s": [round(w, 4) for w in walls],
        "active_ticks_per_s": round(active / busy, 1) if busy > 0 else None,
        "robot_ticks_on": round(on),
        "robot_ticks_per_s": round(on / busy, 1) if busy > 0 else None,
    }


def _note_event(ev: dict, prog: Progress, round_walls: dict[int, list[float]], now: float) -> None:
    if prog.live is not None:
        prog.live.on_event(ev)
    r = ev.get("round")
    if ev.get("kind") == "round_start" and r is not None:
        w = round_walls.setdefault(r, [now])
        w[0] = min(w[0], now)
    elif ev.get("kind") == "off" and r is not None:
        prog.offs[r] = prog.offs.get(r, 0) + 1
        if type(ev.get("known")) is int:
            prog.known = max(prog.known, ev["known"])
        w = round_walls.setdefault(r, [now])
        if len(w) == 1:
            w.append(now)
        else:
            w[1] = max(w[1], now)


def check_options(scenario: Scenario, opts: RunOptions) -> None:
    """What :func:`launch` refuses before it runs anything (ValueError): for callers that must
    know before they touch the output folder."""
    if opts.transport not in TRANSPORTS:
        raise ValueError(f"unknown transport {opts.transport!r}; expected one of {', '.join(TRANSPORTS)}")
    if not opts.record and opts.transport != "inproc":
        raise ValueError("only the inproc transport can run without recording")
    if opts.restart and opts.transport != "zenoh":
        raise ValueError("restarting a killed robot process (restart) needs the zenoh transport; "
                         "in a scenario use [[faults]] kind = \"restart\"")
    if opts.restart and scenario.radio.mobility == "follow":
        raise ValueError("restarting a killed robot process (restart) with radio.mobility = 'follow' is not built: "
                         "a new process does not know where the robot stopped (a scripted [[faults]] restart is)")
    for k, r in opts.restart.items():
        if k not in opts.kill or not opts.kill[k] < r:
            raise ValueError(f"restart of robot {k} at round {r}: it must be killed (kill) in an earlier round")


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (``kill``, systemd, ``docker stop``) ends a run as Ctrl-C does: robots stopped,
    the log closed, one line. It used to end the launcher at once, leaving the recorder and
    robots forked during start-up running until their own timeouts. (Main thread only: where
    Python runs signal handlers.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def launch(scenario: Scenario, opts: RunOptions) -> dict:
    check_options(scenario, opts)
    out = Path(opts.out)
    if opts.record:
        out.mkdir(parents=True, exist_ok=True)
    run_id = opts.run_id or run_id_of(f"{scenario.name}-{uuid.uuid4().hex[:8]}")
    if (why := run_id_problem(run_id)):
        raise ValueError(f"run id {run_id!r}: expected {why}")
    with _sigterm_as_interrupt():
        if opts.transport == "inproc":
            summary = _launch_inproc(scenario, opts, out, run_id)
        else:
            summary = _launch_zenoh(scenario, opts, out, run_id)
    landed = summary["killed_at_round"]  # the round at whose start each kill landed
    for k, r in sorted(opts.kill.items()):  # the external faults, as the scripted ones are reported
        at = landed.get(str(k))
        fault = {"fault": f"SIGKILL robot {k} " + ("before the start" if r < 0 else f"at round {r}"), "kind": "sigkill",
                 "robot": k, "groups": None}
        if at is None:  # its process ended first: no round from r on started (the last one ran before)
            fault.update(applied=False, round=r, recovered_round=None, rounds_to_recover=None,
                         note=f"not applied: no round from {r} on started while robot {k} ran")
        else:
            fault.update(applied=True, **summary_mod.recovery(scenario, summary["per_round"],
                                                              scenario.chaos.round_start_tick(max(at, 0))))
        summary.setdefault("external_faults", []).append(fault)
    if opts.baseline and scenario.chaos.app == "alloc" and (scenario.faults or opts.kill):
        summary.update(_baseline(scenario, summary))
    if opts.record:  # (written before the bound is sought: a failure there loses nothing of the run)
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if opts.bound_s > 0 and scenario.chaos.app == "alloc" and scenario.task_list():
        try:
            summary["bound"] = _bound(scenario, summary, opts.bound_s)
        except Exception as e:  # (OR-Tools on an instance it cannot take: the run stands without its bound)
            log.warning("no bound for this run: %s: %s", type(e).__name__, e)
            summary["bound"] = {"error": f"{type(e).__name__}: {e}"}
        if opts.record:
            (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _bound(scenario: Scenario, summary: dict, time_limit_s: float) -> dict:
    """The offline optimum beside the run (analysis.bound), and how far the run's routes are
    from it (route makespan: the queues' routes from t = 0, free of the allocation's own time)."""
    from analysis.bound import of_scenario

    b = of_scenario(scenario, time_limit_s).as_dict()
    route = summary.get("route_makespan_s")
    if route is not None and b["optimal_makespan_s"] > 0:
        b["route_gap_pct"] = round(100.0 * (route / b["optimal_makespan_s"] - 1.0), 3)
    return b


def _baseline(scenario: Scenario, summary: dict) -> dict:
    """The same scenario without its faults (in process, not recorded): the price of the faults."""
    from dataclasses import replace

    ref = _launch_inproc(replace(scenario, faults=()), RunOptions(transport="inproc", record=False),
                         Path("."), "baseline")
    keys = ("makespan_s", "convergence_s", "radio_on_s", "tasks_completed", "rounds")
    base = {k: ref.get(k) for k in keys}
    out = {"baseline": base}
    # (a run that completed no task has a makespan of 0: no price to compare)
    if summary.get("makespan_s") is not None and base["makespan_s"] is not None and summary.get("tasks_completed"):
        out["makespan_penalty_s"] = round(summary["makespan_s"] - base["makespan_s"], 6)
    return out


def _launch_inproc(scenario: Scenario, opts: RunOptions, out: Path, run_id: str) -> dict:
    from .transport import inproc

    t0 = time.monotonic()
    prog = Progress(scenario.chaos.rounds, scenario.n, started=scenario.n, phase="running", tasks=_n_tasks(scenario),
                    live=opts.live)
    round_walls: dict[int, list[float]] = {}
    results: dict[int, dict] = {}
    rec = McapRecorder(str(out / "run.mcap"), scenario, {"run_id": run_id, "transport": "inproc"}) \
        if opts.record else None
    crash = {k: 0 for k, r in opts.kill.items() if r < 0}  # K@start (K@R: as the Zenoh launcher does it)
    killed_at = {k: -1 for k in crash}
    try:
        def sink(topic: str, node: int, data: bytes) -> None:
            if rec is not None:
                rec.write(topic, node, data, time.time_ns())
            if topic == "event":
                _note_event(decode_json(data), prog, round_walls, time.monotonic())
            elif topic == "result":
                results[node] = decode_json(data)

        last = [0.0]

        def tick_progress(_tick: int) -> None:
            now = time.monotonic()
            if opts.on_progress and now - last[0] > 0.1:
                last[0] = now
                opts.on_progress(prog)

        inproc.run(scenario, sink, crash=crash, on_progress=tick_progress,
                   kill={k: r for k, r in opts.kill.items() if r >= 0}, killed=killed_at)
    finally:
        if rec is not None:
            rec.finish()
    wall = time.monotonic() - t0
    dead = sorted(set(range(scenario.n)) - set(results))
    prog.dead, prog.phase = set(dead), "done"
    if opts.on_progress:
        opts.on_progress(prog)
    s = summary_mod.build(scenario, results, transport="inproc", wall_s=wall, run_id=run_id, dead=dead,
                          extra={"killed_at_round": {str(k): r for k, r in sorted(killed_at.items())}})
    s["timing"] = _timing(round_walls, t0, s)
    return s


def _n_tasks(scenario: Scenario) -> int:
    return len(scenario.task_list()) if scenario.chaos.app == "alloc" else 0


START_WINDOW = 32  # robots started at a time (see the start of _launch_zenoh's loop)


def _use_forkserver() -> bool:
    """Robots are forked from a server that imported their modules once (node.forkserver),
    unless ``MRTA_FORKSERVER=0`` or the platform cannot fork."""
    return hasattr(os, "fork") and os.environ.get("MRTA_FORKSERVER", "1") != "0"


def _child_args(scenario_path: Path, scenario: Scenario) -> list[str]:
    """The overrides that turned the file into ``scenario``, for every child process. Checked: a
    scenario changed in a way no override says (a child would run another one) is refused."""
    from .scenario import load

    over = {"robots": scenario.n, "seed": scenario.seed, "protocol": scenario.protocol,
            "mobility": scenario.radio.mobility}
    if scenario.allocation.strategy != "none":
        over.update(strategy=scenario.allocation.strategy, tasks=scenario.tasks.count, pattern=scenario.tasks.pattern)
    base = load(scenario_path)
    if base.radio.range_m != scenario.radio.range_m:
        over["range_m"] = scenario.radio.range_m
    if base.membership.watch_every_rounds != scenario.membership.watch_every_rounds:
        over["watch_every_rounds"] = scenario.membership.watch_every_rounds
    if replace(base.with_overrides(**over), source=scenario.source, text=scenario.text) != scenario:
        raise ValueError(f"{scenario_path}: the scenario to run differs from this file in more than the "
                         f"overrides robot processes take ({', '.join(over)}); write it to a file of its own")
    args = [str(scenario_path)]
    for k, v in over.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    return args


def _launch_zenoh(scenario: Scenario, opts: RunOptions, out: Path, run_id: str) -> dict:
    import zenoh

    from .transport.zenoh_bus import make_config, open_session

    t0 = time.monotonic()
    prefix = f"mrta/{run_id}"
    (out / "scenario.toml").write_text(scenario.text)  # for the record
    # children read the original file when there is one, so that relative task files resolve
    src = Path(scenario.source)
    scenario_path = src if src.is_file() else out / "scenario.toml"
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    endpoint = opts.listen or f"tcp/127.0.0.1:{free_port()}"
    material = None
    if opts.secure:  # certificates and passwords made for this run, kept in its folder
        from .secure import tls_endpoint, write_material

        endpoint = tls_endpoint(endpoint)
        material = write_material(out / "secure", scenario.n, listen=endpoint)
        router_file = material.router_config
    else:
        router_file = opts.router_config or (BROKER_CONFIGS / "embedded.json5")
    conf = make_config("router", listen=[endpoint], file=router_file if router_file.exists() else None)
    if opts.users:  # the router checks logins against the same file
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(opts.users)))
    prog = Progress(scenario.chaos.rounds, scenario.n, tasks=_n_tasks(scenario), live=opts.live)
    round_walls: dict[int, list[float]] = {}
    results: dict[int, dict] = {}
    rejects = Rejects()
    q: queue.SimpleQueue = queue.SimpleQueue()
    py = [sys.executable, "-m", "node.proc"]  # = `mrta node/record`, without typer (the same options)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    procs: dict[int, subprocess.Popen | Forked] = {}
    forks: ForkServer | None = None
    robot_cpu_s: float | None = None
    restarted: dict[int, int] = {}  # robot -> exit code of its killed process
    killed_at: dict[int, int] = {}  # robot -> the round at whose start it was SIGKILLed (-1: before the start)
    recorder: subprocess.Popen | None = None
    files = []
    with open_session(conf) as session:
        subs = [
            session.declare_subscriber(f"{prefix}/event/*",
                                       lambda s: q.put(("event", (str(s.key_expr), s.payload.to_bytes())))),
            session.declare_subscriber(f"{prefix}/result/*",
                                       lambda s: q.put(("result", (str(s.key_expr), s.payload.to_bytes())))),
            session.liveliness().declare_subscriber(
                f"{prefix}/alive/robot/*",
                lambda s: q.put(("alive", (str(s.key_expr), s.kind == zenoh.SampleKind.PUT))), history=True),
        ]
        # robots and the recorder stop when this token goes (the launcher, and its router, died)
        launcher_token = session.liveliness().declare_token(f"{prefix}/alive/launcher")
        absent: dict[int, object] = {}  # robot -> the token saying it will never come
        try:
            f = open(logs / "recorder.log", "wb")
            files.append(f)
            creds = _read_users(opts.users) if opts.users else {}

            def login(user: str) -> list[str]:
                if material is not None:  # (a config file: no password on a command line)
                    return ["--config", str(material.client_config(user))]
                return ["--user", user, "--password", creds[user]] if user in creds else []

            child = _child_args(scenario_path, scenario)  # (checked once: every child gets the same)
            recorder = subprocess.Popen(
                py + ["record"] + child
                + ["--run", run_id, "--connect", endpoint, "--out", str(out / "run.mcap")] + login("recorder")
                + (["--realtime"] if opts.realtime else []),
                stdout=f, stderr=subprocess.STDOUT, env=env)
            if forks is None and _use_forkserver():
                forks = ForkServer(env)

            def spawn(k: int, rejoin: bool = False):
                path = logs / (f"robot-{k}.log" if not rejoin else f"robot-{k}-rejoined.log")
                argv = (["node", "--id", str(k)] + child
                        + ["--run", run_id, "--connect", endpoint, "--mode", opts.robot_mode,
                           "--start-timeout", str(opts.start_timeout_s)] + login(f"robot{k}")
                        + (["--realtime"] if opts.realtime else []) + (["--rejoin"] if rejoin else []))
                if forks is not None:  # forked from the server: its imports are done already
                    return forks.spawn(argv, path)
                f = open(path, "wb")
                files.append(f)
                return subprocess.Popen(py + argv, stdout=f, stderr=subprocess.STDOUT, env=env)

            # robots are started a window at a time: the next once one of those starting is up
            # (its liveliness token came) or ended. 250 robots forked at once opened their
            # sessions together, and the router, starved, dropped some (they saw the launcher go)
            waiting = list(range(scenario.n))
            up: set[int] = set()

            def start_more() -> None:
                starting = sum(1 for j, p in procs.items() if j not in up and p.poll() is None)
                while waiting and starting < START_WINDOW:
                    k = waiting.pop(0)
                    procs[k] = spawn(k)
                    starting += 1
                    if opts.kill.get(k) == -1:  # dies before the start barrier
                        procs[k].send_signal(signal.SIGKILL)
                        prog.dead.add(k)
                        killed_at[k] = -1

            start_more()
            deadline = time.monotonic() + opts.start_timeout_s + opts.finish_timeout_s
            last_ui = 0.0
            while waiting or any(p.poll() is None for p in procs.values()):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"run did not finish within {opts.start_timeout_s + opts.finish_timeout_s:.0f} s")
                try:
                    kind, payload = q.get(timeout=0.2)
                except queue.Empty:
                    kind = None
                now = time.monotonic()
                if kind == "event":
                    ev = _take_event(*payload, scenario.n, rejects)
                    if ev is not None:
                        _note_event(ev, prog, round_walls, now)
                        if ev.get("kind") == "round_start" and type(ev.get("round")) is int:
                            prog.phase = "running"
                            # K@R: robot K dies as it starts round R or, if it does not start R
                            # (a round not run, as between watch rounds, or one it is scripted
                            # dead in), the first round after R that it starts (inproc.run's
                            # kill does the same)
                            who = ev.get("node")
                            asked = opts.kill.get(who)
                            if asked is not None and 0 <= asked <= ev["round"] and who in procs \
                                    and who not in killed_at and procs[who].poll() is None:
                                procs[who].send_signal(signal.SIGKILL)
                                prog.dead.add(who)
                                killed_at[who] = ev["round"]
                            for k, r in opts.restart.items():
                                if k not in restarted and ev["round"] >= r and k in prog.dead:
                                    restarted[k] = procs[k].wait()
                                    procs[k] = spawn(k, rejoin=True)
                                    prog.dead.discard(k)
                elif kind == "result":
                    _take_result(*payload, results, scenario, rejects)
                elif kind == "alive" and payload[1]:
                    prog.started += 1
                    k = key_robot(payload[0])
                    if k is not None:
                        up.add(k)
                if waiting:
                    start_more()
                if prog.phase == "starting":
                    # a robot whose process ended before the run started will never be there:
                    # say so, so that nobody waits for it at the start barrier
                    for k, p in procs.items():
                        if k not in absent and p.poll() is not None:
                            log.warning("robot %d ended (exit %s) before the run started", k, p.returncode)
                            absent[k] = session.liveliness().declare_token(f"{prefix}/alive/absent/{k}")
                if opts.on_progress and now - last_ui > 0.1:
                    last_ui = now
                    opts.on_progress(prog)
            try:
                recorder.wait(timeout=60)
            except subprocess.TimeoutExpired:
                log.warning("recorder still running after the robots ended; stopping it")
                recorder.terminate()
                recorder.wait(timeout=30)
            while True:
                try:
                    kind, payload = q.get_nowait()
                except queue.Empty:
                    break
                if kind == "result":
                    _take_result(*payload, results, scenario, rejects)
        except BaseException:
            # interrupted (Ctrl-C, or SIGTERM: see below) or failed: every robot goes, those
            # the fork server forked whose pids were not read yet too; the recorder is asked
            # to close its log first
            if forks is not None:
                forks.kill_all()
            if recorder is not None and recorder.poll() is None:
                recorder.terminate()
                try:
                    recorder.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass
            raise
        finally:
            for tok in absent.values():
                tok.undeclare()
            launcher_token.undeclare()
            for p in list(procs.values()) + ([recorder] if recorder else []):
                if p.poll() is None:
                    p.kill()
                    p.wait()
            if forks is not None:
                forks.close()
                robot_cpu_s = forks.cpu_s()
            for f in files:
                f.close()
            for s in subs:
                s.undeclare()
    wall = time.monotonic() - t0
    codes = {k: p.returncode for k, p in procs.items()}
    dead = sorted(k for k in range(scenario.n) if k not in results)
    prog.dead, prog.phase = set(dead), "done"
    if opts.on_progress:
        opts.on_progress(prog)
    s = summary_mod.build(scenario, results, transport="zenoh", wall_s=wall, run_id=run_id, dead=dead,
                          extra={"exit_codes": {str(k): c for k, c in codes.items()},
                                 "bus_rejects": rejects.counts,
                                 **({"restarted": {str(k): {"killed_exit_code": c} for k, c in sorted(restarted.items())}}
                                    if restarted else {}),  # (--restart: over Zenoh only)
                                 "killed_at_round": {str(k): r for k, r in sorted(killed_at.items())},
                                 "recorder_exit_code": recorder.returncode if recorder else None})
    s["timing"] = _timing(round_walls, t0, s)
    # user + system CPU of the robot processes, start-up included (known when they were forked
    # from the fork server)
    s["timing"]["robot_cpu_s"] = robot_cpu_s
    return s
