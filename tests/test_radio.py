"""Physics of node.radio.resolve: unit cases and hypothesis properties.

The receiver sits at the origin unless a test says otherwise. Expected powers are computed
here, independently, from the log-distance law in the module docstring:
P_rx = P_tx - PL(d0) - 10 n log10(d / d0) (no shadowing unless a test turns it on).
Every property runs derandomized, so the suite is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from node import radio
from node.radio import SILENCE, FrameTooLong, Outcome, RadioModel, Rx, Tx, resolve

SEED = 11
TICK = 42
RX_ID = 0
ORIGIN = (0.0, 0.0)

UDG = RadioModel()  # udg, range 25 m, interference 35 m, 0 dBm, capture 3 dB
LOGD = RadioModel(model="logdistance")  # sensitivity -95 dBm, interference floor -100 dBm

props = settings(derandomize=True, max_examples=150, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


# --- independent reference formulas -----------------------------------------------------------

def p_rx_dbm(m: RadioModel, d_m: float, p_tx_dbm: float | None = None) -> float:
    p_tx = m.tx_power_dbm if p_tx_dbm is None else p_tx_dbm
    return p_tx - m.pathloss_d0_db - 10.0 * m.pathloss_exponent * math.log10(max(d_m, m.d0_m) / m.d0_m)


def mw(dbm: float) -> float:
    return 10.0 ** (dbm / 10.0)


def sinr_db(m: RadioModel, signal_mw: float, others_mw: float) -> float:
    """The module's law: udg decides decodability by distance, so noise counts only in logdistance."""
    noise = mw(m.noise_floor_dbm) if m.model == "logdistance" else 0.0
    return 10.0 * math.log10(signal_mw / (noise + others_mw)) if noise + others_mw > 0 else math.inf


def tx_at(sender: int, d_m: float, frame: bytes, angle: float = 0.0, power: float = 0.0) -> Tx:
    return Tx(sender, d_m * math.cos(angle), d_m * math.sin(angle), power, frame)


def dist(t: Tx, pos=ORIGIN) -> float:
    return math.hypot(t.x_m - pos[0], t.y_m - pos[1])


def interferes_ref(m: RadioModel, t: Tx) -> bool:
    if m.model == "udg":
        return dist(t) <= m.interference_range_m
    return p_rx_dbm(m, dist(t), t.power_dbm) >= m.interference_floor_dbm


# --- strategies -------------------------------------------------------------------------------

FRAMES = st.sampled_from([b"A", b"BB", b"CCC", b"\x00" * 20])
ANGLES = st.floats(0.0, 2 * math.pi, allow_nan=False)


def txs_strategy(d_lo: float, d_hi: float, frames=FRAMES, max_size: int = 8):
    """Up to ``max_size`` transmissions from distinct senders 1..40 at distances in [d_lo, d_hi]."""
    one = st.tuples(st.floats(d_lo, d_hi, allow_nan=False), ANGLES, frames)
    return st.lists(st.tuples(st.integers(1, 40), one), min_size=1, max_size=max_size,
                    unique_by=lambda p: p[0]).map(
        lambda items: [tx_at(s, d, f, a) for s, (d, a, f) in items])


# --- out of range -----------------------------------------------------------------------------

@props
@given(txs=txs_strategy(UDG.range_m + 0.01, 60.0))
def test_udg_senders_beyond_range_are_never_decoded(txs):
    out = resolve(UDG, SEED, TICK, RX_ID, ORIGIN, txs)
    assert out.kind != Rx.RX
    assert out.senders == () and out.frame == b""


@props
@given(txs=txs_strategy(0.0, 60.0))
def test_udg_a_decoded_frame_was_sent_by_someone_in_range(txs):
    out = resolve(UDG, SEED, TICK, RX_ID, ORIGIN, txs)
    if out.kind == Rx.RX:
        assert any(t.frame == out.frame and dist(t) <= UDG.range_m for t in txs)


