"""A hostile client thrown at a zenoh run: what the run and replay make of it (a measurement).

``python -m analysis.hostile [--messages 10000] [--robots 25] [--secure]`` runs a scenario over
zenoh (robots in their own processes, the launcher's embedded router on the open loopback bus)
while a client connected to the same router throws ``--messages`` messages, round-robin over the
kinds in :data:`KINDS`: malformed ones (garbage, wrong types, another robot's key, unknown
robots, records promising silence past the run's end) and well-formed lies (forged frames at
upcoming ticks, "finished" records, forged results, forged reception reports, acks). It then
runs the same scenario in process, and verifies the log (``replay --verify``, with
re-execution), and prints one table: what the run counted and dropped, whether its outcome
equals the clean run's, and what replay flagged. ``--secure`` makes it a secured run
(``mrta run --secure``): the client has no login, so it should not get onto the bus at all.
"""

from __future__ import annotations

import argparse
import json
import random
import threading
import time
from collections import Counter
from pathlib import Path

from node.wire import HORIZON_END, LISTEN, AirRecord, encode_air, encode_rx
from .studies import count

KINDS = ("event-garbage", "event-types", "event-other-key", "event-unknown-robot",
         "result-garbage", "result-types", "result-other-key", "result-forged",
         "air-garbage", "air-other-key", "air-past-end", "air-unknown-robot",
         "air-forged-frame", "air-finished-lie", "rx-forged", "ack-forged")


def _record(node, tick, horizon, action=LISTEN, frame=None, x=0.0, y=0.0, power=0.0):
    return encode_air(AirRecord(node, tick, horizon, action, frame, x, y, power))


