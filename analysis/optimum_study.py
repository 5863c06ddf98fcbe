"""How far each strategy's routes are from the optimum, against what the allocation cost.

``python -m analysis.optimum_study [-o docs/results/optimum.csv] [--seeds 15] [--tasks 20,60,140]``
runs the sweep's cells (25 robots, ``scenarios/paper-<pattern>.toml``, in process, resumable)
for DBTA_2, IBTA, AATA and this project's PDBTA (DBTA in 2 passes, 5 bids) and RDBTA (DBTA_2,
then refined routes), computes the
offline optimum of every instance once (:mod:`analysis.bound`, OR-Tools, ``--time-limit`` s,
resumable too: ``<out>-bounds.csv``), and prints the table per strategy and task count: route
makespan / optimum (mean, min, max), convergence, radio-on, conflicts, and the solver's time. It
draws the Pareto view (``--figure``): mean gap to the optimum against radio-on time and
against convergence time, one point per strategy and task count. And it counts how often the
16-bit bids' 1 s resolution makes the two best first-round bids for a task tie (:func:`bid_ties`).
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing as mp
import os
import statistics
from pathlib import Path

from . import sweep as sweep_mod
from .studies import count, counts, seconds

STRATEGIES = ("dbta", "ibta", "aata", "pdbta", "rdbta")
BOUND_COLUMNS = ("pattern", "tasks", "robots", "seed", "optimal_makespan_s", "lower_bound_s", "greedy_makespan_s",
                 "method", "solver_s")


def _bound_cell(args: tuple[str, int, int, int, float]) -> dict:
    from node.scenario import load

    from .bound import of_scenario

    pattern, tasks, robots, seed, limit = args
    sc = load(sweep_mod.scenario_path(pattern)).with_overrides(tasks=tasks, robots=robots, seed=seed)
    b = of_scenario(sc, limit)
    return {"pattern": pattern, "tasks": tasks, "robots": robots, "seed": seed, **{
        k: v for k, v in b.as_dict().items() if k in BOUND_COLUMNS}}


def bounds(instances: list[tuple[str, int, int, int]], out: Path, limit: float, jobs: int | None = None,
           on_row=None) -> dict[tuple[str, int, int, int], dict]:
    done: dict[tuple, dict] = {}
    if out.exists():
        with open(out, newline="") as f:
            for r in csv.DictReader(f):
                done[(r["pattern"], int(r["tasks"]), int(r["robots"]), int(r["seed"]))] = r
    todo = [i for i in instances if i not in done]
    new = not out.exists()
    with open(out, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=BOUND_COLUMNS)
        if new:
            w.writeheader()
        with mp.get_context("spawn").Pool(jobs or os.cpu_count() or 1) as pool:
            for k, row in enumerate(pool.imap_unordered(_bound_cell, [(*i, limit) for i in todo]), 1):
                w.writerow(row)
                f.flush()
                done[(row["pattern"], row["tasks"], row["robots"], row["seed"])] = {k2: str(v) for k2, v in row.items()}
                if on_row:
                    on_row(k, len(todo), row)
    return done


def table(rows: list[dict], opt: dict[tuple, dict]) -> list[dict]:
    out = []
    keys = sorted({(r["strategy"], r["pattern"], r["tasks"]) for r in rows},
                  key=lambda k: (k[1], k[2], STRATEGIES.index(k[0]) if k[0] in STRATEGIES else 99))
    for strategy, pattern, tasks in keys:
        rs = [r for r in rows if (r["strategy"], r["pattern"], r["tasks"]) == (strategy, pattern, tasks)]
        ratios, solver = [], []
        for r in rs:
            b = opt.get((pattern, int(tasks), int(r["robots"]), int(r["seed"])))
            if b and float(b["optimal_makespan_s"]) > 0 and r.get("route_makespan_s") not in (None, ""):
                ratios.append(float(r["route_makespan_s"]) / float(b["optimal_makespan_s"]))
                solver.append(float(b["solver_s"]))
        if not ratios:
            continue
        out.append({"strategy": strategy, "pattern": pattern, "tasks": int(tasks), "sets": len(ratios),
                    "ratio_mean": statistics.mean(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
                    "convergence_s": statistics.mean(float(r["convergence_s"]) for r in rs),
                    "radio_on_s": statistics.mean(float(r["radio_on_s"]) for r in rs),
                    "conflicts": sum(int(r["conflicts"]) for r in rs),
                    "unallocated": sum(int(r["unallocated"]) for r in rs),
                    "solver_s": statistics.mean(solver)})
    return out


def markdown(t: list[dict]) -> str:
    lines = ["| strategy | pattern | T | sets | route / optimum: mean (min-max) | convergence s | radio-on s | "
             "conflicts | unallocated | solver s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in t:
        lines.append(f"| {r['strategy']} | {r['pattern']} | {r['tasks']} | {r['sets']} | {r['ratio_mean']:.3f} "
                     f"({r['ratio_min']:.3f}-{r['ratio_max']:.3f}) | {r['convergence_s']:.1f} | {r['radio_on_s']:.1f} | "
                     f"{r['conflicts']} | {r['unallocated']} | {r['solver_s']:.1f} |")
    return "\n".join(lines) + "\n"


def figure(t: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    marks = {20: "o", 60: "s", 140: "^"}
    colours = {"dbta": "tab:blue", "ibta": "tab:orange", "aata": "tab:green", "pdbta": "tab:red", "rdbta": "tab:purple"}
    for ax, x, label in ((axes[0], "radio_on_s", "radio-on time, all robots (s)"),
                         (axes[1], "convergence_s", "convergence time (s)")):
        for r in t:
            ax.scatter(r[x], 100 * (r["ratio_mean"] - 1), marker=marks.get(r["tasks"], "x"),
                       color=colours.get(r["strategy"], "grey"), s=50)
            ax.annotate(f"{r['strategy']} T={r['tasks']}", (r[x], 100 * (r["ratio_mean"] - 1)), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("route makespan above the optimum (%, mean)")
    fig.suptitle("Allocation quality against its cost (25 robots; lower left is better)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    fig.savefig(path.with_suffix(".svg"))


def bid_ties(tasks: list[int], seeds: list[int], robots: int, resolutions=(1.0, 0.1, 0.025),
             pattern: str = "static") -> list[dict]:
    """How often the two best first-round bids for a task tie at a bid resolution (the paper's
    16-bit utility counts whole seconds): bids of idle robots from their start positions, where
    the robots are closest to one another. A tie goes to the lower robot id."""
    from node.scenario import load

    rows = []
    for t in tasks:
        tied = {r: 0 for r in resolutions}
        diffs, count = [], 0
        for seed in seeds:
            sc = load(sweep_mod.scenario_path(pattern)).with_overrides(tasks=t, seed=seed, robots=robots)
            starts, v = sc.positions(), sc.allocation.speed_mps
            for task in sc.task_list():
                c = sorted(((task.x_m - x) ** 2 + (task.y_m - y) ** 2) ** 0.5 / v for x, y in starts)
                count += 1
                for r in resolutions:
                    tied[r] += -(-c[0] // r) == -(-c[1] // r)
                if -(-c[0] // 1.0) == -(-c[1] // 1.0):
                    diffs.append(c[1] - c[0])
        rows.append({"tasks": t, **{f"tied_at_{r:g}s_pct": round(100 * tied[r] / count, 2) for r in resolutions},
                     "tied_differ_mean_s": round(statistics.mean(diffs), 3) if diffs else 0.0,
                     "tied_differ_max_s": round(max(diffs), 3) if diffs else 0.0})
    return rows


def main(argv: list[str] | None = None) -> int:
    from rich.progress import Progress

    ap = argparse.ArgumentParser(prog="python -m analysis.optimum_study", description=__doc__.split("\n\n")[0])
    ap.add_argument("-o", "--out", default="docs/results/optimum.csv")
    ap.add_argument("--seeds", type=count(1, 10_000), default=15)
    ap.add_argument("--tasks", type=counts, default=[20, 60, 140])
    ap.add_argument("--patterns", default="static")
    ap.add_argument("--strategies", default=",".join(STRATEGIES))
    ap.add_argument("--robots", type=count(1, 4096), default=25)
    ap.add_argument("--time-limit", type=seconds(), default=10.0)
    ap.add_argument("--figure", default="docs/figures/pareto.png")
    args = ap.parse_args(argv)
    out = Path(args.out)
    tasks = args.tasks
    patterns = args.patterns.split(",")
    seeds = list(range(1, args.seeds + 1))
    cells = sweep_mod.grid(args.strategies.split(","), patterns, tasks, seeds, args.robots)
    with Progress() as bar:
        t1 = bar.add_task("runs", total=len(cells))
        sweep_mod.sweep(cells, out, on_row=lambda k, n, row: bar.update(t1, completed=k, total=n))
        t2 = bar.add_task("optimum", total=len(patterns) * len(tasks) * len(seeds))
        opt = bounds([(p, t, args.robots, s) for p in patterns for t in tasks for s in seeds],
                     out.with_name(out.stem + "-bounds.csv"), args.time_limit,
                     on_row=lambda k, n, row: bar.update(t2, completed=k, total=n))
    t = table(sweep_mod.read(out), opt)
    print(markdown(t))
    for row in bid_ties(tasks, seeds, args.robots):
        print("bid ties:", row)
    if args.figure:
        figure(t, Path(args.figure))
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
