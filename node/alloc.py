"""Task allocation over Chaos: the paper's DBTA_i (Algorithms 1 and 2), IBTA and AATA, pure.

Vocabulary (Mahato et al., section 3; DESIGN.md section 5):
- An *entry* is (task id, winner robot, priority, bid). Bids are 16-bit utilities, higher is
  better; 0 means "no bid".
- The DBTA packet is a table of entries, at most ``capacity`` of them, canonically ordered by
  task id. Merging two tables keeps, per task, the higher bid (ties: the lower robot id), then,
  if more tasks than the capacity remain, the ``capacity`` highest bids (ties: lower task id).
  That merge is a join (associative, commutative, idempotent), so every robot that ends a round
  complete holds the same table.
- Algorithm 1 (bidding): a robot walks its own bids best first and, while it has placed fewer
  than ``budget`` bids, overbids a task already in the table only if its bid is strictly higher,
  or appends a task that is absent while the table has room. A placed bid's priority is its
  rank among the robot's placed bids (1 = first). It never places a bid that cannot win.
  The initiator starts the round with its best bid (Algorithm 1's initiator branch breaks
  after one); ``initiator_bids`` lets it place up to ``budget`` (the worked example's R1 does).
- IBTA bids independently: its single best task, kept only if it beats the table's entry.
- Algorithm 2 (allocation after convergence): for priority 1, 2, ... i: each entry of that
  priority goes to its winner if the winner got nothing yet this round. The worked example's
  rule (``all_wins``) gives every entry to its winner.
- Priority 0 is this project's *hold*: the entry of a task already allocated, put back into a
  round by its holder or by a robot that knows it (a defence, a re-announcement). It goes to its
  winner whatever else the winner got: it is not a new task for it. (A defence with the
  priority of the bid it was won on lost to Algorithm 2 whenever its holder won another task in
  that round, and the task stayed with the robot whose bid it beat.)

Frame layouts (the paper's): 2 entries + 103 flag bytes (824 robots) or 20 entries + 13 flag
bytes (104 robots). An entry is 5 bytes, as in the paper: 40 bits packed as
task | winner | priority (3 bits) | bid (16 bits), the winner field as wide as the flags allow
(10 bits for 824 robots, 7 for 104) and the task id taking the rest (11 or 14 bits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, NamedTuple, Sequence

MAX_BID = 0xFFFF
MAX_PRIORITY = 7


class Entry(NamedTuple):
    task: int
    winner: int
    priority: int
    bid: int


Table = tuple[Entry, ...]  # sorted by task id


@dataclass(frozen=True)
class Layout:
    name: str
    entries_per_frame: int
    flags_bytes: int

    @property
    def max_robots(self) -> int:
        return self.flags_bytes * 8

    @property
    def winner_bits(self) -> int:
        return max(1, math.ceil(math.log2(self.max_robots)))

    @property
    def task_bits(self) -> int:
        return 40 - 16 - 3 - self.winner_bits

    @property
    def max_tasks(self) -> int:
        return 1 << self.task_bits

    def encode(self, table: Table) -> bytes:
        out = bytearray([len(table)])
        wb = self.winner_bits
        for e in table:
            v = (((e.task << wb) | e.winner) << 3 | e.priority) << 16 | e.bid
            out += v.to_bytes(5, "big")
        return bytes(out)

    def decode(self, data: bytes) -> Table:
        if not data or len(data) != 1 + 5 * data[0]:
            raise ValueError("bad entry count")
        wb = self.winner_bits
        entries = []
        for k in range(data[0]):
            v = int.from_bytes(data[1 + 5 * k: 6 + 5 * k], "big")
            bid = v & 0xFFFF
            prio = (v >> 16) & 7
            winner = (v >> 19) & ((1 << wb) - 1)
            task = v >> (19 + wb)
            entries.append(Entry(task, winner, prio, bid))
        if any(a.task >= b.task for a, b in zip(entries, entries[1:])):
            raise ValueError("entries not in task order")
        return tuple(entries)


LAYOUTS = {"2x103": Layout("2x103", 2, 103), "20x13": Layout("20x13", 20, 13)}


def _rank(e: Entry) -> tuple[int, int, int]:
    """A total order on entries of one task: higher bid, then lower robot id, then priority."""
    return (e.bid, -e.winner, -e.priority)


def ranks_above(a: Entry, b: Entry) -> bool:
    """Entry a beats entry b of the same task in a merge."""
    return _rank(a) > _rank(b)


def _better(a: Entry, b: Entry) -> Entry:
    return a if _rank(a) >= _rank(b) else b


def normalize(entries: Iterable[Entry], capacity: int) -> Table:
    best: dict[int, Entry] = {}
    for e in entries:
        cur = best.get(e.task)
        best[e.task] = e if cur is None else _better(cur, e)
    kept = list(best.values())
    if len(kept) > capacity:
        kept = sorted(kept, key=lambda e: (-e.bid, e.task, e.winner))[:capacity]
    return tuple(sorted(kept))


def merge(a: Table, b: Table, capacity: int) -> Table:
    return normalize((*a, *b), capacity)


def place_bids(table: Table, me: int, prefs: Sequence[tuple[int, int]], budget: int, capacity: int,
               dynamic: bool = True, first_priority: int = 1) -> tuple[Table, int]:
    """Algorithm 1 for robot ``me``. ``prefs``: (bid, task) best first, bid > 0.

    Returns the new table and how many bids were placed (priorities start at ``first_priority``)."""
    if budget <= 0:
        return table, 0
    entries = {e.task: e for e in table}
    placed = 0
    for bid, task in (prefs if dynamic else prefs[:1]):
        if placed >= budget:
            break
        cur = entries.get(task)
        prio = min(MAX_PRIORITY, first_priority + placed)
        if cur is not None:
            if cur.winner != me and bid > cur.bid:
                entries[task] = Entry(task, me, prio, bid)
                placed += 1
        elif len(entries) < capacity:
            entries[task] = Entry(task, me, prio, bid)
            placed += 1
    return tuple(sorted(entries.values())), placed


def allocate(table: Table, rule: str = "algorithm2", max_priority: int = MAX_PRIORITY) -> dict[int, int]:
    """Task -> robot from a converged table: Algorithm 2, or the worked example's all-wins rule."""
    if rule == "all_wins":
        return {e.task: e.winner for e in table}
    out = {e.task: e.winner for e in table if e.priority == 0}  # holds
    got: set[int] = set()
    for p in range(1, max_priority + 1):
        for e in table:  # packet order
            if e.priority == p and e.winner not in got:
                out[e.task] = e.winner
                got.add(e.winner)
    return out


