"""Turn the robots' final results into ``summary.json`` (machine-readable) and a table.

Per round: the slot at which every robot completed (null if it did not), how many completed,
whether the completed robots agree on the application's expected value, each robot's radio-on
time, and the totals of frames sent, collisions and captures.
"""

from __future__ import annotations

import json
from typing import Any

from node.apps import APPS
from node.scenario import Scenario


V_SUPPLY = 3.0  # CC2420 on a Sky mote (DESIGN.md section 7)
I_RX_MA = 18.8
I_TX_MA = 17.4


def energy_mj(radio_on_us: int, tx_us: int) -> float:
    """V x (I_rx t_rx + I_tx t_tx): transmitting during the airtime, receiving the rest of radio-on."""
    return V_SUPPLY * (I_TX_MA * tx_us + I_RX_MA * max(0, radio_on_us - tx_us)) / 1e6


def build(scenario: Scenario, results: dict[int, dict], *, transport: str, wall_s: float, run_id: str,
          dead: list[int], extra: dict[str, Any] | None = None) -> dict:
    cfg = scenario.chaos
    survivors = sorted(results)
    by_round: dict[int, dict[int, dict]] = {}
    for k in survivors:
        for x in results[k]["rounds"]:
            by_round.setdefault(x["round"], {})[k] = x
    rounds = []
    alloc_run = cfg.app == "alloc"
    for r in sorted(by_round):
        per = by_round[r]
        completed = {k: v for k, v in per.items() if v["complete"]}
        row = {
            "round": r,
            "start_tick": cfg.round_start_tick(r),
            "completion_slots": {str(k): per[k]["complete_slot"] for k in per},
            "nodes_complete": len(completed),
            # the round's latency: when the last robot completed (null unless every robot did)
            "last_completion_slot": (max(v["complete_slot"] for v in completed.values())
                                     if completed and len(completed) == scenario.n else None),
            "slots_active": max((v["off_slot"] for v in per.values()), default=0),
            "ticks_active": max((v.get("off_tick", v["off_slot"]) for v in per.values()), default=0),
            "radio_on_s": {str(k): per[k].get("radio_on_us", 0) / 1e6 for k in per},
            "energy_mj": round(sum(energy_mj(v.get("radio_on_us", 0), v.get("tx_us", 0)) for v in per.values()), 3),
            "frames_sent": sum(v.get("frames_sent", 0) for v in per.values()),
            "collisions": sum(v.get("collisions", 0) for v in per.values()),
            "captures": sum(v.get("captures", 0) for v in per.values()),
        }
        if alloc_run:
            views = {json.dumps(v.get("value")) for v in completed.values()}
            row["agree"] = bool(completed) and len(views) == 1
            allocated = {}
            for v in per.values():
                allocated.update(v.get("allocation") or {})
            row["tasks_allocated"] = len(allocated)
        else:
            expected = APPS[cfg.app].expected(scenario.seed, list(range(scenario.n)), r)
            row["expected_value"] = expected
            row["agree"] = bool(completed) and all(v["value"] == expected for v in completed.values())
            row["values"] = {str(k): per[k]["value"] for k in per}
        rounds.append(row)
    end_tick = cfg.end_tick
    out = {
        "run_id": run_id,
        "scenario": scenario.name,
        "scenario_source": scenario.source,
        "robots": scenario.n,
        "seed": scenario.seed,
        "transport": transport,
        "protocol": scenario.protocol,
        "app": cfg.app,
        "rounds": len(rounds),
        "ticks": end_tick,
        "tick_us": cfg.slot_us,
        "active_ticks": sum(x["ticks_active"] for x in rounds),
        "virtual_s": end_tick * cfg.slot_us / 1e6,
        "wall_s": round(wall_s, 3),
        "hop_diameter": scenario.hop_diameter(),
        "dead": sorted(dead),
        "survivors": survivors,
        "malformed": sum(results[k].get("malformed", 0) for k in survivors),
        "radio_on_s": round(sum(sum(x["radio_on_s"].values()) for x in rounds), 6),
        "energy_mj": round(sum(x["energy_mj"] for x in rounds), 3),
        "per_round": rounds,
    }
    if alloc_run:
        out.update(allocation_metrics(scenario, results, rounds))
    if any("realtime" in results[k] for k in survivors):
        out["realtime"] = {str(k): results[k]["realtime"] for k in survivors if "realtime" in results[k]}
    out.update(extra or {})
    return out


