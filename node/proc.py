"""Entry points of the long-running processes: ``mrta node`` (one robot), ``mrta record`` and
``mrta router``.

Their options are one table (:data:`OPTIONS`) with two front ends: the typer app's commands
(:mod:`node.cli`, what people type, with the help style of every other command) and argparse
for the processes the launcher starts (``python -m node.proc node ...``), which so skip typer's
import: 25 of them start at once on a small machine (and on a Raspberry Pi).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any, NamedTuple

from .errors import BusError
from .scenario import ScenarioError, load

COMMANDS = ("node", "record", "router")
CONNECT_TIMEOUT_S = 60.0  # how long opening a session retries the router's endpoints (--connect-timeout)


class Opt(NamedTuple):
    """One option of a process command, for both front ends: ``mrta node`` etc. (the typer app,
    :mod:`node.cli`) and the launcher's children (``python -m node.proc``, argparse: fast)."""
    flag: str  # "--id"; "" for the positional scenario
    dest: str
    kind: type  # int, float, str, bool (a flag) or list (repeatable)
    default: Any
    help: str
    env: str | None = None  # where the default comes from, if set
    choices: tuple[str, ...] | None = None
    required: bool = False
    short: str | None = None  # a one-letter alias, e.g. "-c"


COMMON = (
    Opt("", "scenario", str, None, "Scenario TOML file.", env="MRTA_SCENARIO"),
    Opt("--connect", "connect", list, None, "Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; "
        "default: $MRTA_CONNECT, comma-separated)."),
    Opt("--run", "run_id", str, None, "Run id shared by every process (default: the scenario name).", env="MRTA_RUN"),
    Opt("--user", "user", str, None, "Zenoh user name (secured routers).", env="MRTA_USER"),
    Opt("--password", "password", str, None, "Zenoh password.", env="MRTA_PASSWORD"),
    Opt("--robots", "robots", int, None, "Override robots.count."),
    Opt("--seed", "seed", int, None, "Override scenario.seed."),
    Opt("--strategy", "strategy", str, None, "Override allocation.strategy."),
    Opt("--tasks", "tasks", int, None, "Override tasks.count."),
    Opt("--pattern", "pattern", str, None, "Override tasks.pattern."),
    Opt("--mobility", "mobility", str, None, "Override radio.mobility (fixed or follow)."),
    Opt("--protocol", "protocol", str, None, "Override scenario.protocol (chaos, netflood)."),
    Opt("--range-m", "range_m", float, None, "Override radio.range_m (the interference range scales with it)."),
    Opt("--watch-every-rounds", "watch_every_rounds", int, None,
        "Override membership.watch_every_rounds (0: no watch rounds once allocation is over)."),
    Opt("--config", "config", str, None, "Zenoh JSON5 config file (see broker-configs/; a secured run's "
        "<user>.json5 carries the login and CA)."),
    Opt("--mode", "mode", str, "client", "Zenoh session mode.", choices=("client", "peer")),
    Opt("--connect-timeout", "connect_timeout", float, CONNECT_TIMEOUT_S,
        "Seconds to keep retrying the endpoints when the router is not up yet."),
)
CONNECT_TIMEOUT = next(o for o in COMMON if o.dest == "connect_timeout")  # (mrta replay --publish has it too)
# the options that change the scenario: Scenario.with_overrides' parameters, by the same names
OVERRIDES = ("robots", "seed", "strategy", "tasks", "pattern", "protocol", "mobility", "range_m", "watch_every_rounds")


def scenario_of(args: argparse.Namespace):
    """The scenario a process runs: its file with the overrides it was given."""
    try:
        return load(args.scenario).with_overrides(**{k: getattr(args, k) for k in OVERRIDES})
    except ScenarioError as e:
        if e.source != "--ranges":  # (with_overrides names the sweep's option for a range)
            raise
        raise ScenarioError("--range-m", e.field, e.expected, e.got) from None


