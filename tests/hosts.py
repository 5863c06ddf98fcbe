"""Test helpers: run one deployment by hand (router(s), recorder, robots as separate processes),
optionally each in its own Linux network namespace, the way a multi-host deployment runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from analysis import summary as summary_mod
from analysis.log import Log
from analysis.replay import scenario_of
from node.wire import decode_json

REPO = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
MRTA = [sys.executable, "-m", "node.entry"]


def mrta_argv(command: list[str]) -> list[str]:
    """A compose command (["mrta", ...]) as this interpreter's argv."""
    assert command[0] == "mrta"
    return MRTA + command[1:]


def run_mrta(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``mrta ARGS...`` to its end, its output captured as text."""
    return subprocess.run(mrta_argv(["mrta", *args]), capture_output=True, text=True, timeout=timeout)


def start(argv: list[str], env: dict | None = None, log: Path | None = None, netns: str | None = None):
    if netns:
        argv = ["ip", "netns", "exec", netns] + argv
    out = open(log, "wb") if log else subprocess.DEVNULL
    return subprocess.Popen(argv, env={**ENV, **(env or {})}, stdout=out, stderr=subprocess.STDOUT, cwd=REPO)


def wait_all(procs, timeout: float = 300) -> list[int]:
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=timeout))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait())
    return codes


def summary_from_log(mcap: Path) -> dict:
    """The summary the launcher would have written, from the robots' results in the log."""
    log = Log.read(mcap)
    sc = scenario_of(log)
    results = {}
    for m in log.messages:
        if m.topic == "result":
            r = decode_json(m.data)
            results[int(r["node"])] = r
    return summary_mod.build(sc, results, transport="manual", wall_s=0.0, run_id="", dead=[])


def netns_available() -> str | None:
    """None if this process can make network namespaces, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if subprocess.run(["ip", "-V"], capture_output=True).returncode != 0:
        return "iproute2 (ip) is not installed"
    probe = f"mrta-probe-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    """Namespaces joined by veth pairs to a bridge in a switch namespace: 10.77.0.<k>/24 each."""

    def __init__(self, names: list[str]):
        self.tag = f"m{os.getpid() % 10000}"
        self.switch = f"{self.tag}-sw"
        self.names = names
        self.addr = {n: f"10.77.0.{i + 1}" for i, n in enumerate(names)}
        self.ns = {n: f"{self.tag}-{n}" for n in names}

    def _ip(self, *args: str, ns: str | None = None) -> None:
        cmd = ["ip"] + (["-n", ns] if ns else []) + list(args)
        subprocess.run(cmd, check=True, capture_output=True)

    def __enter__(self) -> "Hosts":
        self._ip("netns", "add", self.switch)
        self._ip("link", "add", "br0", "type", "bridge", ns=self.switch)
        self._ip("link", "set", "br0", "up", ns=self.switch)
        for i, n in enumerate(self.names):
            ns = self.ns[n]
            self._ip("netns", "add", ns)
            a, b = f"v{i}h", f"v{i}s"
            self._ip("link", "add", a, "type", "veth", "peer", "name", b, ns=self.switch)
            self._ip("link", "set", a, "netns", ns, ns=self.switch)
            self._ip("link", "set", b, "master", "br0", ns=self.switch)
            self._ip("link", "set", b, "up", ns=self.switch)
            self._ip("addr", "add", f"{self.addr[n]}/24", "dev", a, ns=ns)
            self._ip("link", "set", a, "up", ns=ns)
            self._ip("link", "set", "lo", "up", ns=ns)
        return self

    def __exit__(self, *exc) -> None:
        for ns in list(self.ns.values()) + [self.switch]:
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
                subprocess.run(["kill", "-9", pid], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
