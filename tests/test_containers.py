"""The fleet in containers and one robot on aarch64, for real.

- The project's image is built from the Dockerfile on a Debian base made locally
  (``.ci/containers.sh``: debootstrap, ``podman import``), with the dependencies from a local
  wheelhouse, so no registry is needed.
- The generated compose file runs under rootful podman with podman-compose (Debian's 1.0.3; the
  router from the project's image via the generated override, as image registries cannot be
  reached here). The MCAP the recorder container wrote must equal the in-process run of the
  same scenario, reception for reception.
- A robot container killed mid-run behaves as a killed robot process does.
- One robot runs under qemu user-mode emulation in an arm64 Debian root file system, with the
  aarch64 wheels of its dependencies, in a fleet of native robots: the run equals inproc.
Skipped, with the reason, where containers or emulation cannot run.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from analysis import log, replay
from node import deploy
from node.launcher import RunOptions, free_port, launch
from node.scenario import load

from .hosts import REPO, mrta_argv, start, summary_from_log, wait_all

CACHE = Path(os.environ.get("MRTA_CACHE", "/var/cache/mrta"))
BASE = "localhost/mrta-base:bookworm"
ARM_ROOT = CACHE / "rootfs-arm64"
PODMAN, COMPOSE = shutil.which("podman"), shutil.which("podman-compose")
TIMEOUT_S = 600
SETUP = "run .ci/containers.sh as root (./dev test does)"


def _run(argv, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT_S, **kw)


def _why_no_containers() -> str | None:
    if os.geteuid() != 0:
        return "rootful podman needs root"
    if not PODMAN or not COMPOSE:
        return f"podman and podman-compose are not installed ({SETUP})"
    if _run([PODMAN, "image", "exists", BASE]).returncode:
        return f"no {BASE} image ({SETUP})"
    if not list((CACHE / "wheels-amd64").glob(".stamp-*")):
        return f"no wheelhouse in {CACHE / 'wheels-amd64'} ({SETUP})"
    probe = _run([PODMAN, "run", "--rm", BASE, "true"])
    if probe.returncode:
        return "containers cannot run here: " + probe.stderr.strip()[-300:]
    return None


@pytest.fixture(scope="module")
def image():
    why = _why_no_containers()
    if why:
        pytest.skip(why)
    t0 = time.monotonic()
    res = _run([PODMAN, "build", "--build-arg", f"BASE={BASE}", "--build-arg",
                "PIP_ARGS=--no-index --find-links /wheels", "-v", f"{CACHE / 'wheels-amd64'}:/wheels:ro",
                "-t", deploy.IMAGE, str(REPO)])
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    print(f"image {deploy.IMAGE} built in {time.monotonic() - t0:.0f} s")
    size = _run([PODMAN, "image", "inspect", deploy.IMAGE, "--format", "{{.Size}}"]).stdout.strip()
    print(f"image size {int(size) / 1e6:.0f} MB")
    return deploy.IMAGE


class Fleet:
    """The generated compose file and its router override in a folder of their own, under podman-compose."""

    def __init__(self, folder: Path, robots: int, scenario: str, run_id: str):
        self.dir, self.project = folder, f"mrta{run_id}{uuid.uuid4().hex[:6]}"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "docker-compose.yml").write_text(deploy.compose_text(robots, scenario, run_id))
        (folder / deploy.OVERRIDE_FILE).write_text(deploy.override_text())
        shutil.copytree(REPO / "broker-configs", folder / "broker-configs")
        (folder / "out").mkdir()
        self.mcap = folder / "out" / "run.mcap"
        self.services = ["router", "recorder"] + [f"robot-{k}" for k in range(robots)]

    def name(self, service: str) -> str:
        return f"{self.project}_{service}_1"

    def compose(self, *args: str) -> subprocess.CompletedProcess:
        return _run([COMPOSE, "-p", self.project, "-f", "docker-compose.yml", "-f", deploy.OVERRIDE_FILE, *args],
                    cwd=self.dir)

    def up(self) -> float:
        t0 = time.monotonic()
        res = self.compose("up", "-d")
        assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
        return t0

    def wait(self, service: str) -> int:
        res = _run([PODMAN, "wait", self.name(service)])
        assert res.returncode == 0, res.stderr
        return int(res.stdout.strip().splitlines()[-1])

    def exit_code(self, service: str) -> int:
        return int(_run([PODMAN, "inspect", self.name(service), "--format", "{{.State.ExitCode}}"]).stdout.strip())

    def logs(self, service: str) -> str:
        res = _run([PODMAN, "logs", self.name(service)])
        return res.stdout + res.stderr

    def down(self) -> None:
        self.compose("down")

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc) -> None:
        self.down()


def _equals_inproc(mcap: Path, tmp_path: Path, scenario: str) -> None:
    sc = load(REPO / scenario)
    i = launch(sc, RunOptions(out=tmp_path / "inproc", transport="inproc"))
    assert log.receptions(mcap) == log.receptions(tmp_path / "inproc" / "run.mcap")
    assert summary_from_log(mcap)["per_round"] == i["per_round"]


@pytest.mark.parametrize("robots,scenario", [(8, "scenarios/line.toml"), (25, "scenarios/demo.toml")])
def test_the_compose_fleet_equals_inproc(image, tmp_path, robots, scenario):
    with Fleet(tmp_path / "fleet", robots, scenario, f"c{robots}") as fleet:
        t0 = fleet.up()
        assert fleet.wait("recorder") == 0, fleet.logs("recorder")[-2000:]
        codes = {s: fleet.wait(s) for s in fleet.services[2:]}
        wall = time.monotonic() - t0
        assert set(codes.values()) == {0}, {s: fleet.logs(s)[-500:] for s, c in codes.items() if c}
        assert "started run" in fleet.logs("robot-0")
        print(f"{robots} robots in containers: {wall:.1f} s from 'up -d' to the last exit")
    _equals_inproc(fleet.mcap, tmp_path, scenario)


def test_a_killed_robot_container_is_a_killed_robot(image, tmp_path):
    scenario, victim = "scenarios/paper-static.toml", 4
    with Fleet(tmp_path / "fleet", 9, scenario, "kill") as fleet:
        fleet.up()
        # follow the victim's log until it is in round 2, then kill its container
        follow = subprocess.Popen([PODMAN, "logs", "-f", fleet.name(f"robot-{victim}")], stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        seen = []
        for line in follow.stdout:
            seen.append(line)
            if re.search(r"round 2 ", line):
                break
        assert any(re.search(r"round 2 ", ln) for ln in seen), "".join(seen)[-2000:]
        assert _run([PODMAN, "kill", fleet.name(f"robot-{victim}")]).returncode == 0
        follow.wait(timeout=TIMEOUT_S)
        assert fleet.wait("recorder") == 0, fleet.logs("recorder")[-2000:]
        codes = {s: fleet.wait(s) for s in fleet.services[2:]}
        assert codes.pop(f"robot-{victim}") == 137  # SIGKILL, as the launcher's kill
        assert set(codes.values()) == {0}, {s: fleet.logs(s)[-500:] for s, c in codes.items() if c}
    # as with a killed process: its neighbours noticed, the survivors re-allocated its tasks and
    # did every one, its log ends where it died, and replay re-executes everyone to the same records
    results = {r["node"] for r in log.json_messages(fleet.mcap, "result")}
    assert results == set(range(9)) - {victim}
    lost = {e["neighbour"] for e in log.json_messages(fleet.mcap, "event") if e["kind"] == "neighbour_lost"}
    assert lost == {victim}
    s = summary_from_log(fleet.mcap)
    assert s["tasks_completed"] == s["tasks_total"] and s["tasks_lost"] == 0 and s["tasks_reallocated"] > 0
    v = replay.verify(fleet.mcap)
    assert v.ok, (v.mismatches[:3], [str(d) for d in v.divergences[:3]])


def _why_no_arm() -> str | None:
    if os.geteuid() != 0:
        return "chroot needs root"
    if not Path("/proc/sys/fs/binfmt_misc/qemu-aarch64").exists():
        return f"qemu-aarch64 is not registered with binfmt_misc ({SETUP})"
    if not list((ARM_ROOT / "opt" / "mrta").glob(".stamp-*")):
        return f"no arm64 root file system with the dependencies in {ARM_ROOT} ({SETUP})"
    return None


def test_an_aarch64_robot_joins_a_fleet_of_native_robots(tmp_path):
    why = _why_no_arm()
    if why:
        pytest.skip(why)
    scenario, arm = "scenarios/line.toml", 3
    sc = load(REPO / scenario)
    # this checkout's code, run by the arm64 root file system's aarch64 Python and wheels
    inside = Path("/tmp") / f"mrta-{uuid.uuid4().hex[:8]}"
    src = ARM_ROOT / inside.relative_to("/")
    for pkg in ("node", "analysis"):
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / scenario, src / "scenario.toml")
    ep = f"tcp/127.0.0.1:{free_port()}"
    mcap = tmp_path / "run.mcap"
    router = start(mrta_argv(["mrta", "router", "--listen", ep]), log=tmp_path / "router.log")
    try:
        procs = [start(mrta_argv(["mrta", "record", scenario, "--connect", ep, "--run", "arm", "--out", str(mcap)]),
                       log=tmp_path / "recorder.log")]
        for k in range(sc.n):
            if k == arm:
                argv = ["env", "-i", "PATH=/usr/sbin:/usr/bin:/sbin:/bin", f"PYTHONPATH={inside}", "chroot",
                        str(ARM_ROOT), "/opt/mrta/bin/python", "-m", "node.proc", "node", "--id", str(k),
                        str(inside / "scenario.toml"), "--connect", ep, "--run", "arm"]
                procs.append(subprocess.Popen(argv, stdout=open(tmp_path / f"robot-{k}.log", "wb"),
                                              stderr=subprocess.STDOUT))
            else:
                procs.append(start(mrta_argv(["mrta", "node", "--id", str(k), scenario, "--connect", ep,
                                              "--run", "arm"]), log=tmp_path / f"robot-{k}.log"))
        codes = wait_all(procs, TIMEOUT_S)
    finally:
        router.terminate()
        wait_all([router], 30)
        shutil.rmtree(src, ignore_errors=True)
    arm_log = (tmp_path / f"robot-{arm}.log").read_text()
    assert codes == [0] * (sc.n + 1), arm_log[-2000:]
    assert re.search(r"started run arm: .*\(aarch64, Python 3\.11", arm_log), arm_log
    _equals_inproc(mcap, tmp_path, scenario)
