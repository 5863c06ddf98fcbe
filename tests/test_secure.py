"""Secured runs: TLS, a random login per robot, per-robot access control (node.secure)."""

from __future__ import annotations

import json
import socket
import stat
import threading

import pytest
import zenoh

from analysis import log, replay
from node.launcher import RunOptions, free_port, launch
from node.scenario import load
from node.secure import write_material
from node.transport.zenoh_bus import make_config

MARK = b"PAYLOAD-IN-CLEAR-0123456789"


@pytest.fixture(scope="module")
def material(tmp_path_factory):
    return write_material(tmp_path_factory.mktemp("secure"), 5)


@pytest.fixture
def router(material):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("router", listen=[endpoint], file=material.router_config)) as session:
        yield endpoint, session


def _client(material, endpoint, user=None, password=None, ca=True):
    conf = make_config("client", connect=[endpoint], connect_timeout_ms=3000,
                       file=material.client_config(user) if user and password is None else None,
                       user=user if password is not None else None, password=password)
    if ca and (password is not None or user is None):
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(material.folder / "ca.pem")))
    return zenoh.open(conf)


def test_the_material_is_private_and_every_password_different(material):
    f = material.folder
    assert stat.S_IMODE(f.stat().st_mode) == 0o700
    for name in ("users.txt", "router-key.pem", "robot0.json5", "recorder.json5"):
        assert stat.S_IMODE((f / name).stat().st_mode) == 0o600, name
    pw = material.passwords
    assert set(pw) == {f"robot{k}" for k in range(5)} | {"recorder"}
    assert len(set(pw.values())) == len(pw) and min(len(p) for p in pw.values()) >= 20
    again = write_material(f.parent / "again", 5)
    assert not set(again.passwords.values()) & set(pw.values())  # random, not derived
    assert (f / "users.txt").read_text().count("\n") == 6


def test_strangers_wrong_passwords_and_plain_tcp_are_refused(material, router):
    ep, _ = router
    with pytest.raises(zenoh.ZError):
        _client(material, ep)  # TLS and the right CA, but no login
    with pytest.raises(zenoh.ZError):
        _client(material, ep, "robot3", "wrong")
    with pytest.raises(zenoh.ZError):
        _client(material, ep.replace("tls/", "tcp/"), "robot3", material.passwords["robot3"], ca=False)
    with pytest.raises(zenoh.ZError):  # the right login, without the run's CA: the router is not trusted
        _client(material, ep, "robot3", material.passwords["robot3"], ca=False)
    with _client(material, ep, "robot3"):
        pass  # and the robot's own config gets in


def test_a_robot_cannot_speak_as_another(material, router):
    ep, session = router
    got: list[str] = []
    own = threading.Event()

    def on(s):
        got.append(str(s.key_expr))
        if str(s.key_expr) == "mrta/acl/air/3":
            own.set()

    sub = session.declare_subscriber("mrta/acl/**", on)
    with _client(material, ep, "robot3") as r3:
        # robot 3 tries to speak as robot 4, then speaks as itself; its messages arrive in
        # order, so once its own record is in, a forged one would have arrived before it
        for _ in range(100):
            for key in ("air/4", "result/4", "event/4", "ack/4", "plan/4", "cmd/4", "pose/4", "air/3"):
                r3.put(f"mrta/acl/{key}", b"x", congestion_control=zenoh.CongestionControl.BLOCK)
            if own.wait(0.2):
                break
    sub.undeclare()
    assert own.is_set() and set(got) == {"mrta/acl/air/3"}, got


def test_a_robot_may_say_and_hear_what_rejoining_moving_and_driving_need(material, router):
    # a rejoining robot hears its neighbours' events (their grants), a moving one every plan; a
    # car's driver, logged in as its robot, takes the robot's motion goals and gives its pose
    # (before, the access control let none of these through: --secure with --restart waited
    # for grants that never came)
    ep, _ = router
    want = {"robot4": {"mrta/acl/event/3", "mrta/acl/plan/3"}, "driver": {"mrta/acl/cmd/3"},
            "robot3": {"mrta/acl/pose/3"}}
    heard: dict[str, set[str]] = {w: set() for w in want}
    done = threading.Event()

    def on(who):
        def take(s):
            heard[who].add(str(s.key_expr))
            if all(heard[w] >= want[w] for w in want):
                done.set()
        return take

    with _client(material, ep, "robot3") as r3, _client(material, ep, "robot4") as r4, \
            _client(material, ep, "robot3") as driver:
        subs = [r4.declare_subscriber(f"mrta/acl/{t}/*", on("robot4")) for t in ("event", "plan")]
        subs.append(driver.declare_subscriber("mrta/acl/cmd/3", on("driver")))
        subs.append(r3.declare_subscriber("mrta/acl/pose/3", on("robot3")))
        for _ in range(50):  # (again until the subscriptions have reached the router)
            for key in ("event/3", "plan/3", "cmd/3"):
                r3.put(f"mrta/acl/{key}", b"x")
            driver.put("mrta/acl/pose/3", b"x")
            if done.wait(0.2):
                break
        for s in subs:
            s.undeclare()
    assert heard == want, heard


def test_history_queries_pass_the_secured_router(material, router):
    ep, _ = router
    with _client(material, ep, "robot3") as r3, _client(material, ep, "robot4") as r4:
        q = r4.declare_queryable("mrta/acl/history/4", lambda query: query.reply("mrta/acl/history/4", b"records"))
        got = []
        for _ in range(50):
            got = [r.ok.payload.to_bytes() for r in r3.get("mrta/acl/history/4", timeout=2.0) if r.ok is not None]
            if got:
                break
        q.undeclare()
    assert got == [b"records"]


