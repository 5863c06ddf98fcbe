"""Route refinement: a deterministic local search for the min-makespan open routes of a fleet.

Pure and exact, so that every robot that runs it on the same input gets the same output, on any
machine: travel times are integer microseconds (the executor's own rounding), the search walks
its neighbourhoods in a fixed order and draws its perturbations from :mod:`node.rng`, and its
amount of work is a count of iterations, never a time limit.

The problem: robot k is free at ``free_us[k]`` at ``pos[k]`` and does the tasks of its route in
order, travelling straight at ``speed_mps``; a route's cost is when its last task is done. The
search lowers (longest route, sum of routes), lexicographically:

1. inside each route: 2-opt (reverse a stretch) and or-opt (move a stretch of 1-3 tasks);
2. between routes: move a task to its best place in another route (those holding one of its
   ``NEAR`` nearest tasks, and empty ones), taking the best move that lowers the key; when none
   does, swap a task of the longest route with one of another route (each into its best place);
3. iterated: ``iterations`` times, ruin a neighbourhood (a task drawn at random and up to
   ``ruin - 1`` of its nearest tasks leave their routes), recreate it (farthest from the fleet
   first or in a random order, each task where it raises the longest route least), apply 1-2,
   and keep the result if its key is lower.

The travel times are a full matrix: (robots + tasks)^2 integers, built in pure Python (140 tasks
and 25 robots: 27,000 entries, a few milliseconds).

Tasks must have been released: a refined route sets out for each task as soon as it is free.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

from . import rng

Routes = list[list[int]]
NEAR = 12  # a task is tried in the routes of this many of its nearest tasks


def travel_us(a: tuple[float, float], b: tuple[float, float], speed_mps: float) -> int:
    """Straight from a to b at ``speed_mps``, in whole microseconds: the executor's rule
    (:class:`node.allocapp.Executor`), the bound's and the search's."""
    return int(round(math.hypot(b[0] - a[0], b[1] - a[1]) / speed_mps * 1e6))


class Instance:
    """Robots' free times and positions, task positions, and the integer travel times."""

    def __init__(self, free_us: Sequence[int], pos: Sequence[tuple[float, float]],
                 tasks: dict[int, tuple[float, float]], speed_mps: float):
        self.m = len(pos)
        self.free = [int(f) for f in free_us]
        self.ids = sorted(tasks)
        self.index = {t: self.m + i for i, t in enumerate(self.ids)}
        pts = list(pos) + [tasks[t] for t in self.ids]
        self.d = [[travel_us(a, b, speed_mps) for b in pts] for a in pts]
        # each task's other tasks, nearest first (ties: lower id): the ruin's neighbourhoods
        self.near = {i: sorted((j for j in range(self.m, len(pts)) if j != i), key=lambda j: (self.d[i][j], j))
                     for i in range(self.m, len(pts))}

    @staticmethod
    def cost_of(free_us: int, pos: tuple[float, float], route: list[tuple[float, float]], speed_mps: float) -> int:
        """A route's cost from its points (the rounding of :class:`Instance`'s travel times)."""
        c = free_us
        for p in route:
            c += travel_us(pos, p, speed_mps)
            pos = p
        return c

    def cost(self, k: int, route: list[int]) -> int:
        d, c, p = self.d, self.free[k], k
        for i in route:
            c += d[p][i]
            p = i
        return c


def _key(costs: list[int]) -> tuple[int, int]:
    return (max(costs, default=0), sum(costs))


def _two_opt(inst: Instance, k: int, r: list[int]) -> bool:
    """Improve route r of robot k in place by 2-opt and or-opt; True if it changed."""
    d, changed, better = inst.d, False, True
    while better:
        better = False
        n = len(r)
        path = [k, *r]  # path[0] is the robot
        # 2-opt on an open path: reverse path[i..j] (1 <= i < j <= n)
        for i in range(1, n):
            for j in range(i + 1, n + 1):
                a, b, c = path[i - 1], path[i], path[j]
                delta = d[a][c] - d[a][b]
                if j < n:
                    e = path[j + 1]
                    delta += d[b][e] - d[c][e]
                if delta < 0:
                    path[i:j + 1] = path[i:j + 1][::-1]
                    better = changed = True
                    break
            if better:
                break
        if not better:
            # or-opt: move path[i..i+s-1] elsewhere (kept in order)
            base = inst.cost(k, path[1:])
            for s in (1, 2, 3):
                for i in range(1, n - s + 2):
                    seg = path[i:i + s]
                    rest = path[:i] + path[i + s:]
                    for j in range(1, len(rest) + 1):
                        if j == i:
                            continue
                        trial = rest[:j] + seg + rest[j:]
                        if inst.cost(k, trial[1:]) < base:
                            path = trial
                            better = changed = True
                            break
                    if better:
                        break
                if better:
                    break
        r[:] = path[1:]
    return changed


def _best_insert(inst: Instance, k: int, r: list[int], i: int, base: int | None = None) -> tuple[int, int]:
    """(new cost of route k with task i inserted, position) at its cheapest place (``base``:
    the route's cost, if known)."""
    d = inst.d
    di = d[i]
    prev = k
    best = None
    for j, nxt in enumerate(r):
        delta = d[prev][i] + di[nxt] - d[prev][nxt]
        if best is None or delta < best:
            best, at = delta, j
        prev = nxt
    delta = d[prev][i]
    if best is None or delta < best:
        best, at = delta, len(r)
    return (inst.cost(k, r) if base is None else base) + best, at


