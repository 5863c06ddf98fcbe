"""Explicit, reproducible randomness.

Every random draw in the project comes from a stream named by integers and strings:
``stream(seed, "chaos", node)`` or ``uniform(seed, "rx", tick, receiver)``. The mixing is
SplitMix64 (Steele, Lea, Flood 2014), so a draw depends only on its name, never on call order,
process, transport or Python's hash randomisation. Protocol code never touches the global
``random`` module.
"""

from __future__ import annotations

import random
import zlib

MASK64 = (1 << 64) - 1


def _splitmix(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def _key(k: int | str) -> int:
    if isinstance(k, str):
        return zlib.crc32(k.encode()) | (1 << 40)
    return int(k) & MASK64


def mix64(*keys: int | str) -> int:
    """A 64-bit hash of the keys, stable across processes and runs."""
    h = 0x6A09E667F3BCC908
    for k in keys:
        h = _splitmix(h ^ _key(k))
    return h


def uniform(*keys: int | str) -> float:
    """A float in [0, 1) determined by the keys alone."""
    return (mix64(*keys) >> 11) * (1.0 / (1 << 53))


def stream(*keys: int | str) -> random.Random:
    """An independent ``random.Random`` seeded from the keys (for sequential draws)."""
    return random.Random(mix64(*keys))
