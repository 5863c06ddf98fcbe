"""``mrta figures``: the paper's figures from a sweep table, as PNG and SVG.

- ``makespan``, ``convergence``, ``radio_on``: the metric against the number of tasks, one panel
  per arrival pattern (static, spiking, continuous), DBTA / IBTA / AATA, mean and standard
  deviation over seeds (the paper's figures 5-7), for the most common robot count;
- ``bids``: DBTA_2..5 (with IBTA and AATA when present) makespan and convergence at 10 robots
  and the largest task count (the paper's figure 8);
- ``syn_vs_asyn``: syn-DBTA (Chaos) against asyn-DBTA (netflood) makespan, when the table has
  netflood rows;
- ``mobility``: with radios that follow the robots (``mrta sweep --mobility follow --ranges ...``):
  makespan, convergence time, conflicts and unallocated tasks against the radio range, one
  column per arrival pattern, DBTA / IBTA / AATA (mean and sd over seeds), with the fixed-radio
  runs of the same grid as dashed lines.

The paper's figures use the rows with fixed radios at the scenario's range only. Rows that are
not as a sweep writes them (a name it does not run, a number that is not one or out of its
range) are left out by :func:`analysis.sweep.read`, which says which lines and why; rows in no
figure are counted, and what matplotlib would warn about is said the same way.
"""

from __future__ import annotations

import math
import statistics
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .sweep import read  # noqa: E402

LABELS = {"dbta": "DBTA", "ibta": "IBTA", "aata": "AATA", "dbta2": "DBTA$_2$", "dbta3": "DBTA$_3$",
          "dbta4": "DBTA$_4$", "dbta5": "DBTA$_5$"}
METRIC_TITLES = {"makespan_s": "makespan (s)", "convergence_s": "convergence time (s)",
                 "radio_on_s": "total radio-on time (s)"}
PATTERNS = ("static", "spiking", "continuous")


def _mean_sd(xs: list[float]) -> tuple[float, float]:
    return statistics.mean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:  # (a panel with no line of its own has no legend)
        ax.legend(**kw)


def _key(r: dict) -> str:
    return (f"{r['protocol']}/{r['strategy']}/{r['pattern']}, {r['tasks']} tasks, {r['robots']} robots, "
            f"{r['mobility']} radios" + (f" at {r['range_m']} m" if r["range_m"] else ""))


def _save(fig, out: Path, name: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)  # (only once there is a figure to save)
    paths = [out / f"{name}.png", out / f"{name}.svg"]
    for p in paths:
        fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return paths


def _n(k: int, what: str = "row") -> str:
    return f"{k} {what}" + ("s" if k != 1 else "")


def left_out(rows: list[dict]) -> list[str]:
    """What :func:`make` draws no figure of, and why (said, not dropped silently)."""
    notes = []
    unfinished = [r for r in rows if r["makespan_s"] is None]
    if unfinished:
        notes.append(f"{_n(len(unfinished))} without a makespan (runs that allocated nothing): in no figure")
    done = [r for r in rows if r["makespan_s"] is not None]
    chaos = [r for r in done if r["protocol"] == "chaos" and r["mobility"] == "fixed" and r["range_m"] == ""]
    robots = Counter(r["robots"] for r in chaos).most_common(1)[0][0] if chaos else None
    other = Counter(r["strategy"] for r in chaos if r["robots"] == robots and r["strategy"] not in ("dbta", "ibta", "aata"))
    if other:
        notes.append(f"strategies {sorted(other)} at {robots} robots ({_n(sum(other.values()))}): the paper's "
                     "figures show DBTA, IBTA and AATA only")
    if not any(r["robots"] == robots and r["strategy"] in ("dbta", "ibta", "aata") for r in chaos):
        notes.append("no Chaos rows of DBTA, IBTA or AATA with fixed radios at the scenario's range: no makespan, "
                     "convergence or radio_on figure")
    odd = Counter(r["robots"] for r in chaos if r["robots"] not in (robots, 10))
    if odd:
        notes.append(f"runs with {sorted(odd)} robots ({_n(sum(odd.values()))}): only {robots} robots (the "
                     "makespan, convergence and radio-on figures) and 10 (the bids figure) are drawn")
    if not any(r["robots"] == 10 for r in chaos):
        notes.append("no 10-robot rows: no bids figure (DBTA_2..5; run the sweep with --robots 10 --strategies "
                     "dbta2,dbta3,dbta4,dbta5,ibta,aata)")
    if not any(r["protocol"] == "netflood" for r in done):
        notes.append("no netflood rows: no syn_vs_asyn figure (run the sweep with --protocols chaos,netflood)")
    else:
        nf = Counter(r["strategy"] for r in done if r["protocol"] == "netflood" and r["strategy"] != "dbta")
        if nf:
            notes.append(f"netflood rows of {sorted(nf)}: syn_vs_asyn compares DBTA only")
    return notes


