"""Random scenario files, run in process: crashes and broken promises.

``python -m analysis.scenario_fuzz [--cases 400] [--first 0] [--perfect | --wide] [--zenoh] [--verify]
[--keep DIR]`` writes
one random scenario file per case (1-12 robots on a grid, a line or explicit positions; UDG or
log-distance radios, shadowing, frame loss, moving radios; Chaos with every strategy and plain
Chaos, or netflood; odd Chaos parameters, membership settings, kills, restarts and partitions),
loads it as ``mrta run`` would and runs it in process. It reports:

- a case whose file the loader refuses (``ScenarioError``) is skipped and counted: that is
  the loader's job, and its message names the field;
- any other exception: a crash, with its traceback;
- an allocation run over Chaos whose ``rounds_disagreeing`` is not 0: robots that completed a
  round in one view held different tables, which Chaos promises cannot happen;
- with ``--perfect`` (no loss, no shadowing, UDG, fixed radios, no faults, 60 rounds of 127
  slots, Chaos's own timeouts; fleets whose radios do not form one network are skipped), every case with tasks done twice, lost
  or left unallocated, for a person to look at: on a perfect channel they come from rounds
  that complete at some robots and not at others.

``--verify`` records each run and checks its log as a user would: ``replay --verify`` must
pass (every reception recomputed, every robot re-executed from its neighbours' records), and
the report and the Foxglove export must be written ("unverified" otherwise); with ``--zenoh``,
the log of the run over Zenoh too.

``--wide`` draws other files (:func:`wide_text`): up to 16 robots, every field of every
section now and then, at the ends of its range too, and up to three faults. What it checks is
the same: a refusal in one line, or a run with no crash and no disagreeing round.

``--zenoh`` also runs every Chaos case of up to 7 robots and 30 rounds as robot processes
over Zenoh (an embedded router, as ``mrta run``) and lists those whose per-round rows or
metrics differ from the in-process run's ("differs"): the same scenario and seed must give the
same receptions and allocation whichever transport runs it.

Case ``i`` is the same file on every machine (its generator is seeded with ``i``). Found with
it on 2026-12-23: the multi-frame packet fault (docs/membership.md, "One view, one table") and
RDBTA robots that never set out when the allocation ended first (docs/findings.md). Found
with ``--wide`` on 2026-12-23: an allocation file without ``chaos.slot_us`` refused for a slot
its frames did not fit, and multi-frame rounds longer than the period that loaded and then
failed in every robot (README, "Layouts").
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import traceback
from pathlib import Path

from .studies import cases, count

STRATEGIES = ("dbta", "dbta", "ibta", "aata", "pdbta", "rdbta", "none")


def scenario_text(i: int, perfect: bool = False) -> str:
    """The TOML of case ``i``."""
    rng = random.Random(i)
    n = rng.choice([1, 2, 2, 3, 4, 5, 6, 7, 9, 12])
    proto = "netflood" if rng.random() < 1 / 6 else "chaos"
    strategy = rng.choice(STRATEGIES) if proto == "chaos" else "dbta"
    layout = rng.choice(["grid", "line", "explicit"])
    out = ["[scenario]", 'name = "fuzz"', f"seed = {rng.randint(0, 2**32)}", f'protocol = "{proto}"',
           "[robots]", f"count = {n}", f'layout = "{layout}"']
    if layout == "explicit":
        out.append(f"positions_m = {json.dumps([[round(rng.uniform(0, 80), 1), round(rng.uniform(0, 80), 1)] for _ in range(n)])}")
    else:
        out.append(f"spacing_m = {rng.choice([5.0, 15.0, 20.0, 24.0, 30.0])}")
        if layout == "grid" and rng.random() < 0.5:
            out.append(f"columns = {rng.randint(1, n)}")
        if rng.random() < 0.3:
            out.append(f"jitter_m = {rng.choice([1.0, 5.0])}")
    model = "udg" if perfect else rng.choice(["udg", "udg", "logdistance"])
    reach = rng.choice([15.0, 25.0, 40.0])
    out += ["[radio]", f'model = "{model}"', f"range_m = {reach}",
            f"interference_range_m = {reach * rng.choice([1.0, 1.4, 2.0])}"]
    if model == "logdistance" and rng.random() < 0.5:
        out.append(f"shadowing_sigma_db = {rng.choice([2.0, 6.0])}")
    if not perfect and rng.random() < 0.3:
        out.append(f"loss_prob = {rng.choice([0.05, 0.2, 0.5])}")
    if not perfect and proto == "chaos" and rng.random() < 0.15:
        out.append('mobility = "follow"')
    if proto == "chaos":
        slots = rng.choice([20, 60, 127])
        out += ["[chaos]", "slot_us = 4500", f"max_slots = {127 if perfect else slots}"]
        if strategy == "none":
            out.append(f"rounds = {rng.randint(1, 12)}")
        if rng.random() < 0.3:
            out.append(f"n_tx_complete = {rng.choice([1, 2, 5, 9])}")
        if rng.random() < 0.3:
            lo, more = rng.randint(1, 5), rng.randint(0, 6)
            if not perfect:  # (a fixed timeout keeps symmetric neighbours colliding for good)
                out += [f"timeout_min_slots = {lo}", f"timeout_max_slots = {lo + more}"]
        if rng.random() < 0.3:
            out.append(f"initiator = {rng.randrange(n)}")
    if strategy != "none":
        out += ["[tasks]", f"count = {rng.choice([1, 2, 3, 8, 20])}",
                f'pattern = "{rng.choice(["static", "continuous", "spiking"])}"', "area_m = [200.0, 200.0]"]
        if rng.random() < 0.3:
            out.append(f"per_interval = {rng.randint(1, 4)}")
        rounds = rng.choice([8, 25, 60])
        out += ["[allocation]", f'strategy = "{strategy}"', f"max_rounds = {60 if perfect else rounds}"]
        if strategy in ("dbta", "pdbta", "rdbta"):
            out.append(f"bids = {rng.randint(1, 5)}")
            if rng.random() < 0.3:
                out.append(f"initiator_bids = {rng.randint(1, 5)}")
            if rng.random() < 0.3:
                out.append('rule = "all_wins"')
        if rng.random() < 0.3:
            out.append(f'layout = "{rng.choice(["20x13", "2x103"])}"')
        if rng.random() < 0.3:
            out.append(f"repool_rounds = {rng.randint(1, 4)}")
    if proto == "chaos" and rng.random() < 0.5:
        out += ["[membership]", f"enabled = {'true' if rng.random() < 0.85 else 'false'}",
                f"watch_every_rounds = {rng.choice([0, 3, 10])}"]
        if rng.random() < 0.4:
            out += [f"suspect_rounds = {rng.randint(1, 3)}", f"isolation_rounds = {rng.randint(1, 4)}"]
    if not perfect and proto == "chaos" and n >= 2 and rng.random() < 0.5:
        k, at = rng.randrange(n), rng.randint(0, 5)
        if rng.random() < 0.7:
            out += ["[[faults]]", 'kind = "kill"', f"robot = {k}", f"at_round = {at}"]
            if rng.random() < 0.6:
                out += ["[[faults]]", 'kind = "restart"', f"robot = {k}", f"at_round = {at + rng.randint(1, 6)}"]
        if rng.random() < 0.4 and n >= 3:
            ids = list(range(n))
            rng.shuffle(ids)
            cut = rng.randint(1, n - 1)
            out += ["[[faults]]", 'kind = "partition"', f"groups = [{sorted(ids[:cut])}, {sorted(ids[cut:])}]",
                    f"from_round = {rng.randint(0, 4)}"]
            if rng.random() < 0.7:
                out.append(f"to_round = {rng.randint(5, 12)}")
    return "\n".join(out) + "\n"


def _edge(rng: random.Random, lo, hi, typical: list):
    """A field's value for ``--wide``: its least or greatest value now and then, else a typical one."""
    r = rng.random()
    return lo if r < 0.15 else hi if r < 0.25 else rng.choice(typical)


