"""The offline optimum of an allocation: the best known min-makespan routes and a valid lower bound.

The problem is the robots' own (:class:`node.allocapp.Executor`): robot k starts at its start
position at time 0, does its tasks in a route, travels straight at ``speed_mps``, and sets out
for a task no earlier than the task's release (its arrival in the scenario); a task is done when
its robot reaches it; the makespan is when the last task is done. Nobody returns to a depot.

- **Best known** (:func:`solve`): Google OR-Tools' routing library (open routes: every robot's
  route ends at a free dummy node; a global span cost on time, so the longest route is what it
  minimises), warm-started from the min-completion-time greedy that AATA runs (:func:`greedy`),
  with guided local search for ``time_limit_s`` (or ``solutions`` solutions: a deterministic
  amount of search). OR-Tools models time windows on *arrival*, so a release is given to it as
  "arrive no earlier than release + the shortest way in", a relaxation of "set out no earlier
  than release" (a constraint on departures made its local search accept no move at all); its
  routes are timed by the executor's own rule, the better of them and the greedy is kept and,
  with releases, polished by a deterministic local search on the real rule (:func:`improve`).
  With every task known at t = 0 the two rules are the same.
- **Lower bound** (:func:`lower_bound`): the largest of (a) for each task, its release plus the
  shortest way into it, (b) the sum over tasks of the shortest way into each, shared by the
  robots, and (c) the longest shortest way from any robot's start. Each is below the makespan of
  every assignment, so ``best known / lower bound - 1`` bounds how far from optimal it can be.
- :func:`brute_force` gives the true optimum of small instances: :func:`solve` uses it up to
  6 tasks and 3 robots; the tests compare OR-Tools with it. Measured on 12 random instances of
  2-3 robots and 4-6 tasks: OR-Tools found the optimum of all 6 without releases and of 5 of the
  6 with releases (the sixth: 361.8 s against 347.5 s, 4.1 % above).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

from node.refine import travel_us
from node.scenario import Scenario
from node.tasks import Task

UNIT_S = 1e-3  # the solver's integer time unit: milliseconds
EXHAUSTIVE_TASKS = 6  # up to this many tasks (and 3 robots), solve() enumerates: the optimum, proved
FULL_NEIGHBOURHOOD = 30  # tasks up to which improve() tries moving every task, not only the longest route's


@dataclass
class Bound:
    robots: int
    tasks: int
    optimal_makespan_s: float  # best known (the optimum when proved: equal to lower_bound_s)
    lower_bound_s: float
    greedy_makespan_s: float
    solver_s: float
    routes: list[list[int]] = field(default_factory=list)  # task ids per robot, in order
    method: str = "ortools"

    @property
    def gap_bound_pct(self) -> float:
        """How far above the optimum the best known can be, at most (percent)."""
        return 100.0 * (self.optimal_makespan_s / self.lower_bound_s - 1.0) if self.lower_bound_s > 0 else 0.0

    def as_dict(self) -> dict:
        return {"optimal_makespan_s": round(self.optimal_makespan_s, 6), "lower_bound_s": round(self.lower_bound_s, 6),
                "greedy_makespan_s": round(self.greedy_makespan_s, 6), "gap_bound_pct": round(self.gap_bound_pct, 3),
                "solver_s": round(self.solver_s, 3), "method": self.method, "robots": self.robots,
                "tasks": self.tasks}


def _d(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(b[0] - a[0], b[1] - a[1])


def route_finish_s(start: tuple[float, float], route: list[Task], speed: float) -> float:
    """When the last task of ``route`` is done, by the executor's rule (set out at max(free,
    release), straight at ``speed``). Microsecond rounding as the executor's."""
    pos, free = start, 0
    for t in route:
        free = max(t.arrival_us, free) + travel_us(pos, (t.x_m, t.y_m), speed)
        pos = (t.x_m, t.y_m)
    return free / 1e6


def makespan_s(starts: list[tuple[float, float]], routes: list[list[Task]], speed: float) -> float:
    return max((route_finish_s(s, r, speed) for s, r in zip(starts, routes)), default=0.0)


