"""Faults measured: rounds to recover, tasks, makespan against the fault-free run, per seed.

``python -m analysis.fault_study -o docs/results/faults.csv`` runs (in process, one worker per
core) the paper's static setup (25 robots, 140 tasks) with 5 robots killed as round 2 starts,
for several victim sets, strategies and seeds, and a partition that splits the grid in two for
20 s; each row has the fault-free baseline beside it. ``--markdown`` prints the table of means.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from node.scenario import STRATEGIES

from .studies import count

REPO = Path(__file__).resolve().parent.parent
VICTIMS = {
    "row-crossing set (3,7,11,17,22: splits the grid)": [3, 7, 11, 17, 22],
    "X (6,8,12,16,18: stays connected)": [6, 8, 12, 16, 18],
    "initiator's row (0..4)": [0, 1, 2, 3, 4],
}
PARTITION = ("partition: columns 0-1 / 2-4, 4 s to 24 s",
             '[[faults]]\nkind = "partition"\ngroups = [[0, 1, 5, 6, 10, 11, 15, 16, 20, 21], '
             '[2, 3, 4, 7, 8, 9, 12, 13, 14, 17, 18, 19, 22, 23, 24]]\nfrom_s = 4.0\nto_s = 24.0\n')
FIELDS = ("case", "strategy", "seed", "rounds_to_recover_max", "tasks_completed", "tasks_lost", "tasks_reallocated",
          "duplicated_tasks", "duplicated_work_s", "makespan_s", "baseline_makespan_s", "makespan_penalty_s",
          "convergence_s", "baseline_convergence_s", "radio_on_s", "baseline_radio_on_s", "watch_radio_on_s")


def cell(case: str, strategy: str, seed: int) -> dict:
    from node.launcher import RunOptions, launch
    from node.scenario import parse

    text = (REPO / "scenarios" / "paper-static.toml").read_text()
    if case == PARTITION[0]:
        text += "\n" + PARTITION[1]
    else:
        for v in VICTIMS[case]:
            text += f'\n[[faults]]\nkind = "kill"\nrobot = {v}\nat_round = 2\n'
    sc = parse(text, str(REPO / "scenarios" / "study.toml")).with_overrides(strategy=strategy, seed=seed)
    s = launch(sc, RunOptions(transport="inproc", record=False))
    b = s["baseline"]
    return {"case": case, "strategy": strategy, "seed": seed,
            "rounds_to_recover_max": max((f["rounds_to_recover"] for f in s["faults"]
                                          if f["rounds_to_recover"] is not None), default=None),
            **{k: s[k] for k in ("tasks_completed", "tasks_lost", "tasks_reallocated", "duplicated_tasks",
                                 "duplicated_work_s", "makespan_s", "makespan_penalty_s", "convergence_s",
                                 "radio_on_s", "watch_radio_on_s")},
            "baseline_makespan_s": b["makespan_s"], "baseline_convergence_s": b["convergence_s"],
            "baseline_radio_on_s": b["radio_on_s"]}


def markdown(rows: list[dict]) -> str:
    out = ["| case | strategy | failed rounds (max) | completed / lost | re-allocated | done twice | makespan s "
           "(fault-free) | convergence s (fault-free) | radio-on s (fault-free) |",
           "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["case"], r["strategy"]), []).append(r)

    def m(rs, k):
        vals = [float(r[k]) for r in rs if r[k] not in (None, "")]
        return statistics.mean(vals) if vals else float("nan")
    for (case, strategy), rs in groups.items():
        recover = [r["rounds_to_recover_max"] for r in rs]  # ("": a run that never recovered)
        worst = "never" if "" in recover or None in recover else max(int(x) for x in recover)
        out.append(f"| {case} | {strategy} | {worst} | "
                   f"{m(rs, 'tasks_completed'):.0f} / {m(rs, 'tasks_lost'):.0f} | {m(rs, 'tasks_reallocated'):.1f} | "
                   f"{m(rs, 'duplicated_tasks'):.1f} | {m(rs, 'makespan_s'):.0f} ({m(rs, 'baseline_makespan_s'):.0f}) | "
                   f"{m(rs, 'convergence_s'):.1f} ({m(rs, 'baseline_convergence_s'):.1f}) | "
                   f"{m(rs, 'radio_on_s'):.0f} ({m(rs, 'baseline_radio_on_s'):.0f}) |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--out", default="out/faults.csv")
    p.add_argument("--seeds", type=count(1, 10_000), default=5)
    p.add_argument("--strategies", default="dbta,ibta,aata")
    p.add_argument("--markdown", action="store_true", help="print the table of means (from --out if it exists)")
    a = p.parse_args()
    out = Path(a.out)
    if out.exists() and not out.is_file():
        p.error(f"-o {out}: expected a CSV file, and that is not a file")
    strategies = [s for s in a.strategies.split(",") if s]
    bad = [s for s in strategies if s not in STRATEGIES or s == "none"]
    if bad or not strategies:
        p.error(f"--strategies: unknown {bad or strategies} (expected some of {', '.join(STRATEGIES[1:])})")
    if not (a.markdown and out.exists()):
        cases = [*VICTIMS, PARTITION[0]]
        jobs = [(c, s, seed) for c in cases for s in strategies for seed in range(1, a.seeds + 1)]
        with ProcessPoolExecutor(os.cpu_count() or 1) as pool:
            rows = list(pool.map(cell, *zip(*jobs)))
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(f".{out.name}.part")  # (renamed over --out once written whole)
        with part.open("w", newline="") as f:
            w = csv.DictWriter(f, FIELDS)
            w.writeheader()
            w.writerows(rows)
        part.replace(out)
        print(f"wrote {out} ({len(rows)} runs)")
    try:
        with out.open(encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except UnicodeDecodeError:
        raise ValueError(f"{out}: not a CSV table of this study (not UTF-8 text)") from None
    if rows and not set(FIELDS) <= set(rows[0]):
        raise ValueError(f"{out}: not a CSV table of this study (columns {', '.join(FIELDS)})")
    print(markdown(rows))


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