RULES = ("algorithm2", "all_wins")


# --- AATA: centralized allocation over the full bid matrix --------------------------------------

def utility(completion_s: float) -> int:
    """16-bit bid from a completion time in seconds from now: 1 s resolution, higher is better."""
    return max(1, MAX_BID - math.ceil(max(0.0, completion_s)))


def completion_of(bid: int) -> float:
    """Inverse of :func:`utility` (the completion time a bid stands for)."""
    return float(MAX_BID - bid)


def centralized(bids: dict[int, dict[int, int]], task_pos: dict[int, tuple[float, float]],
                speed_mps: float) -> dict[int, int]:
    """Min-completion-time greedy over a bid matrix ``bids[robot][task]``.

    A robot's first task completes at the time its bid stands for; each further task at the
    previous completion plus the travel between the two tasks. Repeatedly assign the pair with
    the earliest completion (ties: lower task id, then lower robot id). The result is in
    assignment order, which is each robot's route."""
    tasks = sorted({t for row in bids.values() for t, b in row.items() if b > 0})
    last: dict[int, tuple[int, float]] = {}  # robot -> (last task, its completion)
    out: dict[int, int] = {}
    remaining = set(tasks)
    while remaining:
        best = None
        for r in sorted(bids):
            row = bids[r]
            for t in sorted(remaining):
                if r in last:
                    lt, lc = last[r]
                    (x0, y0), (x1, y1) = task_pos[lt], task_pos[t]
                    c = lc + math.hypot(x1 - x0, y1 - y0) / speed_mps
                elif row.get(t, 0) > 0:
                    c = completion_of(row[t])
                else:
                    continue
                key = (c, t, r)
                if best is None or key < best:
                    best = key
        if best is None:
            break
        c, t, r = best
        out[t] = r
        last[r] = (t, c)
        remaining.discard(t)
    return out