@props
@given(near=st.lists(st.tuples(st.integers(1, 20), st.floats(0.0, UDG.interference_range_m, allow_nan=False),
                               ANGLES, FRAMES), max_size=6, unique_by=lambda p: p[0]),
       far=txs_strategy(UDG.interference_range_m + 0.01, 500.0),
       tick=st.integers(0, 10_000))
def test_udg_senders_beyond_interference_range_change_nothing(near, far, tick):
    near_txs = [tx_at(s, d, f, a) for s, d, a, f in near]
    far_txs = [t._replace(sender=t.sender + 100) for t in far]
    assert resolve(UDG, SEED, tick, RX_ID, ORIGIN, far_txs) == SILENCE
    assert (resolve(UDG, SEED, tick, RX_ID, ORIGIN, near_txs + far_txs)
            == resolve(UDG, SEED, tick, RX_ID, ORIGIN, near_txs))


def _logd_distance_for(m: RadioModel, p_dbm: float) -> float:
    """The distance at which a 0 dBm sender is received at ``p_dbm`` (inverse log-distance law)."""
    return m.d0_m * 10.0 ** ((m.tx_power_dbm - m.pathloss_d0_db - p_dbm) / (10.0 * m.pathloss_exponent))


LOGD_SENS_D = _logd_distance_for(LOGD, LOGD.sensitivity_dbm)  # ~68.1 m
LOGD_FLOOR_D = _logd_distance_for(LOGD, LOGD.interference_floor_dbm)  # 100 m


def test_logdistance_reference_distances_are_what_the_formula_says():
    assert p_rx_dbm(LOGD, LOGD_SENS_D) == pytest.approx(-95.0)
    assert p_rx_dbm(LOGD, LOGD_FLOOR_D) == pytest.approx(-100.0)
    assert LOGD_SENS_D == pytest.approx(68.13, abs=0.01)


@props
@given(txs=txs_strategy(LOGD_SENS_D * 1.001, 300.0))
def test_logdistance_below_sensitivity_is_never_decoded(txs):
    out = resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, txs)
    assert out.kind != Rx.RX


@props
@given(txs=txs_strategy(0.0, 150.0))
def test_logdistance_a_decoded_frame_had_a_sender_above_sensitivity(txs):
    out = resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, txs)
    if out.kind == Rx.RX:
        assert any(t.frame == out.frame and p_rx_dbm(LOGD, dist(t)) >= LOGD.sensitivity_dbm for t in txs)


@props
@given(near=txs_strategy(0.0, LOGD_FLOOR_D * 0.999, max_size=5),
       far=txs_strategy(LOGD_FLOOR_D * 1.001, 1000.0, max_size=5))
def test_logdistance_senders_below_interference_floor_change_nothing(near, far):
    far_txs = [t._replace(sender=t.sender + 100) for t in far]
    assert resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, far_txs) == SILENCE
    assert (resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, near + far_txs)
            == resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, near))


def test_logdistance_between_sensitivity_and_floor_is_lost_not_silence():
    out = resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, [tx_at(1, 80.0, b"A")])
    assert out.kind == Rx.LOST


@pytest.mark.parametrize("d_m", [85.0, 99.0])
def test_udg_lone_sender_inside_a_long_range_is_decoded(d_m):
    m = RadioModel(range_m=100.0, interference_range_m=120.0)
    out = resolve(m, SEED, TICK, RX_ID, ORIGIN, [tx_at(1, d_m, b"A")])
    assert out == Outcome(Rx.RX, (1,), b"A", False)


# --- at most one frame per receiver per tick ----------------------------------------------------

@props
@given(txs=txs_strategy(0.0, 40.0, max_size=10), model=st.sampled_from([UDG, LOGD]))
def test_at_most_one_frame_and_its_senders_all_sent_it(txs, model):
    out = resolve(model, SEED, TICK, RX_ID, ORIGIN, txs)
    by_sender = {t.sender: t.frame for t in txs}
    if out.kind == Rx.RX:
        assert isinstance(out.frame, bytes) and out.frame in by_sender.values()
        assert out.senders, "a decoded frame has at least one sender"
        assert list(out.senders) == sorted(set(out.senders))
        assert all(by_sender[s] == out.frame for s in out.senders)
        rivals = [t for t in txs if t.frame != out.frame and interferes_ref(model, t)]
        assert out.captured == bool(rivals)
    else:
        assert out.senders == () and out.frame == b"" and not out.captured


