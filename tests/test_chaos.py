"""Chaos as a sans-I/O state machine: events in (on_tick, on_reception), actions out.

Frames fed to a node are built by another Chaos instance's ``encode``, so the tests exercise
the real wire layout. The last tests run whole networks in process (node.transport.inproc).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from pathlib import Path

import pytest

from node import scenario as scenario_mod
from node.apps import MaxApp
from node.chaos import HEADER_BYTES, Chaos, RoundState
from node.protocols.membership import view_id
from node.radio import Outcome, Rx
from node.scenario import ChaosConfig
from node.transport import inproc
from node.wire import LISTEN, OFF, TX

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
SEED = 5
N = 4
CFG = ChaosConfig(rounds=3)  # 4 ms slots, 2 s period: 500 slots per round, 127 active
SILENT = Outcome(Rx.SILENCE)


def make(node: int, n: int = N, cfg: ChaosConfig = CFG, rng_seed: int | None = None) -> Chaos:
    return Chaos(node, n, cfg, MaxApp(node, SEED), random.Random(1000 + node if rng_seed is None else rng_seed))


def frame(flags: int, value: int, round_no: int = 0, slot: int = 0, n: int = N, complete: bool = False,
          sender: int = 3, tainted: bool = False, members: int | None = None) -> bytes:
    """A frame as node ``sender`` of an ``n``-node network would put it on the air (in the view
    of ``members``, every node if None)."""
    other = make(sender, n)
    members = (1 << n) - 1 if members is None else members
    st = RoundState(round=round_no, start=0, flags=flags, value=value, joined=True, tx_next=False,
                    complete=complete, members=members, view=view_id(members), tainted=tainted)
    return other.encode(st, slot)


def rx(data: bytes, sender: int = 3) -> Outcome:
    return Outcome(Rx.RX, (sender,), data)


def value(node: int, round_no: int = 0) -> int:
    return MaxApp.value_of(SEED, node, round_no)


def decoded(c: Chaos, data: bytes, round_no: int = 0):
    got = c.decode(data, round_no)
    assert got is not None, "the node's own frame must decode"
    flags, value, chunk, foreign, _tainted = got
    assert not foreign
    assert chunk == 0  # one frame per slot for the max application
    return flags, value


def run_slots(c: Chaos, first: int, last: int, outcome: Outcome | Callable[[int], Outcome] = SILENT) -> list[int]:
    """Drive ticks first..last with ``outcome`` (or ``outcome(tick)``) heard on every listening
    tick, up to the first OFF; return the TX ticks."""
    txs = []
    for t in range(first, last + 1):
        a = c.on_tick(t)
        if a.kind == TX:
            txs.append(t)
        elif a.kind == LISTEN:
            c.on_reception(t, outcome(t) if callable(outcome) else outcome)
        else:
            break
    return txs


# --- start of a round -------------------------------------------------------------------------

def test_initiator_transmits_at_slot_0_with_only_its_own_flag():
    c = make(0)
    a = c.on_tick(0)
    assert a.kind == TX
    assert decoded(make(1), a.frame) == (0b0001, value(0))
    assert a.frame[0] == 0xC5 and len(a.frame) == HEADER_BYTES + 1 + 4


@pytest.mark.parametrize("initiator", [0, 2])
def test_only_the_configured_initiator_transmits_at_slot_0(initiator):
    cfg = ChaosConfig(initiator=initiator)
    kinds = [make(k, cfg=cfg).on_tick(0).kind for k in range(N)]
    assert kinds == [TX if k == initiator else LISTEN for k in range(N)]


@pytest.mark.parametrize("heard", [SILENT, Outcome(Rx.COLLISION), Outcome(Rx.LOST)])
def test_a_node_that_never_hears_a_good_frame_never_transmits(heard):
    c = make(1)
    actions = []
    for t in range(CFG.max_slots):
        a = c.on_tick(t)
        actions.append(a.kind)
        c.on_reception(t, heard)
    assert set(actions) == {LISTEN}
    off = c.on_tick(CFG.max_slots)
    assert off.kind == OFF and off.until == CFG.round_start_tick(1)
    assert c.results[-1]["complete"] is False and c.results[-1]["flags_set"] == 1


def test_a_listener_ignores_garbage_before_joining_and_still_never_transmits():
    c = make(1)
    for t in range(20):
        assert c.on_tick(t).kind == LISTEN
        c.on_reception(t, rx(b"\xff" * 13))
    assert c.st.bad_frames == 20 and not c.st.joined


# --- new information ----------------------------------------------------------------------------

def test_a_reception_with_new_information_leads_to_tx_in_the_next_slot():
    c = make(1)
    assert c.on_tick(0).kind == LISTEN
    c.on_reception(0, rx(frame(0b0001, value(0)), sender=0))
    a = c.on_tick(1)
    assert a.kind == TX
    assert decoded(make(2), a.frame) == (0b0011, max(value(0), value(1)))


def test_a_reception_with_no_new_information_does_not_lead_to_tx():
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b0001, value(0)), sender=0))
    mine = c.on_tick(1).frame
    flags, val = decoded(c, mine)
    assert c.on_tick(2).kind == LISTEN
    c.on_reception(2, rx(frame(flags, val), sender=2))  # exactly what node 1 already holds
    assert c.on_tick(3).kind == LISTEN
    assert (c.st.flags, c.st.value) == (flags, val)


def test_a_reception_lacking_our_flag_is_new_information_for_the_sender():
    # the original Chaos rule: flags that differ in either direction trigger a transmission
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b0001, value(0)), sender=0))
    flags, val = decoded(c, c.on_tick(1).frame)
    c.on_tick(2)
    c.on_reception(2, rx(frame(0b0001, val), sender=0))  # a subset of what node 1 holds
    assert c.on_tick(3).kind == TX
    assert (c.st.flags, c.st.value) == (flags, val)


def test_a_higher_value_with_the_same_flags_is_new_information():
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b0001, 0), sender=0))
    flags, val = decoded(c, c.on_tick(1).frame)
    c.on_tick(2)
    c.on_reception(2, rx(frame(flags, 0xFFFFFFFF), sender=2))
    a = c.on_tick(3)
    assert a.kind == TX and decoded(c, a.frame) == (flags, 0xFFFFFFFF)


# --- timeout ------------------------------------------------------------------------------------

@pytest.mark.parametrize("rng_seed", range(40))
def test_timeout_retransmits_3_to_7_slots_after_own_tx_when_nothing_is_heard(rng_seed):
    c = make(0, rng_seed=rng_seed)
    txs = run_slots(c, 0, 60)
    assert txs[0] == 0
    silent = [b - a - 1 for a, b in zip(txs, txs[1:])]  # listening slots between two transmissions
    assert len(silent) >= 8
    assert all(CFG.timeout_min_slots <= g <= CFG.timeout_max_slots for g in silent), silent


def test_timeout_draws_cover_the_whole_3_to_7_range():
    gaps = set()
    for rng_seed in range(40):
        txs = run_slots(make(0, rng_seed=rng_seed), 0, 60)
        gaps |= {b - a - 1 for a, b in zip(txs, txs[1:])}
    assert gaps == {3, 4, 5, 6, 7}


def test_timeout_follows_the_configured_window():
    cfg = ChaosConfig(timeout_min_slots=10, timeout_max_slots=12)
    txs = run_slots(make(0, cfg=cfg), 0, 100)
    gaps = {b - a - 1 for a, b in zip(txs, txs[1:])}
    assert gaps and gaps <= {10, 11, 12}


def test_timeout_is_drawn_from_the_given_rng_only():
    a = run_slots(make(0, rng_seed=77), 0, 100)
    b = run_slots(make(0, rng_seed=77), 0, 100)
    assert a == b


def test_a_good_reception_cancels_the_timeout():
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b0001, value(0)), sender=0))
    assert c.on_tick(1).kind == TX  # arms the timer for tick 5..9
    flags, val = c.st.flags, c.st.value
    c.on_tick(2)
    c.on_reception(2, rx(frame(flags, val), sender=2))  # good, but nothing new
    # (Chaos concludes a slot's receptions when the next slot begins: the timer is gone then)
    assert run_slots(c, 3, 1 + CFG.timeout_max_slots + 2) == []
    assert c.st.timeout_at is None


def test_a_bad_frame_does_not_cancel_the_timeout():
    c = make(0)
    assert c.on_tick(0).kind == TX
    due = c.st.timeout_at
    assert c.on_tick(1).kind == LISTEN
    c.on_reception(1, rx(b"\x00" * 16))
    assert c.st.bad_frames == 1 and c.st.timeout_at == due
    txs = run_slots(c, 2, 10, outcome=Outcome(Rx.COLLISION))
    assert txs and txs[0] == due


# --- completion and the final flood -------------------------------------------------------------

def _complete_node(cfg: ChaosConfig, n: int = 3):
    """Node 2 of ``n`` receives everything but its own flag at tick 0; returns it after tick 0."""
    c = make(2, n=n, cfg=cfg)
    assert c.on_tick(0).kind == LISTEN
    c.on_reception(0, rx(frame(((1 << n) - 1) & ~0b100, 7, n=n), sender=0))
    assert c.st.complete and c.st.complete_slot == 0
    return c


@pytest.mark.parametrize("n_tx_complete", [1, 2, 5])
def test_completion_then_exactly_n_tx_complete_reception_triggered_tx_then_off(n_tx_complete):
    cfg = ChaosConfig(n_tx_complete=n_tx_complete, echo=False)  # (the original rule)
    c = _complete_node(cfg)
    assert [e["kind"] for e in c.events] == ["round_start", "complete"]
    full = frame(0b111, 99, n=3, complete=True, sender=1)
    tx_ticks, t = [], 1
    while True:
        a = c.on_tick(t)
        if a.kind == OFF:
            break
        if a.kind == TX:
            tx_ticks.append(t)
            assert decoded(c, a.frame)[0] == 0b111
            assert a.frame[7] == 1  # the "complete" header byte
        else:
            c.on_reception(t, rx(full, sender=1))
        t += 1
        assert t < cfg.max_slots, "the final flood never ended"
    assert len(tx_ticks) == n_tx_complete
    assert tx_ticks == list(range(1, 2 * n_tx_complete, 2))  # each reply right after a reception
    assert a.until == cfg.round_start_tick(1)
    assert c.results[-1]["complete"] is True and c.results[-1]["off_slot"] == t
    assert c.events[-1]["kind"] == "off" and c.events[-1]["why"] == "final_flood"
    # OFF for the rest of the round, whatever is heard
    for t2 in range(t, t + 5):
        assert c.on_tick(t2).kind == OFF
        c.on_reception(t2, rx(full, sender=1))
    assert len(c.results) == 1
    # the next round starts over: node 2 is not the initiator, so it listens
    nxt = cfg.round_start_tick(1)
    assert c.on_tick(nxt).kind == LISTEN
    assert c.st.round == 1 and not c.st.complete and c.st.flags == 0b100


def test_timeouts_after_completion_do_not_count_towards_the_final_flood():
    cfg = ChaosConfig(n_tx_complete=2)
    c = _complete_node(cfg)
    full = frame(0b111, 99, n=3, complete=True, sender=1)
    assert c.on_tick(1).kind == TX  # counted: 1
    timeout_txs = run_slots(c, 2, 30)  # nothing heard: only timeouts
    assert len(timeout_txs) >= 3
    assert c.st.n_tx_complete == 1 and c.st.off_slot is None
    t = 31
    while c.on_tick(t).kind != LISTEN:  # skip a timeout that may be due right now
        t += 1
    c.on_reception(t, rx(full, sender=1))
    assert c.on_tick(t + 1).kind == TX  # counted: 2
    assert c.on_tick(t + 2).kind == OFF


def test_a_node_that_completed_by_its_own_merge_floods_until_it_hears_another_complete_frame():
    """It may be the only one that completed (its frames lost): it stops only once it has heard
    a frame holding every member's flag, from a node that completed too (echo)."""
    cfg = ChaosConfig(n_tx_complete=2)
    partial = rx(frame(0b011, 7, n=3, sender=1), sender=1)  # node 1 still lacks node 2's flag
    full = rx(frame(0b111, 7, n=3, complete=True, sender=1), sender=1)
    c = _complete_node(cfg)
    txs = run_slots(c, 1, 199, lambda t: partial if t < 40 else full)
    assert len(txs) > 2 * cfg.n_tx_complete  # every partial frame was answered, past n_tx_complete
    assert 40 < c.st.off_slot < 45  # the echo at tick 40, then one more answer, then off
    assert c.st.echoed and c.events[-1]["why"] == "final_flood"
    # the original rule stops after n_tx_complete answers, echo or not
    c = _complete_node(ChaosConfig(n_tx_complete=2, echo=False))
    txs = run_slots(c, 1, 199, partial)
    assert len(txs) == 2 and c.st.off_slot == 4 and not c.st.echoed


