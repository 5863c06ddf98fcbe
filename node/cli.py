"""The ``mrta`` command line. Commands only parse arguments and call plain functions."""

from __future__ import annotations

import json
import re
import shlex
import time
from dataclasses import replace
from pathlib import Path
from typing import NoReturn, Optional

import typer

from . import proc
from .errors import BusError, os_error_line
from .scenario import Scenario, ScenarioError, load

def _flags_show_no_type() -> None:
    """typer 0.2x prints a type beside every option, ``<bool>`` beside flags (``--force``, ``-h``)
    too, which take no value: show none there (the value options keep theirs)."""
    from typer.core import TyperOption

    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "_mrta", False):
        return

    def display_type_rich(self, ctx):
        return None if self.is_flag else shown(self, ctx)

    display_type_rich._mrta = True
    TyperOption.display_type_rich = display_type_rich


_flags_show_no_type()
app = typer.Typer(add_completion=False, no_args_is_help=True, context_settings={"help_option_names": ["-h", "--help"]},
                  help="Consensus-based multi-robot task allocation over an emulated synchronous-transmission radio.")


def _version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"mrta {__version__}")
        raise typer.Exit()


# What main() says when Ctrl-C ends a command: typer 0.2x turns the KeyboardInterrupt into exit
# code 130 before main() sees it, so the command's name and what it leaves behind are noted here.
_INTERRUPTED = {"command": "mrta", "left": ""}


@app.callback()
def _main(ctx: typer.Context, version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                                            help="Print the version and exit.")) -> None:
    """Consensus-based multi-robot task allocation over an emulated synchronous-transmission radio."""
    _INTERRUPTED.update(command=ctx.invoked_subcommand or "mrta", left="")

REPO = Path(__file__).resolve().parent.parent
DEMO = REPO / "scenarios" / "demo.toml"


MAX_BOUND_S = 86_400.0  # OR-Tools' search for the optimum: up to a day