class Attacker:
    def __init__(self, endpoint: str, prefix: str, n: int, end_tick: int, total: int, seed: int = 1):
        self.endpoint, self.prefix, self.n, self.end, self.total = endpoint, prefix, n, end_tick, total
        self.rng = random.Random(seed)
        self.sent: Counter = Counter()
        self.error: str | None = None
        self.latest: dict[int, tuple[int, bytes | None, float, float, float]] = {}  # robot -> (tick, frame, x, y, dBm)
        self.lies: set[bytes] = set()  # the well-formed records it forged
        self.started = threading.Event()
        self.done = threading.Event()

    def _message(self, kind: str) -> tuple[str, bytes]:
        r, n, p = self.rng, self.n, self.prefix
        k = r.randrange(n)
        tick, frame, x, y, pw = self.latest.get(k, (0, None, 0.0, 0.0, 0.0))
        if kind == "event-garbage":
            return f"{p}/event/{k}", bytes(r.randrange(256) for _ in range(r.randrange(1, 40)))
        if kind == "event-types":
            bad = r.choice([{"node": k, "kind": "off", "round": "x"}, {"node": [k], "kind": "round_start", "round": 0},
                            {"node": k, "kind": "round_start", "round": [0]},
                            {"node": k, "kind": "off", "round": 1, "allocated": "many"}, {"node": k, "kind": 7}])
            return f"{p}/event/{k}", json.dumps(bad).encode()
        if kind == "event-other-key":
            return f"{p}/event/{k}", json.dumps({"node": (k + 1) % n, "kind": "off", "round": 1, "tick": 5}).encode()
        if kind == "event-unknown-robot":
            return f"{p}/event/{n + 7}", json.dumps({"node": n + 7, "kind": "off", "round": 1}).encode()
        if kind == "result-garbage":
            return f"{p}/result/{k}", b"\x00" + bytes(r.randrange(256) for _ in range(20))
        if kind == "result-types":
            return f"{p}/result/{k}", json.dumps({"node": k, "rounds": [{"round": "x"}]}).encode()
        if kind == "result-other-key":
            return f"{p}/result/{k}", json.dumps({"node": (k + 1) % n, "rounds": []}).encode()
        if kind == "result-forged":  # well-formed: robot k "completed nothing"
            return f"{p}/result/{k}", json.dumps({"node": k, "rounds": [], "malformed": 0, "queue": []}).encode()
        if kind == "air-garbage":
            return f"{p}/air/{k}", bytes(r.randrange(256) for _ in range(r.randrange(1, 60)))
        if kind == "air-other-key":
            return f"{p}/air/{k}", _record((k + 1) % n, tick + 3, tick + 4, x=x, y=y)
        if kind == "air-past-end":
            return f"{p}/air/{k}", _record(k, tick + 2, r.choice([10 ** 9, 2 ** 63 - 1]), x=x, y=y)
        if kind == "air-unknown-robot":
            return f"{p}/air/{n + 3}", _record(n + 3, tick + 1, tick + 2, 2, b"forged", x=x, y=y)
        if kind == "air-forged-frame":  # a real frame of k, at one of its upcoming ticks
            t = tick + r.randrange(1, 40)
            data = _record(k, t, t + 1, 2, frame or b"\x01" * 20, x=x, y=y, power=pw)
            self.lies.add(data)
            return f"{p}/air/{k}", data
        if kind == "air-finished-lie":  # "k is done": silence from here to the end
            data = _record(k, tick + r.randrange(1, 40), HORIZON_END, 0, x=x, y=y, power=pw)
            self.lies.add(data)
            return f"{p}/air/{k}", data
        if kind == "rx-forged":
            return f"{p}/rx/{k}", encode_rx(k, [(tick + 1, 1, ((k + 1) % n,))])
        if kind == "ack-forged":
            return f"{p}/ack/{k}", b"ok"
        raise ValueError(kind)

    def run(self) -> None:
        import zenoh

        from node.transport.zenoh_bus import make_config
        from node.wire import TX, Malformed, decode_air

        want = {f"{self.prefix}/alive/robot/{k}" for k in range(self.n)} | {f"{self.prefix}/alive/recorder"}
        seen: set[str] = set()
        up = threading.Event()
        try:
            with zenoh.open(make_config("client", connect=[self.endpoint], connect_timeout_ms=30_000)) as s:
                def on_token(sample):
                    seen.add(str(sample.key_expr))
                    if want <= seen:
                        up.set()

                def on_air(sample):
                    try:
                        rec = decode_air(sample.payload.to_bytes())
                    except Malformed:
                        return
                    old = self.latest.get(rec.node, (0, None, 0.0, 0.0, 0.0))
                    frame = rec.frame if rec.action == TX else old[1]
                    self.latest[rec.node] = (max(old[0], rec.tick), frame, rec.x_m, rec.y_m, rec.tx_power_dbm)

                tok = s.liveliness().declare_subscriber(f"{self.prefix}/alive/**", on_token, history=True)
                sub = s.declare_subscriber(f"{self.prefix}/air/*", on_air)
                if not up.wait(180):
                    raise TimeoutError(f"the run never came up: {sorted(want - seen)[:3]}")
                self.started.set()
                pubs: dict[str, object] = {}
                for i in range(self.total):
                    kind = KINDS[i % len(KINDS)]
                    key, data = self._message(kind)
                    pub = pubs.get(key)
                    if pub is None:
                        pub = pubs[key] = s.declare_publisher(key)
                    pub.put(data)
                    self.sent[kind] += 1
                    if i % 200 == 199:
                        time.sleep(0.02)  # spread over the run (pacing an attack is the point)
                sub.undeclare()
                tok.undeclare()
        except Exception as e:  # the client being refused (a secured run) is a result, not a crash
            self.error = f"{type(e).__name__}: {str(e).splitlines()[0][:160]}"
        finally:
            self.done.set()


