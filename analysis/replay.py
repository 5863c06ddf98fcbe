"""Replay a run log: verify every reception, recompute the metrics, or put the traffic back on a bus.

Verification recomputes, with the same pure function the robots used (:func:`node.radio.resolve`),
what every robot must have decoded in every tick it reported listening, from the air records
alone (the transmissions in that tick, minus those of a neighbour the robot had declared lost
from that tick on and those a scripted partition cut off), and compares it with what the robot
reported. It then recomputes the
summary from the log: radio-on time, frames, collisions and captures per round and robot from
the raw air and reception records (not from what the robots counted), everything else from the
robots' recorded results, and compares the lot with ``summary.json``.

It also re-executes every robot (:mod:`analysis.reexec`): each one's protocol and application
run again from its neighbours' recorded records, and every frame, reception, event and result
it outputs is compared with the log, bit for bit. The summary is then recomputed from the
re-executed results, so a forged result in ``summary.json`` shows as a difference too.
Asynchronous (netflood) runs are checked by re-execution alone: their receptions span ticks.
"""

from __future__ import annotations

import bisect
import json
import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from node import radio
from node.proc import CONNECT_TIMEOUT_S
from node.radio import Rx, Tx
from node.scenario import Scenario, ScenarioError, parse
from node.wire import HORIZON_END, TX, Malformed, run_id_problem

from . import summary as summary_mod
from .log import NOT_MCAP, Log
from .reexec import Divergence, reexecute

# summary fields that describe the execution rather than the run's outcome
NOT_REPLAYABLE = {"wall_s", "timing", "run_id", "exit_codes", "recorder_exit_code", "transport", "dead", "realtime",
                  "baseline", "makespan_penalty_s", "restarted", "killed_at_round", "external_faults", "bus_rejects",
                  "bound"}


@dataclass
class Mismatch:
    tick: int
    node: int
    reported: tuple
    recomputed: tuple

    def __str__(self) -> str:
        return (f"tick {self.tick} robot {self.node}: reported {_fmt(self.reported)}, "
                f"recomputed {_fmt(self.recomputed)}")


def _fmt(o: tuple) -> str:
    kind, senders = o
    return Rx(kind).name.lower() + (f" from {list(senders)}" if senders else "")


@dataclass
class Verification:
    path: Path
    records: int = 0
    receptions: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    metric_diffs: list[str] = field(default_factory=list)
    summary_checked: bool = False
    truncated: str | None = None
    damaged: str | None = None
    malformed: int = 0
    seconds: float = 0.0
    recomputed: dict = field(default_factory=dict)
    divergences: list[Divergence] = field(default_factory=list)  # re-execution (analysis.reexec)
    reexecuted: dict = field(default_factory=dict)  # what re-execution checked: frames, receptions, events, results
    incomplete: list[str] = field(default_factory=list)  # robots a truncated log let re-execute in part only
    foreign: set[int] = field(default_factory=set)  # log indices of air records that do not follow on (flagged)
    decoded: list = field(default_factory=list)  # every message decoded and checked, by index (None: malformed)
    problems: list[str] = field(default_factory=list)  # of the log as a whole: damaged, nothing to verify
    covered: str = ""  # what of the run a log that ends early holds (and so what was verified)

    @property
    def ok(self) -> bool:
        return not self.mismatches and not self.metric_diffs and not self.divergences and not self.problems


def divergence_count(divergences: list[Divergence]) -> str:
    """How many divergences, in how many robots: "0 divergences", "1 divergence (robot 3)",
    "12 divergences in 4 robots" (a robot may diverge more than once: every forged record is one)."""
    n = len(divergences)
    robots = sorted({d.node for d in divergences})
    text = f"{n} divergence{'' if n == 1 else 's'}"
    if len(robots) == 1:
        return f"{text} (robot {robots[0]})"
    return f"{text} in {len(robots)} robots" if robots else text


