"""``mrta bench``: timing figures for a scenario, per transport (a benchmark, never a test)."""

from __future__ import annotations

import os
import statistics
import threading
import time
from pathlib import Path

from .launcher import RunOptions, launch
from .scenario import Scenario

SAMPLE_S = 1.0  # how often RobotMemory reads the robot processes' memory


def _kb(path: str) -> dict[str, int]:
    """The ``Name:  value kB`` lines of a /proc file (meminfo, smaps_rollup) as numbers."""
    out = {}
    for ln in open(path):
        name, _, rest = ln.partition(":")
        if " " not in name and rest.split() and rest.split()[0].isdigit():  # (not smaps_rollup's header)
            out[name] = int(rest.split()[0])
    return out


def _machine_used_kb() -> int:
    m = _kb("/proc/meminfo")
    return m["MemTotal"] - m["MemAvailable"]


class RobotMemory:
    """The memory of this process's robot children while a run goes (Linux ``/proc``): each robot
    process's largest resident, proportional (PSS: shared pages split among their users) and
    private set, its threads, and how far the machine's memory in use rose. A sampler every
    ``SAMPLE_S``: a measurement, not a synchronisation. (Every 0.25 s, reading ``smaps_rollup``
    of 100 robot processes took 4 % of a 2-core machine, which the tick rate paid.)"""

    def __init__(self) -> None:
        self.ok = os.path.exists("/proc/self/smaps_rollup")
        self.peak: dict[int, tuple[int, int, int, int]] = {}
        self.rise_kb = 0
        self._base = 0  # the machine's memory in use when the run started
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "RobotMemory":
        if self.ok:
            self._base = _machine_used_kb()
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def _sample(self) -> None:
        # robot processes: children of this process that say node.proc node, or children of its
        # fork server (node.forkserver: the launcher's robots are forked from it)
        me = os.getpid()
        procs = {}
        for name in os.listdir("/proc"):
            if name.isdigit():
                try:
                    procs[int(name)] = (int(open(f"/proc/{name}/stat").read().rsplit(")", 1)[1].split()[1]),
                                        open(f"/proc/{name}/cmdline", "rb").read())
                except (OSError, ValueError, IndexError):  # the process is gone meanwhile
                    continue
        servers = {pid for pid, (ppid, cmd) in procs.items() if ppid == me and b"node.forkserver" in cmd}
        for pid, (ppid, cmd) in procs.items():
            if not (ppid == me and b"node.proc\0node\0" in cmd or ppid in servers):
                continue
            try:
                v = _kb(f"/proc/{pid}/smaps_rollup")
                threads = next(int(ln.split()[1]) for ln in open(f"/proc/{pid}/status") if ln.startswith("Threads"))
            except (OSError, ValueError, IndexError, StopIteration):  # the process is gone meanwhile
                continue
            now = (v.get("Rss", 0), v.get("Pss", 0), v.get("Private_Clean", 0) + v.get("Private_Dirty", 0), threads)
            old = self.peak.get(pid, (0, 0, 0, 0))
            self.peak[pid] = tuple(max(a, b) for a, b in zip(old, now))
        self.rise_kb = max(self.rise_kb, _machine_used_kb() - self._base)

    def _run(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            self._sample()

    def figures(self) -> dict:
        """Means over the robot processes (MB), or {} when nothing was sampled."""
        if not self.peak:
            return {}
        n = len(self.peak)
        mean = lambda i: sum(p[i] for p in self.peak.values()) / n  # noqa: E731
        return {"robot_processes": n, "robot_rss_mb": round(mean(0) / 1024, 1), "robot_pss_mb": round(mean(1) / 1024, 1),
                "robot_private_mb": round(mean(2) / 1024, 1), "robot_threads": round(mean(3), 1),
                "machine_rise_mb": round(self.rise_kb / 1024)}


def _children_cpu_s() -> float:
    """User + system CPU of this process's descendants that have ended and been waited for
    (the fork server's robots count once the server itself has been waited for)."""
    import resource

    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def _cpu_per_robot_tick(summary: dict, n: int, launcher_s: float, children_s: float, received: int) -> dict:
    """Where a zenoh run's CPU went, in microseconds per robot-tick (start-up included). The
    robots' own figure comes from the fork server (``timing.robot_cpu_s``); the recorder's is
    what the other children took (with the fork server's own). ``received``: the records
    handed to the robots."""
    ticks = summary["active_ticks"] * n
    if not ticks:
        return {}
    robots = summary["timing"].get("robot_cpu_s")
    per = lambda s: round(1e6 * s / ticks, 1)  # noqa: E731
    # per robot-tick with the radio on: a robot that is off (its round over) costs nothing per
    # tick, and how many are off in an active tick depends on the topology, not the transport
    on = summary["timing"].get("robot_ticks_on") or 0
    return {"robot_cpu_us_per_robot_tick": per(robots) if robots is not None else None,
            "launcher_cpu_us_per_robot_tick": per(launcher_s),
            "recorder_cpu_us_per_robot_tick": per(children_s - robots) if robots is not None else None,
            "robot_cpu_us_per_on_tick": round(1e6 * robots / on, 1) if robots is not None and on else None,
            "records_per_on_tick": round(received / on, 2) if on else None}


def run_bench(scenario: Scenario, transports: list[str], repeat: int, out: Path) -> list[dict]:
    rows = []
    for transport in transports:
        runs, mem, launcher, per_tick = [], [], [], []
        for i in range(repeat):
            cpu, kids = time.process_time(), _children_cpu_s()
            with RobotMemory() as m:
                s = launch(scenario, RunOptions(out=out / f"{transport}-{i}", transport=transport))
            cpu, kids = time.process_time() - cpu, _children_cpu_s() - kids
            if s["dead"]:
                raise RuntimeError(f"bench run {transport}-{i} lost robots {s['dead']}")
            runs.append(s)
            mem.append(m.figures())
            # zenoh: this process is the launcher and its embedded router, which routes every
            # message; its CPU per message handed to a robot should not grow with N
            delivered = sum(s.get("messages_received", {}).values())
            if transport == "zenoh" and delivered:
                launcher.append((cpu, 1e6 * cpu / delivered))
            if transport == "zenoh":
                per_tick.append(_cpu_per_robot_tick(s, scenario.n, cpu, kids, delivered))
        med = lambda xs: statistics.median(xs) if xs else None  # noqa: E731
        startup = [r["timing"]["startup_s"] for r in runs if r["timing"]["startup_s"] is not None]
        rows.append({
            "transport": transport,
            "runs": repeat,
            "active_ticks": runs[0]["active_ticks"],
            "active_ticks_per_s": med([r["timing"]["active_ticks_per_s"] for r in runs]),
            "active_ticks_per_s_all": [r["timing"]["active_ticks_per_s"] for r in runs],
            "robot_ticks_per_s": med([r["timing"]["robot_ticks_per_s"] for r in runs
                                     if r["timing"].get("robot_ticks_per_s") is not None]),
            "wall_s": med([r["wall_s"] for r in runs]),
            "wall_s_all": [r["wall_s"] for r in runs],
            "startup_s": med(startup),
            "virtual_s": runs[0]["emulated_s"],  # (the lockstep's horizon: what the robots step through)
            "wall_per_virtual_s": med([r["wall_s"] / r["emulated_s"] for r in runs]),
            "messages_per_robot_tick": med([r["messages_per_robot_tick"] for r in runs
                                           if r.get("messages_per_robot_tick") is not None]),
            "launcher_cpu_s": med([c for c, _ in launcher]),
            "launcher_cpu_us_per_message": med([u for _, u in launcher]),
            # CPU per robot-tick (one robot's share of an active tick), whole runs: robot
            # processes, this process (launcher and router), the recorder and the fork server
            **{k: med([c[k] for c in per_tick if c.get(k) is not None])
               for k in ("robot_cpu_us_per_robot_tick", "launcher_cpu_us_per_robot_tick",
                         "recorder_cpu_us_per_robot_tick", "robot_cpu_us_per_on_tick", "records_per_on_tick")},
            # per robot process (zenoh): resident, proportional, private MB; threads; the machine's rise
            **{k: med([m[k] for m in mem if k in m]) for k in ("robot_rss_mb", "robot_pss_mb", "robot_private_mb",
                                                               "robot_threads", "machine_rise_mb")},
        })
    return rows


# what ``mrta bench`` shows of a row of :func:`run_bench`: (label, key, format); medians over the runs
FIGURES = (
    ("active ticks/s", "active_ticks_per_s", "{:.0f}"),
    ("robot-ticks on/s", "robot_ticks_per_s", "{:.0f}"),
    ("whole run wall s", "wall_s", "{:.2f}"),
    ("start-up s", "startup_s", "{:.2f}"),
    ("virtual s", "virtual_s", "{:.2f}"),
    ("wall per virtual s", "wall_per_virtual_s", "{:.3f}"),
    ("messages per robot per active tick", "messages_per_robot_tick", "{:.2f}"),
    ("robot MB resident", "robot_rss_mb", "{:.1f}"),
    ("robot MB private", "robot_private_mb", "{:.1f}"),
    ("machine MB in use (rise)", "machine_rise_mb", "{:.0f}"),
    ("launcher+router CPU us per message", "launcher_cpu_us_per_message", "{:.1f}"),
    ("robots' CPU us per robot-tick", "robot_cpu_us_per_robot_tick", "{:.0f}"),
    ("launcher+router CPU us per robot-tick", "launcher_cpu_us_per_robot_tick", "{:.0f}"),
    ("recorder CPU us per robot-tick", "recorder_cpu_us_per_robot_tick", "{:.0f}"),
    ("robot CPU us per robot-tick on", "robot_cpu_us_per_on_tick", "{:.0f}"),
    ("records per robot-tick on", "records_per_on_tick", "{:.2f}"),
)


def table_rows(rows: list[dict]) -> list[list[str]]:
    """The figures of :func:`run_bench`'s rows as a table: one row per figure (its label, then
    its value in each transport's row; "-" where a transport has none)."""
    return [[label, *(fmt.format(r[key]) if r.get(key) is not None else "-" for r in rows)]
            for label, key, fmt in FIGURES]
