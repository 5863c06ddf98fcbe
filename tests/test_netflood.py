"""CSMA and netflood on the shim (events in, actions out; then small in-process floods)."""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from node.asyncradio import AirFrame, AsyncReceiver, frame_ticks
from node.netflood import HEADER_BYTES, Netflood, NetfloodConfig, Queued
from node.radio import MAX_FRAME_BYTES, Outcome, RadioModel, Rx
from node.shim import RadioShim
from node.wire import LISTEN, OFF, TX

UDG = RadioModel()


class Sink:
    def __init__(self, own=None):
        self.own = own
        self.got = []

    def own_packet(self, r, now_us):
        return self.own

    def deliver(self, orig, payload, tick):
        self.got.append((orig, payload, tick))


def frame_of(orig, seqno, hops, payload=b"bids"):
    return Queued(orig, seqno, hops, payload, 0).frame()


def rx(frame, sender=1):
    return Outcome(Rx.RX, (sender,), frame, False)


def nf(node=0, own=None, **cfg):
    return Netflood(node, 25, NetfloodConfig(**cfg), Sink(own), random.Random(7))


# --- CSMA ---------------------------------------------------------------------------------------

def test_csma_defers_while_the_channel_is_busy():
    p = nf(own=b"x", spread_ms=1)
    sent_at = None
    for t in range(0, 200):
        a = p.on_tick(t)
        if a.kind == TX:
            sent_at = t
            break
        p.on_channel(t, busy=t < 20)  # someone else is on the air for the first 20 ticks
    assert sent_at is not None and sent_at > 20  # never while the previous tick was busy
    assert p.results == [] and p.stats.dropped_busy == 0


def test_csma_gives_up_after_max_backoffs():
    p = nf(own=b"x", spread_ms=1, max_backoffs=2)
    for t in range(0, 400):
        assert p.on_tick(t).kind != TX
        p.on_channel(t, busy=True)
    assert p.stats.dropped_busy == 1 and p.mac is None


def test_two_hidden_terminals_collide_at_the_middle_node():
    # A at 0 m and C at 40 m cannot hear each other (range 25 m) but both reach B at 20 m
    m = replace(UDG, interference_range_m=30.0)
    b = AsyncReceiver(m, 1, 1, (20.0, 0.0))
    d = frame_ticks(40, 320)
    fa = AirFrame(0, 0.0, 0.0, 0.0, b"A" * 40, 10, 10 + d)
    fc = AirFrame(2, 40.0, 0.0, 0.0, b"C" * 40, 12, 12 + d)  # C's CCA saw nothing: it starts 2 ticks later
    out = [b.step(t, [f for f in (fa, fc) if f.start <= t < f.end]) for t in range(10, 12 + d)]
    assert Rx.RX not in [o.kind for o in out]
    assert out[0].kind == Rx.BUSY and out[2].kind == Rx.COLLISION  # locked on A, lost when C starts
    # and A alone is received at its last tick
    alone = AsyncReceiver(m, 1, 1, (20.0, 0.0))
    outs = [alone.step(t, [fa]) for t in range(10, 10 + d)]
    assert outs[-1] == Outcome(Rx.RX, (0,), fa.frame, False) and all(o.kind == Rx.BUSY for o in outs[:-1])


def test_capture_decides_per_the_threshold():
    d = frame_ticks(20, 320)
    near = AirFrame(0, 10.0, 0.0, 0.0, b"N" * 20, 5, 5 + d)
    far = AirFrame(2, 0.0, 13.0, 0.0, b"F" * 20, 5, 5 + d)  # 30 log10(1.3) = 3.4 dB weaker
    for capture_db, decoded in ((3.0, True), (3.5, False)):
        r = AsyncReceiver(replace(UDG, capture_db=capture_db), 1, 1, (0.0, 0.0))
        outs = [r.step(t, [near, far]) for t in range(5, 5 + d)]
        assert (outs[-1].kind == Rx.RX) == decoded
        if decoded:
            assert outs[-1].senders == (0,) and outs[-1].captured
    # a stronger frame that starts later cannot take the lock (preamble), it only interferes
    r = AsyncReceiver(UDG, 1, 1, (0.0, 0.0))
    weak = AirFrame(3, 20.0, 0.0, 0.0, b"W" * 20, 5, 5 + d)
    strong = AirFrame(4, 2.0, 0.0, 0.0, b"S" * 20, 7, 7 + d)
    outs = [r.step(t, [f for f in (weak, strong) if f.start <= t < f.end]) for t in range(5, 7 + d)]
    assert Outcome(Rx.RX, (4,), strong.frame, False) not in outs and outs[2].kind == Rx.COLLISION