def scenario_of(log: Log) -> Scenario:
    meta = log.metadata.get("run")
    if meta is None:
        if log.damaged == NOT_MCAP:
            raise ValueError(f"{log.path}: {NOT_MCAP}; expected a run's log")
        raise ValueError(f"{log.path}: no 'run' metadata record (" + (
            f"the log is damaged before it: {log.damaged}" if log.damaged else
            f"the log ends early, before it: {log.truncated}" if log.truncated else "not an mrta log?") + ")")
    source = meta.get("scenario_source") or str(log.path)
    try:
        sc = parse(meta.get("scenario_toml", ""), source, read_files=False)  # (a log never names a file to open)
    except ScenarioError as e:  # (the log's copy of the scenario, not the file it was made from)
        why = str(e)
        why = why[len(source) + 2:] if why.startswith(f"{source}: ") else why
        raise ValueError(f"{log.path}: the scenario recorded in the log (from {source}): {why}") from None
    where = f"{log.path}: run metadata"
    try:
        ov = json.loads(meta.get("overrides", "{}") or "{}")
    except ValueError as e:
        raise ValueError(f"{where}: overrides: expected a JSON object, got {meta.get('overrides')!r} ({e})") from None
    if not isinstance(ov, dict):
        raise ValueError(f"{where}: overrides: expected a JSON object, got {ov!r}")
    for key, kind in (("robots", int), ("seed", int), ("tasks", int), ("strategy", str), ("pattern", str),
                      ("protocol", str), ("mobility", str)):
        if ov.get(key) is not None and (not isinstance(ov[key], kind) or isinstance(ov[key], bool)):
            raise ValueError(f"{where}: overrides.{key}: expected {'an integer' if kind is int else 'a string'}, "
                             f"got {ov[key]!r}")

    def number(key: str, default: int) -> int:
        try:
            return int(meta.get(key, default))
        except ValueError:
            raise ValueError(f"{where}: {key}: expected an integer, got {meta.get(key)!r}") from None

    strategy = ov.get("strategy")
    try:
        return sc.with_overrides(protocol=ov.get("protocol"), robots=ov.get("robots", number("robots", sc.n)),
                                 seed=ov.get("seed", number("seed", sc.seed)),
                                 strategy=strategy,
                                 tasks=ov.get("tasks") if strategy not in (None, "none") else None,
                                 pattern=ov.get("pattern") if strategy not in (None, "none") else None,
                                 mobility=ov.get("mobility"))
    except ScenarioError as e:  # (named after the option the run was given; here the log's record of it)
        raise ValueError(f"{where}: the run's options as recorded: {e}") from None