def test_a_node_that_never_hears_an_echo_stays_on_until_max_slots():
    cfg = ChaosConfig(n_tx_complete=2, max_slots=60)
    partial = rx(frame(0b011, 7, n=3, sender=1), sender=1)
    c = _complete_node(cfg)
    run_slots(c, 1, 199, lambda t: partial if t % 3 == 0 else SILENT)
    assert c.st.off_slot == cfg.max_slots and c.events[-1]["why"] == "max_slots"
    assert c.results[-1]["complete"] is True and not c.st.echoed


def test_an_echo_is_a_whole_set_of_the_views_flags_heard_from_a_frame():
    """A frame that completes the node itself is an echo (its sender held every flag); a frame of
    another view, or a tainted one, is not."""
    c = make(2, n=3)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b111, 7, n=3, complete=True, sender=1), sender=1))
    assert c.st.complete and c.st.echoed
    c = _complete_node(ChaosConfig())
    assert not c.st.echoed  # (it completed by merging a frame without its flag)
    c.on_tick(1)
    c.on_tick(2)
    c.on_reception(2, rx(frame(0b111, 7, slot=2, n=3, complete=True, sender=1, tainted=True), sender=1))
    assert not c.st.echoed
    c = _complete_node(ChaosConfig())
    c.on_tick(1)
    c.on_tick(2)
    c.on_reception(2, rx(frame(0b111, 7, slot=2, n=3, complete=True, sender=1, members=0b011), sender=1))
    assert c.st.foreign == 1 and not c.st.echoed  # (a view without node 2)


