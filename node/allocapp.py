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
collected, among the members of its view. With membership on, that matrix holds only the pages
every member completed: ``confirm_rounds`` (2) rounds after the epoch's last page AND every
robot's bitmap of the pages it completed, so that robots that completed different pages still
allocate the same (other pages are left to the next epoch). Without membership, or where those
rounds fail, a robot whose view of the matrix or table is incomplete (lost frames) allocates on
what it has: the resulting conflicts are measured by the summary, not hidden.

The executor moves the robot through its queue in virtual time: a task starts when the robot is
free (or when it was allocated, if later) and takes the travel time from the previous position.

Membership (:mod:`node.protocols.membership`) tells the application which robots a round
waits for. What the robots do with it:

- **Plans of the others.** Every robot applies the same allocations (those of complete rounds),
  so it can replay every robot's executor: tasks in the order won, each assigned at the latest
  moment the winner could have learnt of it (the round's hard end, ``max_slots`` slots after
  its start), so the replayed finish times are upper bounds of the real ones.
- **A robot that left.** Once robot j has been out of the view of ``repool_rounds`` (3)
  complete rounds of this robot and unheard for as many rounds (2 re-pooled live robots' tasks
  when 80 % of the frames were lost), its tasks whose replayed finish is later than the start of
  the last round j was heard in go back to the pool (j was alive at least until then; work it
  did after that may be done twice, and is counted).
- **A view that grows** (a partition heals, a robot rejoins): this robot re-announces the tasks
  it won while the newcomers were out of its view and has not finished, a few a round, with the
  entries it won them on; whoever knows another owner with a better entry defends the task with
  that entry, the better bid keeps the task and the loser drops it if it has not set out
  (repairs). A defence goes into the defender's own contribution: at once if it hears the claim
  before its first frame of the round, else in its next round (its flag is out, and robots may
  complete the round without ever seeing an entry added later).
- **Watch rounds.** After the last task is allocated the robots still take part in one round in
  ``membership.watch_every_rounds`` (10: every 20 s) to the end of the run, so that a robot
  dying late is still noticed and its tasks reallocated. Their radio-on time is reported apart
  (``watch_radio_on_s``); ``watch_every_rounds = 0`` turns them off (radio off for good once
  allocation is over, as in the paper). A robot that was last heard in a round with nothing to
  bid may have simply stopped: only its absence from watch rounds counts then.
