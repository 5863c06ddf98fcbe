"""How often allocation ends with a task done twice or not at all, on random small fleets.

``python -m analysis.agreement_study [--cases 150] [--strategies dbta,rdbta]`` runs the same
random cases (2-9 robots, 1-30 tasks, the paper's three task patterns, no frame loss: the
property of ``tests/test_alloc.py`` and ``tests/test_refine.py`` with more examples) for each
strategy, in process, and prints the cases whose run had conflicts, tasks done twice, lost or
never allocated. Small fleets on the paper's 2 s period are where Chaos rounds most often end
incomplete for some robots (collisions), so where the robots' views differ.

``--lossy`` runs instead the paper's static setup (25 robots, 140 tasks, seeds 1-3) with 10, 30
and 50 % of frames lost; ``--dynamic`` its continuous and spiking patterns (seeds 1-3): a row
per run, or the means per strategy. ``--frames`` runs packets of several frames (the 2-entry
``2x103`` layout, 25 robots, 40 tasks, static and continuous, seeds 1-3) with 0, 10 and 30 % of
frames lost, for the strategies given (``dbta3,dbta5`` if none): a row per run.
``--restarts`` runs other random small fleets (seed 11) in which one robot is killed at a round
of 1-40 and restarted with no memory 2-25 rounds later, with watch rounds on: what a restart
costs (a task its last life held and nobody does is lost). ``--confirm-rounds N`` sets AATA's
confirm rounds (0: the paper's AATA, which allocates on the
pages each robot completed). ``--no-echo`` ends a Chaos node's final flood after
``n_tx_complete`` answers, as the original Chaos does, whether or not it heard another node
complete (``chaos.echo = false``).
"""

from __future__ import annotations

import argparse
import random
from dataclasses import replace
from .studies import count


def cases(n: int, seed: int = 5) -> list[tuple[int, int, int, str]]:
    rng = random.Random(seed)
    return [(rng.randint(2, 9), rng.randint(1, 30), rng.randint(0, 10_000),
             rng.choice(["static", "continuous", "spiking"])) for _ in range(n)]


AGREEMENT = ("conflicts", "duplicated_tasks", "tasks_lost", "unallocated", "tasks_completed", "rounds_disagreeing")
QUALITY = ("tasks_completed", "tasks_lost", "duplicated_tasks", "conflicts", "route_makespan_s", "makespan_s",
           "convergence_s")