def test_the_node_completing_last_by_its_own_merge_completes():
    c = make(1, n=2)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b01, value(0), n=2), sender=0))
    assert c.st.complete and c.st.flags == 0b11
    assert c.on_tick(1).kind == TX



class _SetApp:
    """A union of the robots' contributions, sent as two frames a slot: chunk j holds the
    contributors k with k % 2 == j (each a byte)."""
    app_id = 9
    frames_per_slot = 2

    def __init__(self, node: int):
        self.node = node

    def initial(self, round_no: int, now_us: int = 0) -> frozenset:
        return frozenset({self.node})

    def merge(self, local: frozenset, received: frozenset) -> frozenset:
        return local | received

    def encode(self, value: frozenset) -> bytes:
        return bytes(sorted(value))

    def encode_chunk(self, value: frozenset, chunk: int, frames: int) -> bytes:
        return bytes(sorted(k for k in value if k % frames == chunk))

    def decode(self, data: bytes) -> frozenset:
        return frozenset(data)


def _two_frame_packet(sender: int, flags: int, value: frozenset, n: int) -> list[bytes]:
    other = Chaos(sender, n, CFG, _SetApp(sender), random.Random(0))
    full = (1 << n) - 1
    st = RoundState(round=0, start=0, flags=flags, value=value, joined=True, tx_next=False, members=full,
                    view=view_id(full))
    return [other.encode(st, 0, j) for j in range(2)]