# --- constructive interference ------------------------------------------------------------------

@props
@given(txs=txs_strategy(0.0, UDG.range_m * 0.999, frames=st.just(b"\x01same frame\x02"), max_size=20))
def test_udg_identical_frames_never_collide(txs):
    out = resolve(UDG, SEED, TICK, RX_ID, ORIGIN, txs)
    assert out == Outcome(Rx.RX, tuple(sorted(t.sender for t in txs)), b"\x01same frame\x02", False)


@props
@given(txs=txs_strategy(0.0, LOGD_SENS_D, frames=st.just(b"payload"), max_size=20))
def test_logdistance_identical_frames_never_collide(txs):
    out = resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, txs)
    assert out == Outcome(Rx.RX, tuple(sorted(t.sender for t in txs)), b"payload", False)


def test_identical_frames_combine_their_power_against_a_differing_frame():
    # B alone at 10 m beats A alone at 12 m by 2.4 dB (< 3 dB): a collision. Four copies of A
    # at 12 m add 6 dB, so A is now stronger and must capture if its SINR clears 3 dB.
    one_a = [tx_at(1, 12.0, b"A"), tx_at(9, 10.0, b"B", angle=math.pi)]
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, one_a).kind == Rx.COLLISION
    a_mw = 4 * mw(p_rx_dbm(UDG, 12.0))
    b_mw = mw(p_rx_dbm(UDG, 10.0))
    assert sinr_db(UDG, a_mw, b_mw) >= UDG.capture_db  # guards the test's own arithmetic
    many_a = [tx_at(s, 12.0, b"A", angle=0.3 * s) for s in (1, 2, 3, 4)] + [tx_at(9, 10.0, b"B", angle=math.pi)]
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, many_a) == Outcome(Rx.RX, (1, 2, 3, 4), b"A", True)


def test_ci_reliability_falls_with_the_number_of_transmitters():
    m = replace(UDG, ci_loss_per_extra_tx=0.2)  # 5 senders: reliability 1 - 0.2 * 4 = 0.2
    five = [tx_at(s, 10.0, b"X", angle=s) for s in range(1, 6)]
    one = five[:1]
    ok_five = sum(resolve(m, SEED, t, RX_ID, ORIGIN, five).kind == Rx.RX for t in range(400))
    ok_one = sum(resolve(m, SEED, t, RX_ID, ORIGIN, one).kind == Rx.RX for t in range(400))
    assert ok_one == 400
    assert 40 <= ok_five <= 120  # ~80 expected of 400 draws
    lost = {resolve(m, SEED, t, RX_ID, ORIGIN, five).kind for t in range(400)}
    assert lost == {Rx.RX, Rx.LOST}


# --- capture ------------------------------------------------------------------------------------

@pytest.mark.parametrize("d_strong, d_weak, capture_db, decoded", [
    (5.0, 20.0, 3.0, True),    # ~18 dB apart
    (10.0, 12.0, 3.0, False),  # 30 log10(1.2) = 2.38 dB
    (10.0, 12.0, 2.0, True),   # same geometry, lower threshold
    (10.0, 12.0, 2.5, False),
    (10.0, 13.0, 3.0, True),   # 30 log10(1.3) = 3.42 dB
    (10.0, 13.0, 3.5, False),
    (10.0, 30.0, 3.0, True),   # the weaker one only interferes (beyond range_m, inside 35 m)
    (24.0, 30.0, 3.0, False),  # 30 log10(1.25) = 2.91 dB: interference alone prevents capture
    (24.0, 30.0, 2.85, True),  # 2.91 dB >= 2.85 (udg counts no noise)
    (10.0, 10.0, 0.0, False),  # equal powers: 0 dB, and the strongest must be strictly stronger
])
def test_capture_threshold_chosen_cases(d_strong, d_weak, capture_db, decoded):
    m = replace(UDG, capture_db=capture_db)
    expected = sinr_db(m, mw(p_rx_dbm(m, d_strong)), mw(p_rx_dbm(m, d_weak)))
    assert (expected >= capture_db and d_strong < d_weak) == decoded  # the table agrees with the law
    txs = [tx_at(1, d_strong, b"strong"), tx_at(2, d_weak, b"weak", angle=math.pi / 2)]
    out = resolve(m, SEED, TICK, RX_ID, ORIGIN, txs)
    if decoded:
        assert out == Outcome(Rx.RX, (1,), b"strong", True)
    else:
        assert out == Outcome(Rx.COLLISION)