def verify(path: str | Path, summary_path: str | Path | None = None, log: Log | None = None) -> Verification:
    """Verify the log at ``path`` (``log``: the same log, already read)."""
    t0 = time.perf_counter()
    log = log if log is not None else Log.read(path)
    v = Verification(Path(path), truncated=log.truncated, damaged=log.damaged)
    if log.damaged:
        v.problems.append(f"the log is damaged ({log.damaged})" + (": nothing after the damage could be read"
                                                                  if log.truncated else ""))
    sc = scenario_of(log)
    synchronous = sc.protocol == "chaos"
    model, seed, tick_us = sc.radio, sc.seed, sc.tick_us
    round_of = sc.chaos.round_of
    txs_at: dict[int, list[Tx]] = defaultdict(list)
    # where each robot's radio was: its records' positions, by the tick each record starts
    # (with mobility a record never spans two rounds, so the one covering a tick has its position)
    pos: dict[int, list[tuple[int, float, float]]] = defaultdict(list)
    tx_ticks: dict[int, list[int]] = defaultdict(list)
    reported: dict[int, list] = defaultdict(list)
    lost: dict[int, dict[int, list]] = defaultdict(dict)  # robot -> neighbour -> [from, to) not heard
    results: dict[int, dict] = {}
    n = sc.n
    # every robot run again first: it also tells which records do not follow on from their
    # robot's others (forged or replayed), which no robot's reception is checked against
    rex = reexecute(sc, log.messages, truncated=bool(log.truncated),
                    realtime=log.metadata.get("run", {}).get("realtime") == "true")
    foreign = v.foreign = rex.foreign
    v.decoded = rex.decoded
    for i, m in enumerate(log.messages):
        v.records += 1
        d = rex.decoded[i]  # (decoded and checked once, by the re-execution's split)
        try:
            if not 0 <= m.node < n:
                raise Malformed(f"a message of robot {m.node}, not in this run")
            if d is None and m.topic in ("air", "rx", "event", "result"):
                raise Malformed(f"a {m.topic} message that does not decode")
            if m.topic == "air":
                rec = d
                if foreign and i in foreign:
                    continue
                if rec.horizon > sc.chaos.end_tick and rec.horizon != HORIZON_END:
                    raise Malformed(f"record promising ticks up to {rec.horizon}, past the run's end")
                pos[rec.node].append((rec.tick, rec.x_m, rec.y_m))
                if rec.action == TX:
                    txs_at[rec.tick].append(Tx(rec.node, rec.x_m, rec.y_m, rec.tx_power_dbm, rec.frame))
                    tx_ticks[rec.node].append(rec.tick)
            elif m.topic == "rx":
                reported[m.node].extend(d[1])
            elif m.topic == "event":
                ev = d
                if ev.get("kind") == "neighbour_lost":  # not heard from this tick ...
                    lost[ev["node"]].setdefault(ev["neighbour"], []).append([ev["tick"], None])
                elif ev.get("kind") == "neighbour_back" and not ev.get("refused"):  # ... to this one
                    spans = lost[ev["node"]].get(ev["neighbour"])
                    if spans and spans[-1][1] is None:
                        spans[-1][1] = ev["tick"]
            elif m.topic == "result":
                results.setdefault(d["node"], d)  # (the launcher keeps the first, too)
        except (Malformed, KeyError, TypeError, ValueError):
            v.malformed += 1
    # every reported reception, recomputed
    stats: dict[tuple[int, int], dict[str, int]] = defaultdict(lambda: defaultdict(int))  # (round, node)
    resolve = radio.resolve
    plan = sc.fault_plan()  # scripted partitions cut links: the same filter the robots applied
    cut = plan.cut if plan.cuts else None
    for node, entries in reported.items() if synchronous else ():
        track = sorted(pos.get(node, ()))
        starts = [t for t, _x, _y in track]
        gone = lost.get(node, {})
        for tick, kind, senders in entries:
            k = bisect.bisect_right(starts, tick) - 1
            here = track[k][1:] if k >= 0 else None
            v.receptions += 1
            txs = txs_at.get(tick)
            if txs and gone:
                txs = [t for t in txs if not any(a <= tick and (b is None or tick < b) for a, b in gone.get(t.sender, ()))]
            if txs and cut is not None:
                txs = [t for t in txs if not cut(tick, t.sender, node)]
            out = resolve(model, seed, tick, node, here, txs) if txs and here else radio.SILENCE
            if out.kind != kind or out.senders != senders:
                v.mismatches.append(Mismatch(tick, node, (int(kind), tuple(senders)), (int(out.kind), out.senders)))
            s = stats[(round_of(tick), node)]
            s["listen"] += 1
            s["collisions"] += out.kind == Rx.COLLISION
            s["captures"] += bool(out.captured)
    for node, ticks in tx_ticks.items():
        for tick in ticks:
            stats[(round_of(tick), node)]["tx"] += 1
    v.divergences, v.incomplete = rex.divergences, rex.incomplete
    anything = any(d is not None for d in rex.decoded)
    if not anything:
        v.problems.append("nothing to verify: no message in the log is one of this run's robots' (air, rx, event "
                          "or result) that decodes")
    ticks = [d.tick for m, d in zip(log.messages, rex.decoded) if m.topic == "air" and d is not None]
    last = max(ticks, default=None)
    upto = ("no robot's record" if last is None else
            f"the robots' records up to tick {last:,}" + (f" (round {round_of(last)})" if synchronous else ""))
    if log.truncated and not log.damaged:
        v.covered = f"{upto}, and the results of {len(results)} of {n} robots"
    # (a part of a run is consistent or not; it is not a run whose outcome was checked)
    if not results and anything and not log.damaged:
        v.problems.append(("the log ends early and holds no robot's result: " if log.truncated else
                           "the log holds no robot's result (the run was interrupted, or its recorder stopped, "
                           "before any robot finished): ")
                          + (f"{upto} were checked, not the run's outcome" if last is not None
                             else "nothing of the run was checked"))
    v.reexecuted = {**rex.checked, "processes": rex.processes}
    if not synchronous:
        v.receptions = rex.checked["receptions"]
    # the summary from what the robots did when run again (a forged result in the log or the
    # summary shows), the recorded result where re-execution could not finish
    v.recomputed = _recomputed_summary(sc, {**results, **rex.results}, stats if synchronous else None, tick_us)
    if summary_path is None:
        cand = Path(path).with_name("summary.json")
        summary_path = cand if cand.is_file() else None
    if summary_path is not None:
        v.summary_checked = True
        v.metric_diffs = _compare(read_summary(summary_path), v.recomputed)
    v.seconds = time.perf_counter() - t0
    return v


def _recomputed_summary(sc: Scenario, results: dict[int, dict], stats, tick_us: int) -> dict:
    s = summary_mod.build(sc, results, transport="replay", wall_s=0.0, run_id="", dead=[])
    if stats is None:
        return s
    for row in s["per_round"]:
        r = row["round"]
        nodes = [int(k) for k in row["radio_on_s"]]
        row["radio_on_s"] = {str(k): (stats[(r, k)]["listen"] + stats[(r, k)]["tx"]) * tick_us / 1e6 for k in nodes}
        row["frames_sent"] = sum(stats[(r, k)]["tx"] for k in nodes)
        row["collisions"] = sum(stats[(r, k)]["collisions"] for k in nodes)
        row["captures"] = sum(stats[(r, k)]["captures"] for k in nodes)
    s.update(summary_mod.radio_totals(s["per_round"]))
    return s


