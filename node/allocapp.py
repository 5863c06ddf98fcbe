"""Task allocation as Chaos applications: the robot side of DBTA_i, IBTA and AATA.

Each Chaos round (one per period) is one allocation round. At the round's start a robot
computes its bids for the tasks it knows of (arrived, not yet allocated in its view) from its
marginal completion time: when its queue frees up plus the travel from the end of its queue,
at ``speed_mps`` (1 m/s, the paper's assumption); utility = 65535 - seconds, so higher is
better. During the round the packet is the DBTA table (:mod:`node.alloc`) and bidding happens
inside the merge, once per round, on the first packet the robot hears (the initiator bids at the
start). When the robot's radio goes off for the round it allocates from the table it holds
(Algorithm 2, or the example's all-wins rule) and appends its own wins to its queue.

AATA shares every robot's bids for every task of an *epoch* (the tasks unallocated when the
epoch starts) all-to-all: one page of tasks per Chaos round, as many as fit one frame for all
robots, then every robot runs the same centralized min-completion-time greedy on the matrix it
collected. A robot whose view of the matrix or table is incomplete (lost frames) allocates on
what it has: the resulting conflicts are measured by the summary, not hidden.

The executor moves the robot through its queue in virtual time: a task starts when the robot is
free (or when it was allocated, if later) and takes the travel time from the previous position.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from . import alloc
from .alloc import Entry, Table
from .scenario import Scenario
from .tasks import Task


class Executor:
    """A robot's route in virtual time: tasks in the order they were assigned, each starting when
    the robot is free (or when it was assigned, if later) and taking the travel time."""

    def __init__(self, pos: tuple[float, float], speed_mps: float):
        self.start = pos
        self.speed = speed_mps
        self._plan: list[tuple[Task, int]] = []  # (task, assigned at)
        self.done: list[tuple[int, int, int]] = []  # (task, start_us, finish_us)
        self.pos, self.free_at_us = pos, 0

    def travel_us(self, a: tuple[float, float], b: tuple[float, float]) -> int:
        return int(round(math.hypot(b[0] - a[0], b[1] - a[1]) / self.speed * 1e6))

    def completion_s(self, task: Task, now_us: int) -> float:
        start = max(now_us, self.free_at_us)
        return (start - now_us + self.travel_us(self.pos, (task.x_m, task.y_m))) / 1e6

    def _replan(self) -> None:
        self.done, self.pos, self.free_at_us = [], self.start, 0
        for task, at in self._plan:
            start = max(at, self.free_at_us)
            finish = start + self.travel_us(self.pos, (task.x_m, task.y_m))
            self.done.append((task.id, start, finish))
            self.pos, self.free_at_us = (task.x_m, task.y_m), finish

    def assign(self, task: Task, now_us: int) -> None:
        self._plan.append((task, now_us))
        self._replan()

    def drop(self, task_id: int, now_us: int) -> bool:
        """Give a task up if the robot has not set out for it yet; True if dropped."""
        for k, (task, _at) in enumerate(self._plan):
            if task.id == task_id:
                if self.done[k][1] <= now_us:
                    return False
                del self._plan[k]
                self._replan()
                return True
        return False

    def holds(self, task_id: int) -> bool:
        return any(t.id == task_id for t, _ in self._plan)


class _Allocating:
    """What DBTA/IBTA and AATA robots share: task knowledge, view of allocations, executor."""

    def __init__(self, node: int, scenario: Scenario, tasks: list[Task], pos: tuple[float, float], slot_us: int):
        self.node, self.scenario, self.tasks = node, scenario, tasks
        self.cfg = scenario.allocation
        self.by_id = {t.id: t for t in tasks}
        self.slot_us = slot_us
        self.allocated: dict[int, int] = {}  # task -> winner, in this robot's view
        self.won_with: dict[int, Entry] = {}  # task -> the entry it was allocated on
        self.repairs: list[dict] = []  # what this robot did about differing views
        self.exec = Executor(pos, self.cfg.speed_mps)
        self.last_arrival_us = max((t.arrival_us for t in tasks), default=0)

    def available(self, now_us: int) -> list[Task]:
        return [t for t in self.tasks if t.arrival_us <= now_us and t.id not in self.allocated]

    def prefs(self, now_us: int, tasks: list[Task] | None = None) -> list[tuple[int, int]]:
        """(bid, task) for the tasks available now, best first (ties: lower task id)."""
        ts = self.available(now_us) if tasks is None else tasks
        bids = [(alloc.utility(self.exec.completion_s(t, now_us)), t.id) for t in ts]
        return sorted(bids, key=lambda b: (-b[0], b[1]))

    def finished(self, now_us: int) -> bool:
        return now_us >= self.last_arrival_us and not self.available(now_us) and not self.pending()

    def pending(self) -> bool:
        return False

    def apply(self, allocation: dict[int, int], now_us: int, entries: dict[int, Entry] | None = None) -> None:
        """Take a round's allocation into this robot's view; its own tasks join its queue in the
        order the allocation made them (AATA's greedy builds routes in that order).

        A task this robot already holds but that the round gave to another robot (views had
        differed, and the other bid won) is dropped if the robot has not set out for it yet;
        otherwise it is kept, and the task is done twice (a conflict the summary counts)."""
        for task, winner in allocation.items():
            old = self.allocated.get(task)
            if old == winner:
                continue
            if old is not None and old == self.node and winner != self.node:
                dropped = self.exec.drop(task, now_us)
                self.repairs.append({"task": task, "to": winner, "at_us": now_us,
                                     "what": "dropped" if dropped else "kept (already under way)"})
            self.allocated[task] = winner
            if entries and task in entries:
                self.won_with[task] = entries[task]
            if winner == self.node and not self.exec.holds(task):
                self.exec.assign(self.by_id[task], now_us)

    def summary(self) -> dict:
        return {"queue": [[t, s, f] for t, s, f in self.exec.done],
                "view": {str(k): v for k, v in self.allocated.items()}, "repairs": self.repairs}


class DbtaApp(_Allocating):
    """DBTA_i (and IBTA: one independent bid, each task to its max bidder)."""

    app_id = 2

    def __init__(self, node: int, scenario: Scenario, tasks: list[Task], pos, slot_us: int, initiator: bool,
                 bid_override: dict[int, dict[int, int]] | None = None):
        super().__init__(node, scenario, tasks, pos, slot_us)
        self.layout = alloc.LAYOUTS[self.cfg.layout]
        self.flags_len = self.layout.flags_bytes
        self.i = self.cfg.i
        # a packet holds at least i entries: more frames per slot when one frame holds fewer
        self.frames_per_slot = -(-self.i // self.layout.entries_per_frame)
        self.capacity = self.layout.entries_per_frame * self.frames_per_slot
        self.dynamic = self.cfg.kind != "ibta"
        self.rule = "all_wins" if self.cfg.kind == "ibta" else self.cfg.rule
        self.initiator = initiator
        self.bid_override = bid_override  # tests: a fixed bid matrix robot -> task -> bid
        self._prefs: list[tuple[int, int]] = []
        self._placed = 0
        self._bid_done = False
        self.claims: list[Entry] = []  # my wins of a round I did not see complete
        self.quiet_rounds = 0  # complete rounds with an empty table since the last arrival
        self.idle_rounds = 0  # empty rounds, complete or not
        self.stopped = False

    def _my_prefs(self, now_us: int) -> list[tuple[int, int]]:
        if self.bid_override is not None:
            row = self.bid_override.get(self.node, {})
            avail = {t.id for t in self.available(now_us)}
            return sorted(((b, t) for t, b in row.items() if t in avail and b > 0), key=lambda x: (-x[0], x[1]))
        return self.prefs(now_us)

    # Every robot takes part in every round (it relays even with nothing to bid) until, after the
    # last task arrived, it has seen QUIET_ROUNDS complete rounds in a row with an empty table:
    # then nobody had anything left to bid on, and everybody knows it. A robot that cannot
    # complete rounds any more (its neighbours stopped, or the channel is that bad) gives up
    # after IDLE_ROUNDS empty rounds in a row with nothing of its own to claim.
    QUIET_ROUNDS = 2
    IDLE_ROUNDS = 5

    def wants_round(self, r: int, now_us: int) -> bool:
        return not self.stopped

    def finished(self, now_us: int) -> bool:
        return self.stopped

    def _bid(self, table: Table, budget: int) -> tuple[Table, int]:
        """Re-claim my wins of an incomplete round (they may be nobody's in my view), then bid."""
        claims = [c for c in self.claims if c.task not in self.allocated]
        self.claims = []
        if claims:
            table = alloc.merge(table, tuple(claims), self.capacity)
        table, placed = alloc.place_bids(table, self.node, self._prefs, budget, self.capacity, self.dynamic)
        return table, placed

    def initial(self, r: int, now_us: int) -> Table:
        self._prefs = self._my_prefs(now_us)
        self._placed, self._bid_done = 0, False
        if self.initiator:
            self._bid_done = True
            table, self._placed = self._bid((), min(self.cfg.initiator_bids, self.i))
            return table
        return ()

    def _defend(self, table: Table) -> Table:
        """An entry for a task already allocated in my view competes with the entry it was
        allocated on: the better bid keeps it (the join keeps the better entry)."""
        defence = [self.won_with[e.task] for e in table
                   if e.task in self.won_with and e != self.won_with[e.task]]
        return alloc.merge(table, tuple(defence), self.capacity) if defence else table

    def merge(self, local: Table, received: Table) -> Table:
        table = self._defend(alloc.merge(local, received, self.capacity))
        if not self._bid_done:
            self._bid_done = True
            table, self._placed = self._bid(table, self.i)
        return table

    def finish(self, r: int, table: Table, complete: bool, now_us: int) -> dict:
        allocation = alloc.allocate(table, self.rule, self.i)
        empty = not table and now_us >= self.last_arrival_us
        if complete:
            self.apply(allocation, now_us, {e.task: e for e in table})
            self.quiet_rounds = self.quiet_rounds + 1 if empty else 0
        else:
            # an incomplete view may differ from everyone else's: take nothing from it, and
            # claim again next round what it says I won
            self.claims = [e for e in table if allocation.get(e.task) == self.node]
            self.quiet_rounds = 0
        self.idle_rounds = self.idle_rounds + 1 if empty and not self.claims else 0
        self.stopped = self.quiet_rounds >= self.QUIET_ROUNDS or self.idle_rounds >= self.IDLE_ROUNDS
        return {"value": [list(e) for e in table], "allocation": {str(t): w for t, w in sorted(allocation.items())},
                "applied": complete, "placed": self._placed}

    def join(self, a: Table, b: Table) -> Table:
        return alloc.merge(a, b, self.capacity)

    def encode(self, table: Table) -> bytes:
        return self.layout.encode(table)

    def encode_chunk(self, table: Table, chunk: int, frames: int) -> bytes:
        e = self.layout.entries_per_frame
        return self.layout.encode(table[chunk * e:(chunk + 1) * e])

    def decode(self, data: bytes) -> Table:
        table = self.layout.decode(data)
        if len(table) > self.layout.entries_per_frame:
            raise ValueError("more entries than a frame of the layout holds")
        return table


class AataApp(_Allocating):
    """AATA: all-to-all bid matrix, one page of tasks per Chaos round, then centralized greedy."""

    app_id = 3

    def __init__(self, node: int, scenario: Scenario, tasks: list[Task], pos, slot_us: int, initiator: bool):
        super().__init__(node, scenario, tasks, pos, slot_us)
        n = scenario.n
        self.n = n
        self.flags_len = (n + 7) // 8
        payload = 127 - 8 - self.flags_len - 1
        self.per_page = max(1, payload // (2 * n))
        self.epoch: list[int] = []  # task ids of the running epoch
        self.page = 0
        self.matrix: dict[int, dict[int, int]] = {}
        self._my_bids: dict[int, int] = {}

    def pending(self) -> bool:
        return bool(self.epoch)

    def _page_tasks(self) -> list[int]:
        return self.epoch[self.page * self.per_page:(self.page + 1) * self.per_page]

    def wants_round(self, r: int, now_us: int) -> bool:
        if not self.epoch:
            ts = self.available(now_us)
            if not ts:
                return False
            self.epoch, self.page, self.matrix = [t.id for t in ts], 0, {}
            self._my_bids = {t: b for b, t in self.prefs(now_us, ts)}
        return True

    def initial(self, r: int, now_us: int) -> tuple:
        row = [0] * (self.n * self.per_page)
        for k, t in enumerate(self._page_tasks()):
            row[self.node * self.per_page + k] = self._my_bids.get(t, 0)
        return tuple(row)

    def merge(self, local: tuple, received: tuple) -> tuple:
        return tuple(a if a >= b else b for a, b in zip(local, received))

    def finish(self, r: int, value: tuple, complete: bool, now_us: int) -> dict:
        page = self._page_tasks()
        for robot in range(self.n):
            for k, t in enumerate(page):
                b = value[robot * self.per_page + k]
                if b > 0:
                    self.matrix.setdefault(robot, {})[t] = b
        self.page += 1
        out: dict[str, Any] = {"value": None, "page": self.page - 1, "pages": -(-len(self.epoch) // self.per_page)}
        if self.page * self.per_page >= len(self.epoch):
            pos = {t.id: (t.x_m, t.y_m) for t in self.tasks}
            allocation = alloc.centralized(self.matrix, pos, self.cfg.speed_mps)
            self.apply(allocation, now_us)
            out["allocation"] = {str(t): w for t, w in sorted(allocation.items())}
            self.epoch = []
        return out

    def encode(self, value: tuple) -> bytes:
        return bytes([self.page & 0xFF]) + struct.pack(f">{len(value)}H", *value)

    def decode(self, data: bytes) -> tuple:
        k = self.n * self.per_page
        if len(data) != 1 + 2 * k or data[0] != self.page & 0xFF:
            raise ValueError("not this page")
        return struct.unpack(f">{k}H", data[1:])


def make(scenario: Scenario, node: int, pos, initiator: bool, bid_override=None):
    tasks = scenario.task_list()
    if scenario.allocation.kind == "aata":
        return AataApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator)
    return DbtaApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator, bid_override)
