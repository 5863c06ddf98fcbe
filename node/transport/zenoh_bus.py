"""The Zenoh transport: each robot, and the recorder, is its own OS process on a Zenoh bus.

Key space (``<run>`` is a run id, so that runs never hear each other)::

    mrta/<run>/air/<k>          air records of robot k (express, congestion control BLOCK)
    mrta/<run>/rx/<k>           robot k's reception reports
    mrta/<run>/event/<k>        robot k's protocol events (JSON)
    mrta/<run>/result/<k>       robot k's final result (JSON)
    mrta/<run>/ack/<k>          the recorder's receipt of robot k's result
    mrta/<run>/alive/robot/<k>  liveliness token of robot k
    mrta/<run>/alive/recorder   liveliness token of the recorder

A robot subscribes only to the air keys of its interference neighbours (traffic grows with
N x degree, not N^2). It starts once every expected token is present (never after a sleep);
a robot token that disappears before its owner finished is a crash, and its neighbours stop
waiting for it. A robot leaves only when its neighbours have finished and the recorder has its
result, so that no graceful exit can be mistaken for a crash.

Pitfalls honoured (DESIGN.md section 10): no fork after a session exists (children are fresh
interpreters); every session closed; BLOCK congestion control on radio records; subscriber
callbacks only enqueue bytes, all work happens in the robot's own loop.
"""

from __future__ import annotations

import json
import logging
import queue
import signal
import time
from pathlib import Path

import zenoh

from ..robot import Robot
from ..recorder import McapRecorder
from ..scenario import Scenario

log = logging.getLogger(__name__)

AIR, ALIVE, GONE, ACK, MSG = range(5)
ROBOT_TOPICS = ("air", "rx", "event", "result")


class StartTimeout(RuntimeError):
    pass


def make_config(mode: str, connect: list[str] | tuple = (), listen: list[str] | tuple = (),
                file: str | Path | None = None) -> zenoh.Config:
    """One place builds every Zenoh config: a broker-configs file (optional) plus overrides."""
    conf = zenoh.Config.from_file(str(file)) if file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _alive_key(prefix: str, who: str) -> str:
    return f"{prefix}/alive/{who}"


def _expected_tokens(prefix: str, n: int) -> set[str]:
    return {_alive_key(prefix, f"robot/{k}") for k in range(n)} | {_alive_key(prefix, "recorder")}


def _robot_of(key: str) -> int | None:
    parts = key.rsplit("/", 2)
    if len(parts) == 3 and parts[1] == "robot" and parts[2].isdigit():
        return int(parts[2])
    return None


def _wait_start(q: queue.SimpleQueue, expected: set[str], timeout_s: float, on_item) -> None:
    present: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while not expected <= present:
        left = deadline - time.monotonic()
        if left <= 0:
            missing = sorted(expected - present)
            raise StartTimeout(f"gave up after {timeout_s:.0f} s waiting for {len(missing)} participants: "
                               f"{', '.join(m.rsplit('/alive/', 1)[1] for m in missing[:8])}")
        try:
            item = q.get(timeout=left)
        except queue.Empty:
            continue
        if item[0] == ALIVE:
            present.add(item[1])
        elif item[0] == GONE:
            present.discard(item[1])
        else:
            on_item(item)


def run_robot(scenario: Scenario, node: int, run_id: str, conf: zenoh.Config, *,
              start_timeout_s: float = 120.0, stall_timeout_s: float = 120.0) -> int:
    """Body of ``mrta node``: one robot on the bus until the run ends. Returns an exit code."""
    robot = Robot(scenario, node)
    prefix = f"mrta/{run_id}"
    q: queue.SimpleQueue = queue.SimpleQueue()
    put = q.put
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(f"{prefix}/air/{j}",
                                           (lambda s, j=j: put((AIR, j, s.payload.to_bytes()))))
                for j in robot.neighbours]
        subs.append(session.declare_subscriber(f"{prefix}/ack/{node}", lambda s: put((ACK, None, None))))
        subs.append(session.liveliness().declare_subscriber(
            f"{prefix}/alive/**",
            lambda s: put((ALIVE if s.kind == zenoh.SampleKind.PUT else GONE, str(s.key_expr), None)),
            history=True))
        pubs = {t: session.declare_publisher(f"{prefix}/{t}/{node}", congestion_control=zenoh.CongestionControl.BLOCK,
                                             express=(t == "air")) for t in ROBOT_TOPICS}
        token = session.liveliness().declare_token(_alive_key(prefix, f"robot/{node}"))
        recorder_key = _alive_key(prefix, "recorder")
        state = {"acked": False, "recorder": True}

        def handle(item) -> None:
            kind, a, b = item
            if kind == AIR:
                robot.receive_air(a, b)
            elif kind == GONE:
                k = _robot_of(a)
                if k is not None and k != node:
                    robot.peer_gone(k)
                elif a == recorder_key:
                    state["recorder"] = False
            elif kind == ACK:
                state["acked"] = True

        try:
            _wait_start(q, _expected_tokens(prefix, scenario.n), start_timeout_s, handle)
        except StartTimeout as e:
            log.error("robot %d: %s", node, e)
            token.undeclare()
            return 3
        code = 0
        while True:
            for topic, data in robot.advance():
                pubs[topic].put(data)
            if robot.done and robot.neighbours_finished() and (state["acked"] or not state["recorder"]):
                break
            try:
                handle(q.get(timeout=stall_timeout_s))
            except queue.Empty:
                log.error("robot %d: nothing heard for %.0f s at tick %d (waiting for %s); giving up",
                          node, stall_timeout_s, robot.shim.tick, robot.shim.blocked_on)
                code = 4
                break
            while True:  # take everything already queued before stepping again
                try:
                    handle(q.get_nowait())
                except queue.Empty:
                    break
        token.undeclare()
        for s in subs:
            s.undeclare()
    return code


def run_recorder(scenario: Scenario, run_id: str, conf: zenoh.Config, out: str, meta: dict[str, str]) -> int:
    """Body of ``mrta record``: write every message of the run until each robot finished or died."""
    prefix = f"mrta/{run_id}"
    rec = McapRecorder(out, scenario, {"run_id": run_id, **meta})
    q: queue.SimpleQueue = queue.SimpleQueue()
    stop = {"now": False}

    def on_signal(signum, frame):  # finish the file cleanly when killed
        stop["now"] = True
        q.put((None, None, None))

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    pending = set(range(scenario.n))
    try:
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber(
                f"{prefix}/*/*", lambda s: q.put((MSG, str(s.key_expr), (s.payload.to_bytes(), time.time_ns()))))
            live = session.liveliness().declare_subscriber(
                f"{prefix}/alive/robot/*",
                lambda s: q.put((GONE, str(s.key_expr), None)) if s.kind == zenoh.SampleKind.DELETE else None)
            token = session.liveliness().declare_token(_alive_key(prefix, "recorder"))
            plen = len(prefix) + 1
            while pending and not stop["now"]:
                try:
                    kind, key, payload = q.get(timeout=1.0)
                except queue.Empty:
                    continue
                if kind == MSG:
                    topic, _, k = key[plen:].partition("/")
                    if not k.isdigit():
                        continue
                    data, wall = payload
                    rec.write(topic, int(k), data, wall)
                    if topic == "result":
                        pending.discard(int(k))
                        session.put(f"{prefix}/ack/{k}", b"1")
                elif kind == GONE:
                    k = _robot_of(key)
                    if k is not None:
                        pending.discard(k)
            token.undeclare()
            sub.undeclare()
            live.undeclare()
    finally:
        rec.finish()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
