"""The machine's floor for a lockstep of N processes: what a step costs when N processes take
turns on the cores, with no Zenoh, no protocol and no project code in the loop.

``python -m analysis.process_floor --robots 25,100 --work-kb 0,64,256``

Each of N forked processes stands for a robot on a line: in every tick it waits for one byte
from each of its ``--hops`` neighbours on either side (a pipe per process), does a fixed piece
of Python work over a private working set of ``--work-kb`` KB (it iterates over a shuffled list
of integer objects made after the fork, as a robot's tick walks its own objects), then writes one
byte to each neighbour. That is the lockstep's shape (each waits for its neighbours' records of
the tick before it steps) with the cheapest transport there is. The CPU of a process-step (user
+ system time of the children over N x ticks) says how much of a robot-tick's growth with N a
transport could ever remove on this machine: with the same work per step at any N, whatever
grows is the processes' taking turns (context switches, and caches and TLBs refilled after the
others ran). The sizes are run alternating, ``--repeat`` times, since the machine's speed
drifts (docs/performance.md).

``python -m analysis.process_floor --touched PID [PID ...] --interval 0.01`` instead measures
what running processes (robots of a ``mrta bench`` under way: ``pgrep -P $(pgrep -f
node.forkserver | head -1)``) touch: it clears their pages' referenced bits
(``/proc/PID/clear_refs``, root only), waits ``--interval`` seconds and sums the pages referenced
since (``/proc/PID/smaps``), per mapping, averaged over the processes. Page-granular: a page
counts if one byte of it was read or written.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import signal
import time

from .studies import count, run


def _neighbours(i: int, n: int, hops: int) -> list[int]:
    """Process i's neighbours on the line: up to ``hops`` on either side."""
    return [j for j in range(i - hops, i + hops + 1) if j != i and 0 <= j < n]