RADIO_FIELDS = (("tx_power_dbm", -40, 20, [0.0, -10.0]), ("sensitivity_dbm", -130, 0, [-95.0, -85.0]),
                ("noise_floor_dbm", -150, 0, [-100.0]), ("interference_floor_dbm", -150, 0, [-110.0]),
                ("capture_db", 0, 60, [3.0, 6.0]), ("pathloss_exponent", 1, 8, [2.0, 3.0, 4.0]),
                ("pathloss_d0_db", 0, 200, [40.0, 55.0]), ("d0_m", 0.01, 100, [1.0]),
                ("shadowing_sigma_db", 0, 30, [2.0, 6.0]), ("ci_loss_per_extra_tx", 0, 1, [0.0, 0.1]),
                ("loss_prob", 0, 1, [0.0, 0.1, 0.4]))
NETFLOOD_FIELDS = (("interval_ms", 1, 60_000, [200, 1000, 2000]), ("hops_max", 1, 255, [2, 5]),
                   ("min_be", 0, 8, [0, 3]), ("max_backoffs", 0, 16, [0, 4]), ("cca_threshold_dbm", -130, 0, [-90, -77]),
                   ("spread_ms", 0, 60_000, [0, 50, 500]), ("quiet_ms", 1, 60_000, [100, 1000]))