def test_a_packet_of_several_frames_counts_only_once_every_frame_of_it_was_heard():
    # node 1 of 2 hears only the second frame of the initiator's packet: its flags say node 0's
    # contribution is in the packet, but it is in the first frame. Counted from that frame,
    # node 1 completed the round without it (and DBTA robots completed rounds with different tables)
    first, second = _two_frame_packet(0, 0b01, frozenset({0}), 2)

    def node1_hearing_only_the_second_frame() -> Chaos:
        c = Chaos(1, 2, CFG, _SetApp(1), random.Random(1))
        assert c.on_tick(0).kind == LISTEN
        c.on_reception(0, Outcome(Rx.LOST))
        assert c.on_tick(1).kind == LISTEN
        c.on_reception(1, rx(second, sender=0))
        return c

    c = node1_hearing_only_the_second_frame()
    assert not c.st.complete and c.st.flags == 0b10 and c.st.value == frozenset({1})
    # a part of a packet does not make a node join: it has nothing to send but its own
    # contribution, whose bids (DBTA) it places at its first whole packet
    assert c.on_tick(2).kind == LISTEN and not c.st.joined
    # the first frame in a later slot (its second lost): the packet is whole now
    c.on_reception(2, rx(first, sender=0))
    assert c.st.complete and c.st.complete_slot == 1 and c.st.value == frozenset({0, 1})
    assert c.on_tick(3).kind == LISTEN
    c.on_reception(3, Outcome(Rx.LOST))
    assert c.on_tick(4).kind == TX  # joined, complete: the final flood
    # who was heard still counts the part of a packet (the membership's evidence of life)
    c = node1_hearing_only_the_second_frame()
    t = 2
    while not c.results:
        if c.on_tick(t).kind == LISTEN:
            c.on_reception(t, SILENT)
        t += 1
    assert c.results[0]["heard"] == [0, 1] and c.results[0]["flags_set"] == 1 and not c.results[0]["complete"]