"""

from __future__ import annotations

import struct
from typing import Any

from . import alloc, refine, rng
from .alloc import Entry, Table
from .chaos import HEADER_BYTES, NotOurs
from .radio import MAX_FRAME_BYTES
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

    @classmethod
    def route(cls, pos: tuple[float, float], speed_mps: float, plan: list[tuple[Task, int]]) -> "Executor":
        """An executor that was given ``plan`` ((task, assigned at) in order) from ``pos``."""
        ex = cls(pos, speed_mps)
        ex._plan = list(plan)
        ex._replan()
        return ex

    def travel_us(self, a: tuple[float, float], b: tuple[float, float]) -> int:
        return refine.travel_us(a, b, self.speed)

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

    def reroute(self, keep: set[int], tail: list[Task], now_us: int) -> None:
        """A new route from now: the tasks in ``keep`` and those already set out for stay where
        they are, ``tail`` follows them (assigned now), every other task is given up."""
        self._plan = [(t, at) for (t, at), (_id, s, _f) in zip(self._plan, self.done) if t.id in keep or s < now_us]
        held = {t.id for t, _ in self._plan}
        self._plan += [(t, now_us) for t in tail if t.id not in held]
        self._replan()

    def holds(self, task_id: int) -> bool:
        return any(t.id == task_id for t, _ in self._plan)

    def position_at(self, us: int) -> tuple[float, float]:
        """Where the robot is at ``us`` on its route (straight lines at ``speed``)."""
        x, y = self.start
        for (task, _at), (_id, s, f) in zip(self._plan, self.done):
            if us <= s:
                break
            if us < f:
                k = (us - s) / (f - s)
                return (x + (task.x_m - x) * k, y + (task.y_m - y) * k)
            x, y = task.x_m, task.y_m
        return (x, y)


# a task a round gave to another robot, kept because this robot defends it with a better entry
# in its next contribution (dropped then, if that round does not give it back)
KEPT_DEFENDED = "kept (defended next round)"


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
        self.starts = scenario.positions()
        self.full = (1 << scenario.n) - 1
        self.view = self.full  # the members of the round being run
        self.last_heard: dict[int, int] = {}  # robot -> last round its flag reached me
        self.unheard: dict[int, int] = {}  # robot -> rounds I took part in, in a row, without its flag
        self.unheard_watch: dict[int, int] = {}  # the same, counting watch rounds only
        self.quiet_when_heard: dict[int, bool] = {}  # robot -> it was last heard in a round with nothing to bid
        self._heard_now = 0
        self.out_complete: dict[int, int] = {}  # robot -> complete rounds of mine whose view lacked it
        self.plans: dict[int, list[tuple[int, int]]] = {}  # robot -> (task, assigned at the latest), in order
        self.won_view: dict[int, int] = {}  # my task -> the view of the round I won it in
        self.announce: list[int] = []  # my tasks to re-announce to a grown view
        self.repooled: list[dict] = []  # tasks I put back in the pool, and why
        self.gone: set[int] = set()  # robots whose tasks I re-pooled (until they are back in my view)
        self.watch_rounds = 0  # watch rounds I took part in
        self.rewatch = 0  # rounds left that I take part in after a watch round that failed
        self._first_round: int | None = None  # the first round of this life (> 0: a restart's)
        self._fps = 1  # frames per slot (DBTA_i with more entries than a frame holds: more)

    def _latest_assign_us(self, r: int) -> int:
        c = self.scenario.chaos
        return (c.round_start_tick(r) + c.max_slots * self._fps) * c.slot_us

    def replay_plan(self, j: int) -> list[tuple[int, int]]:
        """(task, finish upper bound in us) of robot j's plan as this robot knows it: j's
        executor, run on the tasks in the order j won them."""
        return [(t, f) for t, _s, f in self.replay_route(j)]

    def replay_route(self, j: int) -> list[tuple[int, int, int]]:
        """(task, start and finish upper bounds in us) of robot j's plan (:meth:`replay_plan`)."""
        plan = [(self.by_id[t], at) for t, at in self.plans.get(j, [])]
        return Executor.route(self.starts[j], self.cfg.speed_mps, plan).done

    # --- membership hooks (called by Chaos) ----------------------------------------------------
    def on_view(self, r: int, members: int, now_us: int) -> None:
        grown = members & ~self.view
        for j in range(self.scenario.n):
            if members >> j & 1:
                if j in self.gone:
                    self.plans.pop(j, None)  # back after its tasks were re-pooled: it starts afresh
                    self.gone.discard(j)
            else:
                # re-pool on agreed evidence only: repool_rounds rounds of mine completed with a view
                # without j (their members all used that view: nobody heard j in them either),
                # and j has not been heard for as many rounds (j may simply have stopped, allocation
                # being over, if the last round it was heard in had nothing to bid: then only its
                # absence from watch rounds counts)
                need = self.cfg.repool_rounds
                missed = self.unheard_watch.get(j, 0) if self.quiet_when_heard.get(j) else self.unheard.get(j, 0)
                if j not in self.gone and self.out_complete.get(j, 0) >= need and missed >= need:
                    self._repool(j, r)
                    self.gone.add(j)
        if grown:
            fin = dict(self.exec_finishes())
            self.announce = sorted({*self.announce, *(t for t, v in self.won_view.items()
                                                       if v & grown != grown and fin.get(t, 0) > now_us
                                                       and self.allocated.get(t) == self.node)})
        self.view = members

    def _begin_life(self, r: int) -> bool:
        """Note round r as this life's first if none is yet; True only then, and only for a
        later life (a restart: a fresh application that knows nobody's plans or tasks)."""
        if self._first_round is not None:
            return False
        self._first_round = r
        return r > 0

    # after a watch round that failed, the rounds a robot also takes part in (see watching)
    REWATCH_ROUNDS = 1

    def partial_round(self, r: int) -> bool:
        """A round after a failed watch round (see watching): robots that completed the watch
        round sleep through it, so who is missing from it, or silence, is no evidence of a
        death or a cut (Chaos tells the membership; the re-pooling counts do not count it)."""
        return getattr(self, "_watch", False) and not self.watch_round(r)

    def on_round_end(self, r: int, flags: int, members: int, complete: bool, tainted: bool = False) -> None:
        partial = self.partial_round(r)
        watch = getattr(self, "_watch", False) and not partial
        if complete and not tainted:
            self.rewatch = 0
        elif self.watch_round(r):  # (also for a robot still allocating: it may stop now)
            # only when views differ (another view's frames, robots out of mine): a watch round
            # of one view that the radio failed (a long chain, too few slots) is left to the
            # next watch round, since its robots that completed it sleep through the next one
            self.rewatch = self.REWATCH_ROUNDS if tainted or flags & ~members else 0
        elif partial:  # (failed too: the next watch round tries again)
            self.rewatch = max(0, self.rewatch - 1)
        self._heard_now = flags
        for j in range(self.scenario.n):
            if flags >> j & 1:
                self.last_heard[j] = r
                self.unheard.pop(j, None)
                self.unheard_watch.pop(j, None)
                self.out_complete.pop(j, None)
                continue
            if not partial:  # (asleep, not unheard; out_complete still counts a complete one)
                self.unheard[j] = self.unheard.get(j, 0) + 1
            if watch:
                self.unheard_watch[j] = self.unheard_watch.get(j, 0) + 1
            if members >> j & 1:
                self.out_complete.pop(j, None)
            elif complete:
                self.out_complete[j] = self.out_complete.get(j, 0) + 1

    def _note_quiet(self, quiet: bool) -> None:
        """After a round: whether the robots heard in it had anything left to bid on."""
        for j in range(self.scenario.n):
            if self._heard_now >> j & 1:
                self.quiet_when_heard[j] = quiet

    def exec_finishes(self) -> list[tuple[int, int]]:
        return [(t, f) for t, _s, f in self.exec.done]

    def _not_surely_done(self, j: int, heard: int | None) -> tuple[int, list[tuple[int, int]]]:
        """(alive until, [(task, finish bound)]): robot j's tasks in my view that it may not have
        finished, if it was last known alive at the start of round ``heard`` (None: not known)."""
        alive_until = self.scenario.chaos.round_start_tick(heard) * self.slot_us if heard is not None else 0
        return alive_until, [(t, f) for t, f in self.replay_plan(j) if f > alive_until and self.allocated.get(t) == j]

    def _repool(self, j: int, r: int) -> None:
        """Robot j left: its tasks not surely finished go back to the pool."""
        alive_until, tasks = self._not_surely_done(j, self.last_heard.get(j))
        for task, finish in tasks:
            del self.allocated[task]
            self.won_with.pop(task, None)
            self.repooled.append({"task": task, "from": j, "round": r, "alive_until_us": alive_until,
                                  "finish_bound_us": finish})
        self.plans.pop(j, None)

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

    def apply(self, allocation: dict[int, int], now_us: int, entries: dict[int, Entry] | None = None,
              round_no: int | None = None) -> None:
        """Take a round's allocation into this robot's view; its own tasks join its queue in the
        order the allocation made them (AATA's greedy builds routes in that order).

        A task this robot already holds but that the round gave to another robot (views had
        differed, and the other bid won) is dropped if the robot has not set out for it yet;
        otherwise it is kept, and the task is done twice (a conflict the summary counts)."""
        for task, winner in allocation.items():
            old = self.allocated.get(task)
            if task in self.announce:  # the round settled it: mine again, or lost to a better claim
                self.announce.remove(task)
            if old == winner:
                if winner == self.node:
                    self.won_view[task] = self.view
                continue
            if old is not None and old == self.node and winner != self.node:
                if self._defending_next(task):  # (likely won back next round: dropped then if not)
                    self.repairs.append({"task": task, "to": winner, "at_us": now_us, "what": KEPT_DEFENDED})
                else:
                    self._drop(task, winner, now_us)
            if old is not None and old in self.plans:
                self.plans[old] = [p for p in self.plans[old] if p[0] != task]
            self.allocated[task] = winner
            if entries and task in entries:
                self.won_with[task] = entries[task]
            at = self._latest_assign_us(round_no) if round_no is not None else now_us
            self.plans.setdefault(winner, []).append((task, at))
            if winner == self.node:
                self.won_view[task] = self.view
            if winner == self.node and not self.exec.holds(task):
                self.exec.assign(self.by_id[task], self._set_out_at(task, now_us, round_no))

    def _set_out_at(self, task: int, now_us: int, round_no: int | None) -> int:
        """When this robot may set out for a task it won now (DbtaApp: later for a later life)."""
        return now_us

    def _drop(self, task: int, to: int, now_us: int) -> None:
        dropped = self.exec.drop(task, now_us)
        self.repairs.append({"task": task, "to": to, "at_us": now_us,
                             "what": "dropped" if dropped else "kept (already under way)"})

    def _defending_next(self, task: int) -> bool:
        """This robot will defend its hold of ``task`` in its next contribution (DBTA/IBTA)."""
        return False

    def summary(self) -> dict:
        return {"queue": [[t, s, f] for t, s, f in self.exec.done],
                "view": {str(k): v for k, v in self.allocated.items()}, "repairs": self.repairs,
                "repooled": self.repooled, "watch_rounds": self.watch_rounds}

    def watch_enabled(self) -> bool:
        return bool(self.scenario.membership.watch_every_rounds) and self.scenario.membership.enabled

    def watch_round(self, r: int) -> bool:
        return self.watch_enabled() and r % self.scenario.membership.watch_every_rounds == 0

    def watching(self, r: int, now_us: int) -> bool:
        """Allocation is over for now: take part in every ``watch_every_rounds``-th round (to the
        end of the run: a moment every robot agrees on), to notice robots that die late.

        A watch round that failed and heard another view (its frames, or robots out of this
        robot's view) says the views differ (a robot woke into a view the others left while it
        slept, or one came back). Everyone who took part in it then holds the union of who was
        heard, so the robot also takes part in the next round (``REWATCH_ROUNDS``), in which
        those views are the same and the round can complete. Waiting for the next watch round
        instead left the views apart for two of them (20 s each), and robots that had taken up
        allocating again dropped the sleepers anew. Robots that completed the watch round sleep
        through that round: it only lets robots in (:meth:`partial_round`). (Taking part in one
        more round after each partial round that heard robots out of the view was not needed
        in the probes' three cases; in a split grid whose AATA half never agrees again, it kept
        robots on round after round.)"""
        if not self.watch_round(r) and not self.rewatch:
            return False
        self.watch_rounds += 1
        return True


