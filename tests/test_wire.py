"""node.wire: air records round-trip; malformed bytes raise wire.Malformed; a robot counts them.

A malformed record from the bus is a remote error (STYLE.md, h11): counted and dropped,
never a crash.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from node import scenario as scenario_mod
from node import wire
from node.robot import Robot
from node.wire import HORIZON_END, LISTEN, OFF, TX, AirRecord, Malformed, encode_air

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def raw(*fields) -> bytes:
    return msgpack.packb(list(fields), use_bin_type=True)


def good_fields(**over):
    f = dict(version=wire.VERSION, node=3, tick=10, horizon=11, action=TX, frame=b"\xc5\x01hello",
             x=20.0, y=40.0, p=0.0)
    f.update(over)
    return [f["version"], f["node"], f["tick"], f["horizon"], f["action"], f["frame"], f["x"], f["y"], f["p"]]


# --- round trip -------------------------------------------------------------------------------

@pytest.mark.parametrize("rec", [
    AirRecord(3, 10, 11, TX, b"\xc5\x01frame", 20.0, 40.0, 0.0),
    AirRecord(0, 0, 1, LISTEN, None, 0.0, 0.0, -3.0),
    AirRecord(7, 500, 1000, OFF, None, -1.5, 2.25, 0.0),
    AirRecord(24, 1500, HORIZON_END, OFF, None, 80.0, 80.0, 0.0),
    AirRecord(1, 2, 3, TX, b"\x00" * 127, 1e3, -1e3, -25.0),
])
def test_air_record_round_trip(rec):
    data = wire.encode_air(rec)
    assert isinstance(data, bytes)
    assert wire.decode_air(data) == rec
    assert wire.decode_air(data, expect_node=rec.node) == rec
    assert wire.air_tick(data) == rec.tick


@settings(derandomize=True, max_examples=200, deadline=None)
@given(node=st.integers(0, 4095), tick=st.integers(0, 1 << 40), span=st.integers(1, 1 << 20),
       action=st.sampled_from([OFF, LISTEN, TX]), frame=st.binary(min_size=1, max_size=127),
       x=st.floats(-1e6, 1e6), y=st.floats(-1e6, 1e6), p=st.floats(-40, 20))
def test_air_record_round_trip_property(node, tick, span, action, frame, x, y, p):
    horizon = tick + 1 if action == TX else tick + span
    rec = AirRecord(node, tick, horizon, action, frame if action == TX else None, x, y, p)
    back = wire.decode_air(wire.encode_air(rec), expect_node=node)
    assert back == rec
    assert type(back.x_m) is float and type(back.tick) is int


def test_integer_positions_decode_as_floats():
    rec = wire.decode_air(raw(*good_fields(x=20, y=0, p=0)))
    assert (rec.x_m, rec.y_m, rec.tx_power_dbm) == (20.0, 0.0, 0.0)
    assert all(type(v) is float for v in (rec.x_m, rec.y_m, rec.tx_power_dbm))


def test_encoding_is_deterministic_msgpack():
    rec = AirRecord(3, 10, 11, TX, b"abc", 1.0, 2.0, 0.0)
    assert wire.encode_air(rec) == wire.encode_air(rec)
    assert msgpack.unpackb(wire.encode_air(rec)) == [1, 3, 10, 11, 2, b"abc", 1.0, 2.0, 0.0]


# --- malformed --------------------------------------------------------------------------------

MALFORMED = {
    "empty": b"",
    "garbage": b"\xc1\xc1\xc1",  # 0xc1 is never used in msgpack
    "truncated": wire.encode_air(AirRecord(3, 10, 11, TX, b"frame", 1.0, 2.0, 0.0))[:-3],
    "text": b"hello, world",
    "a map": msgpack.packb({"node": 3, "tick": 10}),
    "too few fields": raw(*good_fields()[:8]),
    "too many fields": raw(*good_fields(), 0),
    "wrong version": raw(*good_fields(version=2)),
    "version 0": raw(*good_fields(version=0)),
    "horizon equal to tick": raw(*good_fields(action=LISTEN, frame=None, horizon=10)),
    "horizon before tick": raw(*good_fields(action=OFF, frame=None, horizon=3)),
    "negative tick": raw(*good_fields(tick=-1, horizon=0)),
    "negative node": raw(*good_fields(node=-1)),
    "string tick": raw(*good_fields(tick="10")),
    "float horizon": raw(*good_fields(horizon=11.0)),
    "bool node": raw(*good_fields(node=True)),
    "unknown action": raw(*good_fields(action=7)),
    "TX without frame": raw(*good_fields(frame=None)),
    "TX with empty frame": raw(*good_fields(frame=b"")),
    "TX with a str frame": raw(*good_fields(frame="hello")),
    "TX oversize frame": raw(*good_fields(frame=b"\x00" * 128)),
    "LISTEN with a frame": raw(*good_fields(action=LISTEN)),
    "OFF with a frame": raw(*good_fields(action=OFF, horizon=50)),
    "string position": raw(*good_fields(x="20")),
    "nil power": raw(*good_fields(p=None)),
    "bool position": raw(*good_fields(y=False)),
}


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_bytes_raise_malformed(name):
    with pytest.raises(Malformed):
        wire.decode_air(MALFORMED[name])


def test_malformed_is_a_value_error_so_callers_can_count_it():
    assert issubclass(Malformed, ValueError)


def test_a_tx_record_may_promise_silence_after_its_tick():
    # TX at tick 10, and no transmission in tick 11: one record covers [10, 12)
    rec = wire.decode_air(raw(*good_fields(horizon=12)))
    assert (rec.tick, rec.horizon, rec.action) == (10, 12, TX) and rec.frame


def test_wrong_node_for_the_key_raises_malformed():
    data = wire.encode_air(AirRecord(3, 10, 11, LISTEN, None, 1.0, 2.0, 0.0))
    assert wire.decode_air(data, expect_node=3).node == 3
    with pytest.raises(Malformed, match="node 3 published under node 4"):
        wire.decode_air(data, expect_node=4)


@pytest.mark.parametrize("action", [True, 2.0, 1.0])
def test_non_integer_action_raises_malformed(action):
    frame = b"abc" if action == 2.0 else None
    with pytest.raises(Malformed):
        wire.decode_air(raw(*good_fields(action=action, frame=frame)))


@pytest.mark.parametrize("field", ["x", "y", "p"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_position_or_power_raises_malformed(field, bad):
    with pytest.raises(Malformed):
        wire.decode_air(raw(*good_fields(**{field: bad})))


@settings(derandomize=True, max_examples=300, deadline=None)
@given(data=st.binary(max_size=200))
def test_arbitrary_bytes_either_decode_to_a_valid_record_or_raise_malformed(data):
    try:
        rec = wire.decode_air(data)
    except Malformed:
        return
    assert rec.horizon > rec.tick >= 0 and rec.action in (OFF, LISTEN, TX)


def test_air_tick_of_garbage_is_minus_one():
    assert wire.air_tick(b"\xc1") == -1
    assert wire.air_tick(b"") == -1


def test_rx_report_round_trip_and_malformed():
    entries = [(5, 1, (2, 3)), (6, 2, ()), (7, 0, ())]
    node, back = wire.decode_rx(wire.encode_rx(4, entries))
    assert node == 4 and [(t, int(k), s) for t, k, s in back] == entries
    for bad in (b"", b"\xc1", msgpack.packb([2, 4, []]), msgpack.packb([1, 4, [[1, 9, []]]])):
        with pytest.raises(Malformed):
            wire.decode_rx(bad)


@pytest.mark.parametrize("report", [
    [1, 4, [[-1, 1, [2]]]],  # a tick before the run (its log time would be negative)
    [1, 4, [[wire.HORIZON_END, 1, []]]], [1, 4, [[2 ** 64 - 1, 1, []]]],
    [1, 4, [[5.0, 1, []]]], [1, 4, [[True, 1, []]]], [1, 4, [[5, True, []]]], [1, 4, [[5, 1.0, []]]],
    [1, 4, [[5, 1, [-2]]]], [1, 4, [[5, 1, [2.5]]]], [1, 4, [[5, 1, b"\x02"]]], [1, 4, [[5, 1, "2"]]],
    [1, 4, [[5, 1, {2: 1}]]], [1, 4, {5: [1, []]}], [1, 4, b"\x05\x01"], [1, -4, [[5, 1, [2]]]],
    [1, "4", [[5, 1, [2]]]], [1, 4, [[5, 1]]],
])
def test_a_reception_report_holds_integers_from_0_or_is_malformed(report):
    # what a file or the bus could hold: never a negative tick, a float, a bool or bytes taken
    # for ids (found: a negative tick in a log crashed export-foxglove)
    with pytest.raises(Malformed):
        wire.decode_rx(msgpack.packb(report))


def test_json_records_round_trip_and_malformed():
    obj = {"node": 1, "kind": "off", "tick": 3}
    assert wire.decode_json(wire.encode_json(obj)) == obj
    assert json.loads(wire.encode_json(obj)) == obj
    for bad in (b"{", b"[1, 2]", b"\xff"):
        with pytest.raises(Malformed):
            wire.decode_json(bad)


# --- a robot counts malformed records and carries on --------------------------------------------

@pytest.fixture()
def line():
    return scenario_mod.load(SCENARIOS / "line.toml")


def _air_from(sc, node, tick, horizon, action=LISTEN, frame=None):
    x, y = sc.positions()[node]
    return wire.encode_air(AirRecord(node, tick, horizon, action, frame, x, y, sc.radio.tx_power_dbm))


def test_robot_counts_malformed_air_records_and_does_not_crash(line):
    r = Robot(line, 1)
    assert 0 in r.neighbours and 2 in r.neighbours
    assert r.malformed == 0
    r.receive_air(0, b"\xc1 garbage")
    assert r.malformed == 1
    r.receive_air(0, _air_from(line, 2, 0, 1))  # node 2's record on node 0's key
    assert r.malformed == 2
    r.receive_air(0, raw(*good_fields(node=0, version=9)))
    assert r.malformed == 3
    r.receive_air(0, MALFORMED["TX oversize frame"])
    assert r.malformed == 4
    r.receive_air(0, _air_from(line, 0, 5, 6))  # ahead of a gap: held, not taken, not malformed
    assert r.malformed == 4 and r.shim.gaps == {0: 0}
    r.receive_air(7, _air_from(line, 7, 0, 1))  # node 7 is far outside node 1's interference range
    assert r.malformed == 5
    assert r.shim.cover[0] == 0, "no rejected or held record may advance what the shim holds"

    # a good record is taken and counts nothing; the held one waits for the rest of the gap
    r.receive_air(0, _air_from(line, 0, 0, 3))
    assert r.malformed == 5 and r.shim.cover[0] == 3 and r.shim.gaps == {0: 3}
    r.receive_air(0, _air_from(line, 0, 3, 5))  # fills the gap: the held record follows at once
    assert r.shim.cover[0] == 6 and r.shim.gaps == {}
    r.receive_air(0, _air_from(line, 0, 3, 5))  # already covered: a duplicate, not malformed
    assert r.malformed == 5 and r.shim.duplicates == 1

    # the robot still runs, and reports the problem once as an event and in its result
    out = r.advance()
    events = [json.loads(d) for t, d in out if t == "event"]
    malformed_events = [e for e in events if e["kind"] == "malformed"]
    assert len(malformed_events) == 1 and malformed_events[0]["sender"] == 0
    assert any(t == "air" for t, _ in out)
    r.receive_air(0, b"more junk")
    assert r.malformed == 6
    later = [json.loads(d) for t, d in r.advance() if t == "event"]
    assert not [e for e in later if e["kind"] == "malformed"]
    assert r.result()["malformed"] == 6


def test_a_robot_fed_garbage_between_good_records_still_finishes(line):
    """Run the line in lockstep by hand, interleaving junk on every key: results are unchanged."""
    from node.transport import inproc

    clean = {r.id: r.protocol.results for r in inproc.run(line)}

    positions, nbrs = line.positions(), line.interference_neighbours()
    robots = [Robot(line, k, positions, nbrs) for k in range(line.n)]
    listeners = {k: [r for r in robots if k in r.neighbours] for k in range(line.n)}
    junk = [b"", b"\xc1", raw(*good_fields(version=0)), b"\x93\x01\x02\x03"]
    i = 0
    while not all(r.done for r in robots):
        progressed = False
        for r in robots:
            if r.done:
                continue
            out = r.advance()
            progressed = progressed or bool(out)
            for topic, data in out:
                if topic == "air":
                    for o in listeners[r.id]:
                        o.receive_air(r.id, junk[i % len(junk)])
                        o.receive_air(r.id, data)
                        i += 1
        assert progressed, "junk on the bus must not stall the lockstep"
    assert all(r.malformed > 0 for r in robots)
    assert {r.id: r.protocol.results for r in robots} == clean


def test_events_and_results_from_the_bus_are_checked_before_use():
    from node.wire import check_event, check_result

    good_ev = {"node": 1, "kind": "off", "round": 2, "tick": 40, "allocated": 3}
    assert check_event(good_ev, 4, 1) is None and check_event({"node": 0, "kind": "x", "round": None}, 4) is None
    for bad, says in [({"node": 1, "kind": "off", "round": "x"}, "round"), ({"node": [1], "kind": "off"}, "node"),
                      ({"node": 1, "kind": "off", "round": [0]}, "round"), ({"node": 7, "kind": "off"}, "robot id"),
                      ({"node": 1, "kind": 3}, "kind"), ({"node": 1, "kind": "off", "allocated": "2"}, "allocated"),
                      ({"node": 1, "kind": "neighbour_lost", "neighbour": 9}, "neighbour"), ([1], "object"),
                      ({"node": True, "kind": "off"}, "node")]:
        assert says in check_event(bad, 4), bad
    assert "published under robot 2" in check_event(good_ev, 4, 2)
    row = {"round": 0, "complete": True, "complete_slot": 3, "off_slot": 9, "radio_on_us": 100, "members": [0, 1],
           "allocation": {"5": 1}}
    assert check_result({"node": 1, "rounds": [row], "queue": [[5, 0, 10]]}, 4, 10, 1) is None
    for bad, says in [({"node": 1}, "rounds"), ({"node": 1, "rounds": [{"round": "x"}]}, "round number"),
                      ({"node": 1, "rounds": [{**row, "round": 10}]}, "round number"),
                      ({"node": 1, "rounds": [{**row, "complete": 1}]}, "complete"),
                      ({"node": 1, "rounds": [{**row, "radio_on_us": -5}]}, "radio_on_us"),
                      ({"node": 1, "rounds": [{**row, "allocation": {"x": 1}}]}, "allocation"),
                      ({"node": 1, "rounds": [], "queue": [[1, 2]]}, "queue"),
                      ({"node": 1, "rounds": [], "repairs": "no"}, "repairs")]:
        assert says in check_result(bad, 4, 10, 1), bad
    assert "published under robot 0" in check_result({"node": 1, "rounds": []}, 4, 10, 0)


def test_a_record_promising_silence_past_the_runs_end_is_malformed():
    from node.robot import Robot
    from node.scenario import load
    from node.wire import HORIZON_END

    sc = load("scenarios/line.toml")
    r = Robot(sc, 1)
    end = sc.chaos.end_tick
    for horizon in (end + 1, 10 ** 9, HORIZON_END + 1):
        r.receive_air(0, encode_air(AirRecord(0, 0, horizon, OFF, None, 0.0, 0.0, 0.0)))
    assert r.malformed == 3 and r.shim.cover[0] == 0
    r.receive_air(0, encode_air(AirRecord(0, 0, HORIZON_END, OFF, None, 0.0, 0.0, 0.0)))  # a finished node
    assert r.malformed == 3 and r.shim.cover[0] == HORIZON_END


@pytest.mark.parametrize("data", [b'{"x_m": 1e400, "y_m": 0}', b'{"x_m": NaN, "y_m": 0}', b'{"x_m": 1.7e308, "y_m": 0}',
                                  b'{"x_m": "7", "y_m": 0}', b'{"x_m": true, "y_m": 0}', b'{"x_m": 1}', b"[1, 2]",
                                  b"not json"])
def test_a_pose_that_is_not_two_finite_numbers_in_bounds_is_malformed(data):
    # (a car's driver publishes these; an infinite one crashed a realtime robot, a NaN one won it every bid)
    from node.wire import decode_pose

    with pytest.raises(Malformed):
        decode_pose(data)


def test_a_pose_decodes_to_floats():
    from node.wire import decode_pose

    assert decode_pose(b'{"x_m": 3, "y_m": -4.5}') == (3.0, -4.5)