def test_frames_with_different_flags_are_parts_of_different_packets():
    # chunks from two senders (captures in consecutive ticks): neither packet arrived whole
    c = Chaos(2, 3, CFG, _SetApp(2), random.Random(1))
    a, a2 = _two_frame_packet(0, 0b001, frozenset({0}), 3)
    b1, b = _two_frame_packet(1, 0b011, frozenset({0, 1}), 3)
    assert c.on_tick(0).kind == LISTEN
    c.on_reception(0, rx(a, sender=0))
    assert c.on_tick(1).kind == LISTEN
    c.on_reception(1, rx(b, sender=1))
    assert c.st.flags == 0b100 and not c.st.complete and c.st.value == frozenset({2})
    # the other halves, from anyone and in any slot, make each packet whole
    assert c.on_tick(2).kind == LISTEN
    c.on_reception(2, rx(b1, sender=0))
    assert c.st.flags == 0b111 and c.st.complete and c.st.value == frozenset({0, 1, 2})
    c.on_tick(3)
    c.on_reception(3, rx(a2, sender=0))  # nothing new: a packet of flags it holds
    assert c.st.flags == 0b111 and c.st.value == frozenset({0, 1, 2})

# --- hard cap -----------------------------------------------------------------------------------

@pytest.mark.parametrize("max_slots", [2, 20, 127])
def test_off_at_max_slots(max_slots):
    cfg = ChaosConfig(max_slots=max_slots)
    c = make(0, cfg=cfg)
    kinds = []
    for t in range(max_slots):
        a = c.on_tick(t)
        kinds.append(a.kind)
        if a.kind == LISTEN:
            c.on_reception(t, SILENT)
    assert OFF not in kinds and kinds[0] == TX
    a = c.on_tick(max_slots)
    assert a.kind == OFF and a.until == cfg.round_start_tick(1)
    assert c.events[-1]["why"] == "max_slots" and c.events[-1]["slot"] == max_slots
    assert c.results[-1]["complete"] is False and c.results[-1]["off_slot"] == max_slots


def test_a_round_left_unfinished_is_closed_by_the_next_round_start():
    c = make(1)
    c.on_tick(5)
    c.on_reception(5, SILENT)
    c.on_tick(CFG.round_start_tick(1))  # jumped straight to round 1
    assert [r["round"] for r in c.results] == [0]
    assert c.st.round == 1


def test_round_of_and_round_start_agree_with_uneven_slots():
    cfg = ChaosConfig(slot_us=3000, period_ms=2000, max_slots=100)
    c = make(0, cfg=cfg)
    starts = [cfg.round_start_tick(r) for r in range(4)]
    assert starts == [0, 667, 1334, 2000]
    for r, s in enumerate(starts):
        assert c.round_of(s) == r
        if s:
            assert c.round_of(s - 1) == r - 1


# --- robustness -------------------------------------------------------------------------------