def _fail(message: str) -> NoReturn:
    """A usage error for people: one line on stderr, exit code 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _need_file(path: Path, what: str = "a run's MCAP log") -> None:
    from analysis.log import input_problem

    if (why := input_problem(path, what)):
        _fail(why)


def _scenario(path: Path, robots: Optional[int], seed: Optional[int], **more) -> Scenario:
    try:
        return load(path).with_overrides(robots=robots, seed=seed, **more)
    except ScenarioError as e:
        _fail(str(e))


# What a run writes into its folder (node/launcher.py): beside these, logs/ (one log per process)
# and, with --secure, secure/ (node/secure.py's material)
RUN_FILES = ("run.mcap", "summary.json", "scenario.toml")
RUN_LOGS = re.compile(r"recorder\.log|robot-\d+(-rejoined)?\.log")


def _run_folder(out: Path | None, name: str, force: bool, keep: Path | None = None) -> Path:
    """Where a run goes: a fresh folder by default; an explicit one only if it holds no run
    (or with --force, which removes what the run there wrote, and nothing else; ``keep``: the
    scenario file about to run, never removed): a run is never replaced silently."""
    if out is None:
        base = Path("out") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}".replace("/", "-")
        out, k = base, 1
        while out.exists():
            k += 1
            out = base.with_name(f"{base.name}-{k}")
        return out
    if out.exists() and not out.is_dir() or any(p.exists() and not p.is_dir() for p in out.parents):
        _fail(f"--out {out}: expected a folder (for run.mcap and summary.json), and that is (or is inside) a file")
    held = [f for f in ("run.mcap", "summary.json") if (out / f).exists()]
    if held and not force:
        _fail(f"--out {out}: it already holds a run ({', '.join(held)}); give another --out, or --force to replace it")
    if held:  # (--force: the old run goes first, so that none of it is left beside the new one)
        from .secure import material_files

        old = [out / f for f in RUN_FILES if (out / f).is_file()]
        logs = out / "logs"
        old += [f for f in logs.iterdir() if RUN_LOGS.fullmatch(f.name) and f.is_file()] if logs.is_dir() else []
        old += material_files(out / "secure")
        keep = keep.resolve() if keep is not None and keep.is_file() else None
        for f in old:
            if f.resolve() != keep:
                f.unlink()
        for folder in (logs, out / "secure"):  # (a folder that holds files of the user's own stays)
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
    return out


def _link_latest(out: Path) -> None:
    """out/latest -> the newest run started with the default folder (a convenience: replaced)."""
    link = out.parent / "latest"
    try:
        if link.is_symlink() or link.exists():
            if not link.is_symlink():
                return  # (a real folder of that name: never touched)
            link.unlink()
        link.symlink_to(out.name, target_is_directory=True)
    except OSError:
        pass


def _parse_kill(items: list[str], n: int, opt: str = "--kill", rounds: int | None = None) -> dict[int, int]:
    out = {}
    for it in items:
        try:
            k, r = it.split("@")
            if int(k) in out:
                _fail(f"{opt}: robot {int(k)} given twice ({it!r}); one {opt} per robot")
            out[int(k)] = -1 if r == "start" else int(r)
            if r != "start" and out[int(k)] < 0:  # (-1 is what "start" stands for inside)
                raise ValueError
        except ValueError:
            _fail(f"{opt}: expected ROBOT@ROUND or ROBOT@start (e.g. 3@1), got {it!r}")
        if not 0 <= int(k) < n:
            _fail(f"{opt}: expected a robot id in 0..{n - 1}, got {it!r}")
        if rounds is not None and out[int(k)] >= rounds:
            _fail(f"{opt}: expected a round of the run (0..{rounds - 1}), got {it!r}: it would never happen")
    return out


@app.command()
def run(
    scenario: Path = typer.Argument(DEMO, help="Scenario TOML file."),
    robots: Optional[int] = typer.Option(None, "--robots", help="Override robots.count."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Override scenario.seed."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder for run.mcap and summary.json (default: a "
                                       "fresh out/<scenario>-<date>-<time>, linked as out/latest)."),
    force: bool = typer.Option(False, "--force", help="Replace the run already in --out."),
    transport: str = typer.Option("zenoh", "--transport", help="zenoh (a process per robot) or inproc."),
    kill: list[str] = typer.Option([], "--kill", help="External fault: SIGKILL robot K when it starts round R (K@R), "
                                   "or before the run starts (K@start). Scripted faults go in the scenario ([[faults]])."),
    restart: list[str] = typer.Option([], "--restart", help="Start a killed robot's process again (mrta node --rejoin) "
                                      "when the fleet starts round R (K@R; zenoh transport)."),
    realtime: bool = typer.Option(False, "--realtime", help="Robots pace ticks to the wall clock (as robocars do)."),
    bound_s: float = typer.Option(-1.0, "--bound", help="Seconds of OR-Tools search for the optimum beside the "
                                  "run (summary.json 'bound'); 0: none; default 2 s up to 40 tasks, else none."),
    foxglove: Optional[int] = typer.Option(None, "--foxglove", help="Serve the run live to Foxglove on this port "
                                           "(WebSocket, ws://127.0.0.1:PORT): events, robots, per-round metrics."),
    secure: bool = typer.Option(False, "--secure", help="zenoh: TLS, a random password per robot and per-robot access "
                                "control (made in OUT/secure)."),
    protocol: Optional[str] = typer.Option(None, "--protocol", help="chaos (default) or netflood (override)."),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="dbta, dbta1..dbta5, ibta, aata, pdbta, pdbta1..pdbta5, rdbta, rdbta1..rdbta5 (override)."),
    tasks: Optional[int] = typer.Option(None, "--tasks", help="Override tasks.count."),
    pattern: Optional[str] = typer.Option(None, "--pattern", help="static, continuous, spiking (override)."),
    mobility: Optional[str] = typer.Option(None, "--mobility", help="fixed (radios stay at the start positions) or "
                                           "follow (they move with the robots) (override radio.mobility)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress display."),
) -> None:
    """Run a scenario: robots, an embedded Zenoh router and a recorder; print the summary."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from analysis.summary import TABLE_HEADER, table_rows

    from .launcher import TRANSPORTS, RunOptions, check_options, launch

    if transport not in TRANSPORTS:
        _fail(f"--transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}")
    if secure and transport != "zenoh":
        _fail("--secure: a secured run is a zenoh run (robots in their own processes); drop --transport inproc")
    if bound_s != -1.0 and not 0 <= bound_s <= MAX_BOUND_S:  # (nan fails too)
        _fail(f"--bound: expected seconds in 0..{MAX_BOUND_S:g} (0: none), got {bound_s}")
    sc = _scenario(scenario, robots, seed, strategy=strategy, tasks=tasks, pattern=pattern, protocol=protocol,
                   mobility=mobility)
    given = {o: v for o, v in (("--tasks", tasks), ("--pattern", pattern)) if v is not None}
    if given and sc.chaos.app != "alloc":  # (they would be dropped without a word)
        _fail(f"{' '.join(f'{o} {v}' for o, v in given.items())} (with {scenario}): this scenario allocates no "
              f"tasks (no allocation.strategy; it runs Chaos '{sc.chaos.app}'); give --strategy too (e.g. "
              f"--strategy dbta), or leave {' and '.join(given)} out")
    if sc.protocol == "netflood" and sc.chaos.app == "alloc" and sc.allocation.kind == "aata":
        _fail("--protocol netflood: AATA over netflood is not built; use dbta or ibta")
    kills = _parse_kill(kill, sc.n, rounds=sc.chaos.rounds)
    restarts = _parse_kill(restart, sc.n, "--restart", sc.chaos.rounds)
    if any(r < 0 for r in restarts.values()):
        _fail("--restart: expected ROBOT@ROUND (e.g. 3@5)")
    bound = bound_s if bound_s >= 0 else (2.0 if sc.chaos.app == "alloc" and len(sc.task_list()) <= 40 else 0.0)
    options = RunOptions(transport=transport, kill=kills, restart=restarts, realtime=realtime, secure=secure,
                         bound_s=bound)
    try:  # (before --force removes the run in --out: a run refused replaces nothing)
        check_options(sc, options)
    except ValueError as e:
        _fail(str(e))
    fresh = out is None
    out = _run_folder(out, sc.name, force, keep=Path(sc.source))
    _INTERRUPTED["left"] = f"; the partial run is in {out}"
    console = Console(stderr=True)
    diameter = sc.hop_diameter()
    what = (f"{sc.allocation.strategy} on {sc.tasks.count} {sc.tasks.pattern} tasks, up to {sc.chaos.rounds} rounds"
            if sc.chaos.app == "alloc" else f"{sc.chaos.rounds} Chaos rounds of '{sc.chaos.app}'")
    console.print(f"[bold]{sc.name}[/]: {sc.n} robots, {what}, "
                  f"seed {sc.seed}, transport {transport}, hop diameter "
                  f"{diameter if diameter is not None else 'inf (disconnected!)'}")
    for warning in sc.warnings():
        console.print(f"[yellow]warning[/]: {sc.source}: {warning}")
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=console, disable=quiet) as bar:
        task = bar.add_task("starting", total=1.0)

        def show(p) -> None:
            if p.phase == "starting":
                desc = f"starting: {p.started}/{p.robots} robots up"
            elif p.tasks:
                desc = (f"{p.phase}: round {max(p.offs, default=0) + 1}, {p.tasks_allocated}/{p.tasks} "
                        f"tasks allocated" + (f", dead {sorted(p.dead)}" if p.dead else ""))
            else:
                r = max(p.offs, default=0)
                desc = f"{p.phase}: round {min(r + 1, p.rounds)}/{p.rounds}" + (f", dead {sorted(p.dead)}" if p.dead else "")
            # (short of 100 % until the run is over: the elapsed clock stops at 100 %)
            bar.update(task, completed=p.fraction if p.phase == "done" else min(p.fraction, 0.999),
                       description=desc)

        live = None
        if foxglove is not None:
            from .live import LiveView

            try:
                live = LiveView(sc, port=foxglove)
            except Exception as e:  # (the SDK's own error: most often the port in use)
                _fail(f"--foxglove {foxglove}: cannot serve there ({str(e).splitlines()[0][:120]}); pick another port")
            console.print(f"live view: ws://127.0.0.1:{live.port} (Foxglove: Open connection)")
        try:
            summary = launch(sc, replace(options, out=out, live=live, on_progress=show))
        except (ValueError, BusError) as e:
            _fail(str(e))
        finally:
            if live is not None:
                live.close()
    table = Table(title=f"{summary['scenario']} - {summary['robots']} robots, seed {summary['seed']}, "
                        f"{summary['transport']}")
    if summary["app"] == "alloc":
        from analysis.summary import alloc_rows

        table.add_column("metric")
        table.add_column("value", justify="right")
        for row in alloc_rows(summary):
            table.add_row(*row)
    else:
        for h in TABLE_HEADER:
            table.add_column(h, justify="right")
        for row in table_rows(summary):
            table.add_row(*row)
    Console().print(table)
    t = summary.get("timing", {})
    Console().print(f"virtual {summary['virtual_s']:.3f} s (of {summary['emulated_s']:.0f} s emulated), "
                    f"wall {summary['wall_s']:.2f} s "
                    f"(start-up {t.get('startup_s')} s, {t.get('active_ticks_per_s')} active ticks/s); "
                    f"dead robots: {summary['dead'] or 'none'}; malformed records: {summary['malformed']}")
    Console().print(f"wrote {out / 'run.mcap'} and {out / 'summary.json'}")
    if fresh:
        _link_latest(out)
    Console().print(f"next: mrta report {out / 'run.mcap'} -o {out / 'report.html'}   "
                    f"(or: mrta replay {out / 'run.mcap'} --verify)")
    rejected = summary.get("bus_rejects") or {}
    if rejected:
        Console(stderr=True).print(
            "[yellow]warning[/]: messages not from this run's robots were on the bus and dropped: "
            + ", ".join(f"{sum(v.values())} {k}" for k, v in rejected.items()) + " (bus_rejects in summary.json)")
    errors = []  # (every one said: one problem does not hide another)
    conflicts = sorted(int(k) for k in rejected.get("result (conflicting)", {}))
    if conflicts:
        errors.append(
            f"robots {conflicts} had two different well-formed results on the bus: someone else "
            "published under their keys, and the summary holds whichever came first. `mrta replay "
            f"{out / 'run.mcap'} --verify` re-executes the robots and names the forged ones; `--secure` runs keep "
            "anyone but robot k from publishing as robot k")
    if summary.get("recorder_exit_code") not in (0, None):
        errors.append(f"the recorder ended with exit code {summary['recorder_exit_code']}: "
                      f"the log may be incomplete (see {out / 'logs' / 'recorder.log'})")
    # a robot dead that no --kill asked for (or one that --restart brought back and that died again)
    asked = {k for k in kills if str(k) not in summary.get("restarted", {})}
    if unasked := sorted(set(summary["dead"]) - asked):
        errors.append(f"robot(s) {unasked} died without being asked to (see {out / 'logs'})")
    # a robot that gave up (with its result sent): 4 nothing heard for --stall-timeout, 5 no pose
    # for as long (--realtime without a driver), 6 its launcher or router gone (node.transport.zenoh_bus)
    gave_up = {int(k): c for k, c in (summary.get("exit_codes") or {}).items()
               if c not in (0, None) and int(k) not in asked and int(k) not in unasked}
    if gave_up:
        errors.append("robot(s) " + ", ".join(f"{k} (exit code {c})" for k, c in sorted(gave_up.items()))
                      + f" gave up before the run's end (4: nothing heard for the stall timeout; 5: no pose for "
                      f"as long, --realtime without a pose driver; see {out / 'logs'})")
    for e in errors:
        Console(stderr=True).print(f"[red]error[/]: {e}")
    if errors:
        raise typer.Exit(1)






