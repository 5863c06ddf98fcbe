"""Turn the robots' final results into ``summary.json`` (machine-readable) and a table.

Per round: the slot at which every robot completed (null if it did not), how many completed,
whether the completed robots agree on the application's expected value, the views (membership)
the robots used and who completed in each, each robot's radio-on time, and the totals of frames
sent, collisions and captures. Per scripted fault: how many rounds until every robot taking
part completed again. For allocation runs: what was re-pooled, lost (with a reason) or done twice.
"""

from __future__ import annotations

import json
from typing import Any

from node.apps import APPS
from node.scenario import Scenario

from .bound import route_makespan_s


V_SUPPLY = 3.0  # CC2420 on a Sky mote (DESIGN.md section 7)
I_RX_MA = 18.8
I_TX_MA = 17.4


def energy_mj(radio_on_us: int, tx_us: int) -> float:
    """V x (I_rx t_rx + I_tx t_tx): transmitting during the airtime, receiving the rest of radio-on."""
    return V_SUPPLY * (I_TX_MA * tx_us + I_RX_MA * max(0, radio_on_us - tx_us)) / 1e6


def _views(per: dict[int, dict]) -> list[dict]:
    """The views the robots used in one round: members, who used it, who completed in it."""
    by: dict[tuple, dict] = {}
    for k in sorted(per):
        members = tuple(per[k].get("members") or ())
        v = by.setdefault(members, {"members": list(members), "robots": [], "complete": []})
        v["robots"].append(k)
        if per[k]["complete"]:
            v["complete"].append(k)
    return sorted(by.values(), key=lambda v: (-len(v["robots"]), v["members"]))


def _links(per: dict[int, dict]) -> tuple[list[list[int]], list[list[int]]]:
    """Who heard whom in one round (undirected links, from the frames each robot decoded) and
    the connected components of the robots taking part."""
    links = sorted({(min(k, j), max(k, j)) for k, v in per.items() for j in v.get("heard_from") or () if j != k})
    parent = {k: k for k in per}

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a, b in links:
        if a in parent and b in parent:
            parent[root(a)] = root(b)
    comps: dict[int, list[int]] = {}
    for k in sorted(per):
        comps.setdefault(root(k), []).append(k)
    return [list(x) for x in links], sorted(comps.values(), key=lambda c: (-len(c), c))


def _faults(scenario: Scenario, rows: list[dict]) -> list[dict]:
    """Each scripted fault (and each heal) and how long until every robot taking part in a round
    completed it again (see :func:`recovery`)."""
    plan = scenario.fault_plan()
    out = []
    for f, (t0, t1) in zip(scenario.faults, plan.ticks):
        events = [("start", t0)] + ([("heal", t1)] if t1 is not None else [])
        for what, tick in events:
            out.append({"fault": f.describe(), "kind": f.kind if what == "start" else "heal",
                        "robot": f.robot if f.kind != "partition" else None,
                        "groups": [list(g) for g in f.groups] or None, **recovery(scenario, rows, tick)})
    return out


