"""Chaos all-to-all (Landsiedel et al., SenSys 2013) as a sans-I/O slot protocol.

Rules, from the original code (olafland/chaos ``chaos.c``; iot-chalmers/a2-synchrotron):
- Rounds start every period on a known slot; slot 0's transmitter is the initiator, everyone
  else listens and never transmits before its first good reception (it has not joined).
- A packet carries a flags bitfield (one bit per node: "my contribution is in here") and the
  application's payload. On a good reception the node merges (flags OR, payload by the
  application's merge operator) and transmits in the next slot only if there was new
  information: the flags differed in either direction (the original rule) or the merged
  payload differs from the received or the local one (so that merge operators whose payload
  is not a function of the flags, like dynamic bidding, still spread).
- Timeout: after each of its own transmissions a node arms a timer of 3..7 slots, drawn from its
  own seeded stream; a good reception cancels it; if it expires the node retransmits.
- Completion: all flags set. From then on every good reception is answered by a transmission;
  after N_TX_COMPLETE (5) of those (timeouts do not count) the radio goes off for the round.
  This project adds ``echo`` (on by default): the final flood also lasts until the node has
  heard a frame of another member holding every member's flag (its sender completed too). A
  node completes first by merging the last flag it lacked; if its final frames are all lost
  (two neighbours answering the same reception in the same slot, round after round), it was
  the only one to complete, and the others ran the round again without its contribution
  (allocation: a task it set out for given to another robot). Until the echo it goes on
  answering and timing out, up to ``max_slots``.
- Hard cap: ``max_slots`` per round (127 under Cooja in a2-synchrotron); then radio off.
- A packet larger than one frame (``frames_per_slot`` > 1) is sent as that many frames in
  consecutive ticks of one slot; each frame carries the flags and one chunk and is merged as it
  arrives; the decisions above are taken once per slot. That is the cost of a big aggregate.
  The flags say whose contributions are in the whole packet, so a packet's flags count, and its
  value merges, only once every chunk of it has been heard (chunks with the same flags, from
  any slots and senders of the round, are chunks of one packet); a node that has heard only
  parts of packets does not join.

Membership (:mod:`node.protocols.membership`): a round waits for the members of the robot's
*view*, not for every robot. Frames carry the view's id; frames of another view are foreign:
their flags are merged, their payload is not, and the round is tainted (never completes). The
view changes only at round boundaries, from the round's flags.

Frame (the paper's 8-byte header plus the 4-byte view id)::

    0xC5 | app id | round (u16) | slot (u16) | flags length | chunk << 4, 0x02 tainted, 0x01 complete
    view id (u32) | flags (little-endian bit i = node i) | payload (application-encoded)

The application is a :class:`ChaosApp`: initial value per round, merge, encode, decode.
Optional hooks: ``flags_len`` (a fixed flags field, e.g. the paper's 103 bytes),
``wants_round(r, now_us)`` (False: sit this round out, radio off), ``finished(now_us)``
(True: radio off for the rest of the run), ``finish(r, value, complete, now_us)`` (called
when the node's radio goes off for the round; its dict is merged into the round's result),
``on_view(r, members, now_us)`` (the view a round starts with, before ``initial``) and
``on_round_end(r, flags, members, complete, tainted)`` (who was heard, before ``finish``) and
``partial_round(r)`` (True: some members may sleep through round r; the membership only lets
robots in from it) and ``initiates(r, initiator)`` (before ``initial``: whether this node opens
round r, transmitting before it hears anything; its flag goes out in that first frame, so its
whole contribution must be in the initial value. The membership picks the initiator per view,
and after a silent round a node initiates itself, so this is not always the scenario's).
"""

from __future__ import annotations

import random
import struct
from dataclasses import dataclass, field
from typing import Any, Protocol

from .protocols.membership import Membership, MembershipConfig, members_of
from .radio import Outcome, Rx
from .scenario import ChaosConfig
from .shim import Action
from .wire import LISTEN, OFF, TX

FRAME_TYPE = 0xC5
_HDR = struct.Struct(">BBHHBBI")
HEADER_BYTES = _HDR.size  # 12
COMPLETE_BIT, TAINT_BIT = 0x01, 0x02
_LISTEN = Action(LISTEN)  # (immutable: the one listening action, not a new one every slot)


class NotOurs(ValueError):
    """Raised by an application's decode for a well-formed payload of another aggregate (e.g.
    another AATA page): the frame counts like one of another view (flags merged, round tainted)."""