def _process_command(name: str) -> None:
    """``mrta node``, ``record``, ``router``: typer commands built from the same option table as
    the launcher's fast argparse path (:data:`node.proc.OPTIONS`), so the two cannot drift."""
    import inspect

    types = {int: Optional[int], float: float, str: Optional[str], bool: bool, list: Optional[list[str]]}
    params, notes = [], {}
    for o in proc.OPTIONS[name]:
        env = f" (default: ${o.env})" if o.env else ""
        if not o.flag:
            default = typer.Argument(None, help=o.help + env, show_default=False)
        elif o.kind is bool:
            default = typer.Option(False, o.flag, help=o.help)
        else:
            default = typer.Option(... if o.required else (None if o.kind is list else o.default),
                                   *filter(None, (o.flag, o.short)),
                                   help=o.help + env + (f" One of: {', '.join(o.choices)}." if o.choices else ""),
                                   show_default=o.default is not None and o.kind is not list)
        params.append(inspect.Parameter(o.dest, inspect.Parameter.KEYWORD_ONLY, default=default))
        notes[o.dest] = types[o.kind]

    def command(**values) -> None:
        raise typer.Exit(proc.run(proc.namespace(name, values), by_hand=True))

    command.__signature__ = inspect.Signature(params)
    command.__annotations__ = notes
    command.__doc__ = proc.HELP[name]
    command.__name__ = name
    app.command(name)(command)


