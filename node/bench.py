"""``mrta bench``: timing figures for a scenario, per transport (a benchmark, never a test)."""

from __future__ import annotations

import statistics
from pathlib import Path

from .launcher import RunOptions, launch
from .scenario import Scenario


def run_bench(scenario: Scenario, transports: list[str], repeat: int, out: Path) -> list[dict]:
    rows = []
    for transport in transports:
        runs = []
        for i in range(repeat):
            s = launch(scenario, RunOptions(out=out / f"{transport}-{i}", transport=transport))
            if s["dead"]:
                raise RuntimeError(f"bench run {transport}-{i} lost robots {s['dead']}")
            runs.append(s)
        med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
        startup = [r["timing"]["startup_s"] for r in runs if r["timing"]["startup_s"] is not None]
        rows.append({
            "transport": transport,
            "runs": repeat,
            "active_ticks": runs[0]["active_ticks"],
            "active_ticks_per_s": med([r["timing"]["active_ticks_per_s"] for r in runs]),
            "active_ticks_per_s_all": [r["timing"]["active_ticks_per_s"] for r in runs],
            "robot_ticks_per_s": med([r["timing"]["robot_ticks_per_s"] for r in runs
                                     if r["timing"].get("robot_ticks_per_s") is not None]),
            "wall_s": med([r["wall_s"] for r in runs]),
            "wall_s_all": [r["wall_s"] for r in runs],
            "startup_s": med(startup),
            "virtual_s": runs[0]["emulated_s"],  # (the lockstep's horizon: what the robots step through)
            "wall_per_virtual_s": med([r["wall_s"] / r["emulated_s"] for r in runs]),
            "messages_per_robot_tick": med([r["messages_per_robot_tick"] for r in runs
                                           if r.get("messages_per_robot_tick") is not None]),
        })
    return rows