def allocation_metrics(scenario: Scenario, results: dict[int, dict], rounds: list[dict]) -> dict:
    """makespan, convergence, conflicts and queues from the robots' own records (DESIGN.md 7)."""
    cfg = scenario.chaos
    tasks = scenario.task_list()
    owners: dict[int, list[int]] = {}
    queues = {}
    finish_us = 0
    for k in sorted(results):
        q = results[k].get("queue", [])
        queues[str(k)] = [t for t, _s, _f in q]
        for t, _s, f in q:
            owners.setdefault(t, []).append(k)
            finish_us = max(finish_us, f)
    last_alloc_round = max((x["round"] for x in rounds if x.get("tasks_allocated")), default=None)
    if last_alloc_round is not None:
        row = next(x for x in rounds if x["round"] == last_alloc_round)
        end_us = (row["start_tick"] + row["ticks_active"]) * cfg.slot_us
        first_us = min((t.arrival_us for t in tasks), default=0)
        convergence_s = (end_us - first_us) / 1e6
    else:
        convergence_s = None
    a = scenario.allocation
    return {
        "strategy": a.strategy if a.kind != "dbta" else f"dbta{a.i}",
        "bids_per_robot": a.i,
        "layout": a.layout,
        "rule": a.rule,
        "pattern": scenario.tasks.pattern,
        "tasks_total": len(tasks),
        "tasks_allocated": len(owners),
        "tasks_completed": len(owners),
        "makespan_s": finish_us / 1e6,
        "convergence_s": convergence_s,
        "rounds_with_allocation": sum(1 for x in rounds if x.get("tasks_allocated")),
        "conflicts": sum(1 for v in owners.values() if len(v) > 1),
        "unallocated": len(tasks) - len(owners),
        "queues": queues,
    }


def table_rows(summary: dict) -> list[list[str]]:
    rows = []
    for r in summary["per_round"]:
        rows.append([
            str(r["round"]), f"{r['nodes_complete']}/{len(r['completion_slots'])}",
            str(r["last_completion_slot"]) if r["last_completion_slot"] is not None else "-",
            str(r["slots_active"]), "yes" if r["agree"] else "NO",
            f"{sum(r['radio_on_s'].values()):.3f}", str(r["frames_sent"]), str(r["collisions"]), str(r["captures"]),
        ])
    return rows


TABLE_HEADER = ["round", "complete", "last slot", "active slots", "agree", "radio-on s", "frames", "collisions",
                "captures"]


def alloc_rows(summary: dict) -> list[list[str]]:
    q = summary["queues"]
    lengths = sorted(len(v) for v in q.values())
    conv = summary["convergence_s"]
    return [
        ["strategy", f"{summary['strategy']} ({summary['layout']}, {summary['rule']})"],
        ["pattern", summary["pattern"]],
        ["tasks allocated / total", f"{summary['tasks_allocated']}/{summary['tasks_total']}"],
        ["conflicts (taken twice)", str(summary["conflicts"])],
        ["unallocated", str(summary["unallocated"])],
        ["makespan s", f"{summary['makespan_s']:.1f}"],
        ["convergence s", f"{conv:.2f}" if conv is not None else "-"],
        ["rounds (with allocations)", f"{summary['rounds']} ({summary['rounds_with_allocation']})"],
        ["radio-on s (all robots)", f"{summary['radio_on_s']:.2f}"],
        ["energy mJ", f"{summary['energy_mj']:.0f}"],
        ["queue lengths min/median/max", f"{lengths[0]}/{lengths[len(lengths) // 2]}/{lengths[-1]}" if lengths else "-"],
    ]
