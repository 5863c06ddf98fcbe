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