for _name in ("node", "record", "router"):
    _process_command(_name)


@app.command()
def replay(
    log_file: Path = typer.Argument(..., help="A run's MCAP log."),
    verify: bool = typer.Option(False, "--verify", help="Recompute every reception, re-execute every robot and check all it sent, recompute the summary; exit 1 on any difference."),
    summary: Optional[Path] = typer.Option(None, "--summary", help="summary.json to compare (default: beside the log)."),
    publish: bool = typer.Option(False, "--publish", help="Put the recorded traffic back on a Zenoh bus."),
    foxglove: Optional[int] = typer.Option(None, "--foxglove", help="Serve the run to Foxglove on this port "
                                           "(WebSocket, the channels of export-foxglove) at --speed."),
    speed: float = typer.Option(1.0, "--speed", help="With --publish or --foxglove: times real time (0 = as fast as possible)."),
    connect: list[str] = typer.Option([], "--connect", help="With --publish: Zenoh endpoint(s)."),
    run_id: Optional[str] = typer.Option(None, "--run", help="With --publish: run id for the keys (default: the recorded one)."),
    connect_timeout: float = typer.Option(proc.CONNECT_TIMEOUT.default, "--connect-timeout",
                                          help=f"With --publish: {proc.CONNECT_TIMEOUT.help[0].lower()}"
                                               f"{proc.CONNECT_TIMEOUT.help[1:]}"),
) -> None:
    """Verify a run log against the physics, or replay it on a Zenoh bus."""
    from rich.console import Console

    from analysis import replay as replay_mod
    console = Console()
    _need_file(log_file)
    if not verify and not publish and foxglove is None:
        _fail("say --verify, --publish and/or --foxglove PORT")
    if not (speed == 0 or 1e-3 <= speed <= 1e6):  # (nan fails too)
        _fail(f"--speed: expected 0 (as fast as possible) or a factor in 0.001..1000000, got {speed}")
    if foxglove is not None and not 0 <= foxglove <= 65535:
        _fail(f"--foxglove: expected a port in 0..65535 (0: any free one), got {foxglove}")
    if verify and summary is not None:
        from analysis.log import input_problem

        if (why := input_problem(summary, "a run's summary.json")):
            _fail(f"--summary {why}")
    code = 0
    if verify:
        try:
            v = replay_mod.verify(log_file, summary)
        except ValueError as e:
            _fail(str(e))
        if v.truncated and not v.damaged:
            console.print(f"[yellow]warning[/]: the log ends early ({v.truncated}); verified what it holds: "
                          f"{v.covered}")
        for why in v.problems:
            console.print(f"[red]problem[/]: {why}")
        console.print(f"{v.records} messages, {v.receptions} receptions recomputed in {v.seconds:.2f} s "
                      f"({(v.records + v.receptions) / max(v.seconds, 1e-9):,.0f} records/s); "
                      f"{len(v.mismatches)} mismatches" + (f"; {v.malformed} malformed records skipped" if v.malformed else ""))
        for m in v.mismatches[:50]:
            console.print(f"  [red]mismatch[/] {m}")
        if len(v.mismatches) > 50:
            console.print(f"  ... and {len(v.mismatches) - 50} more")
        rx = v.reexecuted
        console.print(f"re-execution of {rx.get('processes', 0)} robot processes: {rx.get('frames', 0)} frames, "
                      f"{rx.get('positions', 0)} record positions, {rx.get('receptions', 0)} receptions, "
                      f"{rx.get('events', 0)} events and {rx.get('results', 0)} results checked; "
                      + replay_mod.divergence_count(v.divergences))
        for d in v.divergences[:50]:
            console.print(f"  [red]diverges[/] {d}")
        for why in v.incomplete[:20]:
            console.print(f"  [yellow]partly[/] {why}")
        if v.summary_checked:
            console.print(f"summary: {len(v.metric_diffs)} difference{'' if len(v.metric_diffs) == 1 else 's'} from the log")
            for d in v.metric_diffs[:50]:
                console.print(f"  [red]differs[/] {d}")
        else:
            console.print("summary: no summary.json beside the log (give --summary to compare)")
        code = 0 if v.ok else 1
    if publish:
        from .wire import run_id_problem

        if not connect:
            _fail("--publish: give the bus to publish on with --connect tcp/HOST:PORT")
        if run_id is not None and (why := run_id_problem(run_id)):
            _fail(f"--run {run_id!r}: expected {why}")
        if (why := proc.out_of_range(proc.CONNECT_TIMEOUT, connect_timeout)):
            _fail(why)
        try:
            n = replay_mod.publish(log_file, connect, speed, run_id, connect_timeout_s=connect_timeout,
                                   on_open=lambda: proc.say_if_waiting("replay", connect, connect_timeout))
        except (BusError, ValueError) as e:
            _fail(str(e))
        console.print(f"published {n} messages")
    if foxglove is not None:
        from analysis import foxglove as foxglove_mod

        try:
            counts = foxglove_mod.serve(log_file, foxglove, speed, on_ready=lambda srv: console.print(
                f"serving ws://127.0.0.1:{srv.port} (Foxglove: Open connection; it starts once you subscribe) "
                f"at {speed:g}x"))
        except ValueError as e:  # (a log that is not a run's)
            _fail(str(e))
        except RuntimeError as e:  # (the SDK's: most often the port in use)
            _fail(f"--foxglove {foxglove}: cannot serve there ({str(e).splitlines()[0][:120]}); pick another port")
        console.print("served " + ", ".join(f"{n} {t}" for t, n in sorted(counts.items())))
    raise typer.Exit(code)