ALLOCATION_FIELDS = (("speed_mps", 0.001, 1000, [0.5, 1.0, 5.0]), ("repool_rounds", 1, 1000, [1, 3]),
                     ("passes", 1, 8, [1, 2]), ("refine_iterations", 0, 100_000, [0, 10, 500]),
                     ("initiator_bids", 1, 5, [1, 3]), ("confirm_rounds", 0, 10, [0, 1, 2]))
MEMBERSHIP_FIELDS = (("suspect_rounds", 1, 1000, [1, 2, 3]), ("isolation_rounds", 1, 1000, [1, 3, 5]),
                     ("watch_every_rounds", 0, 100_000, [0, 1, 4]))


def wide_text(i: int) -> str:
    """The TOML of case ``i`` of ``--wide``: every field of every section drawn now and then,
    at the ends of its range too (a slot of 500 us or a second, a period of 1 ms or an hour, no
    transmit power, every frame lost, two robots in one place, robots and tasks at negative
    coordinates, explicit tasks with arrival times, up to three faults). ``max_slots`` stays at
    most 2000 so that a round nobody completes still ends in seconds."""
    rng = random.Random(f"wide-{i}")
    n = rng.choice([1, 2, 3, 4, 5, 6, 8, 10, 13, 16])
    proto = "netflood" if rng.random() < 0.3 else "chaos"
    strategy = rng.choice(["dbta", "ibta", "dbta1", "dbta5", "none"] if proto == "netflood" else
                          ["dbta", "ibta", "aata", "dbta3", "pdbta", "pdbta2", "rdbta", "rdbta4", "none"])
    layout = rng.choice(["grid", "line", "explicit"])
    out = ["[scenario]", f"seed = {_edge(rng, 0, 2**64 - 1, [1, 7, 12345])}", f'protocol = "{proto}"',
           "[robots]", f"count = {n}", f'layout = "{layout}"']
    if layout == "explicit":
        pts = [[round(rng.uniform(-50, 50), 2), round(rng.uniform(-50, 50), 2)] for _ in range(n)]
        if n > 1 and rng.random() < 0.2:
            pts[1] = pts[0]
        out.append(f"positions_m = {json.dumps(pts)}")
    else:
        out.append(f"spacing_m = {_edge(rng, 0.001, 1e5, [1.0, 10.0, 20.0, 35.0])}")
        if layout == "grid" and rng.random() < 0.5:
            out.append(f"columns = {rng.choice([0, 1, n, n + 3])}")
        if rng.random() < 0.3:
            out.append(f"jitter_m = {_edge(rng, 0, 1e5, [0.5, 3.0, 20.0])}")
        if rng.random() < 0.3:
            out.append(f"origin_m = [{rng.uniform(-1e3, 1e3):.1f}, {rng.uniform(-1e3, 1e3):.1f}]")
    reach = _edge(rng, 0.01, 1e6, [10.0, 25.0, 50.0])
    out += ["[radio]", f'model = "{rng.choice(["udg", "logdistance"])}"', f"range_m = {reach}",
            f"interference_range_m = {min(1e6, reach * rng.choice([1.0, 1.5, 3.0]))}"]
    out += [f"{key} = {float(_edge(rng, lo, hi, typical))}" for key, lo, hi, typical in RADIO_FIELDS
            if rng.random() < 0.35]
    if proto == "chaos":
        if rng.random() < 0.2:
            out.append('mobility = "follow"')
        out.append("[chaos]")
        if rng.random() < 0.15:
            out.append(f"slot_us = {_edge(rng, 500, 1_000_000, [4500, 5000, 10000])}")
        if rng.random() < 0.3:
            out.append(f"period_ms = {_edge(rng, 1, 3_600_000, [200, 1000, 2000])}")
        if rng.random() < 0.4:
            out.append(f"max_slots = {_edge(rng, 2, 2000, [10, 50, 127, 300])}")
        if rng.random() < 0.3:
            out.append(f"n_tx_complete = {_edge(rng, 1, 255, [1, 3, 5])}")
        if rng.random() < 0.3:
            lo = rng.randint(1, 8)
            out += [f"timeout_min_slots = {lo}", f"timeout_max_slots = {lo + rng.randint(1, 10)}"]
        if rng.random() < 0.3:
            out.append(f"initiator = {rng.randrange(n)}")
        if rng.random() < 0.3:
            out.append(f"echo = {rng.choice(['true', 'false'])}")
        if strategy == "none":
            out.append(f"rounds = {rng.randint(1, 15)}")
    else:
        out.append("[netflood]")
        out += [f"{key} = {_edge(rng, lo, hi, typical)}" for key, lo, hi, typical in NETFLOOD_FIELDS
                if rng.random() < 0.4]
        if rng.random() < 0.3:
            out.append(f"max_be = {rng.randint(3, 8)}")
        if rng.random() < 0.3:
            out.append(f"originators = {sorted(rng.sample(range(n), rng.randint(1, n)))}")
    if strategy != "none":
        pattern = rng.choice(["static", "continuous", "spiking", "explicit"])
        out += ["[tasks]", f'pattern = "{pattern}"']
        if pattern == "explicit":
            k = rng.randint(1, 12)
            out.append(f"positions_m = {json.dumps([[round(rng.uniform(-100, 100), 1), round(rng.uniform(-100, 100), 1)] for _ in range(k)])}")
            if rng.random() < 0.6:
                out.append(f"arrivals_s = {json.dumps(sorted(round(rng.uniform(0, 10), 2) for _ in range(k)))}")
        else:
            out.append(f"count = {rng.choice([1, 2, 5, 17, 40])}")
            if rng.random() < 0.4:
                out.append(f"area_m = [{_edge(rng, 0.001, 1e4, [10.0, 200.0])}, {_edge(rng, 0.001, 1e4, [10.0, 200.0])}]")
            for key, lo, hi, typical in (("interval_ms", 1, 3_600_000, [500, 2000, 10000]),
                                         ("per_interval", 1, 100_000, [1, 3]), ("spike", 1, 100_000, [2, 10])):
                if rng.random() < 0.3:
                    out.append(f"{key} = {_edge(rng, lo, hi, typical)}")
        out += ["[allocation]", f'strategy = "{strategy}"', f"max_rounds = {rng.choice([1, 2, 6, 20, 40])}"]
        if strategy in ("dbta", "pdbta", "rdbta") and rng.random() < 0.3:
            out.append(f"bids = {rng.randint(1, 5)}")
        if rng.random() < 0.3:
            out.append(f'layout = "{rng.choice(["20x13", "2x103"])}"')
        out += [f"{key} = {_edge(rng, lo, hi, typical)}" for key, lo, hi, typical in ALLOCATION_FIELDS
                if rng.random() < 0.25]
        if rng.random() < 0.2:
            out.append(f'rule = "{rng.choice(["algorithm2", "all_wins"])}"')
    if proto == "chaos" and rng.random() < 0.5:
        out += ["[membership]", f"enabled = {'true' if rng.random() < 0.8 else 'false'}"]
        out += [f"{key} = {_edge(rng, lo, hi, typical)}" for key, lo, hi, typical in MEMBERSHIP_FIELDS
                if rng.random() < 0.5]
    if proto == "chaos" and n >= 2 and rng.random() < 0.5:
        for _ in range(rng.randint(1, 3)):
            k = rng.randrange(n)
            if rng.random() < 0.5:
                at = rng.randint(0, 6)
                out += ["[[faults]]", 'kind = "kill"', f"robot = {k}",
                        f"at_round = {at}" if rng.random() < 0.7 else f"at_s = {rng.uniform(0, 8):.3f}"]
                if rng.random() < 0.5:
                    out += ["[[faults]]", 'kind = "restart"', f"robot = {k}", f"at_round = {at + rng.randint(1, 5)}"]
            else:
                ids = list(range(n))
                rng.shuffle(ids)
                cut = rng.randint(1, n - 1)
                groups = [sorted(ids[:cut]), sorted(ids[cut:])]
                if cut > 1 and rng.random() < 0.3:
                    groups = [sorted(ids[:1]), sorted(ids[1:cut]), sorted(ids[cut:])]
                out += ["[[faults]]", 'kind = "partition"', f"groups = {groups}", f"from_round = {rng.randint(0, 4)}"]
                if rng.random() < 0.6:
                    out.append(f"to_round = {rng.randint(5, 12)}")
    return "\n".join(out) + "\n"


