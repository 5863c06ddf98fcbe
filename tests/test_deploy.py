"""Deployment: the compose file (secured routers: tests/test_secure.py)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from node import deploy

REPO = Path(__file__).resolve().parent.parent
COMPOSE = shutil.which("docker-compose")


def test_committed_compose_file_is_the_generators_output():
    assert (REPO / "docker-compose.yml").read_text() == deploy.compose_text(25)


def test_committed_router_override_is_the_generators_output():
    assert (REPO / deploy.OVERRIDE_FILE).read_text() == deploy.override_text()


def test_router_image_robots_and_pyproject_speak_one_zenoh_release():
    import tomllib
    from importlib.metadata import version

    assert deploy.ROUTER_IMAGE == f"eclipse/zenoh:{deploy.ZENOH_VERSION}"
    assert version("eclipse-zenoh") == deploy.ZENOH_VERSION
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    assert f"eclipse-zenoh=={deploy.ZENOH_VERSION}" in [d.replace(" ", "") for d in deps]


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


def _strings(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _strings(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _strings(v)
    elif isinstance(obj, str):
        yield obj


def test_a_dollar_in_a_value_is_written_so_compose_does_not_interpolate_it(tmp_path):
    import re

    import yaml

    scenario = "my scen/$HOME/a-${USER}.toml"
    text = deploy.compose_text(2, scenario)
    values = list(_strings(yaml.safe_load(text)))
    # Compose reads $VAR and ${VAR} in a value as its environment's and $$ as one $: no $ stands alone
    assert not [v for v in values if re.search(r"\$(?!\$)", v.replace("$$", ""))], values
    assert scenario in [v.replace("$$", "$") for v in values]
    if COMPOSE is not None:  # and Compose itself leaves it as it was
        (tmp_path / "docker-compose.yml").write_text(text)
        (tmp_path / "broker-configs").symlink_to(REPO / "broker-configs")
        shutil.copy(REPO / "Dockerfile", tmp_path / "Dockerfile")
        out = subprocess.run([COMPOSE, "config"], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                             env={"PATH": "/usr/bin:/bin", "HOME": "/HOME-OF-THE-HOST", "USER": "someone"})
        assert out.returncode == 0, out.stderr
        assert "HOME-OF-THE-HOST" not in out.stdout and "someone" not in out.stdout, out.stdout