class Proxy:
    """A loopback TCP proxy that keeps a copy of every byte it forwards, both ways."""

    def __init__(self, target_port: int):
        self.target = target_port
        self.seen = bytearray()
        self.lock = threading.Lock()
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                a, _ = self.server.accept()
            except OSError:
                return
            b = socket.create_connection(("127.0.0.1", self.target))
            for src, dst in ((a, b), (b, a)):
                threading.Thread(target=self._pipe, args=(src, dst), daemon=True).start()

    def _pipe(self, src, dst):
        try:
            while data := src.recv(65536):
                with self.lock:
                    self.seen += data
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self):
        self.server.close()


def _through_proxy(material, scheme: str) -> tuple[bytes, bool]:
    """A robot publishes MARK through a proxy to a router (TLS or plain TCP); what crossed the wire."""
    port = free_port()
    if scheme == "tls":
        rconf = make_config("router", listen=[f"tls/127.0.0.1:{port}"], file=material.router_config)
    else:
        rconf = make_config("router", listen=[f"tcp/127.0.0.1:{port}"])
    arrived = threading.Event()
    with zenoh.open(rconf) as router:
        sub = router.declare_subscriber("mrta/wire/air/1", lambda s: arrived.set() if s.payload.to_bytes() == MARK
                                        else None)
        proxy = Proxy(port)
        # the certificate names 127.0.0.1, which the proxy's address is too
        ep = f"{scheme}/127.0.0.1:{proxy.port}"
        conf = make_config("client", connect=[ep], connect_timeout_ms=3000,
                           file=material.client_config("robot1") if scheme == "tls" else None)
        with zenoh.open(conf) as robot:
            for _ in range(100):
                robot.put("mrta/wire/air/1", MARK, congestion_control=zenoh.CongestionControl.BLOCK)
                if arrived.wait(0.2):
                    break
        sub.undeclare()
        proxy.close()
    with proxy.lock:
        return bytes(proxy.seen), arrived.is_set()


def test_the_wire_shows_no_payload_login_or_key_in_clear_text(material):
    plain, ok = _through_proxy(material, "tcp")
    assert ok and MARK in plain and b"mrta/wire/air/1" in plain  # the capture sees what crosses in clear
    wire, ok = _through_proxy(material, "tls")
    assert ok and len(wire) > 1000  # it did cross, through the proxy
    for secret in (MARK, b"mrta/wire", material.passwords["robot1"].encode(), b"robot1"):
        assert secret not in wire, secret


def test_a_whole_secured_run_equals_inproc(tmp_path):
    sc = load("scenarios/line.toml").with_overrides(seed=11)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", secure=True))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0} and z["per_round"] == i["per_round"]
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")
    assert (tmp_path / "z" / "secure" / "router.json5").exists()
    # no password on any command line: the robots read theirs from their own config file
    assert all("--password" not in (tmp_path / "z" / "logs" / f).read_text() for f in ("recorder.log",))
    v = replay.verify(tmp_path / "z" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])


def test_moving_radios_through_the_access_control_get_every_plan(tmp_path):
    # plans (where each robot's radio will be) pass the secured router: before, the access
    # control dropped every one, and the robots ran on their neighbours' air records alone
    sc = load("scenarios/mobile-small.toml")
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", secure=True))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and set(z["exit_codes"].values()) == {0} and z["malformed"] == 0
    # (over Zenoh a plan published after a robot finished is not handed to it, and how many
    # that is depends on the order the processes finish in: 99.7-99.8 % of the in-process count
    # alone on the machine, 98.8 % while a sweep and the suite shared it; the fault gave 0)
    assert z["messages_received"]["plan"] > 0.9 * i["messages_received"]["plan"] > 0, \
        (z["messages_received"], i["messages_received"])
    assert z["per_round"] == i["per_round"] and z["tracks"] == i["tracks"]


def test_a_login_or_ca_of_another_folder_gets_a_one_line_error_naming_both(material, router, tmp_path):
    from node.errors import BusError
    from node.transport.zenoh_bus import open_session

    ep, _ = router
    other = write_material(tmp_path / "other", 5)
    with pytest.raises(BusError) as e:
        open_session(make_config("client", connect=[ep], connect_timeout_ms=2000, file=other.client_config("robot0")))
    msg = str(e.value)
    assert "\n" not in msg and "refused the session" in msg and "root_ca_certificate" in msg, msg


def test_the_command_lines_secure_config_prints_can_be_pasted_into_a_shell(tmp_path):
    import shlex

    from typer.testing import CliRunner

    from node.cli import app

    folder = tmp_path / "odd dir" / "it's $here"
    res = CliRunner().invoke(app, ["secure-config", "--robots", "2", "-o", str(folder)])
    assert res.exit_code == 0, res.output
    lines = dict(ln.split(":", 1) for ln in res.output.splitlines() if ln.startswith(("router:", "robot k:")))
    assert shlex.split(lines["router"]) == ["mrta", "router", "--config", str(folder / "router.json5")]
    robot = shlex.split(lines["robot k"])
    assert robot[robot.index("--config") + 1] == str(folder / "robotK.json5"), robot
    assert (folder / "robot1.json5").is_file()