OPTIONS = {
    "node": (Opt("--id", "id", str, None, "Robot id, 0-based.", env="MRTA_ID"), *COMMON,
             Opt("--start-timeout", "start_timeout", float, 120.0, "Seconds to wait for every participant."),
             Opt("--stall-timeout", "stall_timeout", float, 120.0, "Seconds without any message before giving up."),
             Opt("--realtime", "realtime", bool, False, "Pace ticks to the wall clock; drive a real robot: goals out "
                 "on cmd/<id>, poses in on pose/<id>."),
             Opt("--arrive-m", "arrive_m", float, 1.0, "With --realtime: a task is reached within this distance (m)."),
             Opt("--rejoin", "rejoin", bool, False, "The run is already going (this robot died and is started "
                 "again): no start barrier; its neighbours take it back and it joins at the next round, with no "
                 "memory.")),
    "record": (*COMMON, Opt("--out", "out", str, None, "MCAP file to write.", required=True),
               Opt("--realtime", "realtime", bool, False, "The run's robots are --realtime (said in the log's "
                   "metadata: replay cannot re-execute robots that drove real robots).")),
    "router": (Opt("--config", "config", str, None, "Zenoh JSON5 config (see broker-configs/; -c as for zenohd, "
                   "so a compose file's router command serves both).", short="-c"),
               Opt("--listen", "listen", list, [], "Listen endpoint (repeatable).")),
}
HELP = {"node": "One robot process on a Zenoh bus (what the launcher starts; what a robocar runs).",
        "record": "The recorder process: every message of a run into one MCAP file.",
        "router": "A Zenoh router in this process (where no zenohd is at hand), from a broker-configs file."}


def _env(name: str | None, default=None):
    return (os.environ.get(name) if name else None) or default


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="mrta")
    sub = top.add_subparsers(dest="command", required=True)
    for name, opts in OPTIONS.items():
        p = sub.add_parser(name, help=HELP[name])
        for o in opts:
            if not o.flag:
                p.add_argument(o.dest, nargs="?", default=_env(o.env, o.default), help=o.help)
            elif o.kind is bool:
                p.add_argument(o.flag, dest=o.dest, action="store_true", help=o.help)
            elif o.kind is list:
                p.add_argument(o.flag, dest=o.dest, action="append", default=o.default, metavar="ENDPOINT",
                               help=o.help)
            else:
                p.add_argument(*filter(None, (o.short, o.flag)), dest=o.dest, type=o.kind, default=_env(o.env, o.default), choices=o.choices,
                               required=o.required, help=o.help)
    return top


def namespace(command: str, values: dict[str, Any]) -> argparse.Namespace:
    """The arguments of ``command`` from already-parsed values (the typer front end), the
    environment filling what was not given, as argparse's defaults do."""
    out = {"command": command}
    for o in OPTIONS[command]:
        v = values.get(o.dest)
        out[o.dest] = _env(o.env, o.default) if v is None and o.env else (o.default if v is None else v)
    return argparse.Namespace(**out)


def main(argv: list[str]) -> int:
    return run(parser().parse_args(argv))


def run(args: argparse.Namespace, by_hand: bool = False) -> int:
    """``by_hand``: started from the ``mrta`` app (a person, a compose service), which says
    when the process waits for its router, and says Ctrl-C itself (as for every command)."""
    try:
        return _run(args, by_hand)
    except BusError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line, not a traceback
        if by_hand:
            raise
        print(f"{args.command}: interrupted", file=sys.stderr)
        return 130


def say_if_waiting(who: str, connect: list[str], timeout_s: float) -> None:
    """One line on stderr when no router answers yet at any of ``connect``: opening the session
    then retries them for up to ``timeout_s`` (--connect-timeout), which would otherwise be
    silence. Only TCP and TLS endpoints can be asked; with any other, nothing is said."""
    from .transport.zenoh_bus import _reachable

    if connect and all(e.startswith(("tcp/", "tls/")) for e in connect) and not any(map(_reachable, connect)):
        print(f"{who}: waiting up to {timeout_s:g} s for a router at {', '.join(connect)} (--connect-timeout)",
              file=sys.stderr, flush=True)


# the options' ranges (finite; nan fails too): seconds, metres
LIMITS = {"connect_timeout": (3600.0, "seconds"), "start_timeout": (86_400.0, "seconds"),
          "stall_timeout": (86_400.0, "seconds"), "arrive_m": (1e6, "metres")}