def make(results: str | Path, out: str | Path, notes: list[str] | None = None) -> list[Path]:
    """The figures of a sweep table; what it leaves out is appended to ``notes``. ValueError
    (saying why) when the table is not a sweep's or has nothing to draw."""
    said: list[str] = []
    every = read(results, said)
    rows = [r for r in every if r["makespan_s"] is not None]
    if not rows:
        why = said + ([f"{_n(len(every))} without a makespan"] if every else ["the table has no rows"])
        raise ValueError(f"{results}: no finished rows ({'; '.join(why)})")
    said += left_out(every)
    used: set[int] = set()  # (the rows a figure draws, by id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        written = _draw(rows, Path(out), used, said)
    for w in dict.fromkeys(str(w.message) for w in caught):
        said.append(f"a warning while drawing: {w}")
    unused = [r for r in rows if id(r) not in used]
    if unused:
        groups = Counter(_key(r) for r in unused)
        said.append(f"in all, {len(unused)} of {len(rows)} finished rows are in no figure ("
                    + "; ".join(f"{k}: {n}" for k, n in groups.most_common(5)) + (" ..." if len(groups) > 5 else "")
                    + ")")
    if notes is not None:
        notes += said
    if not written:
        raise ValueError(f"{results}: no figure to draw from its {len(rows)} finished rows ({'; '.join(said)})")
    return written


def _draw(rows: list[dict], out: Path, used: set[int], notes: list[str]) -> list[Path]:
    """Every figure the finished ``rows`` make, in ``out``; the rows drawn go into ``used``."""
    written: list[Path] = []
    paper = [r for r in rows if r["mobility"] == "fixed" and r["range_m"] == ""]
    chaos = [r for r in paper if r["protocol"] == "chaos"]
    robots = Counter(r["robots"] for r in chaos).most_common(1)[0][0] if chaos else None
    main = [r for r in chaos if r["robots"] == robots and r["strategy"] in ("dbta", "ibta", "aata")]
    for metric, title in METRIC_TITLES.items():
        patterns = [p for p in PATTERNS if any(r["pattern"] == p for r in main)]
        if not patterns:
            break
        fig, axes = plt.subplots(1, len(patterns), figsize=(5 * len(patterns), 3.8), squeeze=False)
        for ax, pattern in zip(axes[0], patterns):
            for strategy in ("dbta", "ibta", "aata"):
                by_tasks = defaultdict(list)
                for r in main:
                    if r["pattern"] == pattern and r["strategy"] == strategy and r[metric] is not None:
                        by_tasks[r["tasks"]].append(r[metric])
                        used.add(id(r))
                if not by_tasks:
                    continue
                xs = sorted(by_tasks)
                ms = [_mean_sd(by_tasks[x]) for x in xs]
                ax.errorbar(xs, [m for m, _ in ms], yerr=[s for _, s in ms], marker="o", ms=3, capsize=2,
                            label=LABELS[strategy])
            ax.set_title(f"{pattern} arrival")
            ax.set_xlabel("number of tasks")
            ax.set_ylabel(title)
            ax.grid(alpha=0.3)
            _legend(ax)
        fig.suptitle(f"{title}, {robots} robots (mean ± sd over seeds)", y=1.03)
        written += _save(fig, out, metric.removesuffix("_s"))
    bids = [r for r in chaos if r["robots"] == 10]
    if bids:
        top = max(r["tasks"] for r in bids)
        order = [s for s in ("dbta2", "dbta3", "dbta4", "dbta5", "ibta", "aata") if any(r["strategy"] == s for r in bids)]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for ax, metric in zip(axes, ("makespan_s", "convergence_s")):
            vals = []
            for s in order:
                these = [r for r in bids if r["strategy"] == s and r["tasks"] == top and r[metric] is not None]
                used.update(id(r) for r in these)
                if not these:  # (no bar, rather than a bar at 0)
                    notes.append(f"bids: no {s} row with a {metric} at {top} tasks: its bar is left empty")
                vals.append(_mean_sd([r[metric] for r in these]) if these else (math.nan, math.nan))
            ax.bar([LABELS[s] for s in order], [m for m, _ in vals], yerr=[s for _, s in vals], capsize=3)
            ax.set_ylabel(METRIC_TITLES[metric])
            ax.grid(axis="y", alpha=0.3)
        fig.suptitle(f"effect of more bids: 10 robots, {top} tasks (mean ± sd)")
        written += _save(fig, out, "bids")
    asyn = [r for r in paper if r["protocol"] == "netflood"]
    if asyn:
        fig, axes = plt.subplots(1, len(PATTERNS), figsize=(15, 3.8))
        for ax, pattern in zip(axes, PATTERNS):
            for proto, label in (("chaos", "syn-DBTA"), ("netflood", "asyn-DBTA")):
                by = defaultdict(list)
                for r in paper:
                    if r["protocol"] == proto and r["strategy"] == "dbta" and r["pattern"] == pattern:
                        by[r["tasks"]].append(r["makespan_s"])
                        used.add(id(r))
                if by:
                    xs = sorted(by)
                    ms = [_mean_sd(by[x]) for x in xs]
                    ax.errorbar(xs, [m for m, _ in ms], yerr=[s for _, s in ms], marker="o", ms=3, capsize=2,
                                label=label)
            ax.set_title(f"{pattern} arrival")
            ax.set_xlabel("number of tasks")
            ax.set_ylabel("makespan (s)")
            _legend(ax)
        written += _save(fig, out, "syn_vs_asyn")
    written += _mobility(rows, out, used)
    return written


