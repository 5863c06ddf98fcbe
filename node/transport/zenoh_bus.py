"""The Zenoh transport: each robot, and the recorder, is its own OS process on a Zenoh bus.

Key space (``<run>`` is a run id, so that runs never hear each other)::

    mrta/<run>/air/<k>          air records of robot k (congestion control BLOCK)
    mrta/<run>/rx/<k>           robot k's reception reports
    mrta/<run>/event/<k>        robot k's protocol events (JSON)
    mrta/<run>/result/<k>       robot k's final result (JSON)
    mrta/<run>/ack/<k>          the recorder's receipt of robot k's result
    mrta/<run>/alive/robot/<k>  liveliness token of robot k
    mrta/<run>/alive/recorder   liveliness token of the recorder
    mrta/<run>/alive/absent/<k> declared by the launcher for a robot whose process ended before
                                it came up (it will never be there: nobody waits for it)
    mrta/<run>/plan/<k>         moving radios: where robot k's radio is in the coming rounds

A robot subscribes only to the air keys of its interference neighbours (traffic grows with
N x degree, not N^2); with moving radios, to those of the robots its shim watches (the ones
that could be in reach, see node.mobility), declared and undeclared as they come and go, and to
every robot's plans (one message per robot and round). It starts once every expected token is present (never after a sleep);
a robot token that disappears before its owner finished is a crash, and its neighbours stop
waiting for it. A robot leaves only when its neighbours have finished and the recorder has its
result, so that no graceful exit can be mistaken for a crash.

Pitfalls honoured (DESIGN.md section 10): no fork after a session exists (children are fresh
interpreters, or forked from a server that never opens one); every session closed; BLOCK
congestion control on radio records; all work happens in the robot's own loop: air records wait
in FIFO channels that the loop drains (see :class:`_Inbox`), other subscriber callbacks only
enqueue.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import platform
import queue
import signal
import threading
import time
from collections import deque
from pathlib import Path

import msgpack
import zenoh

from ..errors import BusError
from ..robot import Robot
from ..scenario import Scenario
from ..wire import Malformed, decode_json, decode_pose, decode_result, encode_json, key_robot

log = logging.getLogger(__name__)

AIR, ALIVE, GONE, ACK, MSG, POSE, HISTORY, GRANT, PLAN, SETTLE, CLAIM = range(11)
HISTORY_RETRY_S = 0.5  # a gap not filled this long is asked for again
# The main thread never sleeps longer than this at once: a signal (Ctrl-C, SIGTERM) the kernel
# hands to one of Zenoh's threads instead only marks Python's handler as pending, and the main
# thread runs it once it wakes (a robot at its start barrier, in one 120 s wait, sat out the
# whole wait: reproduced with tgkill to its Zenoh thread)
SIGNALS_EVERY_S = 0.2
HISTORY_ASKS = 240  # at most this many asks for the same gap
GONE_GRACE_S = 1.0  # a robot's token gone is a death only if the router is still there this long after
ROUTER_WAIT_S = 120.0  # a recorder whose router went waits this long for it (as a robot for a record)
QUERY_TIMEOUT_S = 10.0  # a liveliness query unanswered this long is given up (see _alive_now)
WAKE = b"wake"  # the attachment of a wake-up put into a robot's own channel
AIR_BACKLOG = 1 << 16  # records a neighbour's channel holds (a neighbour cannot run far ahead of a robot it waits for)
ROBOT_TOPICS = ("air", "rx", "event", "result")
# Zenoh's batches and receive buffers (every session: robots, recorder, routers). Zenoh reads
# each batch into a buffer from a pool of rx/buffer_size / batch_size buffers, and allocates a new
# zeroed one when none is free. Its default is one 64 KB buffer per link, and a sample waiting in a
# robot's FIFO channel keeps its batch's buffer: so nearly every read zeroed 64 KB (5 us of a
# robot-tick's 280 in perf at 100 robots, and the caches it evicted). Air records are 30-200 bytes;
# 4 KB batches and 16 buffers per link: +9 % active ticks/s at 100 robots (9 pairs)
# (docs/performance.md). A config file's own values win (any but Zenoh's default).
BATCH_BYTES = 4096
RX_BUFFERS = 16
_ZENOH_DEFAULT_BATCH = 65535  # (the default of both settings in zenoh 1.x)


class StartTimeout(RuntimeError):
    pass


def make_config(mode: str, connect: list[str] | tuple = (), listen: list[str] | tuple = (),
                file: str | Path | None = None, connect_timeout_ms: int | None = None,
                user: str | None = None, password: str | None = None) -> zenoh.Config:
    """One place builds every Zenoh config: a broker-configs file (optional) plus overrides.

    ``connect_timeout_ms`` makes opening the session keep retrying the endpoints that long
    (a robot started before its router). What Zenoh refuses (a config file it cannot read, an
    endpoint it cannot parse) is a :class:`BusError` naming the option or the file."""
    def zenoh_says(e: Exception) -> str:  # (Zenoh's message, without the Rust source location)
        msg = str(e).split(" at /", 1)[0].removeprefix("Json5Err(Message { msg: \"")
        return msg.splitlines()[0][:200] if msg else type(e).__name__

    if file:
        path = Path(file)
        if not path.is_file():
            raise BusError(f"--config {file}: no such file")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as e:  # (zenoh.ZError; pyo3 panics are BaseException, not caught)
            raise BusError(f"--config {file}: not a Zenoh JSON5 config Zenoh accepts ({zenoh_says(e)})") from None
    else:
        conf = zenoh.Config()
    for option, key, value in (("--mode", "mode", mode),
                               ("--connect", "connect/endpoints", list(connect) if connect else None),
                               ("--connect-timeout", "connect/timeout_ms",
                                int(connect_timeout_ms) if connect_timeout_ms is not None else None),
                               # user/password authentication against a secured router
                               ("--user", "transport/auth/usrpwd/user", user),
                               ("--password", "transport/auth/usrpwd/password",
                                (password or "") if user is not None else None),
                               ("--listen", "listen/endpoints", list(listen) if listen else None)):
        if value is None:
            continue
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as e:
            shown = "(not shown)" if option == "--password" else " ".join(value) if isinstance(value, list) else value
            raise BusError(f"{option} {shown}: Zenoh refuses it ({zenoh_says(e)})") from None
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in (("transport/link/tx/batch_size", BATCH_BYTES),
                       ("transport/link/rx/buffer_size", BATCH_BYTES * RX_BUFFERS)):
        if _conf_value(conf, key) == _ZENOH_DEFAULT_BATCH:
            conf.insert_json5(key, str(value))
    return conf


def _reachable(endpoint: str, timeout_s: float = 1.0) -> bool:
    """Does anything accept TCP connections at a ``tcp/HOST:PORT`` (or ``tls/...``) endpoint?"""
    import socket

    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return False
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def _conf_value(conf: zenoh.Config, key: str):
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


def _open(conf: zenoh.Config):
    """``zenoh.open`` on a thread of its own, joined a slice at a time: it retries a router that
    is not up for up to the connect timeout (60 s by default) without returning to Python, so
    Ctrl-C was seen only once it gave up. A session that opens after the caller was interrupted
    is closed there."""
    box: dict = {}

    def opening() -> None:
        try:
            session = zenoh.open(conf)
        except BaseException as e:
            box["error"] = e
            return
        with lock:
            if box.get("abandoned"):
                session.close()
            else:
                box["session"] = session

    lock = threading.Lock()
    t = threading.Thread(target=opening, name="zenoh-open", daemon=True)
    t.start()
    try:
        while t.is_alive():
            t.join(SIGNALS_EVERY_S)
    except BaseException:
        with lock:
            box["abandoned"] = True
            if "session" in box:
                box["session"].close()
        raise
    if "error" in box:
        raise box["error"]
    return box["session"]


def open_session(conf: zenoh.Config):
    """``zenoh.open`` with errors for people: no endpoint, nobody listening, a login refused, a
    port in use (one line each, naming what to do; callers exit 2)."""
    try:
        return _open(conf)
    except zenoh.ZError as e:
        msg = str(e)
        connect = [c for c in (_conf_value(conf, "connect/endpoints") or []) if isinstance(c, str)]
        listen = [c for c in (_conf_value(conf, "listen/endpoints") or []) if isinstance(c, str)]
        login = bool(_conf_value(conf, "transport/auth/usrpwd/user"))
        if "No peer specified" in msg:
            raise BusError("no router to connect to: give --connect tcp/HOST:PORT (or set $MRTA_CONNECT)") from None
        if "Address already in use" in msg or "Can not create a new TCP listener" in msg:
            raise BusError(f"cannot listen on {', '.join(listen) or 'the endpoint'}: the port is in use "
                           "(another router or run?); pick another with --listen") from None
        if "Unable to connect" in msg:
            up = [c for c in connect if _reachable(c)]
            if up:
                tls = any(c.startswith("tls/") for c in up)
                why = ("wrong --user/--password (or the login in the --config file) for this router"
                       + (", or its certificate is not signed by the CA in the config's root_ca_certificate"
                          if tls else " (or it wants TLS: connect to tls/HOST:PORT)") if login else
                       "it wants a login (--user/--password, or a --config file with one) or TLS, or is not a "
                       "Zenoh router")
                raise BusError(f"the router at {', '.join(up)} accepts connections but refused the session: {why}") \
                    from None
            raise BusError(f"no router answers at {', '.join(connect)}: start one (mrta router, or mrta run), or "
                           "check the address and --connect-timeout") from None
        raise BusError(f"Zenoh: {msg.split(' at /')[0]}") from None


def _alive_key(prefix: str, who: str) -> str:
    return f"{prefix}/alive/{who}"


def _expected_tokens(prefix: str, n: int) -> set[str]:
    return {_alive_key(prefix, f"robot/{k}") for k in range(n)} | {_alive_key(prefix, "recorder")}


def _robot_of(key: str, kind: str = "robot") -> int | None:
    parts = key.rsplit("/", 2)
    if len(parts) == 3 and parts[1] == kind and parts[2].isdigit():
        return int(parts[2])
    return None


def _absent_as_present(key: str) -> str | None:
    """``alive/absent/<k>`` stands for robot k at the start barrier (it is not coming)."""
    k = _robot_of(key, "absent")
    return None if k is None else key.rsplit("/", 2)[0] + f"/robot/{k}"


LAUNCHER_GONE = "its launcher (and the launcher's router) went away: the run is over"
ROUTER_GONE = ("its router went away: a robot in lockstep cannot tell the records lost with it from "
               "deaths, so the run is over for it")


def _cut_off(session, had_router: bool) -> bool:
    """The session had a router and has none now. Every token of the run then vanishes at once:
    not a fleet that died, a bus that went (the embedded router with its launcher, or a
    deployment's ``mrta router``). A router killed takes its links first, so the deletes come
    after; a router stopped cleanly undeclares every token before it closes its links
    (measured with zenoh 1.10: the last delete 0.6 ms before the link), so a token gone is
    taken as a death only ``GONE_GRACE_S`` later, if the router is still there (:func:`_later`)."""
    return had_router and not list(session.info.routers_zid())


def _later(put, item: tuple) -> None:
    """``put(item)`` ``GONE_GRACE_S`` from now, from a timer thread."""
    t = threading.Timer(GONE_GRACE_S, put, (item,))
    t.daemon = True
    t.start()


def scenario_digest(sc: Scenario) -> str:
    """What every robot of a run must agree on, hashed: the physics, the protocol, the fleet, where
    the robots start, the tasks and the faults (not file names or paths, which differ between
    hosts that hold the same files)."""
    import hashlib

    what = (sc.seed, sc.protocol, sc.n, sc.radio, sc.chaos, sc.allocation, sc.netflood, sc.membership, sc.faults,
            tuple(sc.positions()), tuple(sc.task_list() or ()))
    return hashlib.sha256(repr(what).encode()).hexdigest()[:16]


def _claim_problem(key: str, node: int, digest: str, zid: str, claims: dict[int, set[str]]) -> str | None:
    """A robot's claim (``claim/<k>/<digest>/<zid>``, one liveliness token per robot process)
    seen at the start barrier: what is wrong with the run, or None. Liveliness tokens of one key
    from two processes are one token to a subscriber, so ``alive/robot/<k>`` cannot show two
    processes started as robot k; a claim names its process."""
    parts = key.rsplit("/", 4)
    if len(parts) != 5 or parts[1] != "claim" or not parts[2].isdigit():
        return None
    k, dg, z = int(parts[2]), parts[3], parts[4]
    if dg != digest:
        return (f"robot {k} runs another scenario than this one (digest {dg}, here {digest}): every robot of a "
                "run must be given the same scenario, --robots, --seed, --strategy, --tasks and --pattern")
    claims.setdefault(k, set()).add(z)
    if len(claims[k]) > 1:
        return (f"two processes claim robot {k}" + (" (this one and another)" if k == node and z != zid else "")
                + ": every robot of a run needs its own --id")
    return None


def _wait_start(inbox: "_Inbox", expected: set[str], timeout_s: float, on_item, stop=lambda: False) -> None:
    """Wait until every expected liveliness token has been seen; records that arrive meanwhile
    are kept, and a participant that already left (a fast robot that finished, one that crashed)
    is passed on as a disappearance rather than blocking the start."""
    present: set[str] = set()
    deadline = time.monotonic() + timeout_s
    while not expected <= present:
        if stop():
            raise StartTimeout(LAUNCHER_GONE)
        while inbox.items:
            item = inbox.items.popleft()
            if item[0] == ALIVE:
                stand_in = _absent_as_present(item[1])
                if stand_in is not None:  # never coming: counts as there, and as gone at once
                    present.add(stand_in)
                    on_item((GONE, stand_in, None))
                else:
                    present.add(item[1])
                    on_item(item)
            else:
                on_item(item)
        if expected <= present:
            break
        left = deadline - time.monotonic()
        if left <= 0:
            missing = sorted(expected - present)
            raise StartTimeout(f"gave up after {timeout_s:.0f} s waiting for {len(missing)} participants: "
                               f"{', '.join(m.rsplit('/alive/', 1)[1] for m in missing[:8])}")
        inbox.wait_control(left)


class _Inbox:
    """What arrives for the robot's loop, and how the loop waits for it.

    Air records wait in one Zenoh FIFO channel per watched neighbour, filled by Zenoh's own
    threads without running any Python: the loop takes them (:meth:`drain`) and, when it must
    wait for a neighbour, blocks in that neighbour's channel (:meth:`wait`). A Python callback
    per record cost more than the record's work with 25-100 robot processes on 2 cores: each
    took the GIL on Zenoh's thread, often while the loop held it (measured with ``mrta bench``;
    see docs/performance.md).

    Everything else (liveliness, acks, history replies, poses, plans, grants) is rare and comes
    through Python callbacks into ``items`` (:meth:`control`). Each wakes the loop wherever it
    waits: the Event, or an empty sample (with the attachment ``WAKE``) put into the channel the
    loop is blocked in, from inside this process only (``Locality.SESSION_LOCAL``: it never
    reaches the router, the recorder or another robot). A timer thread does the same every
    ``HISTORY_RETRY_S`` while the loop is blocked, for its timeouts (and so that Ctrl-C is seen).
    """

    def __init__(self, session=None, prefix: str = "") -> None:
        self.items: deque = deque()
        self.wake = threading.Event()
        self.plans_wake = False
        self.session, self.prefix = session, prefix
        self.channels: dict = {}  # neighbour -> its air subscriber (a FIFO channel)
        self.blocked: int | None = None  # the neighbour whose channel the loop is blocked in
        self.held: tuple[int, bytes] | None = None  # the record that ended the last wait
        self._stop = threading.Event()
        self._timer: threading.Thread | None = None
        self._poking = threading.Lock()
        self._closed = False

    # --- air records ----------------------------------------------------------------------
    def watch(self, j: int) -> None:
        self.channels[j] = self.session.declare_subscriber(f"{self.prefix}/air/{j}",
                                                           zenoh.handlers.FifoChannel(AIR_BACKLOG))

    def unwatch(self, j: int, take) -> None:
        """Stop receiving ``j``'s records; those already in its channel go to ``take`` first."""
        self._drain_one(j, self.channels[j], take)
        self.channels.pop(j).undeclare()

    def drain(self, take) -> int:
        """Every record waiting in the channels, to ``take(j, data)``: each neighbour's in the
        order it published them (the shim does not depend on the order across neighbours).
        Returns how many."""
        n = 0
        if self.held is not None:
            j, data = self.held
            self.held = None
            take(j, data)
            n = 1
        for j, sub in self.channels.items():
            n += self._drain_one(j, sub, take)
        return n

    @staticmethod
    def _record(sample) -> bytes | None:
        """A sample's record, or None for a wake-up (empty, with an attachment: see _poke)."""
        data = sample.payload.to_bytes()
        return data if data or sample.attachment is None else None

    def _drain_one(self, j: int, sub, take) -> int:
        recv, n = sub.try_recv, 0
        while True:
            sample = recv()
            if sample is None:
                return n
            data = self._record(sample)
            if data is not None:
                take(j, data)
                n += 1

    def ready(self) -> bool:
        """Is anything waiting to be taken (a control message, or the record that ended a wait)?"""
        return bool(self.items) or self.held is not None

    # --- waking ---------------------------------------------------------------------------
    def control(self, item: tuple) -> None:
        self.items.append(item)
        self.wake.set()
        self._poke(self.blocked)

    def plan(self, j: int, data: bytes) -> None:
        """Mobility: a robot's plan. Wakes the loop only once this robot is done and waits for
        the others to finish (a plan says so); while running, plans are taken with the next wake."""
        self.items.append((PLAN, j, data))
        if self.plans_wake:
            self.wake.set()
            self._poke(self.blocked)

    def _poke(self, j: int | None) -> None:
        """Wake the loop blocked in ``j``'s channel: an empty sample with an attachment (an empty
        record from the bus has none: it is taken, and counted as malformed). The loop may wake
        before the put returns, and go on to close the session: a put still under way then
        made closing fail ("Already borrowed"), so puts and :meth:`close` take turns."""
        if j is None:
            return
        with self._poking:
            if not self._closed and j in self.channels:
                self.session.put(f"{self.prefix}/air/{j}", b"", attachment=WAKE,
                                 allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _tick(self) -> None:
        while not self._stop.wait(HISTORY_RETRY_S):
            self._poke(self.blocked)

    def close(self) -> None:
        """No wake-up is put from here on (call before the session closes)."""
        self._stop.set()
        if self._timer is not None:
            self._timer.join()
        with self._poking:
            self._closed = True

    # --- waiting --------------------------------------------------------------------------
    def wait_control(self, timeout_s: float) -> bool:
        """Sleep until a control message arrives; False on timeout. In slices of
        SIGNALS_EVERY_S, so that a pending signal handler runs meanwhile."""
        self.wake.clear()
        if self.items:  # arrived between the last drain and now
            return True
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            if self.wake.wait(min(left, SIGNALS_EVERY_S)):
                return True

    def wait(self, missing: set[int], timeout_s: float) -> bool:
        """Sleep until a record of a neighbour in ``missing`` or a control message arrives
        (True), or ``timeout_s`` passed (False). Blocks in one of their channels: the loop
        needs every one of them, so which arrives first does not matter."""
        j = next((k for k in sorted(missing) if k in self.channels), None)
        if j is None:
            return self.wait_control(timeout_s)
        if self._timer is None:
            self._timer = threading.Thread(target=self._tick, name="inbox-timer", daemon=True)
            self._timer.start()
        deadline = time.monotonic() + timeout_s
        sub = self.channels[j]
        self.blocked = j  # (before looking at items: a control message after this pokes)
        try:
            while not self.items:
                data = self._record(sub.recv())
                if data is not None:
                    self.held = (j, data)
                    return True
                if time.monotonic() >= deadline:
                    return bool(self.items)
            return True
        finally:
            self.blocked = None


def _alive_now(session, prefix: str, timeout_s: float) -> set[str]:
    """The liveliness tokens of the run that the router knows, by a liveliness query (its
    replies end once the router has answered them all).

    Ask before the session declares a liveliness subscriber: a client session with one answers
    such queries itself, from the tokens it has been told of so far, which just after the
    subscriber's declaration is none or part of them (measured with zenoh 1.10: 0 of 25 tokens
    in 20 of 20 queries made right after it, 25 of 25 in every query before it). Taking the
    subscriber's history instead, up to the recorder's token, missed live robots on a loaded
    machine: the history comes in several deliveries.

    A router answers in milliseconds; one whose access control denies the query answers at
    once with nothing (measured), and the subscriber's history then stands alone. The wait is
    capped at ``QUERY_TIMEOUT_S`` all the same, not at the whole start timeout."""
    return {str(r.ok.key_expr) for r in session.liveliness().get(
        f"{prefix}/alive/**", timeout=min(max(1.0, timeout_s), QUERY_TIMEOUT_S)) if r.ok is not None}


def _rejoin(session, robot: Robot, prefix: str, inbox: "_Inbox", handle, timeout_s: float, alive: set[str]):
    """A robot started again into a running run (``mrta node --rejoin``): its neighbours that are
    alive take it back from their next unresolved tick and say so (``neighbour_back`` events);
    it starts at the first round after the latest of those ticks, silent until then. A neighbour
    that is done, gone or does not answer within ``timeout_s`` is not waited for.

    ``alive``: the tokens present before the session's liveliness subscriber (:func:`_alive_now`);
    what that subscriber brought since (its history, tokens that came or went) is applied after
    them, in order. The recorder's token is there in every running run."""
    node = robot.id
    recorder = _alive_key(prefix, "recorder")
    present: set[int] = set()
    seen_recorder = False

    def seen(kind: str, key: str) -> None:
        nonlocal seen_recorder
        k = _robot_of(key)
        if k is not None:
            (present.add if kind == ALIVE else present.discard)(k)
        elif key == recorder:
            seen_recorder = kind == ALIVE

    for key in alive:
        seen(ALIVE, key)
    deadline = time.monotonic() + timeout_s
    take = lambda j, data: handle((AIR, j, data))  # noqa: E731  (records meanwhile: kept)
    while True:
        inbox.drain(take)
        while inbox.items:
            kind, a, b = inbox.items.popleft()
            if kind in (ALIVE, GONE):
                seen(kind, a)
            else:
                handle((kind, a, b))
        if seen_recorder or time.monotonic() >= deadline:
            break
        inbox.wait_control(max(0.0, min(1.0, deadline - time.monotonic())))
    if not seen_recorder:
        raise StartTimeout(f"no recorder on the bus within {timeout_s:.0f} s: nothing to rejoin")
    # (tests: $MRTA_TEST_REJOIN_UNSEEN lists robots to take as not alive, as the subscriber's
    # history alone once did on a loaded machine; their late grants must still take them back)
    present -= {int(x) for x in os.environ.get("MRTA_TEST_REJOIN_UNSEEN", "").split(",") if x.isdigit()}
    waiting = {j for j in robot.neighbours if j in present}
    log.info("robot %d: rejoining; robots alive: %s; neighbours to take it back: %s", node, sorted(present),
             sorted(waiting))
    # every neighbour's events, for the whole run: a robot missing above (one that came up since,
    # say) that grants it takes it back too
    subs = [session.declare_subscriber(f"{prefix}/event/{j}", lambda s, j=j: inbox.control((GRANT, j, s.payload.to_bytes())))
            for j in robot.neighbours]
    token = session.liveliness().declare_token(_alive_key(prefix, f"robot/{node}"))
    grants: dict[int, int] = {}
    deadline = time.monotonic() + timeout_s
    while waiting - set(grants) and time.monotonic() < deadline:
        inbox.drain(take)
        while inbox.items:
            kind, a, b = inbox.items.popleft()
            if kind == GRANT:
                try:
                    ev = decode_json(b)
                except Malformed:
                    continue
                if ev.get("kind") == "neighbour_back" and ev.get("neighbour") == node and a in robot.neighbours:
                    tick = ev.get("tick")
                    if ev.get("refused") or type(tick) is not int or tick < 0:
                        waiting.discard(a)
                    else:
                        grants[a] = tick
                        waiting.add(a)  # (alive, though the history may not have said so)
            elif kind == GONE and _robot_of(a) in robot.neighbours:
                waiting.discard(_robot_of(a))
                grants.pop(_robot_of(a), None)
            elif kind != ALIVE:
                handle((kind, a, b))
        inbox.wait_control(max(0.0, min(1.0, deadline - time.monotonic())))
    for j in waiting - set(grants):
        log.warning("robot %d: neighbour %d did not take it back within %.0f s; not waiting for it", node, j, timeout_s)
    if not grants:
        for s_ in subs:
            s_.undeclare()
        token.undeclare()
        raise StartTimeout(f"no neighbour of robot {node} took it back (alive: {sorted(present) or 'none'}): "
                           "nothing to rejoin")
    cfg = robot.scenario.chaos
    latest = max(grants.values(), default=0)
    start = cfg.round_start_tick(cfg.round_of(latest) + 1)
    # silent from tick 0: each neighbour keeps only what follows the tick it took this robot back
    # from (a neighbour whose grant comes late, after the join, needs that part too)
    robot.shim.join_at(start, 0)
    # (said for replay: a process killed before the start has no records that this one follows)
    robot.note({"node": node, "tick": start, "kind": "rejoined", "round": cfg.round_of(start)})
    # the others are not waited for from the join on (so their neighbour_lost events say: a
    # grant that comes later takes such a neighbour back, with a neighbour_back event)
    for j in robot.neighbours:
        if j not in grants:
            robot.peer_gone(j)
    log.info("robot %d: rejoining at tick %d (round %d); taken back by %s", node, start, cfg.round_of(start),
             sorted(grants))
    return token, latest, subs


# One Tokio worker thread for all of Zenoh's runtimes in a robot process (7 threads in all
# instead of 10): a robot's traffic is one record out and a few in per tick, and with 25-100
# robot processes on 2 cores every hand-over between Zenoh's threads was a context switch
# (docs/performance.md). A ZENOH_RUNTIME set by the user wins.
ROBOT_RUNTIME = "(app: (worker_threads: 1), acc: (handover: app), tx: (handover: app), rx: (handover: app), " \
                "net: (handover: app))"


def _lean_process(realtime: bool) -> None:
    """Settings for a robot process, made before its Zenoh session (and Zenoh's threads) exist.

    Unless paced to the wall clock, it is also scheduled as a batch job (Linux ``SCHED_BATCH``,
    inherited by the threads it starts): a thread it wakes (Zenoh's, to send a record) no longer
    preempts it, so it finishes its tick first. Measured with ``mrta bench``: 8 % more ticks
    per second at 25 robots. A paced robot keeps the default: it must wake on time."""
    os.environ.setdefault("ZENOH_RUNTIME", ROBOT_RUNTIME)
    if not realtime and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:  # (not allowed here: the default scheduling is correct, only slower)
            pass


def run_robot(scenario: Scenario, node: int, run_id: str, conf: zenoh.Config, *,
              start_timeout_s: float = 120.0, stall_timeout_s: float = 120.0,
              realtime: bool = False, arrive_m: float = 1.0, rejoin: bool = False) -> int:
    """Body of ``mrta node``: one robot on the bus until the run ends. Returns an exit code.

    ``rejoin``: the run is already going (this robot died and is started again): no start
    barrier; its neighbours take it back (see :func:`_rejoin`).

    ``realtime``: ticks paced to the wall clock; with an allocation strategy, the queue goes out
    as motion goals on ``cmd/<id>`` and poses come in on ``pose/<id>`` (see :mod:`node.realtime`);
    the robot stays until it has reached every task of its queue."""
    robot = Robot(scenario, node)
    prefix = f"mrta/{run_id}"
    _lean_process(realtime)
    with open_session(conf) as session:
        # (before any liveliness subscriber of this session: see _alive_now)
        alive = _alive_now(session, prefix, start_timeout_s) if rejoin else set()
        inbox = _Inbox(session, prefix)
        items = inbox.items
        # fixed radios: the interference neighbours, for the whole run; moving radios: the robots
        # the shim watches, declared and undeclared as they come and go (see follow_subs), and
        # every robot's plan (one message a round)
        for j in robot.neighbours if not robot.mobile else ():
            inbox.watch(j)
        subs = []
        if robot.mobile:
            # indirect=False: the callback (an append, never blocking) runs on Zenoh's receiving
            # thread instead of waking one extra Python thread per plan
            subs.append(session.declare_subscriber(
                f"{prefix}/plan/*",
                zenoh.handlers.Callback(lambda s: inbox.plan(key_robot(str(s.key_expr)), s.payload.to_bytes()),
                                        indirect=False)))
        subs.append(session.declare_subscriber(f"{prefix}/ack/{node}", lambda s: inbox.control((ACK, None, None))))

        def serve_history(query) -> None:  # a neighbour missed records (see RadioShim.gaps)
            try:
                start = int(query.parameters.get("from") or 0)
            except ValueError:
                start = 0
            query.reply(f"{prefix}/history/{node}", msgpack.packb(robot.history(start)))

        subs.append(session.declare_queryable(f"{prefix}/history/{node}", serve_history))
        asked: dict[int, tuple[int, int, float]] = {}  # neighbour -> (gap start asked for, times, when)

        def ask_history(also: dict[int, int] | None = None) -> None:
            now = time.monotonic()
            for j, start in list(robot.shim.gaps.items()) + list((also or {}).items()):
                prev, times, when = asked.get(j, (-1, 0, 0.0))
                if prev == start and (times >= HISTORY_ASKS or now - when < HISTORY_RETRY_S):
                    continue
                asked[j] = (start, times + 1 if prev == start else 1, now)
                log.info("robot %d: records of robot %d missing from tick %d; asking for them", node, j, start)

                def on_reply(reply, j=j) -> None:
                    if reply.ok is not None:
                        inbox.control((HISTORY, j, reply.ok.payload.to_bytes()))

                session.get(f"{prefix}/history/{j}?from={start}", on_reply, timeout=10.0)
        # The claim of this process to be robot `node` (see _claim_problem), before its robot
        # token, and the claims of its own id and of its neighbours, before any other token: a
        # router answers a session's declarations in order, so whoever sees a token has seen its
        # robot's claim. (Every robot's claims cost 250 robots 8 s more start-up, 10 -> 18 s:
        # each robot then took 250 tokens. A robot at odds with the run is found by its
        # neighbours and by itself.)
        digest, zid, claims = scenario_digest(scenario), str(session.info.zid()), {}
        claim = session.liveliness().declare_token(f"{prefix}/claim/{node}/{digest}/{zid}")
        claim_subs = [] if rejoin else [session.liveliness().declare_subscriber(
            f"{prefix}/claim/{j}/**", lambda s: inbox.control((CLAIM, str(s.key_expr), None))
            if s.kind == zenoh.SampleKind.PUT else None, history=True) for j in sorted({node, *scenario.interferers_of(node)})]
        subs.append(session.liveliness().declare_subscriber(
            f"{prefix}/alive/**",
            lambda s: inbox.control((ALIVE if s.kind == zenoh.SampleKind.PUT else GONE, str(s.key_expr), None)),
            history=True))
        # Not express: letting Zenoh batch the records that cross the router together halved
        # the CPU per tick and doubled the tick rate at 25 robots on 2 cores (mrta bench).
        pubs = {t: session.declare_publisher(f"{prefix}/{t}/{node}", congestion_control=zenoh.CongestionControl.BLOCK)
                for t in ROBOT_TOPICS + (("plan",) if robot.mobile else ())}

        def follow_subs() -> None:
            """Mobility: subscribe to the air records of exactly the robots the shim watches."""
            shim = robot.shim
            if not shim.watch_changed:
                return
            shim.watch_changed = False
            watched = shim.watched
            for j in [j for j in inbox.channels if j not in watched]:
                inbox.unwatch(j, robot.receive_air)
            for j in watched:
                if j not in inbox.channels:
                    inbox.watch(j)

        if robot.mobile:
            follow_subs()  # whom it watches from the start, subscribed before the start barrier
        pacer = real = None
        if realtime:
            from ..realtime import Pacer, RealExecutor

            pacer = Pacer(scenario.tick_us)
            robot.shim.pace = pacer
            if hasattr(robot.app, "exec"):
                cmd = session.declare_publisher(f"{prefix}/cmd/{node}", congestion_control=zenoh.CongestionControl.BLOCK)
                real = RealExecutor(node, robot.app.exec.start, scenario.allocation.speed_mps, arrive_m,
                                    lambda m: cmd.put(encode_json(m)))
                robot.app.exec = real
                subs.append(session.declare_subscriber(f"{prefix}/pose/{node}",
                                                       lambda s: inbox.control((POSE, s.payload.to_bytes(), None))))
        recorder_key = _alive_key(prefix, "recorder")
        launcher_key = _alive_key(prefix, "launcher")
        state = {"acked": False, "recorder": True, "bad_poses": 0, "launcher": False, "launcher_gone": False,
                 "router_gone": False, "started": False, "refused": None}
        had_router = bool(list(session.info.routers_zid()))
        doubtful: set[int] = set()  # robots whose tokens went less than GONE_GRACE_S ago

        def bus_bound() -> bool:
            """Does the bus going end this robot's run? Started by a launcher, its router went
            with it; a robot in lockstep would otherwise run its remaining rounds alone and report
            them complete. A robot paced to the wall clock (robocars) carries on and takes its
            neighbours back when the router returns (their tokens come back), and so does every
            robot at the start barrier, where nothing has been lost yet."""
            return state["started"] and (state["launcher"] or not realtime)

        def bus_gone() -> bool:
            """Not deaths: the bus went (:func:`_cut_off`), and that ends this robot's run."""
            if not (bus_bound() and _cut_off(session, had_router)):
                return False
            state["launcher_gone" if state["launcher"] else "router_gone"] = True
            return True

        def handle(item) -> None:
            kind, a, b = item
            if kind == AIR:
                robot.receive_air(a, b)
            elif kind == CLAIM:
                if not state["started"] and not state["refused"]:
                    state["refused"] = _claim_problem(a, node, digest, zid, claims)
            elif kind == GONE and bus_gone():
                pass
            elif kind == GONE:
                k = _robot_of(a)
                if k is not None and k != node and bus_bound():  # (a death, or the bus going: see _cut_off)
                    if k not in doubtful:
                        doubtful.add(k)
                        _later(inbox.control, (SETTLE, k, None))
                elif k is not None and k != node:
                    robot.peer_gone(k)
                elif a == recorder_key:
                    state["recorder"] = False
                elif a == launcher_key and state["launcher"]:
                    state["launcher_gone"] = True
            elif kind == ALIVE and a == launcher_key:
                state["launcher"] = True  # started by a launcher: stop when it goes
            elif kind == SETTLE and a in doubtful and not bus_gone():
                doubtful.discard(a)
                robot.peer_gone(a)
            elif kind == ALIVE:  # after the start: a robot that died runs again (--rejoin)
                k = _robot_of(a)
                if k in doubtful:  # (it went and came back within the grace)
                    doubtful.discard(k)
                    robot.peer_gone(k)
                if k is not None and k != node and k in robot.neighbours:
                    robot.peer_back(k)
            elif kind == GRANT:  # rejoined: a neighbour that takes this robot back only now
                try:
                    ev = decode_json(b)
                except Malformed:
                    return
                if ev.get("kind") == "neighbour_back" and ev.get("neighbour") == node and not ev.get("refused") \
                        and a in robot.neighbours and a not in robot.shim.live:
                    log.info("robot %d: neighbour %d took it back late; taking it back too", node, a)
                    robot.peer_back(a, fresh=False)
            elif kind == ACK:
                state["acked"] = True
            elif kind == HISTORY:
                try:
                    records = msgpack.unpackb(b)
                except Exception:
                    records = []
                for data in records if isinstance(records, list) else []:
                    if isinstance(data, bytes):
                        robot.receive_air(a, data)
            elif kind == PLAN:
                if a != node:  # (its own plans come back on plan/*)
                    robot.receive_plan(a if a is not None else -1, b)
            elif kind == POSE and real is not None:
                try:
                    x, y = decode_pose(a)
                except Malformed:  # (not JSON, not numbers, nan, inf, beyond any scenario's area)
                    state["bad_poses"] += 1
                else:
                    real.on_pose(x, y, pacer.now_us())

        if rejoin and robot.mobile:
            log.error("robot %d: --rejoin with radio.mobility = 'follow' is not built (where the robot "
                      "stopped is not known to a new process)", node)
            return 2
        if rejoin:
            try:
                token, rejoined_at, grant_subs = _rejoin(session, robot, prefix, inbox, handle, start_timeout_s, alive)
                subs += grant_subs
            except StartTimeout as e:
                log.error("robot %d: %s", node, e)
                return 3
        else:
            token = session.liveliness().declare_token(_alive_key(prefix, f"robot/{node}"))
            try:
                # (a robot that found the claims at odds waits on: leaving at once, it took its
                # claim away before later robots could see it, and they waited out the barrier)
                _wait_start(inbox, _expected_tokens(prefix, scenario.n), start_timeout_s, handle,
                            stop=lambda: state["launcher_gone"])
                if state["refused"]:
                    raise StartTimeout(state["refused"])
            except StartTimeout as e:
                log.error("robot %d: %s", node, state["refused"] or e)
                token.undeclare()
                for c in claim_subs + [claim]:
                    c.undeclare()
                return 2 if state["refused"] else 3
            for c in claim_subs:
                c.undeclare()
        # (machine and Python, not zenoh's version: importlib.metadata is kept out of robot start-up)
        log.info("robot %d: %s run %s: %d neighbours, %d rounds (%s, Python %s)", node,
                 "rejoined" if rejoin else "started", run_id, len(robot.neighbours), scenario.chaos.rounds,
                 platform.machine(), platform.python_version())
        code = 0
        state["started"] = True
        if pacer is not None:
            # a rejoining robot's clock: its neighbours' latest tick is now
            pacer.start(at_tick=rejoined_at if rejoin else 0)
        # The loop allocates no cycles; a collector walking every imported module from zenoh's
        # threads cost more than the protocol itself (profiled with py-spy). Freeze and pause it.
        gc.collect()
        gc.freeze()
        gc.disable()
        shim = robot.shim
        while True:
            if pacer is not None:
                robot.hold_result = real is not None and not real.idle
                robot.extra_result = {"realtime": {**pacer.stats(), "bad_poses": state["bad_poses"]}}
            for topic, data in robot.advance():
                pubs[topic].put(data)
                if topic == "event":
                    _log_event(node, data)
            if robot.mobile:
                follow_subs()
            if robot.done and robot.neighbours_finished() and (state["acked"] or not state["recorder"]):
                break
            if state["launcher_gone"] or state["router_gone"]:
                log.error("robot %d: %s; stopping at tick %d", node,
                          LAUNCHER_GONE if state["launcher_gone"] else ROUTER_GONE, shim.tick)
                code = 6
                break
            took = inbox.drain(robot.receive_air)  # every record already here, before waiting
            if not took and not items and not shim.pace_pending:
                if robot.done:
                    missing = {j for j in robot.neighbours if not shim.finished(j)}
                    inbox.plans_wake = robot.mobile  # (mobility: "finished" comes in a plan)
                else:
                    missing = shim.waiting_for()
                waited = 0.0
                # mobility: a record published before this robot's new subscription had reached
                # the router is lost, and with a neighbour that waits in turn for this robot no
                # later record reveals the gap: ask for what a silent watched robot sent since
                silent = robot.mobile and not robot.done
                while (robot.shim.gaps or silent) and not inbox.wait(missing, HISTORY_RETRY_S) \
                        and waited < stall_timeout_s:
                    waited += HISTORY_RETRY_S  # the history query found no queryable yet: ask again
                    ask_history({j: shim.cover[j] for j in missing if j in shim.cover} if silent else None)
                if not inbox.ready() and not inbox.wait(missing, max(0.0, stall_timeout_s - waited)):
                    if robot.hold_result:
                        log.error("robot %d: no pose for %.0f s with %d tasks left to drive; giving up",
                                  node, stall_timeout_s, len(real.queue))
                        robot.hold_result = False
                        for topic, data in robot.advance():
                            pubs[topic].put(data)
                        code = 5
                        break
                    log.error("robot %d: nothing heard for %.0f s at tick %d (waiting for %s); giving up",
                              node, stall_timeout_s, shim.tick, sorted(missing))
                    code = 4
                    break
                inbox.drain(robot.receive_air)  # (the record that ended the wait, and any since)
            while items:  # take everything already queued before stepping again
                item = items.popleft()
                if item[0] in (GONE, SETTLE):  # a neighbour's records published before its token went first
                    inbox.drain(robot.receive_air)
                handle(item)
            if robot.shim.gaps:
                ask_history()
        gc.enable()
        inbox.close()
        token.undeclare()
        claim.undeclare()
        for s in subs + list(inbox.channels.values()):
            s.undeclare()
    log.info("robot %d: %s at tick %d of %d; exit code %d", node, "finished" if robot.done else "stopped",
             robot.shim.tick, robot.shim.end_tick, code)
    return code


def _log_event(node: int, data: bytes) -> None:
    """What a robot's log says of its run: each round's end, and what it learnt of others."""
    try:
        ev = decode_json(data)
    except Malformed:
        return
    kind = ev.get("kind")
    if kind == "off":
        log.info("robot %d: round %s %s at slot %s%s", node, ev.get("round"),
                 "complete" if ev.get("complete") else "incomplete", ev.get("slot"),
                 f", {ev['allocated']} tasks allocated" if ev.get("allocated") else "")
    elif kind in ("neighbour_lost", "neighbour_back", "malformed"):
        log.warning("robot %d: %s %s at tick %s", node, kind.replace("_", " "),
                    ev.get("neighbour", ev.get("sender")), ev.get("tick"))


def _result_ok(data: bytes, scenario: Scenario, k: int) -> bool:
    try:
        decode_result(data, scenario.n, scenario.chaos.rounds, k)
        return True
    except Malformed:
        return False


def run_recorder(scenario: Scenario, run_id: str, conf: zenoh.Config, out: str, meta: dict[str, str],
                 prepare=lambda: None) -> int:
    """Body of ``mrta record``: write every message of the run until every robot's process ended
    (its liveliness token went: finished and acknowledged, or died). ``prepare()`` runs once the
    session is open, before the file is made (``mrta record`` keeps an older log there aside:
    a recorder that could not connect renamed it all the same, and left an empty log in its place)."""
    from ..recorder import McapRecorder  # not imported by robots: mcap pulls in importlib.metadata

    prefix = f"mrta/{run_id}"
    q: queue.SimpleQueue = queue.SimpleQueue()
    stop = {"now": False}

    def on_signal(signum, frame):  # finish the file cleanly when killed
        stop["now"] = True
        q.put((None, None, None))

    pending = set(range(scenario.n))
    rec, old = None, {}
    try:
        # (Ctrl-C while the session opens: an interrupt, as anywhere; from the file on, its end)
        with open_session(conf) as session:
            old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
            prepare()
            rec = McapRecorder(out, scenario, {"run_id": run_id, **meta})
            sub = session.declare_subscriber(
                f"{prefix}/*/*", lambda s: q.put((MSG, str(s.key_expr), (s.payload.to_bytes(), time.time_ns()))))
            live = session.liveliness().declare_subscriber(
                f"{prefix}/alive/robot/*",
                lambda s: q.put((GONE if s.kind == zenoh.SampleKind.DELETE else ALIVE, str(s.key_expr), None)),
                history=True)
            launcher_seen = {"up": False}

            def on_launcher(s) -> None:  # started by a launcher: stop (keeping the file) when it goes
                if s.kind == zenoh.SampleKind.PUT:
                    launcher_seen["up"] = True
                elif launcher_seen["up"]:
                    log.error("recorder: %s; closing the log", LAUNCHER_GONE)
                    stop["now"] = stop["launcher_gone"] = True
                    q.put((None, None, None))

            launcher = session.liveliness().declare_subscriber(_alive_key(prefix, "launcher"), on_launcher,
                                                               history=True)
            absent = session.liveliness().declare_subscriber(  # robots that will never come
                f"{prefix}/alive/absent/*",
                lambda s: q.put((GONE, _absent_as_present(str(s.key_expr)), None))
                if s.kind == zenoh.SampleKind.PUT else None, history=True)
            token = session.liveliness().declare_token(_alive_key(prefix, "recorder"))
            plen = len(prefix) + 1
            had_router = bool(list(session.info.routers_zid()))
            cut: set[int] = set()  # robots whose tokens went with the router (see _cut_off)
            back = {"at": None}  # when the router came back
            acked: set[int] = set()  # robots whose results were acknowledged (they leave next)
            doubtful: set[int] = set()  # robots whose tokens went less than GONE_GRACE_S ago

            def router_went(k: int) -> None:
                if launcher_seen["up"]:
                    # the launcher's router went with the launcher: every token vanished at
                    # once, and the robots' going came before the launcher's own delete
                    # reached on_launcher (the log then did not say why the run ended)
                    log.error("recorder: %s; closing the log", LAUNCHER_GONE)
                    stop["now"] = stop["launcher_gone"] = True
                    return
                # a deployment's router went: wait for it, and for the robots to come back
                if not stop.get("router_gone"):
                    log.error("recorder: its router went away; waiting for it and the robots")
                if not cut:
                    back["lost"] = time.monotonic()
                stop["router_gone"] = True
                back["at"] = None
                cut.add(k)

            def write(key: str, payload: tuple[bytes, int]) -> tuple[str, int] | None:
                """Record one message; (topic, robot) if it was a robot's, else None."""
                topic, _, k = key[plen:].partition("/")
                if not k.isdigit() or int(k) >= scenario.n:  # (no such robot in this run)
                    return None
                rec.write(topic, int(k), *payload)
                return topic, int(k)

            gc.collect()
            gc.freeze()
            gc.disable()
            while pending and not stop["now"]:
                if cut and not _cut_off(session, had_router):
                    # the router is back: robots paced to the wall clock declare their tokens
                    # again (ALIVE below); those that have not within QUERY_TIMEOUT_S stopped
                    back["at"] = back["at"] or time.monotonic()
                    if time.monotonic() - back["at"] > QUERY_TIMEOUT_S:
                        pending -= cut
                        cut.clear()
                elif cut and time.monotonic() - back["lost"] > ROUTER_WAIT_S:
                    log.error("recorder: no router for %.0f s; closing the log", ROUTER_WAIT_S)
                    break
                try:
                    kind, key, payload = q.get(timeout=1.0)
                except queue.Empty:
                    continue
                if kind == MSG:
                    written = write(key, payload)
                    # a well-formed result is acknowledged (its robot leaves once it has the
                    # ack), but does not end the robot's part of the log: anyone on an open bus
                    # can publish a well-formed result under result/<k>. The robot's liveliness
                    # token going does (it leaves only after its result was acknowledged)
                    if written is not None and written[0] == "result" and _result_ok(payload[0], scenario, written[1]):
                        session.put(f"{prefix}/ack/{written[1]}", b"1",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
                        acked.add(written[1])
                elif kind == GONE:
                    k = _robot_of(key)
                    if k is None:
                        continue
                    if _cut_off(session, had_router):
                        router_went(k)
                    elif k in acked:  # (finished: it leaves once acknowledged)
                        pending.discard(k)
                    elif k not in doubtful:  # died, or the first of a router's going (see _cut_off)
                        doubtful.add(k)
                        _later(q.put, (SETTLE, key, None))
                elif kind == SETTLE:
                    k = _robot_of(key)
                    if k in doubtful:
                        doubtful.discard(k)
                        if _cut_off(session, had_router):
                            router_went(k)
                        else:
                            pending.discard(k)
                elif kind == ALIVE:  # (a robot started again after it died: wait for it too)
                    k = _robot_of(key)
                    if k is not None:
                        pending.add(k)
                        cut.discard(k)
                        doubtful.discard(k)
                        acked.discard(k)
            gc.enable()
            if stop.get("router_gone"):
                log.error("recorder: the router went away during the run: what was sent meanwhile "
                          "is missing from the log")
            sub.undeclare()
            while True:  # what arrived before the subscriber closed is kept
                try:
                    kind, key, payload = q.get_nowait()
                except queue.Empty:
                    break
                if kind == MSG:
                    write(key, payload)
            token.undeclare()
            live.undeclare()
            absent.undeclare()
            launcher.undeclare()
    finally:
        if rec is not None:
            rec.finish()
        for s, h in old.items():
            signal.signal(s, h)
    return 6 if stop.get("launcher_gone") or stop.get("router_gone") else 0