def greedy(starts: list[tuple[float, float]], tasks: list[Task], speed: float) -> list[list[Task]]:
    """Min-completion-time greedy (AATA's rule on exact times): repeatedly append the (robot,
    task) pair that would be done earliest; ties to the lower task id, then robot id."""
    routes: list[list[Task]] = [[] for _ in starts]
    pos = list(starts)
    free = [0] * len(starts)
    left = sorted(tasks, key=lambda t: t.id)
    while left:
        best = None
        for t in left:
            for k in range(len(starts)):
                c = max(t.arrival_us, free[k]) + travel_us(pos[k], (t.x_m, t.y_m), speed)
                key = (c, t.id, k)
                if best is None or key < best:
                    best = key
        c, tid, k = best
        t = next(x for x in left if x.id == tid)
        routes[k].append(t)
        pos[k], free[k] = (t.x_m, t.y_m), c
        left.remove(t)
    return routes


def _key(starts, routes, speed) -> tuple[float, float]:
    f = [route_finish_s(s, r, speed) for s, r in zip(starts, routes)]
    return (max(f, default=0.0), sum(f))


def improve(starts: list[tuple[float, float]], routes: list[list[Task]], speed: float,
            max_passes: int = 200) -> list[list[Task]]:
    """Deterministic local search on the real rule: move a task (of the longest route, or any
    on small instances) to any place in any route, or swap it with any other task, while that
    lowers (makespan, sum of the routes' finishes)."""
    routes = [list(r) for r in routes]
    best = _key(starts, routes, speed)
    for _ in range(max_passes):
        finishes = [route_finish_s(s, r, speed) for s, r in zip(starts, routes)]
        crit_k = max(range(len(routes)), key=lambda k: (finishes[k], -k))
        # small instances: every task may move; large ones: those of the longest route
        movable = [(c, i) for c in range(len(routes)) for i in range(len(routes[c]))] \
            if sum(map(len, routes)) <= FULL_NEIGHBOURHOOD else [(crit_k, i) for i in range(len(routes[crit_k]))]
        found = None
        for crit, i in movable:
            for k in range(len(routes)):
                for j in range(len(routes[k]) + (0 if k == crit else 1)):
                    trial = [list(r) for r in routes]
                    t = trial[crit].pop(i)
                    trial[k].insert(j, t)
                    key = _key(starts, trial, speed)
                    if key < best and (found is None or key < found[0]):
                        found = (key, trial)
                for j in range(len(routes[k])):
                    if k == crit and j == i:
                        continue
                    trial = [list(r) for r in routes]
                    trial[crit][i], trial[k][j] = trial[k][j], trial[crit][i]
                    key = _key(starts, trial, speed)
                    if key < best and (found is None or key < found[0]):
                        found = (key, trial)
        if found is None:
            break
        best, routes = found
    return routes


def lower_bound(starts: list[tuple[float, float]], tasks: list[Task], speed: float) -> float:
    if not tasks:
        return 0.0
    pts = [(t.x_m, t.y_m) for t in tasks]
    into = []
    for i, t in enumerate(tasks):
        cands = [_d(s, pts[i]) for s in starts] + [_d(pts[j], pts[i]) for j in range(len(tasks)) if j != i]
        into.append(min(cands) / speed)
    a = max(t.arrival_us / 1e6 + w for t, w in zip(tasks, into))
    b = sum(into) / len(starts)
    c = max(min(_d(s, p) for s in starts) / speed for p in pts)
    return max(a, b, c)


def brute_force(starts: list[tuple[float, float]], tasks: list[Task], speed: float) -> tuple[float, list[list[Task]]]:
    """The true optimum by enumeration: every order of the tasks, cut into one route per robot.
    Only for small instances (T! x C(T + m - 1, m - 1) evaluations)."""
    m = len(starts)
    best = (math.inf, [])
    for perm in itertools.permutations(tasks):
        for cuts in itertools.combinations_with_replacement(range(len(tasks) + 1), m - 1):
            bounds = (0, *cuts, len(tasks))
            routes = [list(perm[bounds[k]:bounds[k + 1]]) for k in range(m)]
            v = makespan_s(starts, routes, speed)
            if v < best[0]:
                best = (v, routes)
    return best


