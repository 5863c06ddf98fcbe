"""Turn the robots' final results into ``summary.json`` (machine-readable) and a table.

Per round: the slot at which every robot completed (null if it did not), how many completed,
whether the completed robots agree on the application's expected value, each robot's radio-on
time, and the totals of frames sent, collisions and captures.
"""

from __future__ import annotations

from typing import Any

from node.apps import APPS
from node.scenario import Scenario


def build(scenario: Scenario, results: dict[int, dict], *, transport: str, wall_s: float, run_id: str,
          dead: list[int], extra: dict[str, Any] | None = None) -> dict:
    cfg = scenario.chaos
    app = APPS[cfg.app]
    survivors = sorted(results)
    rounds = []
    for r in range(cfg.rounds):
        per = {k: next((x for x in results[k]["rounds"] if x["round"] == r), None) for k in survivors}
        per = {k: v for k, v in per.items() if v is not None}
        expected = app.expected(scenario.seed, list(range(scenario.n)), r)
        completed = {k: v for k, v in per.items() if v["complete"]}
        rounds.append({
            "round": r,
            "start_tick": cfg.round_start_tick(r),
            "completion_slots": {str(k): per[k]["complete_slot"] for k in per},
            "nodes_complete": len(completed),
            "last_completion_slot": max((v["complete_slot"] for v in completed.values()), default=None),
            "slots_active": max((v["off_slot"] for v in per.values()), default=0),
            "expected_value": expected,
            "agree": bool(completed) and all(v["value"] == expected for v in completed.values()),
            "values": {str(k): per[k]["value"] for k in per},
            "radio_on_s": {str(k): per[k].get("radio_on_us", 0) / 1e6 for k in per},
            "frames_sent": sum(v.get("frames_sent", 0) for v in per.values()),
            "collisions": sum(v.get("collisions", 0) for v in per.values()),
            "captures": sum(v.get("captures", 0) for v in per.values()),
        })
    end_tick = cfg.end_tick
    out = {
        "run_id": run_id,
        "scenario": scenario.name,
        "scenario_source": scenario.source,
        "robots": scenario.n,
        "seed": scenario.seed,
        "transport": transport,
        "protocol": "chaos",
        "app": cfg.app,
        "rounds": cfg.rounds,
        "ticks": end_tick,
        "tick_us": cfg.slot_us,
        "active_ticks": sum(x["slots_active"] for x in rounds),
        "virtual_s": end_tick * cfg.slot_us / 1e6,
        "wall_s": round(wall_s, 3),
        "hop_diameter": scenario.hop_diameter(),
        "dead": sorted(dead),
        "survivors": survivors,
        "malformed": sum(results[k].get("malformed", 0) for k in survivors),
        "radio_on_s": sum(sum(x["radio_on_s"].values()) for x in rounds),
        "per_round": rounds,
    }
    out.update(extra or {})
    return out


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