@app.command()
def compose(
    robots: int = typer.Option(25, "--robots", help="Robot services to declare."),
    scenario: str = typer.Option("scenarios/demo.toml", "--scenario", help="Scenario path inside the image."),
    run_id: str = typer.Option("demo", "--run", help="Run id shared by the services."),
    out: Path = typer.Option(Path("-"), "--out", "-o", help="File to write (default '-': stdout)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing file."),
    router_override: bool = typer.Option(False, "--router-override",
                                         help="Instead: the override that runs the router from the project's image "
                                              "(docker-compose.router-image.yml)."),
) -> None:
    """Print (or write with -o) the docker-compose file for a robot count (the committed one is for the default)."""
    from .deploy import compose_text, override_text

    from .wire import run_id_problem

    if not 1 <= robots <= 4096:
        _fail(f"--robots: expected an integer in 1..4096 (robots.count's range), got {robots}")
    if (why := run_id_problem(run_id)):
        _fail(f"--run {run_id!r}: expected {why}")
    text = override_text() if router_override else compose_text(robots, scenario, run_id)
    if str(out) == "-":
        typer.echo(text, nl=False)
    else:
        if out.exists() and not out.is_file():
            _fail(f"-o {out}: expected a file to write, and that is not a file")
        if out.exists() and not force and out.read_text(errors="replace") != text:
            _fail(f"-o {out}: the file exists and differs; give --force to replace it")
        out.write_text(text)
        typer.echo(f"wrote {out}" + ("" if router_override else f" ({robots} robots)"))


