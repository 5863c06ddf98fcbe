"""What the study and measurement scripts (``python -m analysis.<study>``) share with the
``mrta`` commands: counts and seconds checked by argparse (a usage error, exit 2), and project
errors as one line instead of a traceback."""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import Callable


def count(lo: int = 1, hi: int = 1_000_000) -> Callable[[str], int]:
    """An argparse type: an integer in lo..hi."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {v}")
        return v
    return parse


def seconds(hi: float = 86_400.0) -> Callable[[str], float]:
    """An argparse type: seconds > 0 and <= hi (finite)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
        if not (math.isfinite(v) and 0 < v <= hi):
            raise argparse.ArgumentTypeError(f"expected seconds > 0 and <= {hi:g}, got {text}")
        return v
    return parse


def counts(text: str) -> list[int]:
    """An argparse type: comma-separated integers >= 1 (task counts)."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers, comma-separated (e.g. 20,60,140), got {text!r}") from None
    if not out or min(out) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, comma-separated, got {text!r}")
    return out


def cases(first: int, n: int, check: Callable[[int], tuple[str, str]], listed: Callable[[str], bool],
          where: Callable[[int], object]) -> dict[str, int]:
    """Cases ``first`` .. ``first + n - 1`` of a random search: ``check(i)`` gives (outcome,
    detail); those ``listed`` are printed with ``where(i)`` (the case's file), progress goes to
    stderr every 25, and the tally of outcomes is returned (and printed, one line)."""
    tally: dict[str, int] = {}
    for i in range(first, first + n):
        what, detail = check(i)
        tally[what] = tally.get(what, 0) + 1
        if listed(what):
            print(f"case {i} ({where(i)}): {what}: {detail}", flush=True)
        if (i - first + 1) % 25 == 0 or i - first + 1 == n:
            print(f"... {i - first + 1} of {n} cases", file=sys.stderr, flush=True)
    print(", ".join(f"{k} {v}" for k, v in sorted(tally.items())))
    return tally


def run(main: Callable[[], int | None]) -> None:
    """Run a study's ``main``: its exit code, or one line and exit 2 for a scenario, option or
    file it cannot use (exit 1 for a file or folder the system refuses)."""
    from node.errors import os_error_line
    from node.scenario import ScenarioError

    from .sweep import SweepError

    try:
        code = main()
    except (ScenarioError, SweepError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except OSError as e:
        print(os_error_line(e), file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    except BrokenPipeError:  # (its output piped into head: the reader has gone, nothing to say)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)
    sys.exit(code or 0)