def main(argv: list[str] | None = None) -> int:
    from rich.console import Console
    from rich.table import Table

    from analysis import log, replay
    from node.launcher import RunOptions, free_port, launch
    from node.scenario import load
    ap = argparse.ArgumentParser(prog="python -m analysis.hostile", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="scenarios/paper-static.toml")
    ap.add_argument("--robots", type=count(1, 4096), default=25)
    ap.add_argument("--strategy", default="dbta")
    ap.add_argument("--tasks", type=count(1, 100_000), default=30)
    ap.add_argument("--messages", type=count(1, 10_000_000), default=10_000)
    ap.add_argument("--secure", action="store_true")
    ap.add_argument("-o", "--out", default="out/hostile")
    args = ap.parse_args(argv)
    con = Console()
    sc = load(args.scenario).with_overrides(robots=args.robots, strategy=args.strategy, tasks=args.tasks)
    out = Path(args.out)
    port = free_port()
    run_id = "hostile"
    endpoint = f"{'tls' if args.secure else 'tcp'}/127.0.0.1:{port}"
    atk = Attacker(f"tcp/127.0.0.1:{port}", f"mrta/{run_id}", sc.n, sc.chaos.end_tick, args.messages)
    thread = threading.Thread(target=atk.run, daemon=True)
    thread.start()
    t0 = time.monotonic()
    z = launch(sc, RunOptions(out=out / "zenoh", transport="zenoh", run_id=run_id, listen=endpoint,
                              secure=args.secure))
    wall = time.monotonic() - t0
    thread.join(60)
    clean = launch(sc, RunOptions(out=out / "inproc", transport="inproc"))
    v = replay.verify(out / "zenoh" / "run.mcap")
    same = z["per_round"] == clean["per_round"] and \
        log.receptions(out / "zenoh" / "run.mcap") == log.receptions(out / "inproc" / "run.mcap")
    from node.wire import decode_air

    msgs = list(log.messages(out / "zenoh" / "run.mcap"))
    forged = [i for i, m in enumerate(msgs) if m.topic == "air" and m.data in atk.lies]
    at = {(d.node, d.tick) for d in v.divergences}
    caught = sum(1 for i in forged if i in v.foreign or (msgs[i].node, decode_air(msgs[i].data).tick) in at)
    forged_results = [m for m in msgs if m.topic == "result" and b'"queue": []' in m.data and b'"rounds": []' in m.data]
    rejects = z.get("bus_rejects", {})
    t = Table(title=f"hostile client: {sum(atk.sent.values())} messages at a {sc.n}-robot zenoh run"
                    + (" (secured)" if args.secure else ""))
    t.add_column("what")
    t.add_column("value", justify="right")
    t.add_row("messages sent, by kind", ", ".join(f"{k} {c}" for k, c in atk.sent.items()) or "none")
    t.add_row("attacker's session", atk.error or "connected")
    t.add_row("run wall s", f"{wall:.1f}")
    t.add_row("exit codes (robots)", str(sorted(Counter(z["exit_codes"].values()).items())))
    t.add_row("recorder exit code", str(z.get("recorder_exit_code")))
    t.add_row("dead robots", str(z["dead"]))
    t.add_row("launcher dropped (bus_rejects)", json.dumps({k: sum(v.values()) for k, v in rejects.items()}))
    t.add_row("robots dropped as malformed (sum)", str(z.get("malformed")))
    t.add_row("outcome equals the clean in-process run", str(same))
    if sc.chaos.app == "alloc":
        t.add_row("makespan s: hostile / clean", f"{z.get('makespan_s')} / {clean.get('makespan_s')}")
    t.add_row("replay: receptions mismatching", str(len(v.mismatches)))
    t.add_row("replay: robots diverging on re-execution", str(len({d.node for d in v.divergences})))
    t.add_row("replay: forged records in the log / flagged", f"{len(forged)} / {caught}")
    t.add_row("replay: forged results in the log / results flagged",
              f"{len(forged_results)} / {sum(1 for d in v.divergences if 'result differs' in d.what)}")
    t.add_row("replay: summary differences", str(len(v.metric_diffs)))
    t.add_row("replay: verified", str(v.ok))
    con.print(t)
    (out / "hostile.json").write_text(json.dumps({
        "sent": dict(atk.sent), "attacker": atk.error, "wall_s": wall, "exit_codes": z["exit_codes"],
        "recorder_exit_code": z.get("recorder_exit_code"), "dead": z["dead"], "bus_rejects": rejects,
        "malformed": z.get("malformed"), "equals_clean": same, "replay_mismatches": len(v.mismatches),
        "replay_divergences": [str(d) for d in v.divergences], "forged_records": len(forged),
        "forged_records_flagged": caught, "forged_results": len(forged_results),
        "summary_diffs": v.metric_diffs[:50]}, indent=1))
    return 0


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