def restart_cases(n: int, seed: int = 11) -> list[tuple[int, int, int, str, int, int, int]]:
    """(robots, tasks, seed, pattern, victim, kill round, restart round) of ``--restarts``."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        robots = rng.randint(2, 9)
        kill = rng.randint(1, 40)
        out.append((robots, rng.randint(1, 30), rng.randint(0, 10_000), rng.choice(["static", "continuous", "spiking"]),
                    rng.randrange(robots), kill, kill + rng.randint(2, 25)))
    return out


def one(strategy: str, pattern: str, seed: int, tasks: int, robots: int | None = None, loss: float = 0.0,
        keys: tuple[str, ...] = QUALITY, layout: str | None = None, watch: bool = False,
        confirm_rounds: int | None = None, echo: bool | None = None, faults: list[dict] | None = None) -> dict:
    """One in-process run of ``scenarios/paper-<pattern>.toml``, without watch rounds unless
    ``watch``: ``keys`` of its summary. ``confirm_rounds``: AATA's, ``echo``: Chaos's (the
    scenario's if None); ``faults``: ``[[faults]]`` tables."""
    from node.launcher import RunOptions, launch
    from node.runtime.faults import parse_faults
    from node.scenario import load

    sc = load(f"scenarios/paper-{pattern}.toml").with_overrides(strategy=strategy, tasks=tasks, seed=seed,
                                                                 robots=robots)
    if not watch:
        sc = replace(sc, membership=replace(sc.membership, watch_every_rounds=0))
    if layout:
        sc = replace(sc, allocation=replace(sc.allocation, layout=layout))
    if confirm_rounds is not None:
        sc = replace(sc, allocation=replace(sc.allocation, confirm_rounds=confirm_rounds))
    if echo is not None:
        sc = replace(sc, chaos=replace(sc.chaos, echo=echo))
    if loss:
        sc = replace(sc, radio=replace(sc.radio, loss_prob=loss))
    if faults:
        sc = replace(sc, faults=parse_faults(faults))
    s = launch(sc, RunOptions(transport="inproc", record=False))
    return {k: s[k] for k in keys}


def run(strategy: str, robots: int, tasks: int, seed: int, pattern: str, **opts) -> dict:
    """``opts``: :func:`one`'s ``confirm_rounds`` and ``echo``."""
    return one(strategy, pattern, seed, tasks, robots, keys=AGREEMENT, **opts)


def restarted(strategy: str, robots: int, tasks: int, seed: int, pattern: str, victim: int, kill: int, back: int,
              **opts) -> dict:
    """A case of ``--restarts``: robot ``victim`` killed at round ``kill``, back at ``back``."""
    return one(strategy, pattern, seed, tasks, robots, keys=AGREEMENT, watch=True, **opts,
               faults=[{"kind": "kill", "robot": victim, "at_round": kill},
                       {"kind": "restart", "robot": victim, "at_round": back}])


def paper(strategy: str, pattern: str, seed: int, loss: float = 0.0, **opts) -> dict:
    return one(strategy, pattern, seed, 140, loss=loss, **opts)


FRAMES = ("rounds_disagreeing", "conflicts", "tasks_lost", "unallocated", "tasks_completed", "makespan_s",
          "convergence_s", "radio_on_s")


def frames(strategy: str, pattern: str, seed: int, loss: float, **opts) -> dict:
    """A run of the paper's setup (watch rounds on) with 40 tasks on the 2-entry layout
    (DBTA_3..5: 2-3 frames a slot)."""
    s = one(strategy, pattern, seed, 40, loss=loss, keys=FRAMES, layout="2x103", watch=True, **opts)
    return {k: round(v, 1) if isinstance(v, float) else v for k, v in s.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.agreement_study", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=count(1, 100_000), default=150)
    ap.add_argument("--strategies", default="dbta,rdbta")
    ap.add_argument("--lossy", action="store_true", help="the 25-robot static setup with frames lost")
    ap.add_argument("--dynamic", action="store_true", help="the 25-robot continuous and spiking patterns")
    ap.add_argument("--frames", action="store_true", help="packets of several frames (2x103), 0-30 %% loss")
    ap.add_argument("--confirm-rounds", type=count(0, 10), default=None,
                    help="AATA's confirm rounds (default: the scenario's, 2; 0: the paper's AATA)")
    ap.add_argument("--restarts", action="store_true",
                    help="small fleets with one robot killed and restarted (watch rounds on)")
    ap.add_argument("--no-echo", action="store_true",
                    help="the original Chaos's final flood: n_tx_complete answers, no wait for an echo")
    args = ap.parse_args(argv)
    opts = {"confirm_rounds": args.confirm_rounds, "echo": False if args.no_echo else None}
    if args.frames:
        strategies = args.strategies if args.strategies != ap.get_default("strategies") else "dbta3,dbta5"
        for strategy in strategies.split(","):
            for loss in (0.0, 0.1, 0.3):
                for pattern in ("static", "continuous"):
                    for seed in (1, 2, 3):
                        row = frames(strategy, pattern, seed, loss, **opts)
                        print(f"{strategy} loss {loss} {pattern} seed {seed}: {row}", flush=True)
        return 0
    if args.lossy:
        for loss in (0.1, 0.3, 0.5):
            for strategy in args.strategies.split(","):
                for seed in (1, 2, 3):
                    print(f"loss {loss} {strategy} seed {seed}: {paper(strategy, 'static', seed, loss, **opts)}",
                          flush=True)
        return 0
    if args.dynamic:
        for pattern in ("continuous", "spiking"):
            for strategy in args.strategies.split(","):
                runs = [paper(strategy, pattern, seed, **opts) for seed in (1, 2, 3)]
                mean = {k: round(sum(r[k] for r in runs) / len(runs), 1) for k in runs[0]}
                print(f"{pattern} {strategy}: {mean}", flush=True)
        return 0
    todo = restart_cases(args.cases) if args.restarts else cases(args.cases)
    for strategy in args.strategies.split(","):
        bad = []
        for c in todo:
            m = (restarted if args.restarts else run)(strategy, *c, **opts)
            if m["conflicts"] or m["duplicated_tasks"] or m["tasks_lost"] or m["unallocated"] or \
                    m["tasks_completed"] != c[1] or m["rounds_disagreeing"]:
                bad.append((c, m))
        print(f"{strategy}: {len(bad)} of {len(todo)} cases with a task done twice or not at all, or a round "
              "whose complete robots of one view held different tables")
        for c, m in bad:
            fault = f" robot {c[4]} killed at round {c[5]}, back at {c[6]}" if args.restarts else ""
            print(f"  robots={c[0]} tasks={c[1]} seed={c[2]} pattern={c[3]}{fault}: {m}")
        if bad:
            print(f"  in all: {sum(m['tasks_lost'] for _c, m in bad)} tasks lost, "
                  f"{sum(m['duplicated_tasks'] for _c, m in bad)} done twice")
    return 0


if __name__ == "__main__":
    from .studies import run as run_study

    run_study(main)