class ChaosApp(Protocol):
    app_id: int

    def initial(self, round_no: int, now_us: int) -> Any: ...
    def merge(self, local: Any, received: Any) -> Any: ...
    def encode(self, value: Any) -> bytes: ...
    def decode(self, data: bytes) -> Any: ...  # raises ValueError on garbage


@dataclass
class RoundState:
    round: int
    start: int
    flags: int
    value: Any
    joined: bool
    tx_next: bool
    complete: bool = False
    complete_slot: int | None = None
    timeout_at: int | None = None
    n_tx_complete: int = 0
    echoed: bool = False  # heard a frame of another member holding every member's flag (or alone)
    final_done: bool = False
    off_slot: int | None = None
    bad_frames: int = 0
    tx_slot: bool = False  # transmitting during the current slot
    frames: list = field(default_factory=list)  # this slot's frames, one per chunk
    slot_flags: int = 0  # state when the slot began, to tell what the slot brought
    slot_value: Any = None
    rx_chunks: dict = field(default_factory=dict)  # chunk -> (flags, value) heard this slot
    members: int = 0  # the view this round waits for (a bitmask)
    view: int = 0  # its id, in every frame
    initiator: int = 0
    tainted: bool = False  # a frame of another view was merged into this round's flags
    heard: bool = False  # any good frame this round (own view or not)
    foreign: int = 0  # frames of another view heard
    rx_foreign: list = field(default_factory=list)  # flags of foreign frames heard this slot
    slot_tainted: bool = False
    seen: int = 0  # flags of every packet heard, whole or in part (who is alive)
    parts: dict = field(default_factory=dict)  # (flags, tainted) -> {chunk: value}: packets heard in part
    slot_whole: bool = False  # a whole packet was merged in this slot