def test_capture_exactly_at_the_threshold_decodes():
    # ">= capture_db": set the threshold to the SINR itself (same arithmetic as the module's law)
    d_strong, d_weak = 10.0, 13.0
    s = sinr_db(UDG, mw(p_rx_dbm(UDG, d_strong)), mw(p_rx_dbm(UDG, d_weak)))
    txs = [Tx(1, d_strong, 0.0, 0.0, b"strong"), Tx(2, -d_weak, 0.0, 0.0, b"weak")]
    assert resolve(replace(UDG, capture_db=s), SEED, TICK, RX_ID, ORIGIN, txs).kind == Rx.RX
    above = math.nextafter(s, math.inf) + 1e-9
    assert resolve(replace(UDG, capture_db=above), SEED, TICK, RX_ID, ORIGIN, txs).kind == Rx.COLLISION

@props
@given(d1=st.floats(0.5, 25.0), d2=st.floats(0.5, 35.0), d3=st.floats(0.5, 35.0),
       third=st.booleans(), capture_db=st.floats(0.0, 12.0), model=st.sampled_from(["udg", "logdistance"]))
def test_capture_matches_the_sinr_formula(d1, d2, d3, third, capture_db, model):
    m = RadioModel(model=model, capture_db=capture_db)
    txs = [tx_at(1, d1, b"one"), tx_at(2, d2, b"two", angle=2.0)] + ([tx_at(3, d3, b"three", angle=4.0)] if third else [])
    powers = {t.sender: mw(p_rx_dbm(m, dist(t))) for t in txs}
    best = max(powers, key=powers.get)
    others = sum(p for s, p in powers.items() if s != best)
    s = sinr_db(m, powers[best], others)
    if abs(s - capture_db) < 1e-6 or sorted(powers.values())[-1] == sorted(powers.values())[-2]:
        return  # exactly on the threshold or an exact tie: not this test's business
    out = resolve(m, SEED, TICK, RX_ID, ORIGIN, txs)
    if s >= capture_db:
        assert out == Outcome(Rx.RX, (best,), txs[best - 1].frame, True)
    else:
        assert out == Outcome(Rx.COLLISION)


def test_capture_uses_the_sum_of_all_other_frames():
    # Each weak frame alone is beaten by more than 3 dB, the two together are not.
    strong, weak = 10.0, 13.5  # one weak: 30 log10(1.35) = 3.9 dB > 3; two weak: 0.9 dB < 3
    one = [tx_at(1, strong, b"S"), tx_at(2, weak, b"W1", angle=1.0)]
    two = one + [tx_at(3, weak, b"W2", angle=2.0)]
    assert sinr_db(UDG, mw(p_rx_dbm(UDG, strong)), mw(p_rx_dbm(UDG, weak))) > 3.0
    assert sinr_db(UDG, mw(p_rx_dbm(UDG, strong)), 2 * mw(p_rx_dbm(UDG, weak))) < 3.0
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, one) == Outcome(Rx.RX, (1,), b"S", True)
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, two) == Outcome(Rx.COLLISION)


def test_tx_power_enters_the_capture_comparison():
    # Same distance, 6 dB more power: the louder frame captures.
    txs = [tx_at(1, 15.0, b"loud", power=0.0), tx_at(2, 15.0, b"quiet", angle=1.0, power=-6.0)]
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, txs) == Outcome(Rx.RX, (1,), b"loud", True)


# --- self, silence, determinism -----------------------------------------------------------------