def solve(starts: list[tuple[float, float]], tasks: list[Task], speed: float, time_limit_s: float = 10.0,
          solutions: int | None = None, exhaustive_upto: int = EXHAUSTIVE_TASKS) -> Bound:
    """Best known routes and a lower bound; see the module's docstring. Up to
    ``exhaustive_upto`` tasks (and 3 robots) the optimum is enumerated instead (exact)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    t0 = time.perf_counter()
    m, n = len(starts), len(tasks)
    g = greedy(starts, tasks, speed)
    g_val = makespan_s(starts, g, speed)
    lb = lower_bound(starts, tasks, speed)
    if n == 0:
        return Bound(m, 0, 0.0, 0.0, 0.0, time.perf_counter() - t0, [[] for _ in starts], "empty")
    if n <= exhaustive_upto and m <= 3:
        v, routes = brute_force(starts, tasks, speed)
        return Bound(m, n, v, v, g_val, time.perf_counter() - t0, [[t.id for t in r] for r in routes], "exhaustive")
    pts = list(starts) + [(t.x_m, t.y_m) for t in tasks]
    end = m + n  # the dummy end of every route: free to reach
    manager = pywrapcp.RoutingIndexManager(m + n + 1, m, list(range(m)), [end] * m)
    model = pywrapcp.RoutingModel(manager)

    def travel(i: int, j: int) -> int:
        a, b = manager.IndexToNode(i), manager.IndexToNode(j)
        if b == end or a == end:
            return 0
        return int(round(_d(pts[a], pts[b]) / speed / UNIT_S))

    cb = model.RegisterTransitCallback(travel)
    model.SetArcCostEvaluatorOfAllVehicles(cb)
    horizon = int((max(t.arrival_us for t in tasks) / 1e6 + 2 * sum(
        _d(pts[0], p) for p in pts[m:]) / speed + 1) / UNIT_S)
    model.AddDimension(cb, horizon, horizon, True, "time")
    dim = model.GetDimensionOrDie("time")
    dim.SetGlobalSpanCostCoefficient(1000)
    for i, t in enumerate(tasks):
        if t.arrival_us > 0:  # arrive no earlier than release + the shortest way in (a relaxation)
            into = min(_d(pts[j], pts[m + i]) for j in range(m + n) if j != m + i) / speed
            dim.CumulVar(manager.NodeToIndex(m + i)).SetMin(int(math.ceil((t.arrival_us / 1e6 + into) / UNIT_S)))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    params.time_limit.FromMilliseconds(max(1, int(time_limit_s * 1000)))
    if solutions is not None:  # (a deterministic amount of search, whatever the machine's speed)
        params.solution_limit = solutions
    index = {t.id: m + i for i, t in enumerate(tasks)}
    model.CloseModelWithParameters(params)
    warm = model.ReadAssignmentFromRoutes([[index[t.id] for t in r] for r in g], True)
    sol = model.SolveFromAssignmentWithParameters(warm, params) if warm is not None else \
        model.SolveWithParameters(params)
    best, best_val, method = g, g_val, "greedy"
    if sol is not None:
        routes = []
        for k in range(m):
            i, r = model.Start(k), []
            while not model.IsEnd(i):
                node = manager.IndexToNode(i)
                if node >= m:
                    r.append(tasks[node - m])
                i = sol.Value(model.NextVar(i))
            routes.append(r)
        v = makespan_s(starts, routes, speed)
        if v <= best_val:
            best, best_val, method = routes, v, "ortools"
    if any(t.arrival_us > 0 for t in tasks):  # OR-Tools saw the relaxation: polish on the real rule
        polished = improve(starts, best, speed)
        v = makespan_s(starts, polished, speed)
        if v < best_val - 1e-9:
            best, best_val, method = polished, v, method + "+polish"
    return Bound(m, n, best_val, min(lb, best_val), g_val, time.perf_counter() - t0,
                 [[t.id for t in r] for r in best], method)


def of_scenario(sc: Scenario, time_limit_s: float = 10.0) -> Bound:
    """The bound of a scenario's allocation: its robots from their start positions, its tasks."""
    return solve(list(sc.positions()), sc.task_list(), sc.allocation.speed_mps, time_limit_s)


def route_makespan_s(sc: Scenario, queues: dict[str, list[int]], tasks: list[Task] | None = None) -> float:
    """The makespan of a run's routes (each robot's queue in order) by the same rule as the
    bound: from t = 0, free of the time the allocation itself took (``tasks``: the scenario's
    task list, if the caller has it)."""
    by_id = {t.id: t for t in (tasks if tasks is not None else sc.task_list())}
    starts = sc.positions()
    return makespan_s([starts[int(k)] for k in queues], [[by_id[t] for t in q if t in by_id] for q in queues.values()],
                      sc.allocation.speed_mps)