class Chaos:
    def __init__(self, node: int, n_nodes: int, cfg: ChaosConfig, app: ChaosApp, rng: random.Random,
                 membership: MembershipConfig = MembershipConfig()):
        self.node, self.n, self.cfg, self.app, self.rng = node, n_nodes, cfg, app, rng
        self.round_of = cfg.round_of  # (the round whose period holds a tick)
        self.full = (1 << n_nodes) - 1
        self.membership = Membership(node, n_nodes, membership, cfg.initiator)
        self.flags_len = getattr(app, "flags_len", None) or (n_nodes + 7) // 8
        if self.flags_len * 8 < n_nodes:
            raise ValueError(f"{self.flags_len} flag bytes cannot hold {n_nodes} nodes")
        self.fps = getattr(app, "frames_per_slot", 1)  # frames a packet takes (one per tick)
        self.join = getattr(app, "join", app.merge)  # the merge without side effects
        if cfg.max_slots * self.fps >= cfg.period_us // cfg.slot_us:
            raise ValueError(f"{cfg.max_slots} slots of {self.fps} frames do not fit a {cfg.period_ms} ms period")
        self.st: RoundState | None = None
        self.events: list[dict] = []
        self.results: list[dict] = []

    def _event(self, tick: int, kind: str, **kw: Any) -> None:
        st = self.st
        self.events.append({"node": self.node, "tick": tick, "kind": kind, "round": st.round if st else None, **kw})

    # --- frames -------------------------------------------------------------------------------
    def encode(self, st: RoundState, slot: int, chunk: int = 0) -> bytes:
        hdr = _HDR.pack(FRAME_TYPE, self.app.app_id, st.round & 0xFFFF, slot & 0xFFFF, self.flags_len,
                        (chunk << 4) | (COMPLETE_BIT if st.complete else 0) | (TAINT_BIT if st.tainted else 0),
                        st.view)
        body = self.app.encode_chunk(st.value, chunk, self.fps) if self.fps > 1 else self.app.encode(st.value)
        return hdr + st.flags.to_bytes(self.flags_len, "little") + body

    def decode(self, frame: bytes, round_no: int, view: int | None = None) -> tuple[int, Any, int, bool, bool] | None:
        """(flags, value, chunk index, foreign, tainted) of a frame of this round, or None.

        A frame is foreign if its view id is not ``view`` (when given), or if the application
        says its payload belongs to another aggregate (:class:`NotOurs`); its payload is not
        used (value None)."""
        if len(frame) < HEADER_BYTES + self.flags_len:
            return None
        typ, app, rnd, _slot, flen, bits, fview = _HDR.unpack_from(frame)
        if typ != FRAME_TYPE or app != self.app.app_id or rnd != round_no & 0xFFFF or flen != self.flags_len:
            return None
        chunk = bits >> 4
        if chunk >= self.fps:
            return None
        flags = int.from_bytes(frame[HEADER_BYTES:HEADER_BYTES + flen], "little")
        if flags & ~self.full or not flags:
            return None
        tainted = bool(bits & TAINT_BIT)
        if view is not None and fview != view:
            return flags, None, chunk, True, tainted
        try:
            value = self.app.decode(frame[HEADER_BYTES + flen:])
        except NotOurs:
            if not self.membership.cfg.enabled:
                return None  # the original Chaos: just a frame it cannot use
            return flags, None, chunk, True, tainted
        except ValueError:
            return None
        return flags, value, chunk, False, tainted

    # --- the state machine ----------------------------------------------------------------------
    def _start_round(self, r: int, tick: int) -> None:
        mem = self.membership
        init = self.node == mem.initiator()
        now_us = tick * self.cfg.slot_us
        wants = getattr(self.app, "wants_round", None)
        if wants is not None and not wants(r, now_us):
            self.st = RoundState(round=r, start=tick, flags=0, value=None, joined=False, tx_next=False, off_slot=0,
                                 members=mem.mask, view=mem.view, initiator=mem.initiator())
            return
        on_view = getattr(self.app, "on_view", None)
        if on_view is not None:
            on_view(r, mem.mask, now_us)
        initiates = getattr(self.app, "initiates", None)
        if initiates is not None:
            initiates(r, init)
        self.st = RoundState(round=r, start=tick, flags=1 << self.node, value=self.app.initial(r, now_us),
                             joined=init, tx_next=init, members=mem.mask, view=mem.view, initiator=mem.initiator())
        if mem.mask == 1 << self.node:  # (alone in its view: complete, with no one to echo it)
            self.st.complete, self.st.complete_slot, self.st.echoed = True, 0, True
        self._event(tick, "round_start", slot=0, **({"members": members_of(mem.mask)} if mem.mask != self.full else {}))

    def _finish(self, tick: int, why: str) -> None:
        st = self.st
        st.off_slot = (tick - st.start) // self.fps
        heard = st.flags | st.seen  # who is alive: the flags of packets heard in part too
        result = {
            "round": st.round, "complete": st.complete, "complete_slot": st.complete_slot,
            "off_slot": st.off_slot, "off_tick": tick - st.start, "flags_set": bin(st.flags).count("1"),
            "value": st.value, "bad_frames": st.bad_frames,
            "members": members_of(st.members), "view": st.view, "initiator": st.initiator,
            "heard": members_of(heard), "tainted": st.tainted, "foreign": st.foreign,
        }
        ended = getattr(self.app, "on_round_end", None)
        if ended is not None:
            ended(st.round, heard, st.members, st.complete, st.tainted)
        before = self.membership.mask
        partial = getattr(self.app, "partial_round", None)
        after = self.membership.end_round(heard, st.heard, st.complete, st.tainted,
                                          partial=partial is not None and partial(st.round))
        if after != before:
            result["next_members"] = members_of(after)
        finish = getattr(self.app, "finish", None)
        if finish is not None:
            result.update(finish(st.round, st.value, st.complete, tick * self.cfg.slot_us))
        extra = {"allocated": len(result["allocation"])} if "allocation" in result else {}
        known = getattr(self.app, "allocated", None)
        if isinstance(known, dict):  # (allocation: the tasks allocated in this robot's view so far)
            extra["known"] = len(known)
        self._event(tick, "off", slot=st.off_slot, why=why, complete=st.complete, **extra)
        self.results.append(result)

    def _conclude_slot(self, st: RoundState) -> None:
        """What the receptions of the slot that just ended mean (Chaos decides per slot)."""
        got = st.rx_chunks
        foreign = st.rx_foreign
        if not got and not foreign:
            return
        flags_differ = any(rf != st.slot_flags for rf, _ in got.values()) or any(ff != st.slot_flags for ff in foreign)
        learned = st.flags != st.slot_flags or st.value != st.slot_value or st.tainted != st.slot_tainted
        st.rx_foreign = []
        behind = False
        if got and len(got) == self.fps:  # the whole packet arrived: does the sender lack anything we hold?
            union = None
            for j in sorted(got):
                union = got[j][1] if union is None else self.join(union, got[j][1])
            behind = union != st.value
        st.rx_chunks = {}
        if self.fps > 1 and not st.joined and not st.slot_whole and not foreign:
            return  # only parts of packets: a node joins (and bids) on a whole packet
        st.slot_whole = False
        st.joined = True
        st.timeout_at = None  # a good reception cancels the timeout
        if st.complete or flags_differ or learned or behind:
            st.tx_next = True

    def on_tick(self, tick: int) -> Action:
        r = self.round_of(tick)
        start = self.cfg.round_start_tick(r)
        if r >= self.cfg.rounds:
            return Action(OFF, until=tick + 1)
        if self.st is None or self.st.round != r:
            if self.st is not None and self.st.off_slot is None:
                self._finish(tick, "period")
            self._start_round(r, start)
        st = self.st
        slot, chunk = divmod(tick - start, self.fps)
        if chunk == 0 and st.off_slot is None:
            self._conclude_slot(st)
            if st.final_done:
                self._finish(tick, "final_flood")
            elif slot >= self.cfg.max_slots:
                self._finish(tick, "max_slots")
            else:
                timed_out = st.timeout_at is not None and slot >= st.timeout_at
                st.tx_slot = st.tx_next or timed_out
                if st.tx_slot:
                    counted = st.tx_next and st.complete
                    st.tx_next = False
                    # retransmit after 3..7 silent listening slots following this transmission
                    st.timeout_at = slot + 1 + self.rng.randint(self.cfg.timeout_min_slots, self.cfg.timeout_max_slots)
                    if counted:
                        st.n_tx_complete += 1
                        st.final_done = st.n_tx_complete >= self.cfg.n_tx_complete and \
                            (st.echoed or not self.cfg.echo)
                    st.frames = [self.encode(st, slot, j) for j in range(self.fps)]
                st.slot_flags, st.slot_value, st.slot_tainted = st.flags, st.value, st.tainted
        if st.off_slot is not None:
            done = getattr(self.app, "finished", None)
            if done is not None and done(tick * self.cfg.slot_us):
                return Action(OFF, until=self.cfg.end_tick)
            return Action(OFF, until=self.cfg.round_start_tick(r + 1))
        if st.tx_slot:
            return Action(TX, st.frames[chunk])
        return _LISTEN

    def _assemble(self, st: RoundState, rf: int, rv: Any, chunk: int, tainted: bool) -> Any:
        """A packet of several frames: the whole packet of flags ``rf`` once every chunk of it has
        been heard (in any slots, from any senders), else None.

        A frame's flags say whose contributions are in the sender's whole packet, and one chunk
        holds only a part of them. Counted from one chunk, a robot completed rounds without the
        entries of the chunks it lost, and robots that completed one round held different tables
        (DBTA_3..5 on the 2-entry layout under frame loss). So flags count, and values merge,
        only for a whole packet. The packets of one round with the same flags are the same
        packet: a value merges only whole packets, and each robot's own contribution is fixed
        before its first frame, so a value is the merge of the contributions its flags name.
        (A tainted packet may name robots whose contributions it lacks: its chunks are kept apart.)"""
        st.seen |= rf
        if not tainted and rf | st.flags == st.flags:
            return None  # nothing in it I do not hold
        parts = st.parts.setdefault((rf, tainted), {})
        parts[chunk] = rv
        if len(parts) < self.fps:
            return None
        del st.parts[(rf, tainted)]
        whole = parts[0]
        for j in range(1, self.fps):
            whole = self.join(whole, parts[j])
        st.slot_whole = True
        return whole

    def on_reception(self, tick: int, out: Outcome) -> None:
        st = self.st
        if st is None or st.off_slot is not None or out.kind != Rx.RX:
            return
        got = self.decode(out.frame, st.round, st.view)
        if got is None:
            st.bad_frames += 1
            return
        rf, rv, chunk, foreign, tainted = got
        st.heard = True
        if foreign:  # another view: its flags say who is alive, its payload is not ours
            st.flags |= rf
            st.foreign += 1
            st.tainted = True
            st.rx_foreign.append(rf)
            return
        st.rx_chunks[chunk] = (rf, rv)
        st.tainted = st.tainted or tainted
        if not tainted and rf & st.members == st.members:
            st.echoed = True  # (its sender completed: it holds every contribution)
        if self.fps > 1:
            rv = self._assemble(st, rf, rv, chunk, tainted)
            if rv is None:
                return
        st.value = self.app.merge(st.value, rv)
        st.flags |= rf
        if not st.complete and not st.tainted and st.flags & st.members == st.members:
            st.complete, st.complete_slot = True, (tick - st.start) // self.fps
            self._event(tick, "complete", slot=st.complete_slot)