# --- netflood -----------------------------------------------------------------------------------

def test_netflood_forwards_once_and_drops_duplicates():
    p = nf(node=5)
    p.on_tick(0)
    p.on_reception(3, rx(frame_of(2, 1, 0)))
    assert p.queued is not None and p.queued.hops == 1 and p.app.got == [(2, b"bids", 3)]
    p.on_reception(4, rx(frame_of(2, 1, 3)))  # the same packet again: dropped, and it cancels ours
    assert p.queued is None and p.stats.cancelled == 1 and len(p.app.got) == 1


def test_netflood_refloods_a_stale_copy_after_another_originators_packet():
    p = nf(node=5)
    p.on_tick(0)
    p.on_reception(3, rx(frame_of(2, 1, 0)))
    p.on_reception(60, rx(frame_of(7, 1, 0)))  # another originator: now the last one remembered
    p.on_reception(90, rx(frame_of(2, 1, 4)))  # a late copy of 2's packet: taken again
    assert [g[0] for g in p.app.got] == [2, 7, 2] and p.stats.stale_reforwards == 1
    assert p.queued is not None and (p.queued.originator, p.queued.hops) == (2, 5)


def test_netflood_stops_at_hops_max():
    p = nf(node=5)
    p.on_tick(0)
    p.on_reception(3, rx(frame_of(2, 1, 16)))
    assert p.app.got and p.queued is None  # delivered, not forwarded
    p.on_reception(9, rx(frame_of(3, 1, 15)))
    assert p.queued is not None and p.queued.hops == 16


def test_forwarding_waits_interval_half_plus_random():
    half = NetfloodConfig().ticks(NetfloodConfig().interval_ms / 2)
    delays = set()
    for seed in range(30):
        p = Netflood(5, 25, NetfloodConfig(), Sink(), random.Random(seed))
        p.on_tick(0)
        p.on_reception(10, rx(frame_of(2, 1, 0)))
        delays.add(p.queued.due - 10)
    assert min(delays) >= half and max(delays) <= 2 * half + 1 and len(delays) > 5


def test_idle_nodes_promise_silence_ahead():
    p = nf(node=5)
    a = p.on_tick(0)
    assert a.kind == LISTEN and a.until - 0 >= NetfloodConfig().ticks(NetfloodConfig().interval_ms / 2)
    later = [p.on_tick(t) for t in range(a.until, 4000)]
    assert any(x.kind == OFF for x in later)  # nothing heard for quiet_ms: radio off for the period


@settings(max_examples=300, deadline=None)
@given(seed=st.integers(0, 2**32), start=st.integers(0, 60), later=st.one_of(st.none(), st.integers(0, 200)),
       interval_ms=st.one_of(st.just(32), st.integers(1, 100), st.just(60_000)),
       frames=st.lists(st.tuples(st.integers(0, 12), st.integers(0, 60)), min_size=1, max_size=40))
