"""The allocation figures the paper reports, as a table of means and standard deviations.

    python -m analysis.paper_table [--seeds 5] [--tasks 140] [--robots 25] [--pattern static]

Runs every strategy on scenarios/paper-<pattern>.toml with the in-process transport (the same
robot code as the Zenoh processes) over ``--seeds`` seeds, then DBTA_2..5 with 10 robots.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import json
import statistics
import sys
import time

from node.launcher import RunOptions, launch
from node.scenario import load
from .studies import count

METRICS = ("makespan_s", "convergence_s", "radio_on_s", "energy_mj", "conflicts", "unallocated")


def run_cell(path: str, strategy: str, tasks: int, robots: int, seeds: list[int], out: str) -> dict:
    rows = []
    for seed in seeds:
        sc = load(path).with_overrides(strategy=strategy, tasks=tasks, robots=robots, seed=seed)
        s = launch(sc, RunOptions(out=f"{out}/{strategy}-{robots}-{seed}", transport="inproc"))
        rows.append({m: s[m] for m in METRICS})
    agg = {"strategy": strategy, "robots": robots, "tasks": tasks, "seeds": len(seeds)}
    for m in METRICS:
        xs = [r[m] for r in rows if r[m] is not None]
        agg[m] = (statistics.mean(xs), statistics.stdev(xs) if len(xs) > 1 else 0.0) if xs else None
    return agg


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=count(1, 10_000), default=5)
    ap.add_argument("--tasks", type=count(1, 100_000), default=140)
    ap.add_argument("--robots", type=count(1, 4096), default=25)
    ap.add_argument("--pattern", default="static")
    ap.add_argument("--out", default="out/paper-table")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args(argv)
    path = f"scenarios/paper-{args.pattern}.toml"
    if not Path(path).is_file():
        ap.error(f"--pattern: expected one of static, spiking, continuous (scenarios/paper-<pattern>.toml), "
                 f"got {args.pattern!r}")
    if args.json and Path(args.json).exists() and not Path(args.json).is_file():
        ap.error(f"--json {args.json}: expected a file to write, and that is not a file")
    seeds = list(range(1, args.seeds + 1))
    cells = []
    t0 = time.monotonic()
    todo = [(s, args.robots) for s in ("dbta", "ibta", "aata")] + \
        [(s, 10) for s in ("dbta2", "dbta3", "dbta4", "dbta5", "ibta", "aata")]
    for k, (strategy, robots) in enumerate(todo, 1):
        t1 = time.monotonic()
        cells.append(run_cell(path, strategy, args.tasks, robots, seeds, args.out))
        # (progress on stderr: the table on stdout stays a table)
        print(f"[{k}/{len(todo)}] {strategy}, {robots} robots, {len(seeds)} seeds: {time.monotonic() - t1:.1f} s",
              file=sys.stderr, flush=True)
    print("| strategy | robots | " + " | ".join(METRICS) + " |")
    print("|---|---|" + "---|" * len(METRICS))
    for c in cells:
        vals = [f"{c[m][0]:.1f} ± {c[m][1]:.1f}" if c[m] else "-" for m in METRICS]
        print(f"| {c['strategy']} | {c['robots']} | " + " | ".join(vals) + " |")
    print(f"({args.pattern}, {args.tasks} tasks, seeds {seeds}, {time.monotonic() - t0:.0f} s wall)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(cells, f, indent=2)


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