SAME_OVER_ZENOH = "the same over zenoh"  # the detail of a case compared over Zenoh and found the same
SAME = ("makespan_s", "convergence_s", "radio_on_s", "conflicts", "tasks_completed", "rounds_disagreeing")


def _rows(s: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in s.get("per_round", [])]


def over_zenoh(sc, inproc: dict, folder: Path) -> str:
    """What differs between the run over Zenoh and the in-process summary ``inproc`` ("" if nothing)."""
    from node.launcher import RunOptions, launch

    z = launch(sc, RunOptions(transport="zenoh", out=folder / "zenoh"))
    if _rows(z) != _rows(inproc):
        return "per_round rows"
    return ", ".join(f"{k} {inproc.get(k)} in process, {z.get(k)} over zenoh" for k in SAME if z.get(k) != inproc.get(k))


def recorded(run: Path) -> str:
    """What is wrong with the log in ``run`` ("" if nothing): ``replay --verify`` must pass
    (every reception recomputed, every robot re-executed), and the report and the Foxglove
    export must be written."""
    from . import foxglove, replay, report

    v = replay.verify(run / "run.mcap")
    if not v.ok:
        said = [str(x) for x in (*v.mismatches[:2], *v.divergences[:2], *v.metric_diffs[:2], *v.problems[:2])]
        return f"replay --verify fails: {'; '.join(said)}"
    report.write(run / "run.mcap", run / "report.html")
    foxglove.export(run / "run.mcap", run / "foxglove.mcap")
    return ""


