"""Chaos applications: what a round aggregates, as a merge operator.

``max`` is the canonical Chaos application (network-wide maximum, a2-synchrotron ``lib/max``):
every robot draws a 32-bit value per round from its own seeded stream; the merge keeps the
larger. After a complete round every node holds the maximum of all values.
"""

from __future__ import annotations

import struct

from . import rng

_U32 = struct.Struct(">I")


class MaxApp:
    app_id = 1
    name = "max"

    def __init__(self, node: int, seed: int):
        self.node, self.seed = node, seed

    @staticmethod
    def value_of(seed: int, node: int, round_no: int) -> int:
        return rng.mix64(seed, "max-value", round_no, node) & 0xFFFFFFFF

    def initial(self, round_no: int, now_us: int = 0) -> int:
        return self.value_of(self.seed, self.node, round_no)

    def merge(self, local: int, received: int) -> int:
        return local if local >= received else received

    def encode(self, value: int) -> bytes:
        return _U32.pack(value)

    def decode(self, data: bytes) -> int:
        if len(data) != 4:
            raise ValueError("max payload is 4 bytes")
        return _U32.unpack(data)[0]

    @classmethod
    def expected(cls, seed: int, nodes: list[int], round_no: int) -> int:
        """What a complete round must agree on (for checks and summaries)."""
        return max(cls.value_of(seed, k, round_no) for k in nodes)


def make_app(scenario, node: int, pos, bid_override=None):
    """The Chaos application a scenario asks for, for robot ``node`` at ``pos``."""
    if scenario.chaos.app == "alloc":
        from . import allocapp

        return allocapp.make(scenario, node, pos, node == scenario.chaos.initiator, bid_override)
    return MaxApp(node, scenario.seed)


APPS = {"max": MaxApp}
