"""Entry points of the long-running processes: ``mrta node`` (one robot) and ``mrta record``.

They are parsed with argparse, not typer, so that a robot process starts in a tenth of the
time: 25 of them start at once on a small machine (and on a Raspberry Pi). ``mrta`` dispatches
here before importing anything heavy (see :mod:`node.entry`).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from .errors import BusError
from .scenario import ScenarioError, load

COMMANDS = ("node", "record", "router")


def _env(name: str, default=None):
    return os.environ.get(name) or default


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=_env("MRTA_SCENARIO"),
                   help="scenario TOML file (default: $MRTA_SCENARIO)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; default: $MRTA_CONNECT, "
                        "comma-separated)")
    p.add_argument("--run", dest="run_id", default=_env("MRTA_RUN"),
                   help="run id shared by every process (default: $MRTA_RUN, else the scenario name)")
    p.add_argument("--user", default=_env("MRTA_USER"), help="Zenoh user name (secured routers; default: $MRTA_USER)")
    p.add_argument("--password", default=_env("MRTA_PASSWORD"), help="Zenoh password (default: $MRTA_PASSWORD)")
    p.add_argument("--robots", type=int, default=None, help="override robots.count")
    p.add_argument("--seed", type=int, default=None, help="override scenario.seed")
    p.add_argument("--strategy", default=None, help="override allocation.strategy")
    p.add_argument("--tasks", type=int, default=None, help="override tasks.count")
    p.add_argument("--pattern", default=None, help="override tasks.pattern")
    p.add_argument("--mobility", default=None, help="override radio.mobility (fixed or follow)")
    p.add_argument("--protocol", default=None, help="override scenario.protocol (chaos, netflood)")
    p.add_argument("--config", default=None, help="Zenoh JSON5 config file (see broker-configs/)")
    p.add_argument("--mode", default="client", choices=("client", "peer"), help="Zenoh session mode")
    p.add_argument("--connect-timeout", type=float, default=60.0,
                   help="seconds to keep retrying the endpoints when the router is not up yet")


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="mrta")
    sub = top.add_subparsers(dest="command", required=True)
    n = sub.add_parser("node", help="one robot process on a Zenoh bus (what the launcher starts; what a robocar runs)")
    n.add_argument("--id", type=int, default=_env("MRTA_ID"), help="robot id, 0-based (default: $MRTA_ID)")
    _common(n)
    n.add_argument("--start-timeout", type=float, default=120.0, help="seconds to wait for every participant")
    n.add_argument("--stall-timeout", type=float, default=120.0, help="seconds without any message before giving up")
    n.add_argument("--realtime", action="store_true",
                   help="pace ticks to the wall clock; drive a real robot: goals out on cmd/<id>, poses in on pose/<id>")
    n.add_argument("--arrive-m", type=float, default=1.0, help="with --realtime: a task is reached within this distance")
    n.add_argument("--rejoin", action="store_true",
                   help="the run is already going (this robot died and is started again): no start barrier; its "
                        "neighbours take it back and it joins at the next round, with no memory")
    r = sub.add_parser("record", help="the recorder process: every message of a run into one MCAP file")
    _common(r)
    r.add_argument("--out", required=True, help="MCAP file to write")
    r.add_argument("--realtime", action="store_true",
                   help="the run's robots are --realtime (said in the log's metadata: replay cannot re-execute "
                        "robots that drove real robots)")
    z = sub.add_parser("router", help="a Zenoh router in this process (where no zenohd is at hand)")
    z.add_argument("--config", default=None, help="Zenoh JSON5 config (see broker-configs/)")
    z.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="listen endpoint (repeatable)")
    return top


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    try:
        return _run(args)
    except BusError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: one line, not a traceback
        print(f"{args.command}: interrupted", file=sys.stderr)
        return 130


def _run(args) -> int:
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
        sc = load(args.scenario).with_overrides(robots=args.robots, seed=args.seed, strategy=args.strategy,
                                                tasks=args.tasks, pattern=args.pattern, protocol=args.protocol,
                                                mobility=args.mobility)
    except ScenarioError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from .transport.zenoh_bus import make_config, run_recorder, run_robot

    run_id = args.run_id or sc.name
    if args.command == "node":
        if not 0 <= args.id < sc.n:
            print(f"error: --id: expected a robot id in 0..{sc.n - 1}, got {args.id}", file=sys.stderr)
            return 2
        logging.basicConfig(level=logging.INFO, format=f"robot {args.id}: %(levelname)s %(message)s")
        return run_robot(sc, args.id, run_id, make_config(args.mode, connect=args.connect, file=args.config,
                                   connect_timeout_ms=int(args.connect_timeout * 1000),
                                   user=args.user, password=args.password),
                         start_timeout_s=args.start_timeout, stall_timeout_s=args.stall_timeout,
                         realtime=args.realtime, arrive_m=args.arrive_m, rejoin=args.rejoin)
    logging.basicConfig(level=logging.INFO, format="recorder: %(levelname)s %(message)s")
    return run_recorder(sc, run_id, make_config(args.mode, connect=args.connect, file=args.config,
                                   connect_timeout_ms=int(args.connect_timeout * 1000),
                                   user=args.user, password=args.password), args.out,
                        {"transport": "zenoh", **({"realtime": "true"} if args.realtime else {})})
