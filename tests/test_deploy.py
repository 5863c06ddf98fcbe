"""Deployment: the compose file, broker configs with access control, two routers bridged."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
from pathlib import Path

import pytest
import zenoh

from analysis import log
from node import deploy
from node.launcher import RunOptions, free_port, launch
from node.scenario import load
from node.transport.zenoh_bus import make_config

REPO = Path(__file__).resolve().parent.parent
COMPOSE = shutil.which("docker-compose")


def test_committed_compose_file_is_the_generators_output():
    assert (REPO / "docker-compose.yml").read_text() == deploy.compose_text(25)


def test_compose_declares_router_recorder_and_one_service_per_robot():
    c = deploy.compose(25)["services"]
    assert set(c) == {"router", "recorder"} | {f"robot-{k}" for k in range(25)}
    assert c["router"]["image"].startswith("eclipse/zenoh")
    cfg = c["router"]["command"][-1].removeprefix("/configs/")
    assert (REPO / "broker-configs" / cfg).is_file()
    assert "./broker-configs:/configs:ro" in c["router"]["volumes"]
    assert "./out:/out" in c["recorder"]["volumes"]
    for k in range(25):
        env = c[f"robot-{k}"]["environment"]
        assert env["MRTA_ID"] == str(k) and env["MRTA_CONNECT"] == "tcp/router:7447"
        assert (REPO / env["MRTA_SCENARIO"]).is_file()
        assert c[f"robot-{k}"]["image"] == c["recorder"]["image"]


@pytest.mark.skipif(COMPOSE is None, reason="docker-compose (Debian's package) is not installed")
def test_compose_file_validates_and_declares_what_the_generator_says(tmp_path):
    out = subprocess.run([COMPOSE, "-f", str(REPO / "docker-compose.yml"), "config"], capture_output=True, text=True,
                         cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    gen = deploy.compose(25)["services"]
    text = out.stdout
    for name, svc in gen.items():
        assert f"  {name}:" in text
        for word in svc["command"]:
            assert word in text
    other = tmp_path / "docker-compose.yml"
    other.write_text(deploy.compose_text(3))
    (tmp_path / "broker-configs").symlink_to(REPO / "broker-configs")
    shutil.copy(REPO / "Dockerfile", tmp_path / "Dockerfile")
    assert subprocess.run([COMPOSE, "-f", str(other), "config", "-q"], cwd=tmp_path, timeout=120).returncode == 0


def test_committed_secure_config_is_the_generators_output():
    assert (REPO / "broker-configs" / "secure.json5").read_text() == deploy.secure_text(25)
    assert (REPO / "broker-configs" / "secure-users.txt").read_text() == deploy.secure_users(25)


@pytest.fixture
def secure_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = make_config("router", listen=[endpoint], file=REPO / "broker-configs" / "secure.json5")
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(REPO / "broker-configs" / "secure-users.txt")))
    with zenoh.open(conf):
        yield endpoint


def _client(endpoint, user=None, password=None):
    return zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=3000, user=user, password=password))


def test_access_control_refuses_strangers_and_forgery(secure_router):
    ep = secure_router
    with pytest.raises(zenoh.ZError):
        _client(ep)  # no credentials: not even a session
    with pytest.raises(zenoh.ZError):
        _client(ep, "robot3", "wrong")  # wrong password
    got: list[tuple[str, bytes]] = []
    own = threading.Event()

    def on(s):
        got.append((str(s.key_expr), s.payload.to_bytes()))
        if str(s.key_expr) == "mrta/acl/air/3":
            own.set()

    with _client(ep, "recorder", "change-me-recorder") as rec, _client(ep, "robot3", "change-me-3") as r3:
        sub = rec.declare_subscriber("mrta/acl/**", on)
        # robot 3 tries to speak as robot 4, then speaks as itself; its messages arrive in order,
        # so once its own record is in, a forged one would have arrived before it
        for _ in range(100):
            r3.put("mrta/acl/air/4", b"forged", congestion_control=zenoh.CongestionControl.BLOCK)
            r3.put("mrta/acl/rx/4", b"forged", congestion_control=zenoh.CongestionControl.BLOCK)
            r3.put("mrta/acl/air/3", b"own", congestion_control=zenoh.CongestionControl.BLOCK)
            if own.wait(0.2):
                break
        sub.undeclare()
    assert own.is_set()
    assert all(k == "mrta/acl/air/3" for k, _ in got), got


def test_a_whole_run_through_the_secured_router_equals_inproc(tmp_path):
    sc = load("scenarios/line.toml").with_overrides(seed=11)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh", router_config=REPO / "broker-configs" / "secure.json5",
                              users=REPO / "broker-configs" / "secure-users.txt"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and z["per_round"] == i["per_round"]
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")


def test_history_queries_pass_the_secured_router(secure_router):
    # a robot asks a neighbour for records it missed; only the owner may answer for its key
    ep = secure_router
    with _client(ep, "robot3", "change-me-3") as r3, _client(ep, "robot4", "change-me-4") as r4:
        q = r4.declare_queryable("mrta/acl/history/4", lambda query: query.reply("mrta/acl/history/4", b"records"))
        got = []
        for _ in range(50):
            got = [r.ok.payload.to_bytes() for r in r3.get("mrta/acl/history/4", timeout=2.0) if r.ok is not None]
            if got:
                break
        assert got == [b"records"]
        q.undeclare()