def recovery(scenario: Scenario, rows: list[dict], tick: int) -> dict:
    """From a fault at ``tick``: the first round in which every robot taking part completed,
    the rounds that ran and failed meanwhile (once allocation is over only watch rounds run),
    and the virtual seconds."""
    cfg = scenario.chaos
    r0 = cfg.round_of(tick)

    def whole(x: dict) -> bool:
        return bool(x["nodes_complete"]) and x["nodes_complete"] == len(x["completion_slots"])

    # a round that started before a fault in its midst (at_s, from_s) is no recovery from it,
    # though it may have completed before the fault struck: recovered_after_s would be negative
    rec = next((x["round"] for x in rows if cfg.round_start_tick(x["round"]) >= tick and whole(x)), None)
    failed = sum(1 for x in rows if r0 <= x["round"] < rec and not whole(x)) if rec is not None else None
    return {"tick": tick, "round": r0, "recovered_round": rec, "rounds_to_recover": failed,
            "recovered_after_s": (round((cfg.round_start_tick(rec) - tick) * cfg.slot_us / 1e6, 6)
                                  if rec is not None else None)}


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
            # the round's latency: when the last robot completed (null unless every robot taking
            # part did)
            "last_completion_slot": (max(v["complete_slot"] for v in completed.values())
                                     if completed and len(completed) == len(per) else None),
            "views": _views(per),
            **dict(zip(("links", "components"), _links(per))),
            "watch": any(v.get("watch") for v in per.values()),
            "slots_active": max((v["off_slot"] for v in per.values()), default=0),
            "ticks_active": max((v.get("off_tick", v["off_slot"]) for v in per.values()), default=0),
            "radio_on_s": {str(k): per[k].get("radio_on_us", 0) / 1e6 for k in per},
            "energy_mj": round(sum(energy_mj(v.get("radio_on_us", 0), v.get("tx_us", 0)) for v in per.values()), 3),
            "frames_sent": sum(v.get("frames_sent", 0) for v in per.values()),
            "collisions": sum(v.get("collisions", 0) for v in per.values()),
            "captures": sum(v.get("captures", 0) for v in per.values()),
        }
        if alloc_run:
            # Chaos's guarantee: robots that complete a round in one view hold one table (two
            # views, a split fleet, may differ). A round that breaks it is a protocol fault
            held: dict[Any, set[str]] = {}
            for v in completed.values():
                held.setdefault(v.get("view"), set()).add(json.dumps(v.get("value")))
            row["agree"] = bool(completed) and len(set().union(*held.values())) == 1
            row["split_views"] = sorted((w for w, vals in held.items() if len(vals) > 1), key=str)
            allocated = {}
            for v in per.values():  # (what robots took: not a round a robot did not complete)
                if v.get("applied", True) is not False:
                    allocated.update(v.get("allocation") or {})
            row["tasks_allocated"] = len(allocated)
        else:
            # a complete robot holds the maximum over the members of its view
            def expect(v: dict) -> int:
                return APPS[cfg.app].expected(scenario.seed, v.get("members") or list(range(scenario.n)), r)
            first = next(iter(completed.values()), None)
            row["expected_value"] = expect(first) if first else APPS[cfg.app].expected(
                scenario.seed, list(range(scenario.n)), r)
            row["agree"] = bool(completed) and all(v["value"] == expect(v) for v in completed.values())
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
        "watch_rounds": sum(1 for x in rounds if x.get("watch")),
        "ticks": end_tick,
        "tick_us": cfg.slot_us,
        "active_ticks": sum(x["ticks_active"] for x in rounds),
        # the lockstep's horizon (what every robot steps through); virtual_s (below) is what the
        # run actually spanned
        "emulated_s": end_tick * cfg.slot_us / 1e6,
        "wall_s": round(wall_s, 3),
        "hop_diameter": scenario.hop_diameter(),
        "dead": sorted(dead),
        "survivors": survivors,
        "malformed": sum(results[k].get("malformed", 0) for k in survivors),
        **radio_totals(rounds),
        "mobility": scenario.radio.mobility,
        # what the transport handed the robots: air records (and plans, with mobility) per robot
        # and active tick: about the degree with fixed radios (the cost of a tick)
        "messages_received": {k: sum(results[j].get("received", {}).get(k, 0) for j in survivors)
                              for k in ("air", "plan")},
        "rounds_partitioned": sum(1 for x in rounds if len(x["components"]) > 1),
        "killed": sorted({f.robot for f in scenario.faults if f.kind == "kill"}),
        "faults": _faults(scenario, rounds),
        "per_round": rounds,
    }
    if alloc_run:
        out.update(allocation_metrics(scenario, results, rounds))
    # the virtual time the run spanned: to the end of its last radio activity, or to the last
    # task done (robots still drive when their radios are off for good)
    last_on = max((x["start_tick"] + x["ticks_active"] for x in rounds if x["ticks_active"]), default=0)
    out["virtual_s"] = round(max(last_on * cfg.slot_us / 1e6, out.get("makespan_s") or 0.0), 6)
    active = out["active_ticks"] * max(1, len(survivors))
    out["messages_per_robot_tick"] = round(sum(out["messages_received"].values()) / active, 3) if active else None
    if scenario.radio.mobility == "follow":
        out["tracks"] = {str(k): results[k].get("track", []) for k in survivors}
        # whom the robots watched (under Zenoh: air subscribers declared and undeclared)
        out["watch_changes"] = {w: sum(results[k].get("watched", {}).get(w, 0) for k in survivors)
                                for w in ("started", "stopped")}
    if any("realtime" in results[k] for k in survivors):
        out["realtime"] = {str(k): results[k]["realtime"] for k in survivors if "realtime" in results[k]}
    out.update(extra or {})
    return out