def read_summary(path: str | Path) -> dict:
    """A summary.json to compare with, read; ValueError (naming the file) when it is not one."""
    path = Path(path)
    try:
        s = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"{path}: cannot read it ({e.strerror or e})") from None
    except ValueError as e:  # (not UTF-8, not JSON, an integer of thousands of digits)
        raise ValueError(f"{path}: expected a run's summary.json (a JSON object), and it is not JSON: {e}") from None
    except RecursionError:
        raise ValueError(f"{path}: expected a run's summary.json (a JSON object), and it nests arrays or objects "
                         "too deeply to read") from None
    if not isinstance(s, dict):
        raise ValueError(f"{path}: expected a run's summary.json (a JSON object), got a {type(s).__name__}")
    return s


def _compare(expected, got, where: str = "") -> list[str]:
    diffs: list[str] = []
    if isinstance(expected, dict) and isinstance(got, dict):
        for k in expected:
            if not where and k in NOT_REPLAYABLE:
                continue
            if k not in got:
                diffs.append(f"{where}{k}: in summary.json, not recomputed")
            else:
                diffs += _compare(expected[k], got[k], f"{where}{k}.")
        for k in got:  # (a summary with fields left out does not pass for one that agrees)
            if k not in expected and not (not where and k in NOT_REPLAYABLE):
                diffs.append(f"{where}{k}: recomputed, not in summary.json")
    elif isinstance(expected, list) and isinstance(got, list):
        if len(expected) != len(got):
            diffs.append(f"{where[:-1]}: {len(expected)} items in summary.json, {len(got)} recomputed")
        for i, (a, b) in enumerate(zip(expected, got)):
            diffs += _compare(a, b, f"{where}{i}.")
    elif isinstance(expected, float) or isinstance(got, float):
        if not _close(expected, got):
            diffs.append(f"{where[:-1]}: summary.json {_short(expected)}, recomputed {_short(got)}")
    elif type(expected) is not type(got) or expected != got:  # (True is not 1, "12" not 12)
        diffs.append(f"{where[:-1]}: summary.json {_short(expected)}, recomputed {_short(got)}")
    return diffs


def _close(a, b) -> bool:
    """Two numbers equal to the summary's rounding (anything else, a string or a list where a
    number is, an integer too large for a float, is not)."""
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, b)):
        return False
    try:
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-6)
    except OverflowError:
        return False


def _short(v, limit: int = 80) -> str:
    """A value as a difference shows it: its repr, cut to ``limit`` characters."""
    try:
        text = repr(v)
    except (ValueError, RecursionError):  # (an integer of thousands of digits; nesting)
        text = f"<a {type(v).__name__}>"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def publish(path: str | Path, connect: list[str], speed: float, run_id: str | None = None,
            on_message: Callable[[int, int], None] | None = None, connect_timeout_s: float = CONNECT_TIMEOUT_S,
            on_open: Callable[[], None] | None = None) -> int:
    """Put a log's messages back on a Zenoh bus in virtual-time order, ``speed`` times real time
    (0: as fast as possible). Keys as recorded: ``mrta/<run>/<topic>/<robot>``. Opening the session
    retries ``connect`` for up to ``connect_timeout_s``; ``on_open()`` is called just before (the
    log read and found to be a run's). Returns the count."""
    import zenoh

    from node.transport.zenoh_bus import make_config, open_session

    log = Log.read(path)
    if "run" not in log.metadata:
        raise ValueError(f"{path}: no 'run' metadata record (not an mrta log?)")
    run = run_id or log.metadata["run"].get("run_id", "replay")
    if (why := run_id_problem(run)):
        raise ValueError(f"{path}: run id {run!r} (the log's, or --run): expected {why}")
    msgs = sorted(log.messages, key=lambda m: m.log_time_ns)  # stable: file order within a time
    sent = 0
    conf = make_config("client", connect=connect, connect_timeout_ms=int(connect_timeout_s * 1000))
    if on_open:
        on_open()
    with open_session(conf) as session:
        pubs: dict[str, object] = {}
        start_wall = time.monotonic()
        first = msgs[0].log_time_ns if msgs else 0
        for m in msgs:
            if speed > 0:
                due = start_wall + (m.log_time_ns - first) / 1e9 / speed
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # pacing to the wall clock is the point of --speed
            key = f"mrta/{run}/{m.topic}/{m.node}"
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(m.data)
            sent += 1
            if on_message:
                on_message(sent, len(msgs))
        for p in pubs.values():
            p.undeclare()
    return sent