def wakes_in(scenario: Scenario, first: int) -> int:
    """The round a DBTA-family life whose first round is ``first`` takes part from: a later life
    (restarted with no memory) sleeps to the next watch round, if there are watch rounds. Alone
    in its view until then when the others slept (between watch rounds), it allocated to itself
    every task it saw, and set out for those others were doing. (The report names the sleep.)"""
    m = scenario.membership
    every = m.watch_every_rounds
    if first == 0 or not (every and m.enabled):
        return first
    return -(-first // every) * every


class DbtaApp(_Allocating):
    """DBTA_i (and IBTA: one independent bid, each task to its max bidder)."""

    app_id = 2

    def __init__(self, node: int, scenario: Scenario, tasks: list[Task], pos, slot_us: int, initiator: bool,
                 bid_override: dict[int, dict[int, int]] | None = None):
        super().__init__(node, scenario, tasks, pos, slot_us)
        self.layout = alloc.LAYOUTS[self.cfg.layout]
        self.flags_len = self.layout.flags_bytes
        self.i = self.cfg.i
        self.max_priority = self.i  # Algorithm 2 looks at priorities 1..i
        # a packet holds at least i entries: more frames per slot when one frame holds fewer
        self.frames_per_slot = self.cfg.packet_frames
        self._fps = self.frames_per_slot
        self.capacity = self.layout.entries_per_frame * self.frames_per_slot
        self.dynamic = self.cfg.kind != "ibta"
        self.rule = "all_wins" if self.cfg.kind == "ibta" else self.cfg.rule
        self.initiator = initiator  # opens the next round (Chaos says so each round: initiates)
        self.lead = initiator  # the scenario's initiator (Algorithm 1's: initiator_bids bids)
        self.bid_override = bid_override  # tests: a fixed bid matrix robot -> task -> bid
        self._prefs: list[tuple[int, int]] = []
        self._placed = 0
        self._bid_done = False
        self.claims: list[Entry] = []  # my wins of a round I did not see complete
        self.defences: dict[int, Entry] = {}  # task -> the better entry to defend it with next round
        self._defending: list[Entry] = []  # the defences in this round's contribution
        self.quiet_rounds = 0  # complete rounds with an empty table since the last arrival
        self.idle_rounds = 0  # empty rounds, complete or not
        self.stopped = False  # allocation over (tasks may come back to the pool: see on_view)
        self._watch = False  # the running round is a watch round
        # held tasks compete with the completion their holder has left from the running round's
        # start (see _current); netflood's asynchronous robots keep the bids as they were made
        self.refresh_holds = scenario.protocol == "chaos"
        self._round_us: int | None = None  # the running round's start
        self._woke = False  # this life took part in a round (a later life waits for a watch round)
        self._woke_us: int | None = None  # when a later life first took part in a round
        self._lonely = 0  # watch rounds in a row in which this robot heard nobody
        self._bounds: dict[int, dict[int, tuple[int, int]]] = {}  # robot -> task -> (start, finish), this round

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
        self._watch = False
        if not self._woke:
            if r < wakes_in(self.scenario, r):
                return False
            self._woke = True
            self._woke_us = now_us if r > 0 else None
        if not self.stopped:
            return True
        self._watch = self.watching(r, now_us)
        return self._watch

    def finished(self, now_us: int) -> bool:
        return self.stopped and not self.watch_enabled()  # watching: never off for good

    def on_round_end(self, r: int, flags: int, members: int, complete: bool, tainted: bool = False) -> None:
        super().on_round_end(r, flags, members, complete, tainted)
        if self.watch_round(r):
            self._lonely = self._lonely + 1 if flags == 1 << self.node else 0

    def _set_out_at(self, task: int, now_us: int, round_no: int | None) -> int:
        """A later life sets out for a task that arrived before it woke only after the next round:
        someone may hold the task, and its defence comes a round after the bid that beat it (a
        holder defends in its own contribution, and its first frame had gone out). Setting out at
        once, the new life kept the task it then lost, and both did it."""
        if self._woke_us is None or round_no is None or self.by_id[task].arrival_us >= self._woke_us:
            return now_us
        return max(now_us, self._latest_assign_us(round_no + 1))

    def _bid(self, table: Table, budget: int) -> tuple[Table, int]:
        """Re-claim my wins of an incomplete round (they may be nobody's in my view), then bid."""
        claims = [c for c in self.claims if c.task not in self.allocated]
        self.claims = []
        claims += [self._current(t) for t in self.announce[:self.i] if t in self.won_with]
        self._defending = [self.defences[t] for t in sorted(self.defences)[:self.i]]
        claims += self._defending
        if claims:
            table = alloc.merge(table, tuple(claims), self.capacity)
        table, placed = alloc.place_bids(table, self.node, self._prefs, budget, self.capacity, self.dynamic)
        return table, placed

    def initiates(self, r: int, initiator: bool) -> None:
        self.initiator = initiator

    def _begin_round(self, now_us: int) -> None:
        """What every round's start sets: its time (for holds), its bids."""
        self._round_us, self._bounds = now_us, {}
        self._prefs = self._my_prefs(now_us)
        if self._woke_us is not None and self.view == 1 << self.node and self._lonely < self.cfg.repool_rounds \
                and self.watch_enabled():
            # a later life alone in its view bids for (or claims) the tasks that arrived before it
            # woke only once it has heard nobody in repool_rounds watch rounds (when the others,
            # if alive, are on): it had done them alone while the others did, and a view of one
            # at a watch round only says that it heard nobody in the rounds before. (Without
            # watch rounds the others, once stopped, never come back: it bids at once)
            self._prefs = [(b, t) for b, t in self._prefs if self.by_id[t].arrival_us >= self._woke_us]
            self.claims = [c for c in self.claims if self.by_id[c.task].arrival_us >= self._woke_us]

    def initial(self, r: int, now_us: int) -> Table:
        self._begin_round(now_us)
        self._placed, self._bid_done, self._defending = 0, False, []
        # the round's initiator bids at the start: its flag goes out with its first frame, and
        # its bids must be in it (a robot that bid later, at its first reception, let the others
        # complete the round without its bids: the views' initiators, robots that start rounds
        # after a silence). So does a robot whose view is itself alone (it hears no packet to
        # bid on: a robot that drove out of everyone's range)
        if self.initiator or self.view == 1 << self.node:
            self._bid_done = True
            table, self._placed = self._bid((), min(self.cfg.initiator_bids, self.i) if self.lead else self.i)
            return table
        return ()

    def _defend(self, table: Table) -> Table:
        """An entry for a task already allocated in my view competes with the entry it was
        allocated on: the better bid keeps it (the join keeps the better entry). For netflood,
        which has no rounds to complete; Chaos robots defend a round later (:meth:`merge`)."""
        defence = self._beaten(table)
        return alloc.merge(table, tuple(defence), self.capacity) if defence else table

    def _beaten(self, table: Table) -> list[Entry]:
        """The entries known in my view (those tasks were allocated on, see :meth:`_current`) that
        beat the table's."""
        return [w for e in table if e.task in self.won_with
                and not (self.refresh_holds and e.winner == self.won_with[e.task].winner)  # (its own entry)
                and alloc.ranks_above(w := self._current(e.task), e)]

    def _current(self, task: int) -> Entry:
        """The entry ``task`` was allocated on in my view, with the bid its holder would make now:
        the completion it has left from the running round's start, if that is better.

        It is a hold (priority 0, see :mod:`node.alloc`). A bid counts the time to completion
        from when it was made. A held task's entry, made rounds before, lost to fresh bids of
        robots that would finish it later, while its holder was on its way and kept it: the task
        was done twice. A robot restarted with no memory bids for every task it sees, so this
        was common (``python -m analysis.agreement_study --restarts``; docs/membership.md,
        "Restarted robots"). The holder's finish is exact at the holder, and an upper bound (its
        plan replayed) at the others, so nobody claims more than the holder can do. A task the
        holder has set out for (or done) gets the best bid from the holder: it keeps the task
        anyway (:meth:`apply`), so giving it to another robot only has it done twice. (Only the holder knows when it set out: the others' replay does not
        know that a restarted robot sets out a round late, and taking their bound for it, they
        gave a task back to the new life that its holder was doing.)"""
        w = self.won_with[task]
        if not self.refresh_holds or self._round_us is None:
            return w
        bounds = self._bounds.get(w.winner)
        if bounds is None:
            route = self.exec.done if w.winner == self.node else self.replay_route(w.winner)
            bounds = self._bounds[w.winner] = {t: (s0, f) for t, s0, f in route}
        start, finish = bounds.get(task, (None, None))
        if start is None:
            bid = 0
        elif start <= self._round_us and w.winner == self.node:
            bid = alloc.MAX_BID  # under way (or done): the holder keeps it whatever anyone bids
        else:
            bid = alloc.utility((finish - self._round_us) / 1e6)
        return w._replace(priority=0, bid=max(bid, w.bid))

    def _note_defences(self, table: Table) -> None:
        """Entries that a better entry I know of (the one a task was allocated on in my view)
        would beat: defend them in my contribution (:meth:`_bid`). That is this round's if I
        have not bid yet (nothing of mine has gone out), else my next round's.

        Never into the running round once I have transmitted: my flag is out, and robots can
        complete the round without ever seeing an entry I add later. Adding it anyway let two
        sets of robots complete one round with different tables (a re-announced task that
        another robot held: each set allocated it to a different robot, and both did it)."""
        for w in self._beaten(table):
            d = self.defences.get(w.task)
            self.defences[w.task] = w if d is None or alloc.ranks_above(w, d) else d

    def merge(self, local: Table, received: Table) -> Table:
        table = alloc.merge(local, received, self.capacity)
        self._note_defences(table)
        if not self._bid_done:
            self._bid_done = True
            table, self._placed = self._bid(table, self.i)
        return table

    def finish(self, r: int, table: Table, complete: bool, now_us: int) -> dict:
        self._note_quiet(not table)
        allocation = alloc.allocate(table, self.rule, self.max_priority)
        empty = not table and now_us >= self.last_arrival_us
        if complete:
            entries = {e.task: e for e in table}
            self._settle_defences(entries)
            self.apply(allocation, now_us, entries, r)
            for w in self._defending:  # my defences of my own tasks that did not win them back
                owner = self.allocated.get(w.task)
                if w.winner == self.node and owner not in (None, self.node) and self.exec.holds(w.task):
                    self._drop(w.task, owner, now_us)
            self.quiet_rounds = self.quiet_rounds + 1 if empty else 0
        else:
            # an incomplete view may differ from everyone else's: take nothing from it, and
            # claim again next round what it says I won
            self.claims = [e for e in table if allocation.get(e.task) == self.node]
            self.quiet_rounds = 0
        self._stop_or_go(table, complete, empty)
        return {"value": [list(e) for e in table], "allocation": {str(t): w for t, w in sorted(allocation.items())},
                "applied": complete, "placed": self._placed, "watch": self._watch}

    def _defending_next(self, task: int) -> bool:
        d = self.defences.get(task)
        return d is not None and d.winner == self.node

    def _repool(self, j: int, r: int) -> None:
        super()._repool(j, r)
        # a pending defence of robot j's hold would give a task back to a robot that left
        for t in [t for t, w in self.defences.items() if w.winner == j]:
            del self.defences[t]

    def _settle_defences(self, got: dict[int, Entry]) -> None:
        """A complete round (``got``: its table by task) holds the join of everyone's
        contribution: the defences that were in mine are in it (or beaten, or squeezed out by
        better bids), and so is every entry at least as good as a defence I noted."""
        for w in self._defending:
            self.defences.pop(w.task, None)
        for t, w in list(self.defences.items()):
            if t in got and not alloc.ranks_above(w, got[t]):
                del self.defences[t]

    def _stop_or_go(self, table: Table, complete: bool, empty: bool) -> None:
        """After a round: stop allocating (nothing left to bid on), or take it up again."""
        self.idle_rounds = self.idle_rounds + 1 if empty and not self.claims and not self.announce \
            and not self.defences else 0
        if self.stopped and table:
            # a watch round brought bids (tasks back in the pool, claims of a grown view): every
            # robot that completed it saw that, and all take up allocating again together. So
            # does a robot that did not complete it: the bids say others allocate (the rounds
            # after a restart or a heal), and a robot that slept through them would be dropped
            # from their view, then let in at the next watch round, and so on
            self.stopped, self.quiet_rounds, self.idle_rounds = False, 0, 0
        elif not self.stopped:
            # (not while completing rounds that will re-pool a lost robot's tasks, without watch
            # rounds: nobody would come back to them)
            wait = complete and self._repool_pending()
            self.stopped = not wait and (self.quiet_rounds >= self.QUIET_ROUNDS or self.idle_rounds >= self.IDLE_ROUNDS)

    def _repool_pending(self) -> bool:
        """Without watch rounds: a robot that was busy when last heard has left my view, and my
        complete rounds have not yet re-pooled its tasks (see on_view). Stopping then, the fleet
        never ran the rounds that would: a tester's 4-robot fleet, robot 0 killed while tasks
        still arrived, lost its 4 tasks (the survivors completed 2 rounds without it, then had
        nothing left to bid on and stopped for good). A robot that had nothing to bid when last
        heard may simply have stopped: only watch rounds can tell. Not with moving radios,
        whose robots leave the view by driving away, alive: the fleet went on until it had
        re-pooled their tasks, and the mobility sweep's runs at 25 m came out worse (DBTA on
        static tasks: makespan +4 to +16 % on 3 of 5 seeds, radio-on +4 to +11 %)."""
        if self.watch_enabled() or not self.scenario.membership.enabled or self.scenario.radio.mobility == "follow":
            return False
        return any(self.out_complete.get(j, 0) and j not in self.gone and not self.quiet_when_heard.get(j)
                   for j in range(self.scenario.n) if j != self.node)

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
        return self.check_entries(table)

    def check_entries(self, table: Table) -> Table:
        """The table, if every entry is for a task and a robot of this run (ValueError if not).
        The layout's fields hold more robots and tasks than a run has: such an entry, from a
        forged or broken frame, was allocated, and an unknown task crashed the executor."""
        if any(e.task not in self.by_id or e.winner >= self.scenario.n for e in table):
            raise ValueError("an entry for a task or a robot this run does not have")
        return table


class PdbtaApp(DbtaApp):
    """DBTA in passes (``pdbta``): this project's extension, not the paper's.

    DBTA's robots bid once, early in a round, having seen a few entries of the table: one
    uncontested poor bid can set the makespan. Here an allocation takes ``allocation.passes``
    (K) Chaos rounds. The first is a DBTA round (i = 5 bids by default) but allocates nothing;
    each later one starts from the table the robot ended the previous one with, and each robot,
    at its first reception as in DBTA, bids once more with the budget its lost entries freed
    (i minus its entries still in the table; priorities after its own), now seeing everyone's
    bids. Only the K-th round allocates (Algorithm 2 over all priorities).

    Consistent by construction as DBTA is: in every round each robot contributes once (its
    starting table and its bids, fixed when it first transmits), the table's merge is a join
    (the best entry per task, the best ``capacity`` entries), so every robot that completes the
    K-th round holds the join of all contributions: the same table, the same allocation. A robot
    that does not complete it takes nothing and claims its wins again (DBTA's repair rules, the
    same membership, re-pooling and watch rounds apply)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.passes = self.cfg.passes
        self.max_priority = alloc.MAX_PRIORITY
        self.carry: Table | None = None  # the table the last (not allocating) pass ended with
        self._pass = 0

    def initial(self, r: int, now_us: int) -> Table:
        self._pass = r % self.passes
        if self._pass == 0 or self.carry is None:  # (a robot with nothing carried bids as in DBTA)
            self._pass, self.carry = 0, None
            return super().initial(r, now_us)
        table, self.carry = self.carry, None
        self._begin_round(now_us)
        self._placed, self._bid_done = 0, False
        if self.initiator or self.view == 1 << self.node:
            self._bid_done = True
            table, self._placed = self._bid(table, self.i)
        return table

    def _bid(self, table: Table, budget: int) -> tuple[Table, int]:
        if self._pass == 0:
            return super()._bid(table, budget)
        mine = [e for e in table if e.winner == self.node]
        first = min(alloc.MAX_PRIORITY, max((e.priority for e in mine), default=0) + 1)
        return alloc.place_bids(table, self.node, self._prefs, min(budget, self.i - len(mine)), self.capacity,
                                True, first)

    def finish(self, r: int, table: Table, complete: bool, now_us: int) -> dict:
        if self._pass == self.passes - 1 or self.passes == 1:
            self.carry = None
            return {**super().finish(r, table, complete, now_us), "pass": self._pass}
        # a pass that allocates nothing: the next one starts from this table
        self.carry = table
        self._note_quiet(not table)
        empty = not table and now_us >= self.last_arrival_us
        self.quiet_rounds = self.quiet_rounds + 1 if empty and complete else 0
        self._stop_or_go(table, complete, empty)
        return {"value": [list(e) for e in table], "allocation": {}, "applied": False, "placed": self._placed,
                "watch": self._watch, "pass": self._pass}


class RdbtaApp(DbtaApp):
    """DBTA, then refined routes (``rdbta``): this project's extension, not the paper's.

    DBTA_i allocates (i = 2 bids by default), as in the paper, but a robot does not set out for
    what it won until the routes are refined. Refinement happens at the end of a complete round
    whose table came back empty after an allocation: nobody had anything left to bid on or to
    claim, so every member held every arrived task as allocated, and every robot that completed
    the round knows that. It is computed as of the round after the last allocation, with that
    round's members, so that robots that completed different empty rounds refine alike. Every
    robot runs the same deterministic search (:mod:`node.refine`) on an input built from common
    knowledge only: the members, their start positions, the owner of every task (the complete
    rounds' allocations), the previous refinement's plans and that round's hard end. Plans of the
    previous refinement keep the tasks a robot may have set out for by then (judged on the
    earliest it could have started each); everything else may move between robots and be
    reordered; the tasks allocated since come after, in task-id order. Every robot that holds the
    same owners and took part in the same refinements computes the same plans, so agreement is
    DBTA's own; the robot's route (its queue) becomes its plan. Its cost is computation, not
    radio: the packet and Chaos rounds are DBTA's; bids are made on the queue, as DBTA's are.
    Membership, re-pooling, repairs and watch rounds are DBTA's; re-pooled or re-allocated tasks
    are refined after their allocation. After a partition healed or a robot came back, nobody's
    plan is known to every member: each robot then reorders only its own tasks, alone.

    Not refined while tasks keep arriving every round (no round comes back empty): robots then
    wait. If the allocation ends (``max_rounds``) with wins not yet refined, each robot does its
    own wins alone, reordered as after a heal (they were left undone). A refinement every K
    rounds during arrivals was tried and dropped: a robot that completed such a round while
    others did not refined alone, on owners the others did not yet hold (measured: tasks done
    twice or never on 3 of 150 small fleets, against DBTA's 1), for 2.5-4 % of makespan on the
    paper's dynamic patterns."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.route = Executor(self.exec.start, self.cfg.speed_mps)  # what the robot does (self.exec: what it bids on)
        self.refined: dict[int, list[tuple[int, int]]] = {}  # robot -> its plan of the last refinement
        # the robots whose plans every member knows: those of my last refinement (at the start
        # nobody has set out, and everybody knows it), less those re-pooled and back since
        self.known = self.full
        self.refinements: list[dict] = []
        self._since = False  # something was allocated since the last refinement
        self._last_alloc = -1  # the last complete round that allocated
        self._view_at: dict[int, int] = {}  # round -> its members (the recent ones)

    def finish(self, r: int, table: Table, complete: bool, now_us: int) -> dict:
        out = super().finish(r, table, complete, now_us)
        if complete:
            self._refine_after(r, table, now_us, out)
        if self._since and r >= self.scenario.chaos.rounds - 1:
            # the allocation ends before a round came back empty (tasks arrived until the last
            # round, or no such round completed here): nobody refines any more. Waiting, as
            # before, left the robot's wins undone (80 tasks arriving through 20 rounds, 9
            # robots: none done); it does them alone, as after a heal
            mine = [t for t, _s, _f in self.exec.done if self.allocated.get(t) == self.node]  # DBTA's order
            self._reorder(mine + sorted(t for t, j in self.allocated.items() if j == self.node and t not in mine),
                          now_us, r)
            self._since = False
        return out

    def _refine_after(self, r: int, table: Table, now_us: int, out: dict) -> None:
        me = self.node
        for t, _s, _f in list(self.route.done):  # repairs: a task of mine another claim won
            if self.allocated.get(t) != me:
                self.route.drop(t, now_us)
        if out["allocation"]:
            self._since, self._last_alloc = True, r
        if self._since and not table:
            # as of the round after the last allocation: a robot that missed that round (and
            # so refines after a later empty one) refines the same plans as those that did not
            moved = self._refine(self._last_alloc + 1, now_us)
            self._since = False
            out["allocation"] = {str(t): w for t, w in sorted({**{int(t): w for t, w in out["allocation"].items()},
                                                                **moved}.items())}
            out["refined"] = self.refinements[-1]

    def on_view(self, r: int, members: int, now_us: int) -> None:
        if self._begin_life(r):
            self.known = 0
        self.known &= ~(members & self._gone_mask())  # back after its tasks were re-pooled
        super().on_view(r, members, now_us)
        self._view_at[r] = members
        self._view_at.pop(r - 64, None)

    def _gone_mask(self) -> int:
        return sum(1 << j for j in self.gone)

    def _repool(self, j: int, r: int) -> None:
        super()._repool(j, r)
        self.refined.pop(j, None)

    def _refine(self, r: int, now_us: int) -> dict[int, int]:
        """Refine every member's plan as of round ``r``'s hard end; the tasks that changed robot.
        (Plans say a refined task was assigned then; a robot applying later starts it later.)"""
        c = self.scenario.chaos
        end = self._latest_assign_us(r)
        early = c.max_slots * self._fps * c.slot_us  # a task's latest assignment minus its earliest
        view = self._view_at.get(r, self.view)  # the members of round r, if I took part in it
        # refined only if every member's plan is known to all: after a partition healed, or a
        # robot came back (its tasks were re-pooled, or it is a later life, which knows nobody's
        # plans), nobody's is any more, and every robot only reorders its own tasks, alone, to
        # the end of the run
        members = [j for j in range(self.scenario.n) if view >> j & 1 and j not in self.gone] \
            if view & self.known == view else []
        free, pos, frozen, movable = [], [], {}, {}
        owned: dict[int, list[int]] = {}
        for t, j in sorted(self.allocated.items()):
            owned.setdefault(j, []).append(t)
        for j in members:
            plan = [(self.by_id[t], at) for t, at in self.refined.get(j, []) if self.allocated.get(t) == j]
            late = Executor.route(self.starts[j], self.cfg.speed_mps, plan).done
            soon = Executor.route(self.starts[j], self.cfg.speed_mps, [(t, at - early) for t, at in plan]).done
            cut = max((k + 1 for k, (_t, s, _f) in enumerate(soon) if s <= end), default=0)
            frozen[j] = [(t.id, at) for t, at in plan[:cut]]
            held = {t.id for t, _ in plan}
            movable[j] = [t.id for t, _ in plan[cut:]] + [t for t in owned.get(j, []) if t not in held]
            free.append(max(end, late[cut - 1][2] if cut else 0))
            last = plan[cut - 1][0] if cut else None
            pos.append((last.x_m, last.y_m) if last else self.starts[j])
        tasks = {t: (self.by_id[t].x_m, self.by_id[t].y_m) for j in members for t in movable[j]}
        before = [refine.Instance.cost_of(free[k], pos[k], [tasks[t] for t in movable[j]], self.cfg.speed_mps)
                  for k, j in enumerate(members)]
        routes = refine.refined(tuple(free), tuple(pos), tuple(sorted(tasks.items())),
                                tuple(tuple(movable[j]) for j in members), self.cfg.speed_mps,
                                self.cfg.refine_iterations, rng.mix64(self.scenario.seed, "refine", r))
        if members:
            self.known = view
        moved: dict[int, int] = {}
        for k, j in enumerate(members):
            moved.update({t: j for t in routes[k] if self.allocated.get(t) != j})
            self.refined[j] = frozen[j] + [(t, end) for t in routes[k]]
            self.plans[j] = list(self.refined[j])
        for t, j in moved.items():
            self.allocated[t] = j
            if t in self.announce:
                self.announce.remove(t)
        for k, j in enumerate(members):
            fin = dict(self.replay_plan(j))
            for t in routes[k]:
                self.won_with[t] = Entry(t, j, 1, alloc.utility((fin[t] - now_us) / 1e6))
                if j == self.node:
                    self.won_view[t] = self.view
        if self.node in members:
            mine = routes[members.index(self.node)]
            keep = {t for t, _ in frozen[self.node]}
            for ex in (self.route, self.exec):
                ex.reroute(keep, [self.by_id[t] for t in mine], now_us)
        else:  # plans are not everyone's: I do what I hold, in the best order I find alone
            self._reorder(owned.get(self.node, []), now_us, r)
        after = [refine.Instance.cost_of(free[k], pos[k], [tasks[t] for t in routes[k]], self.cfg.speed_mps)
                 for k in range(len(members))]
        self.refinements.append({"round": r, "moved": len(moved), "tasks": len(tasks), "robots": len(members),
                                 "longest_before_s": max(before, default=0) / 1e6,
                                 "longest_after_s": max(after, default=0) / 1e6})
        return moved

    def _reorder(self, mine: list[int], now_us: int, r: int) -> None:
        """My route alone: what I set out for stays, my other tasks in the order the search finds."""
        started = [(t, s, f) for t, s, f in self.route.done if s < now_us]
        keep = {t for t, _s, _f in started}
        last = self.by_id[started[-1][0]] if started else None
        rest = [t for t in mine if t not in keep]
        tasks = tuple((t, (self.by_id[t].x_m, self.by_id[t].y_m)) for t in sorted(rest))
        free = max(now_us, started[-1][2] if started else 0)
        [order] = refine.refined((free,), ((last.x_m, last.y_m) if last else self.starts[self.node],), tasks,
                                 (tuple(rest),), self.cfg.speed_mps, self.cfg.refine_iterations,
                                 rng.mix64(self.scenario.seed, "refine", r, self.node))
        for ex in (self.route, self.exec):
            ex.reroute(keep, [self.by_id[t] for t in order], now_us)

    def summary(self) -> dict:
        return {**super().summary(), "queue": [[t, s, f] for t, s, f in self.route.done],
                "refinements": self.refinements}


class AataApp(_Allocating):
    """AATA: all-to-all bid matrix, one page of tasks per Chaos round, then centralized greedy."""

    app_id = 3

    def __init__(self, node: int, scenario: Scenario, tasks: list[Task], pos, slot_us: int, initiator: bool):
        super().__init__(node, scenario, tasks, pos, slot_us)
        n = scenario.n
        self.n = n
        self.flags_len = (n + 7) // 8
        payload = MAX_FRAME_BYTES - HEADER_BYTES - self.flags_len - 1  # (1: the page number)
        self.per_page = max(1, payload // (2 * n))
        self.epoch: list[int] = []  # task ids of the running epoch
        self.page = 0
        self.matrix: dict[int, dict[int, int]] = {}
        self._my_bids: dict[int, int] = {}
        self._watch = False
        self.page_view: dict[int, int] = {}  # task -> the view its page completed in
        self._looked_us: int | None = None  # when this robot last looked for tasks to start an epoch on
        self._born_us = 0  # when this life began (a later life: the tasks before are not its own)
        # agreement on an epoch's pages (see _finish_confirm): confirm rounds after the last page,
        # in which the value is the AND of every robot's bitmap of the pages it completed (none
        # without membership: the original Chaos, in which every robot allocates on what it has)
        self.confirm_rounds = self.cfg.confirm_rounds if scenario.membership.enabled else 0
        self._value_bytes = 2 * n * self.per_page  # a page's rows; a confirm round's bitmap too
        self.max_pages = 8 * (self._value_bytes - 4) if self.confirm_rounds else None  # (4: the epoch's tag)
        self.agreed: int | None = None  # the pages every robot completed, once a confirm round said so
        # the running epoch's tag, 4 bytes naming its tasks at the end of a confirm frame: robots
        # whose epochs hold different tasks do not AND their bitmaps (their confirm rounds fail)
        self._tag = b""
        self._epoch_ended = False  # an epoch just ended on its confirm rounds: what it left out goes on now
        self._confirm_view = 0  # the view of the epoch's first confirm round: whom it allocates among
        self._heard_pages = 0  # the AND of this epoch's confirm rounds' values so far
        # handing a restarted robot the tasks its last life held (see _watch_value)
        self.waiting = False  # a later life that has not been handed its last life's tasks yet
        self._cap = self._handover_capacity()  # tasks per window of a handover
        self._windows = max(1, -(-len(tasks) // self._cap))
        self._handed: set[int] = set()  # the windows of its handover it has had
        self._waiting_seen = 0  # the robots waiting in the last watch round this robot completed
        self._serve: tuple[int, int] | None = None  # (robot, first round of its life): hand it its tasks
        self._served: tuple[int, int, int, list[int]] | None = None  # (robot, born, window, tasks) it handed now
        self._tainted = False  # the round that just ended heard another view's frames
        self.heard_spans: dict[int, list[list[int]]] = {}  # robot -> [first, last] runs of rounds heard
        self.handed_over: list[dict] = []  # the tasks handed to this robot, and when
        self._task_index = {t.id: k for k, t in enumerate(tasks)}

    # no round after a failed watch round (see _Allocating.watching): a robot that joins an
    # epoch's page round with a watch frame fails it for everyone, and AATA allocates only on
    # agreed pages anyway. Measured with it (docs/membership.md), on AATA variants of the probes'
    # three cases (seeds 1-3, 72): no task, conflict or makespan changed, radio-on rose 4-18 %
    # (two grid runs ended in one view, not two); the fault study's split grid took 26 % more
    # radio-on, and one of its seeds converged 4 times later
    REWATCH_ROUNDS = 0

    def pending(self) -> bool:
        return bool(self.epoch)

    def _pages(self) -> int:
        return -(-len(self.epoch) // self.per_page)

    def _page_tasks(self, page: int | None = None) -> list[int]:
        p = self.page if page is None else page
        return self.epoch[p * self.per_page:(p + 1) * self.per_page]

    def _confirming(self) -> bool:
        """The running round is one of the epoch's confirm rounds (after its last page)."""
        return bool(self.epoch) and self.page >= self._pages()

    def _completed_pages(self, view: int) -> int:
        """A bitmap of the epoch's pages whose round this robot completed in a view holding all
        the members of ``view`` (the pages it can allocate on; with confirm rounds, ``view`` is
        their first round's, and the bitmap is its contribution to them)."""
        bits = 0
        for p in range(self._pages()):
            if all(t in self.page_view and not view & ~self.page_view[t] for t in self._page_tasks(p)):
                bits |= 1 << p
        return bits

    def available(self, now_us: int) -> list[Task]:
        # a robot restarted with no memory cannot know who holds the tasks that arrived before
        # it came back: an epoch on them would be its alone (the others hold them allocated),
        # and it would never complete; it bids on what arrives from then on, with everyone else
        return [t for t in super().available(now_us) if t.arrival_us >= self._born_us]

    def wants_round(self, r: int, now_us: int) -> bool:
        self._watch = False
        if self._begin_life(r):
            self._born_us = now_us
            self.waiting = self.watch_enabled()
        if not self.epoch:
            ts = self.available(now_us)
            # tasks that arrived since this robot last looked: every robot sees them arrive at the
            # same time (a robot that joined late looks first at its first round)
            since = self._looked_us if self._looked_us is not None else now_us - 1
            self._looked_us = now_us
            fresh = any(t.arrival_us > since for t in ts)
            ended, self._epoch_ended = self._epoch_ended, False
            if ts and not fresh and not ended and now_us >= self.last_arrival_us and self.watch_enabled() \
                    and not self.watch_round(r):
                # after the last arrival only tasks re-pooled by this robot can show up (or the
                # pages its last epoch left out, without confirm rounds): start their epoch on a
                # watch round, when everyone else who re-pooled them is on too (the last arrivals
                # themselves go now: waiting for a watch round for them made the watch rounds
                # change the metrics). The pages confirm rounds left out go now too: every robot
                # ended the epoch in the same round. (Waiting for a watch round after an epoch none
                # of whose confirm rounds completed held up a split half of the fault study's grid,
                # row-crossing seed 2: its later epochs ended in rounds 91, 118 and 240, and
                # convergence took 512 s instead of 176 s.)
                ts = []
            if not ts:
                self._watch = self.watching(r, now_us)
                return self._watch
            if self.max_pages is not None:  # (a confirm round's bitmap names at most max_pages)
                ts = ts[:self.max_pages * self.per_page]
            self.epoch, self.page, self.matrix, self.page_view = [t.id for t in ts], 0, {}, {}
            self.agreed = None
            self._tag = (rng.mix64("aata-epoch", len(self.epoch), *self.epoch) & 0xFFFFFFFF).to_bytes(4, "little")
            self._my_bids = {t: b for b, t in self.prefs(now_us, ts)}
        return True

    def finished(self, now_us: int) -> bool:
        return super().finished(now_us) and not self.watch_enabled()

    def initial(self, r: int, now_us: int) -> Any:
        if not self.epoch:  # a watch round
            return self._watch_value(r)
        if self._confirming():
            if self.page == self._pages():
                self._confirm_view = self.view
            return self._completed_pages(self._confirm_view)
        row = [0] * (self.n * self.per_page)
        for k, t in enumerate(self._page_tasks()):
            row[self.node * self.per_page + k] = self._my_bids.get(t, 0)
        return tuple(row)

    def merge(self, local: Any, received: Any) -> Any:
        if isinstance(local, int):  # a confirm round: the pages everyone heard so far completed
            return local & received
        if isinstance(local, bytes):  # a watch round: who waits, who asks, what is handed over
            return (int.from_bytes(local, "little") | int.from_bytes(received, "little")).to_bytes(len(local), "little")
        return tuple(a if a >= b else b for a, b in zip(local, received))

    def finish(self, r: int, value: Any, complete: bool, now_us: int) -> dict:
        if self._confirming():
            return self._finish_confirm(r, value, complete, now_us)
        if self._watch:  # a watch round carries no page
            self._note_quiet(True)
            return self._finish_watch(r, value, complete, now_us)
        # robots may sit out from the next round on: after the epoch's last round, and at any
        # time after the last arrival (a robot with nothing left to allocate runs no epoch)
        self._note_quiet(now_us >= self.last_arrival_us
                         or (not self.confirm_rounds and (self.page + 1) * self.per_page >= len(self.epoch)))
        page = self._page_tasks()
        # only a complete page is the same at every robot that completed it; a page lost to a
        # death or a split (nobody completes) is left out of the epoch, for the next one
        for robot in range(self.n) if complete or not self.scenario.membership.enabled else ():
            for k, t in enumerate(page):
                b = value[robot * self.per_page + k]
                if b > 0:
                    self.matrix.setdefault(robot, {})[t] = b
        if complete:
            for t in page:
                self.page_view[t] = self.view
        self.page += 1
        out: dict[str, Any] = {"value": None, "page": self.page - 1, "pages": self._pages()}
        if self.page >= self._pages() and not self.confirm_rounds:
            # a page is the same everywhere only for robots that were all in the view it completed
            # in: with membership, pages of a view that lacked some of today's members (completed
            # in a partition, or before a robot rejoined) go to the next epoch
            pages = self._completed_pages(self.view) if self.scenario.membership.enabled else -1
            out["allocation"] = self._allocate(self._tasks_of(pages), r, now_us)
            self.epoch = []
        return out

    def _finish_confirm(self, r: int, value: int, complete: bool, now_us: int) -> dict:
        """The end of a confirm round.

        Chaos does not tell a robot whether the others completed a round it completed. Each
        allocating on the pages it had completed, robots of one view allocated different
        pages (a page only some completed), or one robot an epoch the others ran again: in
        small fleets of a perfect channel, 251 of 2,000 random fleets did a task twice or lost
        one, and 3 with two confirm rounds (``python -m analysis.agreement_study --strategies
        aata --cases 2000 [--confirm-rounds 0]``; docs/membership.md).

        In a confirm round each robot contributes the bitmap of the pages it completed (in a
        view holding every member of the epoch's first confirm round) and the merge is AND. A
        robot that completes it in that same view holds the pages *every* member completed:
        the same pages, so the same matrix and allocation, at every robot that completes
        one. It allocates on them (among that view) at once; the pages left out go to the
        next epoch, which starts at once. The confirm rounds after it give the robots that
        failed it another chance (the AND is the same in each). A robot that completes none
        allocates on the pages it completed that were also in every value it heard in them
        (``unconfirmed`` in the result): a robot that alone completed a page hears the
        others' bitmaps without it."""
        k = self.page - self._pages()
        last = k + 1 >= self.confirm_rounds
        self._heard_pages = value if k == 0 else self._heard_pages & value
        self._note_quiet(now_us >= self.last_arrival_us or last)
        out: dict[str, Any] = {"value": None, "confirm": k}
        # (a round completed in another view than the first one's: an AND over other members)
        if complete and self.agreed is None and self.view == self._confirm_view:
            self.agreed = value
            out["allocation"] = self._allocate(self._tasks_of(value), r, now_us, self._confirm_view)
        self.page += 1
        if last:
            if self.agreed is None:
                pages = self._completed_pages(self._confirm_view) & self._heard_pages
                out["allocation"] = self._allocate(self._tasks_of(pages), r, now_us, self._confirm_view)
                out["unconfirmed"] = True
            self._epoch_ended = True
            self.epoch = []
        return out

    # --- a restarted robot's tasks, handed over in watch rounds ------------------------------------
    # A robot that died and came back while everyone else slept between watch rounds is not
    # noticed: its new life knows nothing, and the others still hold its last life's tasks
    # allocated to it, so nobody does them (DBTA and IBTA get them back by bidding for every task
    # they see; AATA's epochs cannot). So a later life *waits* for its tasks, and watch rounds
    # carry them. A watch round's value is ``_value_bytes`` bytes (a page's length), merged by OR:
    #   - a bitmap of the robots waiting (each sets its own bit);
    #   - a request (robot + 1, its life's first round mod 2^16, a check): written by a waiting
    #     robot unless a lower-numbered one waited in the last watch round it completed, so that
    #     one robot is served at a time (two requests OR-ed together fail the check);
    #   - a handover (robot + 1, window, a check) and two bitmaps of task indices in that window,
    #     written by every robot that completed a watch round with a valid request. The first
    #     holds the tasks it has allocated to that robot whose finish bound (its replay of the
    #     robot's plan) falls after the start of the last round it heard the robot in before its
    #     new life began: those its last life may not have finished (as _repool's cut). The
    #     second holds the tasks it has allocated to any other robot.
    # The waiting robot takes the tasks in the first bitmap and not in the second, from a
    # handover for it in a watch round it completes; it stops waiting once it had every window.
    # (A robot that had not re-pooled the tasks of the last life, when the others had and gave
    # them to other robots, would otherwise hand them over: done twice.) In every other watch
    # round the value is all zeros, the frame the watch round carried before.
    _REQUEST, _HANDOVER = 6, 5  # bytes: robot + 1, first round, check / robot + 1, window, check
    HEARD_SPANS = 64  # runs of rounds each robot was heard in, kept (the oldest go first)

    def _layout(self) -> tuple[int, int, int]:
        """Offsets in a watch value of the request, the handover and its task bitmap."""
        req = (self.n + 7) // 8
        return req, req + self._REQUEST, req + self._REQUEST + self._HANDOVER

    def _handover_capacity(self) -> int:
        """Tasks per window: the bits of each of the handover's two bitmaps."""
        return 8 * ((self._value_bytes - self._layout()[2]) // 2)

    @staticmethod
    def _check(*keys: int | str) -> int:
        return rng.mix64("aata-handover", *keys) & 0xFFFF

    def _watch_value(self, r: int) -> bytes:
        v = bytearray(self._value_bytes)
        req, hdr, bits = self._layout()
        if self.waiting:
            v[self.node // 8] |= 1 << self.node % 8
            if not self._waiting_seen & ((1 << self.node) - 1):
                b = self._first_round & 0xFFFF
                v[req:hdr] = struct.pack("<HHH", self.node + 1, b, self._check("request", self.node, b))
        self._served = None
        if self._serve is not None:
            s, born = self._serve
            win = (r // self.scenario.membership.watch_every_rounds) % self._windows
            v[hdr:bits] = struct.pack("<HBH", s + 1, win, self._check("handover", s, win))
            cap = self._cap
            tasks = [t for t in self._last_life_tasks(s, born) if self._task_index[t] // cap == win]
            others = [t for t, w in self.allocated.items() if w != s and self._task_index[t] // cap == win]
            for t, at in [(t, bits) for t in tasks] + [(t, bits + cap // 8) for t in others]:
                k = self._task_index[t] - win * cap
                v[at + k // 8] |= 1 << k % 8
            self._served = (s, born, win, tasks)
        return bytes(v)

    def _last_life_tasks(self, s: int, born: int) -> list[int]:
        """The tasks this robot holds allocated to robot ``s`` that the life of ``s`` before the
        one that began in round ``born`` may not have finished."""
        return sorted(t for t, _f in self._not_surely_done(s, self._heard_before(s, born))[1])

    def _heard_before(self, j: int, r: int) -> int | None:
        """The last round before ``r`` in which this robot heard robot ``j`` (None: not known)."""
        for first, last in reversed(self.heard_spans.get(j, [])):
            if first < r:
                return min(last, r - 1)
        return None

    def on_round_end(self, r: int, flags: int, members: int, complete: bool, tainted: bool = False) -> None:
        super().on_round_end(r, flags, members, complete, tainted)
        self._tainted = tainted
        for j in range(self.n):
            if flags >> j & 1:
                spans = self.heard_spans.setdefault(j, [])
                if spans and spans[-1][1] == r - 1:
                    spans[-1][1] = r
                elif not spans or spans[-1][1] < r:
                    spans.append([r, r])
                    del spans[:-self.HEARD_SPANS]

    def _finish_watch(self, r: int, value: bytes, complete: bool, now_us: int) -> dict:
        out: dict[str, Any] = {"value": None, "watch": True}
        served, self._served = self._served, None
        if served is not None and served[3]:
            # the served robot's new route as far as this robot knows: its new life's tasks, then
            # these (at the latest), so that a later re-pooling takes its finish bounds from it
            # (the last life's tasks of this window that were not handed over were finished)
            s, born, win, tasks = served
            since = self.scenario.chaos.round_start_tick(born) * self.slot_us
            cap = self._cap
            self.plans[s] = [p for p in self.plans.get(s, []) if p[0] not in tasks and
                             (p[1] >= since or self._task_index[p[0]] // cap != win)] + \
                [(t, self._latest_assign_us(r)) for t in tasks]
        if not complete or self._tainted or not isinstance(value, bytes):
            return out
        req, hdr, bits = self._layout()
        self._waiting_seen = int.from_bytes(value[:req], "little")
        s1, b, chk = struct.unpack("<HHH", value[req:hdr])
        self._serve = None
        born = r - (r - b) % 0x10000  # (the latest round not after this one with those low bits)
        if 0 < s1 <= self.n and chk == self._check("request", s1 - 1, b) and self._waiting_seen >> (s1 - 1) & 1 \
                and s1 - 1 != self.node and born >= 0:
            self._serve = (s1 - 1, born)
        h1, win, chk = struct.unpack("<HBH", value[hdr:bits])
        if self.waiting and h1 == self.node + 1 and chk == self._check("handover", self.node, win) \
                and win < self._windows and win not in self._handed:
            cap = self._cap
            held = int.from_bytes(value[bits:bits + cap // 8], "little")
            held &= ~int.from_bytes(value[bits + cap // 8:bits + cap // 4], "little")
            got = [self.tasks[win * cap + k].id for k in range(min(cap, len(self.tasks) - win * cap)) if held >> k & 1]
            mine = {t: self.node for t in got if self.allocated.get(t) != self.node}
            self.apply(mine, now_us, round_no=r)
            self._handed.add(win)
            self.waiting = len(self._handed) < self._windows
            self.handed_over.append({"round": r, "window": win, "tasks": got})
            if mine:
                out["allocation"] = {str(t): w for t, w in sorted(mine.items())}
        return out

    def summary(self) -> dict:
        return {**super().summary(), "handed_over": self.handed_over, "waiting": self.waiting}

    def _tasks_of(self, pages: int) -> set[int]:
        return {t for p in range(self._pages()) if pages >> p & 1 for t in self._page_tasks(p)
                if t not in self.allocated}

    def _allocate(self, epoch: set[int], r: int, now_us: int, view: int | None = None) -> dict[str, int]:
        """The centralized greedy on the epoch's tasks ``epoch``, among the members of ``view``
        (this robot's view if None; the epoch survives membership changes: robots that left
        since are not given tasks)."""
        view = self.view if view is None else view
        pos = {t.id: (t.x_m, t.y_m) for t in self.tasks}
        members = {k: row for k, row in self.matrix.items() if view >> k & 1}
        allocation = alloc.centralized({k: {t: b for t, b in row.items() if t in epoch}
                                        for k, row in members.items()}, pos, self.cfg.speed_mps)
        self.apply(allocation, now_us, round_no=r)
        return {str(t): w for t, w in sorted(allocation.items())}

    WATCH_BYTE = 0xFF
    CONFIRM_BYTE = 0xFE

    def _page_byte(self) -> int:
        """The frame's first byte: the page number (mod 254), ``CONFIRM_BYTE`` in a confirm
        round, or ``WATCH_BYTE`` in a watch round (no epoch), so that watch rounds agree whatever
        pages each robot ran before.

        It does not tell epochs apart. Robots of one view whose epochs hold different tasks (a
        page completed at some of them and not at others, when no confirm round completed)
        read each other's bids by position, for the wrong tasks. A hash of the epoch's tasks
        was tried in page frames: their rounds then failed instead, and the epochs did not meet
        again (the fault study's split grid, seed 1: no robot of one half completed rounds
        72-79). See docs/membership.md. Confirm frames carry one (``_tag``)."""
        if not self.epoch:
            return self.WATCH_BYTE
        return self.CONFIRM_BYTE if self._confirming() else self.page % self.CONFIRM_BYTE

    def encode(self, value: Any) -> bytes:
        if isinstance(value, bytes):
            return bytes([self.WATCH_BYTE]) + value
        if isinstance(value, int):
            return bytes([self.CONFIRM_BYTE]) + value.to_bytes(self._value_bytes - 4, "little") + self._tag
        return bytes([self._page_byte()]) + struct.pack(f">{len(value)}H", *value)

    def decode(self, data: bytes) -> Any:
        k = self.n * self.per_page
        if len(data) != 1 + 2 * k:
            raise ValueError("not an AATA page of this fleet")
        if data[0] != self._page_byte():
            raise NotOurs("another page: the sender's epoch differs")
        if data[0] == self.WATCH_BYTE:
            return bytes(data[1:])
        if data[0] == self.CONFIRM_BYTE:
            if data[-4:] != self._tag:
                raise NotOurs("a confirm round of another epoch")
            pages = int.from_bytes(data[1:-4], "little")
            if pages >> self._pages():
                raise ValueError("a confirm bitmap naming pages the epoch does not have")
            return pages
        return struct.unpack(f">{k}H", data[1:])


def make(scenario: Scenario, node: int, pos, initiator: bool, bid_override=None):
    tasks = scenario.task_list()
    if scenario.allocation.kind == "aata":
        return AataApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator)
    if scenario.allocation.kind == "rdbta":
        return RdbtaApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator, bid_override)
    if scenario.allocation.kind == "pdbta":
        return PdbtaApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator, bid_override)
    return DbtaApp(node, scenario, tasks, pos, scenario.chaos.slot_us, initiator, bid_override)