def check(i: int, folder: Path, perfect: bool = False, zenoh: bool = False, wide: bool = False,
          verify: bool = False) -> tuple[str, str]:
    """(outcome, detail) of case ``i``: "refused", "crash", "disagree", "split" (``perfect``: not
    one network), "suspect", "differs" (``zenoh``), "unverified" (``verify``) or "ok"."""
    from node.launcher import RunOptions, launch
    from node.scenario import ScenarioError, load

    path = folder / f"case{i}.toml"
    path.write_text(wide_text(i) if wide else scenario_text(i, perfect))
    try:
        sc = load(str(path))
    except ScenarioError as e:
        return "refused", str(e)
    try:
        run = folder / f"case{i}-run"
        s = launch(sc, RunOptions(transport="inproc", record=verify, out=run))  # (written only if verify)
    except Exception:  # noqa: BLE001 - any crash is the finding
        return "crash", traceback.format_exc()
    if verify:
        try:
            wrong = recorded(run)
        except Exception:  # noqa: BLE001 - a log tool that fails on a run's own log is the finding
            return "crash", "reading the log: " + traceback.format_exc()
        if wrong:
            return "unverified", wrong
    compared = zenoh and sc.protocol == "chaos" and sc.n <= 7 and sc.chaos.rounds <= 30
    same = SAME_OVER_ZENOH if compared else ""
    if compared:
        try:
            diff = over_zenoh(sc, s, folder / f"case{i}")
            wrong = recorded(folder / f"case{i}" / "zenoh") if verify else ""
        except Exception:  # noqa: BLE001 - a run that fails over Zenoh is the finding
            return "crash", "over zenoh: " + traceback.format_exc()
        if diff:
            return "differs", diff
        if wrong:
            return "unverified", "over zenoh: " + wrong
    if sc.allocation.strategy == "none" or sc.protocol != "chaos":
        return "ok", same
    if s.get("rounds_disagreeing"):
        return "disagree", f"rounds_disagreeing={s['rounds_disagreeing']} strategy={sc.allocation.strategy}"
    if perfect and sc.hop_diameter() is None:  # (None: the radios do not form one network)
        return "split", "the radios do not form one network: each part allocates every task"
    bad = {k: s[k] for k in ("duplicated_tasks", "tasks_lost", "unallocated") if s.get(k)}
    if perfect and bad:
        return "suspect", f"{bad} strategy={sc.allocation.strategy}"
    return "ok", same


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.scenario_fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=count(1, 1_000_000), default=400)
    ap.add_argument("--first", type=count(0, 10**9), default=0, help="the first case number")
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--perfect", action="store_true", help="perfect channels, no faults: list lost or doubled tasks")
    kind.add_argument("--wide", action="store_true", help="every field of the scenario file, at its limits too")
    ap.add_argument("--verify", action="store_true",
                    help="record each run, verify its log (replay --verify), write its report and Foxglove export")
    ap.add_argument("--zenoh", action="store_true", help="also run small Chaos cases over Zenoh and compare")
    ap.add_argument("--keep", type=Path, help="write the case files here (default: a temporary folder)")
    args = ap.parse_args(argv)
    compared = []

    def one(i: int) -> tuple[str, str]:
        what, detail = check(i, folder, args.perfect, args.zenoh, args.wide, args.verify)
        if detail == SAME_OVER_ZENOH:
            compared.append(i)
        return what, detail

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        tally = cases(args.first, args.cases, one, lambda what: what not in ("ok", "refused", "split"),
                      lambda i: folder / f"case{i}.toml")
    if args.zenoh:
        print(f"{len(compared)} of the ok cases ran over zenoh too, with the same rows and metrics")
    return 1 if tally.get("crash") or tally.get("disagree") or tally.get("differs") or tally.get("unverified") else 0


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
