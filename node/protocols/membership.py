"""Who a Chaos round waits for: a membership agreed over the radio, sans-I/O.

Original Chaos completes a round when the flags of *every* node are set, so one dead node stops
every round for good. A2-Synchrotron (Al Nahas et al., SenSys 2017; iot-chalmers/a2-synchrotron,
``service/joinleave/join.c``) lets nodes join: a fixed initiator collects the ids of nodes
without an index in join rounds (a ``join`` bit in every packet header, OR-merged, asks for one)
and commits the list; it has no leave (its ``leave`` header bit is a TODO) and its 2PC never
decides on a missing flag inside a round, only at the round's end (timeout). Crystal and Mixer
have no membership at all; a vanished node is simply silent (Crystal counts silent slots before
it sleeps). We keep what carries over (decisions only at round boundaries, flags as the evidence,
a header bit OR-merged through the round, a node with no memory simply rejoins) and make it
leaderless, because the initiator can die too:

- A robot's *view* is a set of robot ids; its id is a 32-bit hash of the set, carried in every
  Chaos frame. The view for round r is fixed when round r starts.
- Frames of another view are *foreign*: their flags are still OR-merged (the flags now say "alive
  and in this round"), but not their payload, and the round becomes *tainted* (a header bit,
  OR-merged like the flags). A round completes for a robot when the flags of every member of its
  view are set and the round is not tainted. So every flag in a complete robot's packet arrived
  through frames of its own view: every member used the same view, and everyone who completes
  a round agrees on the membership it used. Two robots that complete round r with different
  views have disjoint member sets (separate partitions).
- At a round's end (the only moment a view changes): complete -> keep the view. Incomplete,
  having heard frames -> every robot whose flag this robot holds (any view) is in: a robot
  that (re)joins or a healed partition comes in; a member whose flag was missing from
  ``suspect_rounds`` incomplete rounds in a row is out (2 by default: a death costs two
  rounds, while a flood that missed one robot once changes nobody's view; with 1 such a glitch
  split the views and cost two rounds). In a connected component where the floods reach
  everyone, all robots derive the same view and the next round completes; where views still
  differ, the frames are foreign to each other, the round is tainted for all, and the views
  grow to the union of who was heard, which is the same everywhere once the flood has spread.
- A robot that completed a round and then heard a foreign frame (the round's end says tainted)
  changes its view like an incomplete one: it keeps what it completed, and its view still
  follows the flags (a component of one completes every round at once, and must still merge).
- Nobody transmits in a round without an initiator. The initiator of a view is its lowest id
  (the scenario's initiator for the full view). A robot that heard nothing at all in a round
  (the initiator died, or it is cut off) initiates the next rounds itself until one completes:
  all robots that heard silence do, their frames collide at first and Chaos's random 3..7-slot
  timeouts spread them; a member missing from such a round is out at once (the silence was
  the first round of evidence).
  After ``isolation_rounds`` silent rounds in a row a robot is alone: its view becomes just
  itself (a component of one).
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import rng


@dataclass(frozen=True)
class MembershipConfig:
    enabled: bool = True  # False: the original Chaos, every round waits for every robot
    suspect_rounds: int = 2
    isolation_rounds: int = 3
    watch_every_rounds: int = 10  # allocation over: still one round in this many (0: radio off for good)


def view_id(mask: int) -> int:
    """The 32-bit id of a member set (a bitmask over robot ids, any size: hashed 64 bits at a time)."""
    chunks = []
    while True:
        chunks.append(mask & 0xFFFFFFFFFFFFFFFF)
        mask >>= 64
        if not mask:
            break
    return rng.mix64("view", len(chunks), *chunks) & 0xFFFFFFFF


def members_of(mask: int) -> list[int]:
    out, i = [], 0
    while mask:
        if mask & 1:
            out.append(i)
        mask >>= 1
        i += 1
    return out


def mask_of(ids) -> int:
    m = 0
    for i in ids:
        m |= 1 << i
    return m


class Membership:
    """One robot's view, updated at round boundaries from what the round brought."""

    def __init__(self, node: int, n: int, cfg: MembershipConfig = MembershipConfig(), initiator: int = 0):
        self.node, self.n, self.cfg = node, n, cfg
        self.full = (1 << n) - 1
        self.mask = self.full
        self.base_initiator = initiator  # the scenario's initiator leads the full view
        self.silent = 0  # rounds in a row with nothing heard
        self.self_start = False  # a silent round since the last complete one: initiate rounds myself
        self.missing: dict[int, int] = {}  # member -> incomplete rounds in a row without its flag

    @property
    def view(self) -> int:
        return view_id(self.mask) if self.cfg.enabled else 0

    def initiator(self) -> int:
        """Who starts the next round: the scenario's initiator in the full view, else the view's
        lowest id; after a round in which this robot heard nothing, this robot itself."""
        if self.self_start:
            return self.node
        if self.mask == self.full:
            return self.base_initiator
        return members_of(self.mask)[0]

    def end_round(self, flags: int, heard: bool, complete: bool, tainted: bool, partial: bool = False) -> int:
        """The view for the next round; returns it (a mask). ``partial``: a round that some
        members may have slept through (the round after a failed watch round): who was heard
        comes in, and nothing else is concluded from it (neither absence nor silence)."""
        if not self.cfg.enabled:
            return self.mask
        me = 1 << self.node
        if complete and not tainted:
            self.silent, self.missing, self.self_start = 0, {}, False
            return self.mask
        if partial:
            if heard:
                self.mask |= (flags | me) & self.full
            return self.mask
        if complete:
            self.self_start = False
        if not heard:
            self.silent += 1
            self.self_start = True
            if self.silent >= self.cfg.isolation_rounds:
                self.mask, self.silent, self.missing = me, 0, {}
            return self.mask
        self.silent = 0
        heard_mask = (flags | me) & self.full
        keep = self.mask | heard_mask  # a robot heard (in any view) is in: joins, heals
        # after a silent round (the view's initiator is gone) the view must change anyway: who
        # is missing from the round the robots started themselves is out at once
        need = 1 if self.self_start else self.cfg.suspect_rounds
        for j in members_of(self.mask & ~heard_mask):
            self.missing[j] = self.missing.get(j, 0) + 1
            if self.missing[j] >= need:
                keep &= ~(1 << j)
                del self.missing[j]
        for j in members_of(heard_mask):
            self.missing.pop(j, None)
        self.mask = keep
        return self.mask