def _bad_frames():
    good = frame(0b0001, 1234)
    return {
        "empty": b"",
        "short": b"\xc5\x01\x00",
        "zeros": b"\x00" * 32,
        "ones": b"\xff" * 127,
        "wrong frame type": b"\xc6" + good[1:],
        "wrong app id": good[:1] + b"\x09" + good[2:],
        "other network size": frame(0b1, 5, n=20),
        "flags beyond n": frame(0b1, 5)[:HEADER_BYTES] + b"\xf1" + frame(0b1, 5)[HEADER_BYTES + 1:],
        "wrong flags length byte": good[:6] + b"\x02" + good[7:],
        "payload too short": good[:-1],
        "payload too long": good + b"\x00",
        "truncated header": good[:HEADER_BYTES - 1],
    }


@pytest.mark.parametrize("name", list(_bad_frames()))
def test_garbage_and_foreign_frames_are_counted_and_ignored(name):
    bad = _bad_frames()[name]
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(bad))
    assert c.st.bad_frames == 1
    assert not c.st.joined and c.st.flags == 0b0010 and c.st.value == value(1)
    assert c.on_tick(1).kind == LISTEN


def test_garbage_does_not_disturb_a_joined_node():
    c = make(1)
    c.on_tick(0)
    c.on_reception(0, rx(frame(0b0001, value(0)), sender=0))
    c.on_tick(1)
    before = (c.st.flags, c.st.value, c.st.timeout_at)
    for t, bad in zip(range(2, 20), _bad_frames().values()):
        if c.on_tick(t).kind == LISTEN:
            c.on_reception(t, rx(bad))
    assert (c.st.flags, c.st.value) == before[:2]
    assert c.st.bad_frames >= 3


def test_random_bytes_never_crash_and_are_counted():
    rnd = random.Random(2024)
    c = make(1)
    c.on_tick(0)
    for i in range(500):
        c.on_reception(0, rx(bytes(rnd.randrange(256) for _ in range(rnd.randrange(0, 128)))))
    assert c.st.bad_frames == 500 and not c.st.joined


def test_bad_frames_are_reported_per_round():
    c = make(1, cfg=ChaosConfig(max_slots=5))
    for t in range(5):
        c.on_tick(t)
        c.on_reception(t, rx(b"junk"))
    c.on_tick(5)
    assert c.results[-1]["bad_frames"] == 5


@pytest.mark.parametrize("frame_round, node_round", [(0, 1), (2, 1), (1, 0)])
def test_a_frame_for_another_round_is_ignored(frame_round, node_round):
    c = make(1)
    start = CFG.round_start_tick(node_round)
    assert c.on_tick(start).kind == LISTEN
    c.on_reception(start, rx(frame(0b0001, 0xFFFFFFFF, round_no=frame_round), sender=0))
    assert c.st.bad_frames == 1 and not c.st.joined and c.st.value == value(1, node_round)
    assert c.on_tick(start + 1).kind == LISTEN


def test_non_rx_outcomes_are_not_counted_as_bad_frames():
    c = make(1)
    for t, kind in enumerate([Rx.SILENCE, Rx.COLLISION, Rx.LOST]):
        c.on_tick(t)
        c.on_reception(t, Outcome(kind))
    assert c.st.bad_frames == 0


# --- two and three state machines joined by a perfect link ----------------------------------------

def _lossless_network(n: int, cfg: ChaosConfig):
    """All nodes hear each other; a tick with several different frames is a collision."""
    nodes = [make(k, n=n, cfg=cfg) for k in range(n)]
    for t in range(cfg.end_tick):
        acts = [c.on_tick(t) for c in nodes]
        sent = {k: a.frame for k, a in enumerate(acts) if a.kind == TX}
        for k, (c, a) in enumerate(zip(nodes, acts)):
            if a.kind != LISTEN:
                continue
            frames = {f for j, f in sent.items() if j != k}
            if not frames:
                c.on_reception(t, SILENT)
            elif len(frames) == 1:
                c.on_reception(t, Outcome(Rx.RX, tuple(j for j in sent if j != k), frames.pop()))
            else:
                c.on_reception(t, Outcome(Rx.COLLISION))
    return nodes


def test_a_fully_connected_network_completes_every_round_and_agrees_on_the_max():
    cfg = ChaosConfig(rounds=2)
    nodes = _lossless_network(3, cfg)
    for c in nodes:
        assert [r["round"] for r in c.results] == [0, 1]
        for r in c.results:
            assert r["complete"], r
            assert r["value"] == MaxApp.expected(SEED, [0, 1, 2], r["round"])