MOBILITY_METRICS = {"makespan_s": "makespan (s)", "convergence_s": "convergence time (s)",
                    "conflicts": "conflicts (tasks taken twice)", "unallocated": "unallocated tasks"}


def _mobility(rows: list[dict], out: Path, used: set[int]) -> list[Path]:
    moving = [r for r in rows if r["mobility"] == "follow" and r["protocol"] == "chaos" and r["range_m"] != ""]
    if not moving:
        return []
    robots = Counter(r["robots"] for r in moving).most_common(1)[0][0]
    tasks = Counter(r["tasks"] for r in moving).most_common(1)[0][0]
    moving = [r for r in moving if r["robots"] == robots and r["tasks"] == tasks]
    fixed = [r for r in rows if r["mobility"] == "fixed" and r["range_m"] == "" and r["protocol"] == "chaos"
             and r["robots"] == robots and r["tasks"] == tasks]
    patterns = [p for p in PATTERNS if any(r["pattern"] == p for r in moving)]
    colours = {"dbta": "tab:blue", "ibta": "tab:orange", "aata": "tab:green"}
    fig, axes = plt.subplots(len(MOBILITY_METRICS), len(patterns), figsize=(4.6 * len(patterns), 12), squeeze=False)
    for col, pattern in enumerate(patterns):
        for row, (metric, title) in enumerate(MOBILITY_METRICS.items()):
            ax = axes[row][col]
            for strategy in ("dbta", "ibta", "aata"):
                by = defaultdict(list)
                for r in moving:
                    if r["pattern"] == pattern and r["strategy"] == strategy and r[metric] is not None:
                        by[float(r["range_m"])].append(r[metric])
                        used.add(id(r))
                if by:
                    xs = sorted(by)
                    ms = [_mean_sd(by[x]) for x in xs]
                    ax.errorbar(xs, [m for m, _ in ms], yerr=[sd for _, sd in ms], marker="o", ms=3, capsize=2,
                                color=colours[strategy], label=f"{LABELS[strategy]}, radios follow")
                base = [r for r in fixed if r["pattern"] == pattern and r["strategy"] == strategy
                        and r[metric] is not None]
                used.update(id(r) for r in base)
                if base:
                    ax.axhline(statistics.mean(r[metric] for r in base), color=colours[strategy], ls="--", lw=1,
                               label=f"{LABELS[strategy]}, fixed radios")
            ax.set_xscale("log")
            ax.set_xlabel("radio range (m; interference range scales with it)")
            ax.set_ylabel(title)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{pattern} arrival")
            if row == 0 and col == len(patterns) - 1:
                _legend(ax, fontsize=7)
    fig.suptitle(f"radios that move with the robots: {robots} robots, {tasks} tasks (mean ± sd over seeds)", y=1.0)
    fig.tight_layout()
    return _save(fig, out, "mobility")