def radio_totals(rounds: list[dict]) -> dict:
    """Radio-on time and energy of the allocation rounds (the paper's metric) and, apart, of the
    watch rounds that keep membership up once allocation is over."""
    def total(watch: bool) -> tuple[float, float]:
        sel = [x for x in rounds if bool(x.get("watch")) == watch]
        return (round(sum(sum(x["radio_on_s"].values()) for x in sel), 6),
                round(sum(x["energy_mj"] for x in sel), 3))
    (on, mj), (won, wmj) = total(False), total(True)
    return {"radio_on_s": on, "energy_mj": mj, "watch_radio_on_s": won, "watch_energy_mj": wmj}


def allocation_metrics(scenario: Scenario, results: dict[int, dict], rounds: list[dict]) -> dict:
    """makespan, convergence, conflicts and queues from the robots' own records (DESIGN.md 7)."""
    cfg = scenario.chaos
    tasks = scenario.task_list()
    owners: dict[int, list[int]] = {}
    runs: dict[int, list[tuple[int, int]]] = {}  # task -> (start, finish) of each time it was done
    queues = {}
    finish_us = 0
    for k in sorted(results):
        q = results[k].get("queue", [])  # a killed life's queue holds only what it finished
        queues[str(k)] = [t for t, _s, _f in q]
        for t, s0, f in q:
            owners.setdefault(t, []).append(k)
            runs.setdefault(t, []).append((s0, f))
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
    def items(k: int, key: str, kind: type) -> list:  # a robot's list or dict field, malformed ones ignored
        v = results[k].get(key)
        return (list(v.items()) if kind is dict else list(v)) if isinstance(v, kind) else []

    repooled = {d.get("task") for k in results for d in items(k, "repooled", list) if isinstance(d, dict)}
    # AATA: tasks handed to a restarted robot in watch rounds (its last life held them)
    handed = {t for k in results for d in items(k, "handed_over", list) if isinstance(d, dict)
              for t in (d.get("tasks") if isinstance(d.get("tasks"), list) else [])}
    held_at_death = {t: k for k in sorted(results) for life in items(k, "lives", list) if isinstance(life, dict)
                     for t in (life.get("unfinished") if isinstance(life.get("unfinished"), list) else [])}
    views: dict[int, set[int]] = {}
    for k in results:
        for t, w in items(k, "view", dict):
            if str(t).isdigit() and type(w) is int:
                views.setdefault(int(t), set()).add(w)
    dead = set(range(scenario.n)) - set(results)
    lost = []
    for t in (t.id for t in tasks):
        if t in owners:
            continue
        if t in held_at_death:
            why = f"robot {held_at_death[t]} held it when it died; no survivor took it over"
        elif views.get(t, set()) & dead:
            why = f"allocated to robot {min(views[t] & dead)}, which died (no result)"
        elif views.get(t):
            why = f"allocated to robot {min(views[t])}, not in its queue"
        else:
            why = "never allocated"
        lost.append({"task": t, "reason": why})
    extra_runs = [sorted(r, key=lambda x: x[1])[1:] for r in runs.values() if len(r) > 1]
    return {
        "strategy": f"{a.kind}{a.i}" if a.kind in ("dbta", "pdbta", "rdbta") else a.strategy,
        **({"passes": a.passes} if a.kind == "pdbta" else {}),
        **({"refine_iterations": a.refine_iterations} if a.kind == "rdbta" else {}),
        "bids_per_robot": a.i,
        "layout": a.layout,
        "rule": a.rule,
        "pattern": scenario.tasks.pattern,
        "tasks_total": len(tasks),
        "tasks_allocated": len(set(owners) | set(views)),
        "tasks_completed": len(owners),
        "tasks_reallocated": len(repooled & set(owners)),
        **({"tasks_handed_over": len(handed & set(owners))} if a.kind == "aata" else {}),
        "tasks_lost": len(lost),
        "lost": lost,
        "duplicated_tasks": len(extra_runs),
        "duplicated_work_s": round(sum(f - s0 for r in extra_runs for s0, f in r) / 1e6, 3),
        "makespan_s": finish_us / 1e6,
        # the same routes from t = 0, free of the allocation's own time (what analysis.bound optimises)
        "route_makespan_s": round(route_makespan_s(scenario, queues, tasks), 6),
        "convergence_s": convergence_s,
        "rounds_with_allocation": sum(1 for x in rounds if x.get("tasks_allocated")),
        # rounds in which robots that completed them in one view held different tables (a fault
        # of the protocol or the strategy, never of the radio: should be 0)
        "rounds_disagreeing": sum(1 for x in rounds if x.get("split_views")),
        "conflicts": sum(1 for v in owners.values() if len(v) > 1),
        "unallocated": len(tasks) - len(set(owners) | set(views)),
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
        *([["rounds complete with differing tables", f"{summary['rounds_disagreeing']} (a protocol fault: "
                                                     "robots of one view should agree)"]]
          if summary.get("rounds_disagreeing") else []),
        ["unallocated", str(summary["unallocated"])],
        *([["handed to a restarted robot", str(summary["tasks_handed_over"])]] if summary.get("tasks_handed_over")
          else []),
        ["re-allocated / lost / done twice", f"{summary.get('tasks_reallocated', 0)} / {summary.get('tasks_lost', 0)} / "
                                             f"{summary.get('duplicated_tasks', 0)} ({summary.get('duplicated_work_s', 0):.0f} s of work)"],
        ["makespan s", f"{summary['makespan_s']:.1f}"],
        ["convergence s", f"{conv:.2f}" if conv is not None else "-"],
        ["rounds (with allocations)", f"{summary['rounds']} ({summary['rounds_with_allocation']})"],
        *([["radio mobility", f"follow: {summary['rounds_partitioned']} of {summary['rounds']} rounds with the "
                              f"fleet in more than one component (most: "
                              f"{max((len(r['components']) for r in summary['per_round']), default=0)})"]]
          if summary.get("mobility") == "follow" else []),
        *([["faults: failed rounds before recovery", ", ".join(
            f"{f['kind']} r{f['round']}: " + ("not applied" if f.get("applied") is False else
                                               f"{f['rounds_to_recover'] if f['rounds_to_recover'] is not None else 'never'}")
            for f in summary.get("faults", []) + summary.get("external_faults", []))]]
          if summary.get("faults") or summary.get("external_faults") else []),
        ["radio-on s (all robots)", f"{summary['radio_on_s']:.2f}" + (
            f" (+{summary['watch_radio_on_s']:.2f} in watch rounds)" if summary.get("watch_radio_on_s") else "")],
        ["energy mJ", f"{summary['energy_mj']:.0f}"],
        ["queue lengths min/median/max", f"{lengths[0]}/{lengths[len(lengths) // 2]}/{lengths[-1]}" if lengths else "-"],
    ]