# --- whole networks in process ------------------------------------------------------------------

def _check_all_complete(sc, robots):
    assert len(robots) == sc.n
    nodes = list(range(sc.n))
    for r in robots:
        assert r.done
        res = r.protocol.results
        assert [x["round"] for x in res] == list(range(sc.chaos.rounds))
        for x in res:
            assert x["complete"], (r.id, x)
            assert x["flags_set"] == sc.n
            assert x["value"] == MaxApp.expected(sc.seed, nodes, x["round"])
            assert x["off_slot"] <= sc.chaos.max_slots
        assert r.malformed == 0
        assert sum(x["bad_frames"] for x in res) == 0


def test_inproc_demo_25_nodes_every_node_completes_every_round_and_agrees():
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    assert sc.n == 25
    robots = inproc.run(sc)
    _check_all_complete(sc, robots)
    # a multi-hop grid: completion takes longer than the hop diameter in slots
    slots = [x["complete_slot"] for r in robots for x in r.protocol.results]
    assert min(slots) >= sc.hop_diameter()


def test_inproc_line_scenario_completes_and_agrees():
    sc = scenario_mod.load(SCENARIOS / "line.toml")
    robots = inproc.run(sc)
    _check_all_complete(sc, robots)


def test_inproc_run_is_reproducible():
    sc = scenario_mod.load(SCENARIOS / "line.toml")
    a = [(r.protocol.results, r.shim.rx_log) for r in inproc.run(sc)]
    b = [(r.protocol.results, r.shim.rx_log) for r in inproc.run(sc)]
    assert a == b


def test_inproc_other_seed_still_agrees():
    sc = scenario_mod.load(SCENARIOS / "demo.toml").with_overrides(seed=12345)
    _check_all_complete(sc, inproc.run(sc))


# --- shim level: a crashed node -----------------------------------------------------------------

@pytest.mark.parametrize("victim, tick", [(12, 0), (12, 520), (0, 600)])
def test_a_crashed_node_does_not_hang_the_others_and_survivors_finish(victim, tick):
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    robots = inproc.run(sc, crash={victim: tick})  # raises inproc.Deadlock if anyone hangs
    survivors = [r for r in robots if r.id != victim]
    assert not robots[victim].done
    for r in survivors:
        assert r.done and r.shim.tick == sc.chaos.end_tick
        assert [x["round"] for x in r.protocol.results] == list(range(sc.chaos.rounds))
    # every neighbour of the victim noticed, at the tick its records stopped covering
    listeners = [r for r in survivors if victim in r.neighbours]
    assert listeners
    stop = {r.lost.get(victim) for r in listeners}
    assert len(stop) == 1 and None not in stop and stop.pop() >= tick
    assert all(victim not in r.lost for r in survivors if victim not in r.neighbours)
    # a round whose view still waits for the dead victim cannot complete anywhere; a round that
    # completes after the death has a view without it
    dead_from = robots[victim].shim.tick
    for r in survivors:
        for x in r.protocol.results:
            if sc.chaos.round_start_tick(x["round"]) >= dead_from:
                assert not (x["complete"] and victim in x["members"])
    if tick == 0:  # dead from the start: missing from two rounds (suspect_rounds), then out
        for r in survivors:
            assert [x["complete"] for x in r.protocol.results] == [False, False, True]
            assert r.protocol.results[1]["members"] == list(range(sc.n))
            assert r.protocol.results[2]["members"] == [k for k in range(sc.n) if k != victim]


def test_a_node_crashed_from_the_start_leaves_survivors_agreeing_on_their_own_max():
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    victim = 24  # a corner: its loss does not split the grid
    robots = inproc.run(sc, crash={victim: 0})
    survivors = [r for r in robots if r.id != victim]
    for rnd in range(sc.chaos.rounds):
        vals = {r.protocol.results[rnd]["value"] for r in survivors}
        flags = {r.protocol.results[rnd]["flags_set"] for r in survivors}
        assert vals == {MaxApp.expected(sc.seed, [r.id for r in survivors], rnd)}
        assert flags == {sc.n - 1}