@app.command()
def bound(
    scenario: Path = typer.Argument(..., help="Scenario TOML with tasks (or give --tasks); its allocation "
                                    "strategy, if any, plays no part: the bound is of the tasks and the robots."),
    robots: Optional[int] = typer.Option(None, "--robots", help="Override robots.count."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Override scenario.seed."),
    tasks: Optional[int] = typer.Option(None, "--tasks", help="Override tasks.count."),
    pattern: Optional[str] = typer.Option(None, "--pattern", help="static, continuous, spiking (override)."),
    time_limit: float = typer.Option(10.0, "--time-limit", help="Seconds of OR-Tools search after the greedy start."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """The offline optimum of a scenario's allocation: best known min-makespan routes (OR-Tools) and a lower bound."""
    import json as json_mod

    from analysis.bound import of_scenario

    sc = _scenario(scenario, robots, seed, tasks=tasks, pattern=pattern)
    if not sc.task_list():
        _fail(f"{scenario}: no tasks to allocate (its [tasks] makes none): give --tasks N")
    if not 0 < time_limit <= MAX_BOUND_S:  # (nan fails too)
        _fail(f"--time-limit: expected seconds > 0 and <= {MAX_BOUND_S:g}, got {time_limit}")
    b = of_scenario(sc, time_limit)
    if as_json:
        typer.echo(json_mod.dumps({**b.as_dict(), "routes": b.routes}))
        return
    typer.echo(f"{sc.name}: {b.robots} robots, {b.tasks} {sc.tasks.pattern} tasks, seed {sc.seed}\n"
               f"best known makespan {b.optimal_makespan_s:.1f} s ({b.method}; greedy {b.greedy_makespan_s:.1f} s), "
               f"lower bound {b.lower_bound_s:.1f} s: at most {b.gap_bound_pct:.1f} % above the optimum; "
               f"solved in {b.solver_s:.1f} s")


@app.command("secure-config")
def secure_config_cmd(
    robots: int = typer.Option(25, "--robots", help="Robots to make logins for (robot0 .. robotN-1, and recorder)."),
    out_dir: Path = typer.Option(Path("secure"), "-o", "--out", help="Folder to write (made private, mode 0700)."),
    host: list[str] = typer.Option([], "--host", help="Name or address robots reach the router by (repeatable; "
                                   "default: localhost, 127.0.0.1 and router, the compose service)."),
    listen: str = typer.Option("tls/0.0.0.0:7447", "--listen", help="The router's TLS endpoint."),
    force: bool = typer.Option(False, "--force", help="Replace the passwords and certificates of an existing folder."),
) -> None:
    """Write a secured deployment: TLS certificates, a random password per robot, router and client configs."""
    from .secure import material_files, write_material

    if not 1 <= robots <= 4096:
        _fail(f"--robots: expected an integer in 1..4096 (robots.count's range), got {robots}")
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"-o {out_dir}: expected a folder to write, and that is a file")
    if (out_dir / "users.txt").exists() and not force:
        _fail(f"{out_dir} already holds passwords and certificates; give --force to replace them")
    if out_dir.is_dir() and not (out_dir / "users.txt").exists() and any(out_dir.iterdir()):
        _fail(f"-o {out_dir}: the folder holds other files (it would be made private, 0700); give an empty or new one")
    proto, _, addr = listen.partition("/")
    host_part, _, port = addr.rpartition(":")
    if proto != "tls" or not host_part or not port.isdigit() or not 1 <= int(port) <= 65535:
        _fail(f"--listen: expected a tls/HOST:PORT endpoint (port 1..65535), got {listen!r}")
    if force:  # (the old client configs of robots beyond --robots would keep stale passwords)
        for old in material_files(out_dir):
            old.unlink()
    m = write_material(out_dir, robots, hosts=host or ["localhost", "127.0.0.1", "router"], listen=listen)
    typer.echo(f"wrote {m.folder}: router.json5, users.txt, ca.pem, router-cert.pem, router-key.pem and a client "
               f"config per user ({robots} robots + recorder)\n"
               f"router:  mrta router --config {shlex.quote(str(m.router_config))}\n"
               f"robot k: mrta node SCENARIO --id K --connect tls/HOST:{port} --config "
               f"{shlex.quote(str(m.client_config('robotK')))}")


@app.command()
def sweep(
    out: Path = typer.Option(Path("out/sweep.csv"), "--out", "-o", help="CSV table to append to (resumable)."),
    strategies: str = typer.Option("dbta,ibta,aata", "--strategies", help="Comma-separated strategies."),
    patterns: str = typer.Option("static,spiking,continuous", "--patterns", help="Comma-separated patterns."),
    tasks: str = typer.Option("10..140:10", "--tasks", help="Task counts: N, N,M,... or LO..HI[:STEP]."),
    seeds: str = typer.Option("1..15", "--seeds", help="Seeds: N, N,M,... or LO..HI."),
    robots: int = typer.Option(25, "--robots", help="Robots in every cell."),
    jobs: Optional[int] = typer.Option(None, "--jobs", help="Worker processes (default: all cores)."),
    protocols: str = typer.Option("chaos", "--protocols", help="chaos and/or netflood (asyn-DBTA), comma-separated."),
    mobility: str = typer.Option("fixed", "--mobility", help="fixed and/or follow (radios move with the robots), "
                                 "comma-separated."),
    ranges: str = typer.Option("", "--ranges", help="Radio ranges in metres, comma-separated (the interference "
                               "range scales with each); empty: the scenario's."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="A Dask distributed scheduler "
                                            "(tcp://HOST:8786): its workers run the cells (default: a local pool)."),
    transport: str = typer.Option("inproc", "--transport", help="inproc, or zenoh: each cell as robot processes "
                                  "over Zenoh (slower; for spot checks)."),
) -> None:
    """Run the paper's experiment grid in-process on all cores (or a Dask cluster); a finished cell is never rerun."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from analysis import sweep as sweep_mod
    from node.mobility import MOBILITY
    from node.scenario import PATTERNS, PROTOCOLS, STRATEGIES

    def choices(text: str, allowed, opt: str, what: str) -> list[str]:
        out = list(dict.fromkeys(x for x in text.split(",") if x))  # (each once)
        for x in out:
            if x not in allowed:
                _fail(f"{opt}: unknown {what} {x!r} (expected: {', '.join(allowed)})")
        return out

    if jobs is not None and jobs < 1:
        _fail(f"--jobs: expected at least 1 worker process, got {jobs}")
    strat = choices(strategies, [x for x in STRATEGIES if x != "none"], "--strategies", "strategy")
    pats = choices(patterns, [x for x in PATTERNS if x != "explicit"], "--patterns", "pattern")
    protos = choices(protocols, PROTOCOLS, "--protocols", "protocol")
    if "netflood" in protos and "aata" in strat:
        _fail("--protocols netflood: AATA over netflood is not built; leave aata out")
    mobs = choices(mobility, MOBILITY, "--mobility", "mobility")
    if transport not in sweep_mod.TRANSPORTS:
        _fail(f"--transport: expected one of {', '.join(sweep_mod.TRANSPORTS)}, got {transport!r}")
    if "follow" in mobs and "netflood" in protos:
        _fail("--mobility follow: moving radios are built for Chaos runs; leave netflood out")
    try:
        rngs = list(dict.fromkeys(float(x) for x in ranges.split(",") if x.strip())) or [None]
    except ValueError:
        _fail(f"--ranges: expected metres, comma-separated (e.g. 25,100,300), got {ranges!r}")
    try:  # what each cell will do, checked before any runs (a worker's error would stop the pool)
        for p in pats:
            base = load(sweep_mod.scenario_path(p))
            for r in rngs:
                if r is not None:
                    base.with_overrides(range_m=r)
    except ScenarioError as e:
        _fail(f"--ranges: expected distances > 0 m ({e.field}: {e.expected}), got {ranges!r}")
    try:  # (each value once; a grid too big for a sweep is refused before it is made)
        counts, seed_list = sweep_mod.values(tasks, "--tasks"), sweep_mod.values(seeds, "--seeds")
        cells = [c for p in protos for c in sweep_mod.grid(strat, pats, counts, seed_list, robots, protocol=p,
                                                           mobility=mobs, ranges=rngs)]
    except sweep_mod.SweepError as e:
        _fail(str(e))
    console = Console()
    with Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), console=console) as bar:
        task = bar.add_task("sweep", total=None)

        def on_row(k: int, n: int, row: dict) -> None:
            bar.update(task, completed=k, total=n)

        notes: list[str] = []
        try:
            ran, skipped = sweep_mod.sweep(cells, out, jobs, on_row, scheduler=scheduler, transport=transport,
                                           notes=notes)
        except sweep_mod.SweepError as e:
            _fail(str(e))
    for n in notes:
        console.print(f"[yellow]note[/]: {n}")
    console.print(f"{ran} cells run, {skipped} already in {out}" + (f" (on {scheduler})" if scheduler else ""))


@app.command()
def figures(
    results: Path = typer.Argument(..., help="A sweep's CSV table."),
    out: Path = typer.Option(Path("out/figures"), "--out", "-o", help="Folder for the PNG and SVG files."),
) -> None:
    """The paper's figures from a sweep table (PNG and SVG)."""
    from analysis import figures as figures_mod

    _need_file(results, "a sweep's CSV table")
    if out.exists() and not out.is_dir():
        _fail(f"-o {out}: expected a folder for the figures, and that is a file")
    notes: list[str] = []
    try:
        paths = figures_mod.make(results, out, notes)
    except (ValueError, KeyError) as e:
        _fail(str(e) if str(e).startswith(f"{results}:") else f"{results}: {e}")
    for p in paths:
        typer.echo(str(p))
    for n in notes:
        typer.echo(f"left out: {n}")


@app.command()
def report(
    log_file: Path = typer.Argument(..., help="A run's MCAP log."),
    out: Path = typer.Option(Path("report.html"), "--out", "-o", help="HTML file to write."),
) -> None:
    """One self-contained HTML page: topology, timeline, allocation map, metrics."""
    from analysis import report as report_mod

    _need_file(log_file)
    try:
        typer.echo(str(report_mod.write(log_file, out)))
    except ValueError as e:
        _fail(str(e))


@app.command("export-foxglove")
def export_foxglove(
    log_file: Path = typer.Argument(..., help="A run's MCAP log."),
    out: Path = typer.Argument(..., help="MCAP file to write."),
) -> None:
    """The run for Foxglove: a 3D scene (robots, tasks, links, routes), Log messages and per-round metrics with
    Foxglove's schemas, and the raw traffic as JSON (open with docs/foxglove-layout.json)."""
    from analysis import foxglove

    _need_file(log_file)
    try:
        counts = foxglove.export(log_file, out)
    except ValueError as e:
        _fail(str(e))
    typer.echo(f"wrote {out}: " + ", ".join(f"{n} {t}" for t, n in sorted(counts.items())))


@app.command()
def bench(
    scenario: Path = typer.Argument(DEMO, help="Scenario TOML file to measure."),
    robots: Optional[int] = typer.Option(None, "--robots", help="Override robots.count."),
    repeat: int = typer.Option(3, "--repeat", help="Runs per transport."),
    out: Path = typer.Option(Path("out/bench"), "--out", help="Folder for the measured runs' logs."),
    transport: list[str] = typer.Option(["zenoh", "inproc"], "--transport", help="Transport to measure (repeatable)."),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as JSON too."),
    replay_log: Optional[Path] = typer.Option(None, "--replay", help="Instead: replay verification speed on this log."),
    realtime: bool = typer.Option(False, "--realtime", help="Instead: how closely --realtime robots keep wall time."),
    mobility: Optional[str] = typer.Option(None, "--mobility", help="fixed or follow (override radio.mobility)."),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="Override allocation.strategy."),
) -> None:
    """Performance figures: active ticks/s, whole-run wall time, start-up, per transport."""
    from rich.console import Console
    from rich.table import Table

    from .launcher import TRANSPORTS

    if repeat < 1:
        _fail(f"--repeat: expected at least 1 run, got {repeat}")
    for t in transport:
        if t not in TRANSPORTS:
            _fail(f"--transport: expected one of {', '.join(TRANSPORTS)}, got {t!r}")
    if out.exists() and not out.is_dir():
        _fail(f"--out {out}: expected a folder (for the measured runs' logs), and that is a file")
    if replay_log is not None:
        from analysis.replay import verify

        _need_file(replay_log)
        try:
            runs = [verify(replay_log) for _ in range(repeat)]
        except ValueError as e:
            _fail(str(e))
        best = min(runs, key=lambda v: v.seconds)
        Console().print(f"replay --verify of {replay_log}: {best.records} messages + {best.receptions} receptions; "
                        f"best of {repeat}: {best.seconds:.3f} s = {best.records / best.seconds:,.0f} messages/s, "
                        f"{(best.records + best.receptions) / best.seconds:,.0f} records/s "
                        f"(all: {', '.join(f'{v.seconds:.3f}' for v in runs)} s); ok={best.ok}")
        return

    from .bench import run_bench, table_rows

    sc = _scenario(scenario, robots, None, mobility=mobility, strategy=strategy)
    if realtime:
        from .launcher import RunOptions, launch

        for i in range(repeat):
            s = launch(sc, RunOptions(out=out / f"realtime-{i}", transport="zenoh", realtime=True))
            rt = s.get("realtime", {}).values()
            Console().print(
                f"realtime run {i}: {sc.n} robots, {s['emulated_s']:.2f} virtual s in {s['wall_s']:.2f} wall s "
                f"(start-up {s['timing']['startup_s']} s); ticks paced {sum(r['ticks'] for r in rt)}, overruns "
                f"{sum(r['overruns'] for r in rt)} (late by more than {max(r['tolerance_ms'] for r in rt)} ms), "
                f"worst lag {max(r['max_lag_ms'] for r in rt):.1f} ms, mean lag "
                f"{sum(r['mean_lag_ms'] for r in rt) / max(1, len(rt)):.2f} ms")
        return
    rows = run_bench(sc, transports=transport, repeat=repeat, out=out)
    table = Table(title=f"mrta bench: {sc.name}, {sc.n} robots, {sc.chaos.rounds} rounds, {repeat} runs each")
    # (one row per figure, a column per transport: 13 columns of figures did not fit 80 columns)
    table.add_column("figure (median of the runs)")
    for r in rows:
        table.add_column(r["transport"], justify="right")
    for row in table_rows(rows):
        table.add_row(*row)
    Console().print(table)
    if as_json:
        print(json.dumps(rows, indent=2))


def main() -> None:
    """The console script. Usage errors (a bad value, an unknown option) are one line on stderr,
    exit code 2, as every other error of ours."""
    import sys

    usage_errors = []  # typer 0.2x raises its own copy of click's; older typers, click's
    for where in ("typer._click.exceptions", "click.exceptions"):
        try:
            usage_errors.append(__import__(where, fromlist=["UsageError"]).UsageError)
        except ImportError:
            pass
    try:
        code = app(prog_name="mrta", standalone_mode=False)
    except tuple(usage_errors) as e:
        where = f"{e.ctx.command_path}: " if getattr(e, "ctx", None) is not None else ""
        typer.echo(f"error: {where}{e.format_message() or 'give a command'} (see -h)", err=True)
        sys.exit(2)
    except (typer.Abort, KeyboardInterrupt):  # (outside a command: typer returns 130 for one inside)
        code = 130
    except OSError as e:  # a file or folder that cannot be read or written (what the user named, mostly)
        typer.echo(os_error_line(e), err=True)
        sys.exit(1)
    if code == 130:  # Ctrl-C: one line (the command's own name, and where what it did is)
        typer.echo(f"{_INTERRUPTED['command']}: interrupted{_INTERRUPTED['left']}", err=True)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