def _child(i: int, n: int, hops: int, ticks: int, work_kb: int, in_order: bool, rfd: int, wfds: list[int]) -> None:
    neighbours = _neighbours(i, n, hops)
    deg = len(neighbours)
    outs = [wfds[j] for j in neighbours]
    # a private working set: integer objects (not the small cached ones), about 36 bytes each
    objs = [10_000 + k for k in range(work_kb * 1024 // 36)]
    if not in_order:  # walked in no order of their addresses, as a tick's objects are
        random.Random(i).shuffle(objs)
    pending = [0, 0]  # bytes heard for the current tick and the next (a neighbour is at most one ahead)
    acc = 0
    for t in range(ticks):
        p = t & 1
        while pending[p] < deg:
            for b in os.read(rfd, 4096):
                pending[b] += 1
        pending[p] -= deg
        for o in objs:
            acc += o
        msg = bytes((p ^ 1,))  # heard by a neighbour as its next tick's
        for fd in outs:
            os.write(fd, msg)
    os._exit(0 if acc >= 0 else 1)


def measure(n: int, hops: int, ticks: int, work_kb: int, in_order: bool = False) -> dict:
    """One lockstep of ``n`` processes for ``ticks`` ticks: wall, ticks/s, CPU per process-step."""
    pipes = [os.pipe() for _ in range(n)]
    wfds = [w for _, w in pipes]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    pids = []
    for i in range(n):
        pid = os.fork()
        if pid == 0:
            try:
                for k, (r, w) in enumerate(pipes):
                    if k != i:
                        os.close(r)
                _child(i, n, hops, ticks, work_kb, in_order, pipes[i][0], wfds)
            finally:
                os._exit(1)
        pids.append(pid)
    start = time.monotonic()
    # prime tick 0: each process waits for deg bytes of parity 0, sent here on its neighbours' behalf
    for i in range(n):
        os.write(wfds[i], bytes(len(_neighbours(i, n, hops))))
    first_failure, left = None, set(pids)
    while left:
        pid, status = os.wait()
        if pid not in left:  # (a child of the caller's own)
            continue
        left.discard(pid)
        if status != 0 and first_failure is None:  # its neighbours would wait for ever: end them all
            first_failure = (pids.index(pid), status)
            for other in left:
                os.kill(other, signal.SIGKILL)
    wall = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    for r, w in pipes:
        os.close(r)
        os.close(w)
    if first_failure is not None:
        raise RuntimeError(f"process {first_failure[0]} of {n} failed (wait status {first_failure[1]}); "
                           "the others were stopped")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"robots": n, "work_kb": work_kb, "in_order": in_order, "ticks": ticks, "wall_s": round(wall, 3),
            "ticks_per_s": round(ticks / wall, 1),
            "cpu_us_per_step": round(cpu / (n * ticks) * 1e6, 1),
            "sys_us_per_step": round((after.ru_stime - before.ru_stime) / (n * ticks) * 1e6, 1)}


def clear_referenced(pids: list[int]) -> None:
    """Clear the referenced bits of every page of ``pids`` (``/proc/PID/clear_refs``)."""
    for pid in pids:
        with open(f"/proc/{pid}/clear_refs", "w") as f:
            f.write("1")


def referenced(pids: list[int]) -> dict[str, float]:
    """KB of pages each mapping (by file name; ``[anon]``, ``[heap]``...) of ``pids`` referenced
    since :func:`clear_referenced`, averaged over the processes, largest first."""
    total: dict[str, float] = {}
    for pid in pids:
        name = "?"
        with open(f"/proc/{pid}/smaps") as f:
            for line in f:
                head, _, rest = line.partition(" ")
                if "-" in head and not head.endswith(":"):  # a mapping's first line
                    fields = rest.split()
                    name = os.path.basename(fields[4]) if len(fields) > 4 else "[anon]"
                elif head == "Referenced:":
                    total[name] = total.get(name, 0) + int(rest.split()[0]) / len(pids)
    return dict(sorted(total.items(), key=lambda kv: -kv[1]))


def main() -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.process_floor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default="25,100", help="process counts, comma-separated (default 25,100)")
    ap.add_argument("--work-kb", default="0,64,256", help="working set per process in KB, comma-separated")
    ap.add_argument("--hops", type=count(1, 8), default=2, help="neighbours on either side (default 2)")
    ap.add_argument("--robot-ticks", type=count(1000, 10**8), default=200_000,
                    help="process-steps per measurement: ticks = this / robots (default 200000)")
    ap.add_argument("--in-order", action="store_true",
                    help="walk the working set in address order (the prefetcher follows) instead of shuffled")
    ap.add_argument("--repeat", type=count(1, 100), default=3)
    ap.add_argument("--json", action="store_true", help="one JSON object per measurement")
    ap.add_argument("--touched", type=int, nargs="+", metavar="PID",
                    help="instead: KB of pages these running processes touch within --interval")
    ap.add_argument("--interval", type=float, default=0.01, help="seconds, for --touched (default 0.01)")
    a = ap.parse_args()
    if a.touched:
        if not 0 < a.interval <= 60:
            ap.error("--interval: expected seconds in (0, 60]")
        if gone := [pid for pid in a.touched if not os.path.isdir(f"/proc/{pid}")]:
            ap.error(f"--touched: no process {', '.join(map(str, gone))}")
        clear_referenced(a.touched)
        time.sleep(a.interval)
        kb = referenced(a.touched)
        if a.json:
            print(json.dumps(kb))
        else:
            for name, v in list(kb.items())[:12]:
                print(f"{v:9.0f} KB  {name}")
            print(f"{sum(kb.values()):9.0f} KB  in all, per process, in {a.interval:g} s")
        return 0
    try:
        sizes = [int(x) for x in a.robots.split(",")]
        works = [int(x) for x in a.work_kb.split(",")]
    except ValueError:
        ap.error("--robots and --work-kb take integers, comma-separated")
    if not sizes or min(sizes) < 2 or max(sizes) > 1000:
        ap.error("--robots: expected counts in 2..1000")
    if not works or min(works) < 0 or max(works) > 65536:
        ap.error("--work-kb: expected sizes in 0..65536")
    if max(sizes) * max(works) > 4 << 20:
        ap.error("--robots x --work-kb: more than 4 GB of working sets in all")
    if not a.json:
        print(f"{'robots':>6} {'work KB':>7} {'ticks/s':>9} {'CPU us/step':>11} {'sys us/step':>11}")
    for _ in range(a.repeat):
        for w in works:
            for n in sizes:
                r = measure(n, a.hops, max(10, a.robot_ticks // n), w, a.in_order)
                if a.json:
                    print(json.dumps(r), flush=True)
                else:
                    print(f"{n:>6} {w:>7} {r['ticks_per_s']:>9} {r['cpu_us_per_step']:>11} "
                          f"{r['sys_us_per_step']:>11}", flush=True)
    return 0


if __name__ == "__main__":
    run(main)