def test_silence_without_transmissions():
    assert resolve(UDG, SEED, TICK, RX_ID, ORIGIN, []) == SILENCE
    assert resolve(LOGD, SEED, TICK, RX_ID, ORIGIN, []) == SILENCE
    assert SILENCE.kind == Rx.SILENCE and SILENCE.senders == ()


@props
@given(txs=txs_strategy(0.0, 40.0, max_size=6), own=FRAMES, model=st.sampled_from([UDG, LOGD]))
def test_a_receiver_never_hears_itself(txs, own, model):
    me = 7
    others = [t for t in txs if t.sender != me]
    mine = Tx(me, 0.0, 0.0, 0.0, own)
    assert resolve(model, SEED, TICK, me, ORIGIN, [mine]) == SILENCE
    out = resolve(model, SEED, TICK, me, ORIGIN, others + [mine])
    assert me not in out.senders
    assert out == resolve(model, SEED, TICK, me, ORIGIN, others)


@props
@given(data=st.data(), txs=txs_strategy(0.0, 40.0, max_size=10),
       model=st.sampled_from([UDG, LOGD, replace(UDG, loss_prob=0.3, ci_loss_per_extra_tx=0.1),
                              replace(LOGD, shadowing_sigma_db=6.0, loss_prob=0.2)]),
       tick=st.integers(0, 1 << 20))
def test_resolve_is_deterministic_and_independent_of_tx_order(data, txs, model, tick):
    first = resolve(model, SEED, tick, RX_ID, ORIGIN, txs)
    assert resolve(model, SEED, tick, RX_ID, ORIGIN, list(txs)) == first
    shuffled = data.draw(st.permutations(txs))
    assert resolve(model, SEED, tick, RX_ID, ORIGIN, shuffled) == first
    assert resolve(model, SEED, tick, RX_ID, ORIGIN, tuple(reversed(txs))) == first


def test_random_loss_is_named_by_tick_and_receiver_not_by_call_order():
    m = replace(UDG, loss_prob=0.5)
    txs = [tx_at(1, 5.0, b"A")]
    first = [resolve(m, SEED, t, RX_ID, ORIGIN, txs).kind for t in range(200)]
    backwards = [resolve(m, SEED, t, RX_ID, ORIGIN, txs).kind for t in reversed(range(200))][::-1]
    assert first == backwards
    assert set(first) == {Rx.RX, Rx.LOST}
    assert 60 <= first.count(Rx.RX) <= 140
    other_seed = [resolve(m, SEED + 1, t, RX_ID, ORIGIN, txs).kind for t in range(200)]
    assert other_seed != first


def test_shadowing_is_symmetric_and_seeded():
    m = RadioModel(model="logdistance", shadowing_sigma_db=8.0)
    a, b = (0.0, 0.0), (30.0, 40.0)
    ab = radio.link(m, SEED, 3, *a, 0.0, 9, *b)[0]
    ba = radio.link(m, SEED, 9, *b, 0.0, 3, *a)[0]
    assert ab == pytest.approx(ba)
    assert ab != pytest.approx(p_rx_dbm(m, 50.0))  # an offset was applied
    other = radio.link(m, SEED + 1, 3, *a, 0.0, 9, *b)[0]
    assert other != pytest.approx(ab)


# --- frame limits -------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, 1, 100, 127])
def test_frames_up_to_127_bytes_are_accepted(n):
    radio.check_frame(b"\xaa" * n)  # must not raise


@pytest.mark.parametrize("n", [128, 200, 1000])
def test_frames_over_127_bytes_raise_frame_too_long(n):
    with pytest.raises(FrameTooLong, match=str(n)):
        radio.check_frame(b"\xaa" * n)


def test_frame_too_long_is_a_value_error():
    assert issubclass(FrameTooLong, ValueError)


@pytest.mark.parametrize("n, us", [(0, 192), (1, 224), (10, 512), (127, 4256)])
def test_airtime_is_32_us_per_byte_plus_6_bytes_of_phy_overhead(n, us):
    assert radio.airtime_us(n) == us == (n + 6) * 32

