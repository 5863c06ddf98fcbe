"""Robots on separate hosts: network namespaces with their own addresses, and two routers bridged."""

from __future__ import annotations

import pytest

from analysis import log
from node import deploy
from node.launcher import RunOptions, free_port, launch
from node.scenario import load

from .hosts import REPO, Hosts, mrta_argv, netns_available, start, summary_from_log, wait_all

SCENARIO = "scenarios/line.toml"


def _single_host(tmp_path):
    sc = load(SCENARIO)
    s = launch(sc, RunOptions(out=tmp_path / "single", transport="inproc"))
    return s, log.receptions(tmp_path / "single" / "run.mcap")


def test_two_routers_bridged_carry_one_run(tmp_path):
    sc = load(SCENARIO)
    a, b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    routers = [
        start(mrta_argv(["mrta", "router", "--config", "broker-configs/router-a.json5", "--listen", a]),
              log=tmp_path / "router-a.log"),
    ]
    # router B connects to A: the config's placeholder endpoint is replaced by A's real one
    conf_b = tmp_path / "router-b.json5"
    conf_b.write_text((REPO / "broker-configs" / "router-b.json5").read_text()
                      .replace("tcp/router-a:7447", a).replace("tcp/0.0.0.0:7448", b))
    routers.append(start(mrta_argv(["mrta", "router", "--config", str(conf_b)]), log=tmp_path / "router-b.log"))
    run_id = "bridged"
    mcap = tmp_path / "run.mcap"
    # the recorder and the first half of the robots on A, the rest on B
    procs = [start(mrta_argv(["mrta", "record", SCENARIO, "--connect", a, "--run", run_id, "--out", str(mcap)]),
                   log=tmp_path / "recorder.log")]
    for k in range(sc.n):
        ep = a if k < sc.n // 2 else b
        procs.append(start(mrta_argv(["mrta", "node", "--id", str(k), SCENARIO, "--connect", ep, "--run", run_id]),
                           log=tmp_path / f"robot-{k}.log"))
    try:
        codes = wait_all(procs)
    finally:
        for r in routers:
            r.terminate()
        wait_all(routers, 30)
    assert codes == [0] * (sc.n + 1), [(p, (tmp_path / f"robot-{k}.log").read_text()[-300:]) for k, p in
                                        enumerate(codes[1:]) if p]
    single, single_rx = _single_host(tmp_path)
    assert summary_from_log(mcap)["per_round"] == single["per_round"]
    assert log.receptions(mcap) == single_rx


@pytest.mark.skipif(netns_available() is not None, reason=str(netns_available()))
def test_robots_on_separate_hosts_in_network_namespaces(tmp_path):
    sc = load(SCENARIO)
    spec = deploy.compose(sc.n, scenario=SCENARIO, run_id="netns")["services"]
    names = ["router"] + [f"robot-{k}" for k in range(sc.n)]
    mcap = tmp_path / "run.mcap"
    with Hosts(names) as hosts:
        router_ep = f"tcp/{hosts.addr['router']}:{deploy.ROUTER_PORT}"
        cfg = spec["router"]["command"][-1].replace("/configs/", "broker-configs/")  # the mounted config
        router = start(mrta_argv(["mrta", "router", "--config", cfg]), netns=hosts.ns["router"],
                       log=tmp_path / "router.log")
        rec_cmd = [router_ep if w == "tcp/router:7447" else str(mcap) if w == "/out/run.mcap" else w
                   for w in spec["recorder"]["command"]]
        procs = [start(mrta_argv(rec_cmd), netns=hosts.ns["router"], log=tmp_path / "recorder.log")]
        for k in range(sc.n):
            svc = spec[f"robot-{k}"]
            env = {**svc["environment"], "MRTA_CONNECT": router_ep}
            procs.append(start(mrta_argv(svc["command"]), env=env, netns=hosts.ns[f"robot-{k}"],
                               log=tmp_path / f"robot-{k}.log"))
        try:
            codes = wait_all(procs)
        finally:
            router.terminate()
            wait_all([router], 30)
    assert codes == [0] * (sc.n + 1), (tmp_path / "robot-0.log").read_text()[-500:]
    single, single_rx = _single_host(tmp_path)
    assert summary_from_log(mcap)["per_round"] == single["per_round"]
    assert log.receptions(mcap) == single_rx