def out_of_range(o: Opt, v) -> str | None:
    """What is wrong with ``v`` for option ``o`` by :data:`LIMITS`, or None."""
    if o.dest in LIMITS:
        hi, unit = LIMITS[o.dest]
        if not 0 < v <= hi:
            return f"{o.flag}: expected {unit} > 0 and <= {hi:g}, got {v}"
    return None


def bad_option(args: argparse.Namespace) -> str | None:
    """What is wrong with a process command's options (the typer front end does not enforce
    choices or ranges; argparse only types), or None."""
    for o in OPTIONS[args.command]:
        v = getattr(args, o.dest, None)
        if v is None:
            continue
        if o.choices and v not in o.choices:
            return f"{o.flag}: expected one of {', '.join(o.choices)}, got {v!r}"
        if (why := out_of_range(o, v)):
            return why
    if args.command != "router" and (args.user is None) != (args.password is None):
        given, missing = ("--user", "--password") if args.password is None else ("--password", "--user")
        return (f"{given} without {missing}: give both (or $MRTA_USER and $MRTA_PASSWORD), or neither and a "
                "--config that carries the login")
    return None


def _run(args, by_hand: bool = False) -> int:
    why = bad_option(args)
    if why is not None:
        print(f"error: {why}", file=sys.stderr)
        return 2
    if args.command == "router":
        from .deploy import run_router

        return run_router(args.config, args.listen)
    if args.scenario is None:
        print("error: a scenario file is needed (argument or $MRTA_SCENARIO)", file=sys.stderr)
        return 2
    if args.connect is None:
        args.connect = [e for e in (_env("MRTA_CONNECT") or "").split(",") if e]
    if args.command == "node":
        if args.id is None:
            print("error: --id (or $MRTA_ID) is needed", file=sys.stderr)
            return 2
        try:
            args.id = int(args.id)
        except ValueError:
            print(f"error: --id: expected an integer, got {args.id!r}", file=sys.stderr)
            return 2
    try:
        sc = scenario_of(args)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from .transport.zenoh_bus import make_config, run_recorder, run_robot
    from .wire import run_id_of, run_id_problem

    run_id = args.run_id or run_id_of(sc.name)
    if (why := run_id_problem(run_id)):
        print(f"error: --run {run_id!r}: expected {why}", file=sys.stderr)
        return 2
    if args.command == "node" and not 0 <= args.id < sc.n:
        print(f"error: --id: expected a robot id in 0..{sc.n - 1}, got {args.id}", file=sys.stderr)
        return 2
    if args.command == "record":
        out = Path(args.out)
        if out.exists() and not out.is_file():
            print(f"error: --out {out}: expected an MCAP file to write, and that is not a file", file=sys.stderr)
            return 2
    conf = make_config(args.mode, connect=args.connect, file=args.config,
                       connect_timeout_ms=int(args.connect_timeout * 1000), user=args.user, password=args.password)
    if by_hand:
        say_if_waiting(args.command, args.connect, args.connect_timeout)
    if args.command == "node":
        logging.basicConfig(level=logging.INFO, format=f"robot {args.id}: %(levelname)s %(message)s")
        return run_robot(sc, args.id, run_id, conf, start_timeout_s=args.start_timeout,
                         stall_timeout_s=args.stall_timeout, realtime=args.realtime, arrive_m=args.arrive_m,
                         rejoin=args.rejoin)
    logging.basicConfig(level=logging.INFO, format="recorder: %(levelname)s %(message)s")

    def keep_old() -> None:  # (once connected: see run_recorder)
        if out.exists():  # a log is never replaced silently: the one there is kept beside, renamed
            kept = next(out.with_name(f"{out.name}.{k}") for k in range(1, 1 << 30)
                        if not out.with_name(f"{out.name}.{k}").exists())
            out.rename(kept)
            logging.warning("--out %s existed: kept as %s", out, kept)
        out.parent.mkdir(parents=True, exist_ok=True)

    return run_recorder(sc, run_id, conf, args.out, {"transport": "zenoh", **({"realtime": "true"} if args.realtime else {})},
                        prepare=keep_old)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
