"""Tasks of a scenario: where they are and when they become known (the paper's patterns).

Area 1000 m x 1000 m, positions uniform at random (seeded); the discovery interval is
2000 ms (Mahato et al., section 4.3):
- ``static``: every task known at time 0;
- ``continuous``: about ``per_interval`` (4) new tasks at every interval (uniformly one fewer,
  as many, or one more);
- ``spiking``: repeating sets of 5 intervals: 1 or 2 tasks after each of the first three,
  ``spike`` (8) after each of the next two;
- ``explicit``: positions (and arrival times) given inline or in a JSON file, so that a
  published layout can be rerun or another allocator compared on identical inputs.
Batch k arrives at k x interval, k = 0, 1, ...
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from . import rng

PATTERNS = ("static", "continuous", "spiking", "explicit")


class Task(NamedTuple):
    id: int
    x_m: float
    y_m: float
    arrival_us: int


@dataclass(frozen=True)
class TasksConfig:
    count: int = 0
    pattern: str = "static"
    area_m: tuple[float, float] = (1000.0, 1000.0)
    interval_ms: int = 2000
    per_interval: int = 4
    spike: int = 8
    positions_m: tuple[tuple[float, float], ...] = ()
    arrivals_s: tuple[float, ...] = ()
    file: str = ""


def batch_sizes(cfg: TasksConfig, seed: int) -> list[int]:
    sizes, left, k = [], cfg.count, 0
    while left > 0:
        if cfg.pattern == "static":
            n = left
        elif cfg.pattern == "continuous":
            n = max(1, cfg.per_interval - 1 + int(rng.uniform(seed, "continuous", k) * 3))
        else:  # spiking
            n = (1 + int(rng.uniform(seed, "spiking", k) * 2)) if k % 5 < 3 else cfg.spike
        n = min(n, left)
        sizes.append(n)
        left -= n
        k += 1
    return sizes


SIDE_FILE_LIMIT = 64 << 20  # bytes: a scenario, or a file it names (tasks.file, robots.file)


def read_side_file(path: Path, limit: int = SIDE_FILE_LIMIT) -> str:
    """The text of a regular file of at most ``limit`` bytes (OSError or ValueError if not). A
    FIFO or a device named as a scenario's file hung the loader or filled the memory."""
    import os
    import stat

    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # (a FIFO: no wait for a writer)
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ValueError("a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError("not a regular file (a device, FIFO or socket)")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"larger than {limit >> 20} MiB")
    try:
        return data.decode("utf-8").removeprefix("\ufeff")  # (a BOM: saved by a Windows editor)
    except UnicodeDecodeError as e:
        raise ValueError(f"byte {e.start} is not UTF-8: binary data?") from None


def load_task_file(path: Path) -> tuple[list[tuple[float, float]], list[float]]:
    """Positions and arrival times from a task file (JSON: a list of [x, y] or
    [x, y, arrival_s], or {"tasks": [...]})."""
    data = json.loads(read_side_file(path))
    if isinstance(data, dict):
        if set(data) != {"tasks"}:
            raise ValueError(f"an object with one key, 'tasks', got keys {sorted(data)}")
        data = data["tasks"]
    if not isinstance(data, list):
        raise ValueError(f"a list of tasks, got {type(data).__name__}")
    pos, arr = [], []
    for i, item in enumerate(data):
        if isinstance(item, dict):
            if not {"x_m", "y_m"} <= set(item) <= {"x_m", "y_m", "arrival_s"}:
                raise ValueError(f"task {i}: keys x_m, y_m and (optional) arrival_s, got {sorted(item)}")
            x, y, a = item["x_m"], item["y_m"], item.get("arrival_s", 0.0)
        elif isinstance(item, list) and len(item) in (2, 3):
            x, y, a = item[0], item[1], (item[2] if len(item) > 2 else 0.0)
        else:
            raise ValueError(f"task {i}: [x, y] or [x, y, arrival_s], got {item!r}")
        for name, v, lo, hi in (("x_m", x, -1e6, 1e6), ("y_m", y, -1e6, 1e6), ("arrival_s", a, 0.0, 1e7)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"task {i}: {name} {v!r} is not a number in {lo:g}..{hi:g}")
        pos.append((float(x), float(y)))
        arr.append(float(a))
    return pos, arr


def load_explicit(cfg: TasksConfig, base: Path | None) -> tuple[list[tuple[float, float]], list[float]]:
    """Positions and arrival times from the scenario, or from ``file`` if the scenario holds none
    (the loader writes a file's tasks into the scenario: see node.scenario.parse)."""
    if cfg.positions_m or not cfg.file:
        return list(cfg.positions_m), list(cfg.arrivals_s)
    path = Path(cfg.file)
    if base is not None and not path.is_absolute():
        path = base / path
    return load_task_file(path)


def generate(cfg: TasksConfig, seed: int, base: Path | None = None) -> list[Task]:
    if cfg.pattern == "explicit":
        pos, arr = load_explicit(cfg, base)
        arr = arr or [0.0] * len(pos)
        return [Task(i, x, y, int(round(a * 1e6))) for i, ((x, y), a) in enumerate(zip(pos, arr))]
    w, h = cfg.area_m
    tasks, tid = [], 0
    for k, n in enumerate(batch_sizes(cfg, seed)):
        for _ in range(n):
            tasks.append(Task(tid, rng.uniform(seed, "task", tid, 0) * w, rng.uniform(seed, "task", tid, 1) * h,
                              k * cfg.interval_ms * 1000))
            tid += 1
    return tasks