def _removal(inst: Instance, k: int, r: list[int], p: int, base: int) -> int:
    """Cost of route k (``base`` now) without its p-th task."""
    d = inst.d
    prev = r[p - 1] if p else k
    delta = -d[prev][r[p]]
    if p + 1 < len(r):
        delta += d[prev][r[p + 1]] - d[r[p]][r[p + 1]]
    return base + delta


def _inter(inst: Instance, routes: Routes, costs: list[int]) -> bool:
    """The best relocate or swap between two routes that lowers the key; True if one was made.

    A task is tried in the routes of its ``NEAR`` nearest tasks and in empty routes only (the
    granular neighbourhood of vehicle routing: far routes never take it cheaply)."""
    key = _key(costs)
    best = None
    m = inst.m
    ranked = sorted(range(m), key=lambda k: -costs[k])[:3]

    def longest_but(a: int, b: int) -> int:  # the longest route other than a's and b's
        return next((costs[k] for k in ranked if k != a and k != b), 0)

    route_of = {i: k for k, r in enumerate(routes) for i in r}
    empty = [k for k in range(m) if not routes[k]]
    for a in range(m):
        ra = routes[a]
        for p in range(len(ra)):
            i = ra[p]
            ca = _removal(inst, a, ra, p, costs[a])
            for b in sorted({*(route_of[j] for j in inst.near[i][:NEAR] if j in route_of), *empty}):
                if b == a:
                    continue
                cb, q = _best_insert(inst, b, routes[b], i, costs[b])
                new = (max(longest_but(a, b), ca, cb), key[1] - costs[a] - costs[b] + ca + cb)
                if new < key and (best is None or new < best[0]):
                    best = (new, ("move", a, p, b, q))
    if best is None:
        # swaps: only with the longest route (the full neighbourhood is quadratic in tasks)
        a = max(range(m), key=lambda k: (costs[k], -k))
        ra = routes[a]
        for p in range(len(ra)):
            for b in range(m):
                if b == a:
                    continue
                rb = routes[b]
                for q in range(len(rb)):
                    na, nb = ra[:p] + ra[p + 1:], rb[:q] + rb[q + 1:]
                    ca, pa = _best_insert(inst, a, na, rb[q])
                    cb, pb = _best_insert(inst, b, nb, ra[p])
                    new = (max(longest_but(a, b), ca, cb), key[1] - costs[a] - costs[b] + ca + cb)
                    if new < key and (best is None or new < best[0]):
                        best = (new, ("swap", a, p, b, q, pa, pb))
    if best is None:
        return False
    mv = best[1]
    a, p, b, q = mv[1:5]
    if mv[0] == "move":
        routes[b].insert(q, routes[a].pop(p))
    else:
        pa, pb = mv[5:]
        i, j = routes[a].pop(p), routes[b].pop(q)
        routes[a].insert(pa, j)
        routes[b].insert(pb, i)
    for k in (a, b):
        _two_opt(inst, k, routes[k])
        costs[k] = inst.cost(k, routes[k])
    return True


def _descend(inst: Instance, routes: Routes) -> list[int]:
    for k in range(inst.m):
        _two_opt(inst, k, routes[k])
    costs = [inst.cost(k, r) for k, r in enumerate(routes)]
    while _inter(inst, routes, costs):
        pass
    return costs


def _recreate(inst: Instance, routes: Routes, costs: list[int], out: list[int]) -> None:
    """Put tasks back in the order given, each where it raises the longest route least."""
    for i in out:
        top = max(costs)
        best = None
        for k in range(inst.m):
            c, q = _best_insert(inst, k, routes[k], i)
            key = (max(top, c), c - costs[k], k)
            if best is None or key < best[0]:
                best = (key, k, q, c)
        _, k, q, c = best
        routes[k].insert(q, i)
        costs[k] = c


def refine(inst: Instance, routes: Routes, iterations: int = 200, ruin: int = 8, seed: int = 0) -> Routes:
    """Routes (task ids per robot) improved from ``routes``; see the module's docstring."""
    if not inst.m:
        return []
    cur = [[inst.index[t] for t in r] for r in routes]
    costs = _descend(inst, cur)
    best, best_key = [list(r) for r in cur], _key(costs)
    draw = rng.stream(seed, "refine")
    tasks = [i for r in cur for i in r]
    for _ in range(iterations if tasks else 0):
        trial = [list(r) for r in best]
        centre = tasks[draw.randrange(len(tasks))]
        out = [centre, *inst.near[centre][:draw.randint(1, max(1, min(ruin, len(tasks)))) - 1]]
        gone = set(out)
        for r in trial:
            r[:] = [i for i in r if i not in gone]
        tc = [inst.cost(k, r) for k, r in enumerate(trial)]
        if draw.random() < 0.5:  # farthest from the fleet first, or in a random order
            far = {i: min(inst.d[k][i] for k in range(inst.m)) for i in out}
            out.sort(key=lambda i: (-far[i], i))
        else:
            draw.shuffle(out)
        _recreate(inst, trial, tc, out)
        tc = _descend(inst, trial)
        if _key(tc) < best_key:
            best, best_key = trial, _key(tc)
    return [[inst.ids[i - inst.m] for i in r] for r in best]


@functools.lru_cache(maxsize=4)
def refined(free_us: tuple[int, ...], pos: tuple[tuple[float, float], ...], tasks: tuple[tuple[int, tuple[float, float]], ...],
            routes: tuple[tuple[int, ...], ...], speed_mps: float, iterations: int, seed: int) -> Routes:
    """:func:`refine` of hashable inputs, remembered: robots sharing a process (in-process runs)
    that hold the same plans compute them once. Callers must not change the result."""
    return refine(Instance(free_us, pos, dict(tasks), speed_mps), [list(r) for r in routes], iterations, seed=seed)