def test_no_packet_heard_is_forwarded_before_the_promise(seed, start, later, interval_ms, frames):
    """The promise of an idle listener (_reception_lead, read ahead from its next forward delays,
    counted from the first tick a frame can be decoded in, and cut down to its grid) holds
    whatever it hears from then on: new packets of any length (a header at least), decoded back
    to back or with gaps, each replacing the one queued before."""
    cfg = NetfloodConfig(interval_ms=interval_ms)
    p = Netflood(5, 25, cfg, Sink(), random.Random(seed))
    first = start if later is None else start + later  # the shim's first_decode (None: this tick)
    a = p.on_tick(start, None if later is None else first)
    assert a.kind == LISTEN
    promise = first + p._reception_lead()
    assert a.until <= promise
    t = first
    for k, (gap, payload) in enumerate(frames):
        frame = frame_of(k % 24 + (k % 24 >= 5), k // 24 + 1, 0, b"x" * payload)
        # the first is decoded from ``first`` on; each next frame starts after the one before
        # was decoded, and takes its airtime
        t = t + gap if k == 0 else t + 1 + gap + frame_ticks(len(frame), cfg.tick_us) - 1
        p.on_reception(t, rx(frame))
        assert p.queued is not None and p.queued.due >= promise, (k, t, p.queued, promise)


def test_idle_listeners_promise_up_to_the_same_ticks():
    """Whatever their next forward delays, idle listeners called in the same tick of the grid
    (interval/2 + a header's airtime), each told a frame could be decoded in the next tick at
    the soonest, all promise up to the next tick of the grid: over Zenoh their records then
    arrive together."""
    cfg = NetfloodConfig()
    grid = cfg.ticks(cfg.interval_ms / 2) + frame_ticks(HEADER_BYTES, cfg.tick_us)
    for t in (grid * 3, grid * 20):
        ends = {Netflood(k, 25, cfg, Sink(), random.Random(k)).on_tick(t, t + 1).until for k in range(40)}
        assert ends == {t + grid}, ends
    # off the grid (after a frame of its own, say), the next tick of the grid
    assert {Netflood(k, 25, cfg, Sink(), random.Random(k)).on_tick(grid * 3 + 7, grid * 3 + 8).until
            for k in range(40)} == {grid * 4}


def test_the_shim_says_when_a_frame_can_be_decoded_at_the_soonest():
    """first_decode: the last tick of a frame held (one on the air now), or of the shortest frame
    that starts where a live neighbour's records end."""
    from node.wire import AirRecord

    p = nf()
    shim = RadioShim(0, (0.0, 0.0), 0.0, [1, 2], UDG, 1, 320, 10_000, p)
    frame = frame_of(3, 1, 0, b"x" * 20)  # 25 bytes: 4 ticks on air
    assert frame_ticks(len(frame), 320) == 4 and p.min_frame_ticks == 2
    for r in (AirRecord(1, 0, 100, LISTEN, None, 5.0, 0.0, 0.0), AirRecord(2, 0, 10, LISTEN, None, 0.0, 5.0, 0.0),
              AirRecord(2, 10, 40, TX, frame, 0.0, 5.0, 0.0)):
        assert shim.offer(r) is None
    assert shim._first_decode(5) == 13  # node 2's frame, ticks 10-13
    assert shim._first_decode(14) == 41  # node 2 silent up to 40, then a frame of 2 ticks at least
    shim.lost(2)
    assert shim._first_decode(14) == 101  # node 1's records alone
    assert shim._first_decode(200) == 200


def test_the_promise_reaches_past_interval_half():
    """Read-ahead delays promise more than interval/2 (the bound before): 1 + interval/2 + the
    least of the next delays, each offset by the frames that would have to come before it."""
    half = NetfloodConfig().ticks(NetfloodConfig().interval_ms / 2)
    leads = [Netflood(5, 25, NetfloodConfig(), Sink(), random.Random(s))._reception_lead() for s in range(200)]
    assert min(leads) >= 1 + half and sum(leads) / len(leads) > 1 + half + 5
    assert max(leads) <= 1 + 2 * half + 1


def test_a_period_shorter_than_the_floods_still_closes_every_round():
    """A period too short for the radio to go quiet ends each round in its last tick, or at the
    start of a frame of this robot's that runs through it (such a round used to be lost when
    no call of the protocol fell on that tick)."""
    from node.scenario import load
    from node.transport import inproc

    sc = load("scenarios/demo.toml").with_overrides(protocol="netflood")
    sc = replace(sc, chaos=replace(sc.chaos, rounds=3, period_ms=400))
    period = sc.netflood_config().period_ticks
    for r in inproc.run(sc):
        rounds = r.result()["rounds"]
        assert [x["round"] for x in rounds] == [0, 1, 2]
        assert all(period - frame_ticks(MAX_FRAME_BYTES, sc.chaos.slot_us) <= x["off_slot"] <= period - 1
                   for x in rounds)
        assert sum(x["off_slot"] == period - 1 for x in rounds) >= 1


# --- on the shim, in-process ---------------------------------------------------------------------

def _flood(originators):
    from node.scenario import load
    from node.transport import inproc

    sc = load("scenarios/demo.toml").with_overrides(protocol="netflood")
    sc = replace(sc, chaos=replace(sc.chaos, rounds=1), netflood=replace(sc.netflood, originators=originators))
    return sc, inproc.run(sc)


def test_a_flood_from_one_originator_reaches_all_25_robots_over_several_hops():
    sc, robots = _flood((0,))
    assert sc.tick_us == 320 and sc.hop_diameter() >= 4
    res = [r.protocol.results[0] for r in robots]
    assert all(x["first_rx_tick"] is not None for x in res[1:])  # everyone heard it
    assert all(r.app.initial(0) is not None for r in robots)
    from node.wire import decode_air

    sent = next(rec.tick for rec in (decode_air(d) for _t, _h, d in robots[0].sent_air) if rec.action == TX)
    arrivals = sorted(x["first_rx_tick"] for x in res[1:])
    assert arrivals[0] > sent  # heard after it was sent...
    assert arrivals[-1] - sent > 2 * (arrivals[0] - sent)  # ...and the far robots much later, over hops
    forwards = sum(x["forwarded"] for x in res)
    assert 0 < forwards <= 24  # each robot forwards it at most once


def test_floods_from_everyone_lose_packets_and_say_so():
    sc, robots = _flood(())
    res = [r.protocol.results[0] for r in robots]
    heard = [x["flags_set"] for x in res]
    assert all(1 <= h <= 25 for h in heard)
    assert sum(x["complete"] for x in res) == sum(1 for h in heard if h == 25)  # counted, not hidden
    assert sum(r.shim.stats[0].frames_sent for r in robots) >= 25


def test_netflood_over_processes_equals_inproc(tmp_path):
    from analysis import log
    from node.launcher import RunOptions, launch
    from node.scenario import load

    sc = load("scenarios/line.toml").with_overrides(protocol="netflood")
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == [] and z["protocol"] == "netflood"
    assert z["per_round"] == i["per_round"]
    assert log.receptions(tmp_path / "z" / "run.mcap") == log.receptions(tmp_path / "i" / "run.mcap")
    assert sum(r["frames_sent"] for r in z["per_round"]) > 8


def _asyn(tasks=12, robots=9, seed=2):
    from node.scenario import load

    return load("scenarios/paper-static.toml").with_overrides(strategy="dbta", tasks=tasks, robots=robots, seed=seed,
                                                              protocol="netflood")


def test_asyn_dbta_allocates_on_what_arrived_and_counts_conflicts():
    from analysis import summary as summary_mod
    from node.transport import inproc

    sc = _asyn()
    robots = inproc.run(sc)
    s = summary_mod.build(sc, {r.id: r.result() for r in robots}, transport="inproc", wall_s=0, run_id="", dead=[])
    assert s["protocol"] == "netflood" and s["strategy"] == "dbta2"
    queued = [t for q in s["queues"].values() for t in q]
    assert s["unallocated"] == 0 and s["tasks_allocated"] == 12 == len(set(queued))
    assert s["conflicts"] == sum(1 for t in set(queued) if queued.count(t) > 1)
    assert s["rounds"] < sc.allocation.max_rounds
    assert all("heard_all" in x for r in robots for x in r.protocol.results if "allocation" in x)


def test_asyn_dbta_over_processes_equals_inproc(tmp_path):
    from node.launcher import RunOptions, launch

    sc = _asyn(tasks=8, robots=9, seed=4)
    z = launch(sc, RunOptions(out=tmp_path / "z", transport="zenoh"))
    i = launch(sc, RunOptions(out=tmp_path / "i", transport="inproc"))
    assert z["dead"] == []
    for key in ("queues", "makespan_s", "convergence_s", "conflicts", "per_round"):
        assert z[key] == i[key], key


def test_the_progress_of_an_asynchronous_allocation_never_counts_past_its_tasks():
    # asyn-DBTA allocates on what arrived in every robot's view, round after round: summing
    # per-round counts went past the total ("344/140"); progress counts each task once
    from node.launcher import RunOptions, launch
    from node.scenario import load

    seen = []
    sc = load("scenarios/paper-static.toml").with_overrides(protocol="netflood", robots=9, tasks=12, seed=2)
    s = launch(sc, RunOptions(transport="inproc", record=False, on_progress=lambda p: seen.append(
        (p.tasks_allocated, p.fraction, p.phase))))
    assert seen and all(0 <= n <= 12 and 0.0 <= f <= 1.0 for n, f, _ in seen)
    assert seen[-1][0] == s["tasks_allocated"] == 12 and seen[-1][2] == "done"
    # and virtual_s is what the run spanned: at least the makespan, at most the emulated horizon
    last_on = max(r["start_tick"] + r["ticks_active"] for r in s["per_round"] if r["ticks_active"]) * s["tick_us"] / 1e6
    assert last_on < s["emulated_s"] / 2  # the radios were done long before max_rounds ...
    assert s["virtual_s"] == round(max(last_on, s["makespan_s"]), 6)  # ... the robots' driving counts too


LOSSY = 'model = "logdistance"\nshadowing_sigma_db = 4.0\nloss_prob = 0.1'  # in place of the udg model


def _scenario(tmp_path, name: str, radio: str, overrides: dict):
    """A scenario of scenarios/, its radio model replaced by ``radio`` (if any), overridden."""
    from pathlib import Path

    from node.scenario import load

    text = (Path(__file__).resolve().parent.parent / "scenarios" / name).read_text()
    path = tmp_path / name
    path.write_text(text.replace('model = "udg"', radio) if radio else text)
    return load(path).with_overrides(**overrides)


@pytest.mark.parametrize("name, radio, overrides", [
    ("paper-static.toml", "", dict(strategy="dbta", tasks=40, protocol="netflood", seed=4)),
    ("demo.toml", "", dict(protocol="netflood", seed=2)),
    ("demo.toml", LOSSY, dict(protocol="netflood", seed=9, robots=16)),
])
def test_silent_stretches_taken_at_once_change_nothing(tmp_path, monkeypatch, name, radio, overrides):
    """The shim takes a netflood robot's silent listening ticks in stretches (quiet_listening);
    every message published and every robot's result equal those of tick-by-tick listening."""
    from node.transport import inproc

    sc = _scenario(tmp_path, name, radio, overrides)

    def run() -> list:
        out: list = []
        robots = inproc.run(sc, sink=lambda topic, node, data: out.append((topic, node, data)))
        return out + [r.result() for r in robots]

    stretched = run()
    monkeypatch.setattr(Netflood, "quiet_listening", False)
    assert run() == stretched
    assert sum(1 for m in stretched if isinstance(m, tuple) and m[0] == "rx") > 0


@pytest.mark.parametrize("name, radio, overrides, rounds", [
    ("paper-static.toml", "", dict(strategy="dbta", tasks=20, protocol="netflood", seed=3), 3),
    ("demo.toml", LOSSY, dict(protocol="netflood", seed=5, robots=16), 2),
])
def test_what_a_robot_does_does_not_depend_on_how_far_it_promises(tmp_path, monkeypatch, name, radio, overrides,
                                                                   rounds):
    """Every reception, event and result is the same when each netflood robot promises only the
    next tick (on_tick called in every tick, the shim's first_decode left out) as with its
    read-ahead promise from first_decode on, cut to the grid: the promise is kept, and nothing
    the protocol does waits for a call that a longer promise would skip."""
    import json

    from node.transport import inproc
    from node.wire import decode_rx

    sc = _scenario(tmp_path, name, radio, overrides)
    sc = replace(sc, chaos=replace(sc.chaos, rounds=rounds))

    def run() -> tuple:
        out: dict = {}
        robots = inproc.run(sc, sink=lambda topic, node, data: out.setdefault((topic, node), []).append(data))
        rx = {k[1]: [e for d in v for e in decode_rx(d)[1]] for k, v in out.items() if k[0] == "rx"}
        events = {k: v for k, v in out.items() if k[0] == "event"}
        results = [{k: v for k, v in r.result().items() if k != "received"} for r in robots]
        air = sum(len(v) for k, v in out.items() if k[0] == "air")
        return (rx, events, json.dumps(results, sort_keys=True)), air

    ahead, records = run()
    monkeypatch.setattr(Netflood, "_reception_lead", lambda self: 1)
    monkeypatch.setattr(RadioShim, "_first_decode", lambda self, t: t)
    every_tick, records_every_tick = run()
    assert every_tick == ahead
    assert sum(len(v) for v in ahead[0].values()) > 0 and records_every_tick > 10 * records


@pytest.mark.parametrize("entry", [(999, 1, 1, 65000), (1, 9, 1, 65000)])
def test_asyn_dbta_counts_a_table_for_a_task_or_robot_the_run_lacks_and_drops_it(entry):
    from node.alloc import Entry
    from node.allocapp import DbtaApp
    from node.netflood import DbtaFlood
    from node.scenario import load

    sc = load("scenarios/line.toml").with_overrides(protocol="netflood", tasks=4)
    app = DbtaApp(1, sc, sc.task_list(), (20.0, 0.0), sc.chaos.slot_us, False, bid_override={1: {}})
    flood = DbtaFlood(app, sc.n)
    flood.own_packet(0, 0)
    flood.deliver(0, app.layout.encode((Entry(*entry),)), 5)
    good = Entry(2, 0, 1, 60000)
    flood.deliver(0, app.layout.encode((good,)), 6)
    assert flood.value == (good,)
    out = flood.finish_round(0, True, 10_000)  # (an unknown task given to robot 1 crashed here)
    assert out["bad_frames"] == 1 and out["allocation"] == {"2": 0}


CANCELLED_FORWARD = """
[scenario]
seed = 7
protocol = "netflood"
[robots]
count = 16
layout = "explicit"
positions_m = [[-35.89, -5.79], [-35.89, -5.79], [8.33, 3.53], [-11.35, -3.92], [38.32, 27.55], [-26.75, 23.94],
               [-37.67, -41.68], [21.36, 39.98], [10.42, 24.58], [11.1, -5.62], [49.95, -39.32], [16.84, -43.94],
               [32.48, 16.77], [14.98, 0.1], [-28.62, 24.62], [-24.85, 16.21]]
[radio]
range_m = 1000000.0
interference_range_m = 1000000.0
tx_power_dbm = 20.0
shadowing_sigma_db = 6.0
ci_loss_per_extra_tx = 0.1
loss_prob = 0.1
[netflood]
interval_ms = 1000
hops_max = 2
max_backoffs = 16
[tasks]
pattern = "spiking"
count = 2
[allocation]
strategy = "dbta5"
max_rounds = 1
speed_mps = 5.0
rule = "all_wins"
"""


def test_a_forward_cancelled_by_a_packet_heard_does_not_put_the_radio_off_late(tmp_path):
    # everyone in range, two hops: robots hold a forward due far ahead and promise up to it;
    # another robot's copy cancels it (ipolite), and the radio must still go off quiet_ms after
    # the last activity. It went off at the end of the promise instead, when the promise could
    # reach further: re-execution (fed far ahead) turned robots off up to 600 ticks later than
    # the run did (found by analysis.scenario_fuzz --wide, recorded and verified)
    from analysis import replay
    from node.launcher import RunOptions, launch
    from node.scenario import parse

    sc = parse(CANCELLED_FORWARD, str(tmp_path / "cancelled.toml"))
    launch(sc, RunOptions(out=tmp_path / "run", transport="inproc"))
    v = replay.verify(tmp_path / "run" / "run.mcap")
    assert v.ok and v.reexecuted["processes"] == 16, ([str(d) for d in v.divergences[:3]], v.metric_diffs[:3])
    assert v.reexecuted["events"] > 16
