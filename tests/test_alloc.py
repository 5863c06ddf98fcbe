"""Task allocation: the paper's worked example, Algorithm 1 and 2 properties, perfect-channel runs."""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from analysis import summary as summary_mod
from analysis.log import json_messages as log_json
from node import alloc
from node.alloc import Entry, LAYOUTS
from node.allocapp import KEPT_DEFENDED, DbtaApp
from node.chaos import HEADER_BYTES
from node.radio import Rx
from node.scenario import load, parse
from node.transport import inproc
from node.wire import TX, decode_air, decode_rx

# --- the worked example (Mahato et al., section 3.4) -------------------------------------------
# R1 - R2 - R3 on a line; R3 is closer to R2 than R1 is, so that in the slot where both R1 and
# R3 transmit, R2 captures R3's frame (12 m against 20 m: 6.7 dB with path-loss exponent 3).
EXAMPLE = """
[scenario]
name = "worked-example"
seed = 3
[robots]
layout = "explicit"
positions_m = [[0.0, 0.0], [20.0, 0.0], [32.0, 0.0]]
[radio]
range_m = 25.0
interference_range_m = 35.0
[chaos]
slot_us = 4500
initiator = 0
[tasks]
pattern = "explicit"
positions_m = [[100.0, 0.0], [200.0, 0.0], [300.0, 0.0], [400.0, 0.0], [500.0, 0.0]]
[allocation]
strategy = "dbta"
bids = 2
layout = "20x13"
initiator_bids = 2
max_rounds = 4
"""
R1, R2, R3 = 0, 1, 2
T1, T2, T3, T4, T5 = 0, 1, 2, 3, 4
# bids chosen to play the example: R1's two best are T1 and T2; R2 beats R1 on T1 and adds T3
# (its T2 bid is lower than R1's); R3 loses to the table on T1..T3, so it adds T4 and T5
BIDS = {
    R1: {T1: 500, T2: 400, T3: 100, T4: 90, T5: 80},
    R2: {T1: 600, T2: 300, T3: 550, T4: 60, T5: 50},
    R3: {T1: 200, T2: 150, T3: 100, T4: 450, T5: 420},
}


def run_example(rule: str = "algorithm2"):
    sc = parse(EXAMPLE, "worked-example.toml")
    sc = replace(sc, allocation=replace(sc.allocation, rule=rule))
    layout = LAYOUTS["20x13"]
    sent: dict[int, dict[int, tuple[int, tuple]]] = {}  # slot -> robot -> (flags, table)
    heard: dict[int, dict[int, tuple]] = {}  # robot -> tick -> (kind, senders)

    def sink(topic, node, data):
        if topic == "air":
            rec = decode_air(data)
            if rec.action == TX and rec.tick < 40:
                flags = int.from_bytes(rec.frame[HEADER_BYTES:HEADER_BYTES + 13], "little")
                sent.setdefault(rec.tick, {})[node] = (flags, layout.decode(rec.frame[HEADER_BYTES + 13:]))
        elif topic == "rx":
            _, entries = decode_rx(data)
            for t, k, s in entries:
                heard.setdefault(node, {})[t] = (k, s)

    robots = inproc.run(sc, sink, bid_override=BIDS)
    return sc, robots, sent, heard


def E(task, winner, prio, bid):
    return Entry(task, winner, prio, bid)


def test_worked_example_packets_slot_by_slot():
    _, robots, sent, heard = run_example()
    t_r1 = (E(T1, R1, 1, 500), E(T2, R1, 2, 400))
    t_r2 = (E(T1, R2, 1, 600), E(T2, R1, 2, 400), E(T3, R2, 2, 550))
    full = t_r2[:2] + (E(T3, R2, 2, 550), E(T4, R3, 1, 450), E(T5, R3, 2, 420))
    # paper slot 1: R1 initiates with its two best bids; R2 hears it
    assert sent[0] == {R1: (0b001, t_r1)}
    assert heard[R2][0] == (Rx.RX, (R1,))
    # paper slots 2-3: R2 overbids T1, adds T3 with priority 2, transmits; R1 and R3 hear it
    assert sent[1] == {R2: (0b011, t_r2)}
    assert heard[R1][1] == (Rx.RX, (R2,)) and heard[R3][1] == (Rx.RX, (R2,))
    # paper slot 4: R1 (new information) and R3 (adds T4, T5) transmit; R2 captures R3's frame
    assert set(sent[2]) == {R1, R3}
    assert sent[2][R1] == (0b011, t_r2)
    assert sent[2][R3] == (0b111, full)
    assert heard[R2][2] == (Rx.RX, (R3,))
    assert robots[R2].shim.stats[0].captures >= 1
    # paper slot 5: R2 merges and retransmits; R1 and R3 hear it; R3 learns nothing new
    assert sent[3] == {R2: (0b111, full)}
    assert heard[R1][3] == (Rx.RX, (R2,)) and heard[R3][3] == (Rx.RX, (R2,))
    # paper slot 6: R1 transmits what it learnt. (R3 transmits too: it completed in slot 2 and
    # Chaos answers every reception of a complete node with its final flood; the frames are
    # byte-identical, so they add up at R2.)
    assert sent[4][R1] == (0b111, full)
    assert all(v == (0b111, full) for v in sent[4].values())
    # consensus: the three robots end the round with the same table
    tables = {tuple(map(tuple, r.protocol.results[0]["value"])) for r in robots}
    assert tables == {tuple(full)}


def test_worked_example_allocation_algorithm2():
    _, robots, _, _ = run_example("algorithm2")
    first = robots[R1].protocol.results[0]["allocation"]
    # priority 1 first (T1 to R2, T4 to R3), then priority 2 to robots with nothing yet (T2 to R1)
    assert first == {str(T1): R2, str(T2): R1, str(T4): R3}
    assert all(r.protocol.results[0]["allocation"] == first for r in robots)
    # T3 and T5 were left over; later rounds allocate them, each exactly once
    owners = {}
    for r in robots:
        for t, _s, _f in r.app.exec.done:
            owners.setdefault(t, []).append(r.id)
    assert sorted(owners) == [T1, T2, T3, T4, T5] and all(len(v) == 1 for v in owners.values())


def test_worked_example_allocation_all_wins_rule():
    _, robots, _, _ = run_example("all_wins")
    first = robots[R1].protocol.results[0]["allocation"]
    assert first == {str(T1): R2, str(T2): R1, str(T3): R2, str(T4): R3, str(T5): R3}
    queues = {r.id: [t for t, _s, _f in r.app.exec.done] for r in robots}
    assert queues == {R1: [T2], R2: [T1, T3], R3: [T4, T5]}


# --- Algorithm 1 and the merge as properties ----------------------------------------------------

ROBOTS = st.integers(0, 7)
TASKS = st.integers(0, 30)
entry = st.builds(Entry, TASKS, ROBOTS, st.integers(1, 5), st.integers(1, 2000))
table_st = st.lists(entry, max_size=12).map(lambda es: alloc.normalize(es, 20))
prefs_st = st.lists(st.tuples(st.integers(1, 2000), TASKS), max_size=15, unique_by=lambda p: p[1]).map(
    lambda ps: sorted(ps, key=lambda p: (-p[0], p[1])))
props = settings(derandomize=True, max_examples=300, deadline=None)


@props
@given(table=table_st, me=ROBOTS, prefs=prefs_st, budget=st.integers(1, 5), cap=st.sampled_from([2, 5, 20]),
       dynamic=st.booleans())
def test_algorithm1_places_only_bids_that_can_win_and_at_most_i(table, me, prefs, budget, cap, dynamic):
    table = alloc.normalize(table, cap)
    new, placed = alloc.place_bids(table, me, prefs, budget, cap, dynamic)
    before = {e.task: e for e in table}
    changed = [e for e in new if before.get(e.task) != e]
    assert len(changed) == placed <= budget
    assert len(new) <= cap
    my_bid = {t: b for b, t in prefs}
    for e in changed:
        assert e.winner == me and e.bid == my_bid[e.task]
        old = before.get(e.task)
        assert old is None or e.bid > old.bid  # never a bid that cannot win
    assert sorted(e.priority for e in changed) == list(range(1, placed + 1))
    # entries it did not touch are exactly the old ones
    assert {e.task: e for e in new if e not in changed} == {t: e for t, e in before.items()
                                                            if t not in {c.task for c in changed}}


@props
@given(parts=st.lists(table_st, min_size=1, max_size=6), seed=st.integers(0, 1000), cap=st.sampled_from([2, 5, 20]))
def test_merge_is_order_independent(parts, seed, cap):
    # what makes every complete robot's final packet identical: the merge is a join
    def fold(ts):
        acc = ()
        for t in ts:
            acc = alloc.merge(acc, t, cap)
        return acc
    shuffled = list(parts)
    random.Random(seed).shuffle(shuffled)
    a, b = fold(parts), fold(shuffled)
    assert a == b
    assert alloc.merge(a, a, cap) == a


@props
@given(table=table_st, i=st.integers(1, 5))
def test_algorithm2_gives_each_robot_at_most_one_task_per_round(table, i):
    out = alloc.allocate(table, "algorithm2", i)
    assert len(set(out.values())) == len(out)
    assert set(out) <= {e.task for e in table}
    # every priority-1 entry of a robot that has only one is honoured
    for e in table:
        if e.priority == 1 and sum(1 for x in table if x.winner == e.winner and x.priority == 1) == 1:
            assert out[e.task] == e.winner


holds_st = st.lists(st.builds(Entry, st.integers(31, 40), ROBOTS, st.just(0), st.integers(1, 2000)), max_size=5,
                    unique_by=lambda e: e.task)


@props
@given(table=table_st, holds=holds_st, i=st.integers(1, 5))
def test_algorithm2_gives_every_hold_to_its_holder_besides_one_new_task(table, holds, i):
    # a hold (priority 0: a defence, a re-announcement) is not a new task for its holder
    both = alloc.merge(table, tuple(holds), 40)
    out = alloc.allocate(both, "algorithm2", i)
    assert {e.task: out[e.task] for e in holds} == {e.task: e.winner for e in holds}
    assert {t: w for t, w in out.items() if t not in {e.task for e in holds}} == alloc.allocate(table, "algorithm2", i)


@pytest.mark.parametrize("layout", ["2x103", "20x13"])
def test_layouts_fit_one_frame_and_round_trip(layout):
    lay = LAYOUTS[layout]
    table = tuple(Entry(t, (t * 7) % lay.max_robots, 1 + t % 5, 1000 + t) for t in range(lay.entries_per_frame))
    data = lay.encode(table)
    assert HEADER_BYTES + lay.flags_bytes + len(data) <= 127
    assert lay.decode(data) == table
    assert len(data) == 1 + 5 * lay.entries_per_frame  # 5-byte entries, as in the paper


# --- perfect channel: everything allocated exactly once, for every strategy and pattern ----------

def small(strategy: str, pattern: str, tasks: int = 18, seed: int = 2):
    return load(f"scenarios/paper-{pattern}.toml").with_overrides(strategy=strategy, tasks=tasks, robots=9, seed=seed)


def summarise(sc, robots):
    return summary_mod.build(sc, {r.id: r.result() for r in robots}, transport="inproc", wall_s=0.0,
                             run_id="t", dead=[])


@pytest.mark.parametrize("pattern", ["static", "continuous", "spiking"])
@pytest.mark.parametrize("strategy", ["dbta", "ibta", "aata", "dbta1", "dbta3", "dbta5"])
def test_perfect_channel_allocates_every_task_exactly_once(strategy, pattern):
    sc = small(strategy, pattern)
    s = summarise(sc, inproc.run(sc))
    assert s["tasks_total"] == 18
    assert s["conflicts"] == 0 and s["unallocated"] == 0
    assert s["tasks_allocated"] == s["tasks_completed"] == 18
    queued = sorted(t for q in s["queues"].values() for t in q)
    assert queued == list(range(18))
    assert all(r["nodes_complete"] == 9 and r["agree"] for r in s["per_round"])
    assert s["makespan_s"] > 0 and s["convergence_s"] > 0 and s["radio_on_s"] > 0
    arrivals = {t.id: t.arrival_us for t in sc.task_list()}
    for k, r in enumerate(inproc.run(sc)):
        for t, start, finish in r.app.exec.done:
            assert start >= arrivals[t] and finish > start  # executed after it was known, in order


def test_aata_equals_the_centralized_allocation_of_the_bid_matrix():
    sc = small("aata", "static", tasks=12)
    robots = inproc.run(sc)
    # the bid matrix, computed directly: every robot at its start, free at time 0
    tasks = sc.task_list()
    pos = sc.positions()
    matrix = {}
    for k in range(sc.n):
        ex = robots[k].app.exec.__class__(pos[k], sc.allocation.speed_mps)
        matrix[k] = {t.id: alloc.utility(ex.completion_s(t, 0)) for t in tasks}
    expected = alloc.centralized(matrix, {t.id: (t.x_m, t.y_m) for t in tasks}, sc.allocation.speed_mps)
    got = {t: r.id for r in robots for t, _s, _f in r.app.exec.done}
    assert got == expected
    pages = [x for x in robots[0].protocol.results if "page" in x]
    assert len(pages) == -(-12 // robots[0].app.per_page)  # as many rounds as pages of bids


# --- one view, one table: Chaos's guarantee, kept by the strategies ------------------------------

@settings(max_examples=10, deadline=None, derandomize=True)
@given(robots=st.integers(2, 9), tasks=st.integers(1, 30), seed=st.integers(0, 10_000),
       pattern=st.sampled_from(["static", "continuous"]),
       strategy=st.sampled_from(["dbta", "dbta3", "ibta", "pdbta2", "rdbta"]))
# found by running many: a task re-announced to a grown view and defended by its holder after
# the holder's flag was in (robots completed the round on either table, and each set did the task)
@example(robots=4, tasks=28, seed=1024, pattern="continuous", strategy="dbta3")
@example(robots=4, tasks=28, seed=392, pattern="static", strategy="dbta3")
def test_robots_that_complete_a_round_in_one_view_hold_one_table(robots, tasks, seed, pattern, strategy):
    sc = load(f"scenarios/paper-{pattern}.toml").with_overrides(robots=robots, tasks=tasks, seed=seed,
                                                                 strategy=strategy)
    sc = replace(sc, membership=replace(sc.membership, watch_every_rounds=0))
    s = summarise(sc, inproc.run(sc))
    assert s["rounds_disagreeing"] == 0, [(r["round"], r["split_views"]) for r in s["per_round"] if r["split_views"]]
    assert sum(1 for r in s["per_round"] if r["nodes_complete"]) > 0
    assert s["conflicts"] == 0 and s["duplicated_tasks"] == 0 and s["tasks_completed"] == tasks


def test_a_defence_goes_into_the_robots_own_contribution_never_after_it():
    sc = small("dbta", "static", tasks=6)
    app = DbtaApp(3, sc, sc.task_list(), (0.0, 0.0), sc.chaos.slot_us, False, bid_override={3: {}})
    mine = Entry(4, 3, 1, 64210)
    app.allocated[4], app.won_with[4] = 3, mine  # robot 3 won task 4 in a round others missed
    app.exec.assign(app.by_id[4], 10_000_000)  # (it sets out at 10 s)
    worse = Entry(4, 1, 1, 63758)  # robot 1 re-announces its own win of it
    other = Entry(0, 2, 1, 60000)
    # heard before robot 3 first transmits: the defence is part of what its flag stands for
    app.initial(4, 0)
    held = app._current(4)  # its hold: the entry it won task 4 on, as a hold (see node.alloc)
    assert held[:3] == (4, 3, 0) and held.bid >= mine.bid
    assert held in app.merge((), (worse,))
    assert app.defences == {4: held} and app._defending == [held]
    app.defences.clear()
    # heard after: its flag is out, robots may complete the round without it: not now
    app.initial(5, 0)
    table = app.merge(app.merge((), (other,)), (worse,))
    assert held not in table and worse in table and app.defences == {4: held}
    app.finish(5, table, True, 0)  # the round gave task 4 to robot 1: kept, to defend next round
    assert app.allocated[4] == 1 and app.exec.holds(4) and app.defences == {4: held}
    assert app.repairs[-1]["what"] == KEPT_DEFENDED
    route = list(app.exec.done)
    # (robot 1 has another task before it: robot 3's hold is still the better one now)
    app.plans[1].insert(0, (5, 0))
    app.initial(6, 0)
    table = app.merge((), (worse,))
    assert held in table  # in its next contribution: the better bid wins it back
    app.finish(6, table, True, 0)
    assert app.allocated[4] == 3 and app.defences == {} and app.exec.done == route  # (where it was)
    # a defence that does not win the task back: dropped after its round, not set out yet
    app.allocated[4], app.won_with[4], app.defences[4] = 1, worse, mine  # (as after round 5)
    app.initiates(7, True)
    table = app.initial(7, 0)  # robot 3 opens round 7: its defence goes out with its first frame
    assert mine in table and app._defending == [mine]
    table = app.merge(table, (Entry(4, 2, 1, 65000),))  # a better claim than both
    app.finish(7, table, True, 0)
    assert app.allocated[4] == 2 and not app.exec.holds(4) and app.repairs[-1]["what"] == "dropped"


def test_an_entry_at_least_as_good_as_the_defence_settles_it():
    sc = small("dbta", "static", tasks=6)
    app = DbtaApp(0, sc, sc.task_list(), (0.0, 0.0), sc.chaos.slot_us, False, bid_override={0: {}})
    app.allocated[2], app.won_with[2] = 5, Entry(2, 5, 1, 64000)
    app.initial(1, 0)
    table = app.merge(app.merge((), (Entry(0, 2, 1, 60000),)), (Entry(2, 7, 1, 63000),))
    assert app.defences == {2: Entry(2, 5, 0, 64000)} and not app._defending  # (as a hold)
    table = app.merge(table, (Entry(2, 6, 2, 64100),))  # a better claim arrived in the round too
    app.finish(1, table, True, 0)
    assert app.defences == {} and app.allocated[2] == 6


def test_a_pending_defence_of_a_robot_that_left_is_dropped_with_its_tasks():
    sc = small("dbta", "static", tasks=6)
    app = DbtaApp(0, sc, sc.task_list(), (0.0, 0.0), sc.chaos.slot_us, False, bid_override={0: {}})
    app.allocated[2], app.won_with[2] = 5, Entry(2, 5, 1, 64000)
    app.plans[5] = [(2, 0)]
    app.initial(1, 0)
    app.merge(app.merge((), (Entry(0, 2, 1, 60000),)), (Entry(2, 7, 1, 63000),))
    assert list(app.defences) == [2] and app.defences[2][:3] == (2, 5, 0) and app.defences[2].bid >= 64000
    app._repool(5, 1)  # robot 5 left: task 2 is back in the pool, nobody defends it for 5
    assert 2 not in app.allocated and app.defences == {}


def test_the_summary_counts_rounds_whose_complete_robots_of_one_view_disagree():
    sc = small("dbta", "static", tasks=6)
    def rnd(value, view, complete=True):
        return {"round": 0, "complete": complete, "complete_slot": 3 if complete else None, "off_slot": 20,
                "value": value, "view": view, "members": [0, 1, 2], "heard": [0, 1, 2]}
    a, b = [[1, 0, 1, 64000]], [[1, 2, 1, 64100]]
    def count(*rounds):
        results = {k: {"rounds": [x], "queue": []} for k, x in enumerate(rounds)}
        return summary_mod.build(sc, results, transport="inproc", wall_s=0.0, run_id="t", dead=[])["rounds_disagreeing"]
    assert count(rnd(a, 7), rnd(a, 7), rnd(b, 7, complete=False)) == 0  # the incomplete one may differ
    assert count(rnd(a, 7), rnd(b, 9)) == 0  # two views (a split fleet) may differ
    assert count(rnd(a, 7), rnd(a, 7), rnd(b, 7)) == 1


@pytest.mark.parametrize("loss, seed", [(0.3, 2), (0.8, 1), (0.8, 2)])
def test_lossy_channel_views_differ_and_are_repaired_not_hidden(loss, seed):
    # with heavy frame loss some robots end rounds incomplete: they take nothing from those
    # rounds and claim their wins again; a task given twice is dropped by the worse bid's robot
    sc = small("dbta", "static", tasks=20, seed=seed)
    sc = replace(sc, radio=replace(sc.radio, loss_prob=loss))
    robots = inproc.run(sc)
    s = summarise(sc, robots)
    queued = [t for q in s["queues"].values() for t in q]
    assert s["tasks_allocated"] == len(set(queued))
    assert s["conflicts"] == sum(1 for t in set(queued) if queued.count(t) > 1)
    assert s["unallocated"] == 20 - len(set(queued)) == 0  # nothing lost
    assert s["rounds"] < sc.allocation.max_rounds  # and the robots knew when to stop
    incomplete = sum(1 for r in robots for x in r.protocol.results if not x["complete"])
    if loss >= 0.8:
        assert incomplete > 0  # the situation the repair is for did arise
    for r in robots:
        done = {t: s0 for t, s0, _f in r.app.exec.done}
        for rep in r.app.repairs:
            assert rep["to"] != r.id and rep["what"] in ("dropped", "kept (already under way)", KEPT_DEFENDED)
            if rep["what"] == "dropped" and rep["task"] in done:
                # won back later (its entry was the better: defended a round after): done from then
                assert r.app.allocated[rep["task"]] == r.id and done[rep["task"]] >= rep["at_us"], rep


@pytest.mark.parametrize("i, frames", [(2, 1), (3, 2), (4, 2), (5, 3)])
def test_a_packet_larger_than_one_frame_takes_more_frames_and_more_time(i, frames):
    # the 2-entry layout holds DBTA_2 in one frame; DBTA_3..5 need 2..3 frames per slot
    base = load("scenarios/paper-static.toml").with_overrides(strategy=f"dbta{i}", tasks=12, robots=9, seed=2)
    sc = replace(base, allocation=replace(base.allocation, layout="2x103"))
    robots = inproc.run(sc)
    assert robots[0].app.frames_per_slot == frames and robots[0].app.capacity == 2 * frames
    s = summarise(sc, robots)
    assert s["conflicts"] == 0 and s["unallocated"] == 0
    first = s["per_round"][0]
    # every slot of the round is `frames` ticks long
    assert first["ticks_active"] == pytest.approx(first["slots_active"] * frames, abs=frames)
    entries = max(len(r.protocol.results[0]["value"]) for r in robots)
    assert entries <= 2 * frames
    if frames > 1:
        assert entries > 2  # the aggregate really spilled into a second frame


@pytest.mark.parametrize("echo", [False, True])
@pytest.mark.parametrize("i, loss, seed", [(3, 0.2, 2), (3, 0.4, 1), (5, 0.2, 1), (5, 0.4, 2)])
def test_packets_of_several_frames_under_loss_keep_one_table_per_view(i, loss, seed, echo):
    # a robot that heard one frame of a packet counted the packet's flags and completed rounds
    # without the entries of the frames it lost: 2-7 rounds of each of these runs had robots of
    # one view complete with different tables, and tasks were done twice (found before Chaos's
    # echo, which also spares the third run its incomplete rounds: run with and without it)
    base = load("scenarios/paper-static.toml").with_overrides(strategy=f"dbta{i}", tasks=12, robots=9, seed=seed)
    sc = replace(base, allocation=replace(base.allocation, layout="2x103"), radio=replace(base.radio, loss_prob=loss),
                 chaos=replace(base.chaos, echo=echo))
    robots = inproc.run(sc)
    assert robots[0].app.frames_per_slot > 1
    s = summarise(sc, robots)
    assert s["rounds_disagreeing"] == 0, [(r["round"], r["split_views"]) for r in s["per_round"] if r["split_views"]]
    if not echo:
        assert any(not x["complete"] for r in robots for x in r.protocol.results)  # the loss did bite
    assert s["tasks_completed"] == 12 and s["tasks_lost"] == 0


def test_explicit_robots_and_tasks_from_a_json_file(tmp_path):
    import json

    (tmp_path / "layout.json").write_text(json.dumps(
        {"tasks": [{"x_m": 100.0, "y_m": 50.0, "arrival_s": 0.0}, {"x_m": 10.0, "y_m": 300.0, "arrival_s": 4.0},
                   {"x_m": 500.0, "y_m": 500.0}]}))
    (tmp_path / "robots.json").write_text(json.dumps([[0.0, 0.0], [20.0, 0.0], [40.0, 0.0], [20.0, 20.0]]))
    (tmp_path / "s.toml").write_text("""
[robots]
file = "robots.json"
[chaos]
slot_us = 4500
[tasks]
pattern = "explicit"
file = "layout.json"
[allocation]
strategy = "dbta"
""")
    sc = load(tmp_path / "s.toml")
    assert sc.n == 4 and sc.tasks.count == 3
    assert sc.positions() == [(0.0, 0.0), (20.0, 0.0), (40.0, 0.0), (20.0, 20.0)]
    tasks = sc.task_list()
    assert [(t.x_m, t.y_m, t.arrival_us) for t in tasks] == [(100.0, 50.0, 0), (10.0, 300.0, 4_000_000),
                                                              (500.0, 500.0, 0)]
    s = summarise(sc, inproc.run(sc))
    assert s["tasks_allocated"] == 3 and s["conflicts"] == 0
    for r in inproc.run(sc):  # a task is never started before it is known
        for t, start, _f in r.app.exec.done:
            assert start >= tasks[t].arrival_us


def test_a_bad_task_file_is_a_scenario_error(tmp_path):
    from node.scenario import ScenarioError

    (tmp_path / "s.toml").write_text('[tasks]\npattern = "explicit"\nfile = "missing.json"\n'
                                     '[allocation]\nstrategy = "dbta"\n[chaos]\nslot_us = 4500\n')
    with pytest.raises(ScenarioError, match=r"s\.toml: tasks\.file: expected a readable JSON"):
        load(tmp_path / "s.toml")


def test_an_aata_page_fits_one_frame_for_every_fleet_size():
    # the page size follows the Chaos header (12 bytes with the view id): 3 robots once made
    # 128-byte frames
    from node.allocapp import AataApp
    from node.chaos import HEADER_BYTES
    from node.radio import MAX_FRAME_BYTES
    from node.scenario import parse

    import pytest as _pytest
    from node.scenario import ScenarioError

    for n in range(1, 101):
        text = f"[robots]\ncount = {n}\n[tasks]\ncount = 5\n[allocation]\nstrategy = \"aata\"\n[chaos]\nslot_us = 4500\n"
        if n > 53:  # not even one task's bids of every robot fit: refused with the limit
            with _pytest.raises(ScenarioError, match="at most 53 robots with AATA"):
                parse(text)
            continue
        sc = parse(text)
        app = AataApp(0, sc, sc.task_list(), (0.0, 0.0), sc.chaos.slot_us, True)
        page = app.encode(tuple([0] * (n * app.per_page)))
        assert HEADER_BYTES + app.flags_len + len(page) <= MAX_FRAME_BYTES, n


# --- Chaos's echo: the robot that completed a round first is not the only one ---------------------

# small fleets of a perfect channel (the agreement study's) in which one robot completed rounds
# alone: its final frames all collided (at the others, with the frames of a robot that answered
# the same receptions in the same slots), it set out for a task it won, and the others, who ran
# the round again without its bid, gave the task to another robot, which set out too. (Two more,
# DBTA 5 robots 19 tasks seed 7437 and PDBTA 5 robots 8 tasks seed 6127, do every task once
# without the echo too since holds compete with what their holder has left: DbtaApp._current)
LONE_COMPLETIONS = [("dbta", 4, 24, 5067, "continuous"), ("ibta", 4, 8, 2957, "spiking"),
                    ("ibta", 4, 23, 306, "spiking"), ("pdbta", 4, 10, 5138, "static")]


FLEET_KEYS = ("duplicated_tasks", "tasks_lost", "conflicts", "unallocated", "tasks_completed", "per_round")


def small_fleet(strategy: str, robots: int, tasks: int, seed: int, pattern: str, **opts) -> dict:
    """A run of the agreement study's (no watch rounds); ``opts``: its ``echo`` and
    ``confirm_rounds``."""
    from analysis.agreement_study import one

    return one(strategy, pattern, seed, tasks, robots, keys=FLEET_KEYS, **opts)


def completed_by(s: dict) -> list[set[int]]:
    return [{k for v in row["views"] for k in v["complete"]} for row in s["per_round"]]


@pytest.mark.parametrize("strategy, robots, tasks, seed, pattern", LONE_COMPLETIONS)
def test_a_robot_that_completed_alone_floods_until_the_others_complete_too(strategy, robots, tasks, seed, pattern):
    before = small_fleet(strategy, robots, tasks, seed, pattern, echo=False)
    assert before["duplicated_tasks"]  # (the case is one that did a task twice)
    assert any(len(done) == 1 for done in completed_by(before))  # (in a round one robot completed)
    s = small_fleet(strategy, robots, tasks, seed, pattern)
    assert s["duplicated_tasks"] == s["tasks_lost"] == s["conflicts"] == s["unallocated"] == 0
    assert s["tasks_completed"] == tasks
    assert sum(len(done) == 1 for done in completed_by(s)) < sum(len(done) == 1 for done in completed_by(before))


# --- AATA's confirm rounds: one allocation of the pages every robot completed ---------------------

# small fleets of a perfect channel in which some robots completed an epoch's page round and the
# others did not (Chaos does not tell them): without confirm rounds each allocated the pages it
# had, and tasks were done twice or lost (python -m analysis.agreement_study --strategies aata)
AATA_SPLITS = [(4, 10, 5138, "static"), (5, 6, 3225, "continuous"), (4, 20, 3219, "static"),
               (4, 24, 5067, "continuous"), (4, 19, 7226, "spiking"), (5, 16, 4385, "static")]


def aata_fleet(robots: int, tasks: int, seed: int, pattern: str, confirm_rounds: int) -> dict:
    """Without Chaos's echo, which also spares most of these fleets the rounds that some robots
    completed and others did not: the confirm rounds are tested on their own."""
    return small_fleet("aata", robots, tasks, seed, pattern, echo=False, confirm_rounds=confirm_rounds)


@pytest.mark.parametrize("robots, tasks, seed, pattern", AATA_SPLITS)
def test_aata_confirm_rounds_give_every_task_once_where_pages_completed_at_some_robots(robots, tasks, seed,
                                                                                       pattern):
    before = aata_fleet(robots, tasks, seed, pattern, confirm_rounds=0)
    assert before["duplicated_tasks"] or before["tasks_lost"]  # (the case is one that split)
    s = aata_fleet(robots, tasks, seed, pattern, confirm_rounds=2)
    assert s["duplicated_tasks"] == s["tasks_lost"] == s["conflicts"] == s["unallocated"] == 0
    assert s["tasks_completed"] == tasks


def aata_epoch(tasks: int = 6):
    """An AATA robot of 25 (2 tasks a page) that started an epoch on ``tasks`` static tasks."""
    from node.allocapp import AataApp

    sc = parse(f'[robots]\ncount = 25\n[tasks]\ncount = {tasks}\n[allocation]\nstrategy = "aata"\n')
    app = AataApp(0, sc, sc.task_list(), (0.0, 0.0), sc.chaos.slot_us, True)
    assert app.per_page == 2 and app.wants_round(0, 0)
    return app


def run_pages(app, completed: set[int]) -> None:
    """The epoch's page rounds, each with every robot's bids; ``completed``: the pages whose
    round this robot completed."""
    for p in range(app._pages()):
        assert app.initial(p, 0) != ()
        rows = tuple(100 + k for k in range(app.n * app.per_page))
        assert "allocation" not in app.finish(p, rows, p in completed, 0)


def test_aata_allocates_the_pages_a_confirm_round_says_every_robot_completed():
    app = aata_epoch()
    run_pages(app, {0, 2})
    r = app._pages()
    mine = app.initial(r, 0)
    assert mine == 0b101  # its contribution: the pages it completed
    heard = app.merge(mine, 0b011)  # another robot completed pages 0 and 1
    assert heard == 0b001
    out = app.finish(r, heard, True, 0)
    page0 = set(app.epoch[:2])
    assert set(map(int, out["allocation"])) == page0 and "unconfirmed" not in out
    assert "allocation" not in app.finish(r + 1, heard, False, 0) and not app.epoch
    assert app.wants_round(r + 2, 0)  # pages 1 and 2 go to the next epoch
    assert len(app.epoch) == 4 and not page0 & set(app.epoch)


@pytest.mark.parametrize("heard, pages", [((0b101, 0b101), {0, 2}), ((0b101, 0b001), {0}), ((0b100, 0b111), {2})])
def test_aata_without_a_complete_confirm_round_allocates_the_pages_it_completed_that_all_it_heard_had(heard,
                                                                                                     pages):
    # heard: the values its two confirm rounds ended with (its own bitmap, 0b101, ANDed with
    # those of the robots it heard): a page only it completed is left out once it hears one
    # robot without it
    app = aata_epoch()
    run_pages(app, {0, 2})
    epoch, r = list(app.epoch), app._pages()
    assert app.initial(r, 0) == 0b101 and "allocation" not in app.finish(r, heard[0], False, 0)
    assert app.initial(r + 1, 0) == 0b101
    out = app.finish(r + 1, heard[1], False, 0)
    assert out["unconfirmed"] and set(map(int, out["allocation"])) == {t for p in pages for t in epoch[2 * p:2 * p + 2]}
    assert not app.epoch
    # the rest go on at once, not at the next watch round (round 5 is none: one in 10)
    assert app.watch_enabled() and not app.watch_round(r + 2)
    assert app.wants_round(r + 2, 0) and set(app.epoch) == set(epoch) - set(map(int, out["allocation"]))


def test_aata_confirm_frames_name_their_epoch_and_are_no_page():
    from node.chaos import NotOurs

    app = aata_epoch()
    run_pages(app, {0, 1, 2})
    frame = app.encode(app.initial(app._pages(), 0))
    assert len(frame) == 1 + 2 * app.n * app.per_page and app.decode(frame) == 0b111
    with pytest.raises(ValueError, match="pages the epoch does not have"):
        app.decode(app.encode(0b1111))
    other = aata_epoch(tasks=8)  # another epoch: its tasks differ
    run_pages(other, {0, 1, 2, 3})
    with pytest.raises(NotOurs):
        app.decode(other.encode(0b111))
    page = aata_epoch()  # a robot still at page 0 of the same epoch
    with pytest.raises(NotOurs):
        page.decode(frame)
    with pytest.raises(NotOurs):
        app.decode(page.encode(page.initial(0, 0)))


# --- PDBTA: DBTA in passes (this project's extension) ----------------------------------------------

@settings(max_examples=8, deadline=None, derandomize=True)
@given(robots=st.integers(2, 9), tasks=st.integers(1, 30), seed=st.integers(0, 10_000),
       pattern=st.sampled_from(["static", "continuous", "spiking"]), passes=st.integers(1, 3),
       bids=st.sampled_from(["pdbta", "pdbta2", "pdbta3"]))
def test_pdbta_allocates_every_task_exactly_once_on_a_perfect_channel(robots, tasks, seed, pattern, passes, bids):
    from node.launcher import RunOptions, launch

    sc = load(f"scenarios/paper-{pattern}.toml").with_overrides(robots=robots, tasks=tasks, seed=seed, strategy=bids)
    sc = replace(sc, allocation=replace(sc.allocation, passes=passes),
                 membership=replace(sc.membership, watch_every_rounds=0))
    s = launch(sc, RunOptions(transport="inproc", record=False))
    assert s["tasks_completed"] == s["tasks_total"] == tasks
    assert s["conflicts"] == 0 and s["duplicated_tasks"] == 0 and s["unallocated"] == 0 and s["tasks_lost"] == 0
    assert sorted(t for q in s["queues"].values() for t in q) == list(range(tasks))
    # only every passes-th round allocates
    for row in s["per_round"]:
        if row["round"] % passes != passes - 1:
            assert row["tasks_allocated"] == 0, row


def test_pdbta_bids_again_in_the_second_pass_and_beats_dbta_on_route_quality(tmp_path):
    from node.launcher import RunOptions, launch

    sc = load("scenarios/paper-static.toml").with_overrides(robots=9, tasks=40, seed=3)
    p = launch(sc.with_overrides(strategy="pdbta"), RunOptions(out=tmp_path / "p", transport="inproc"))
    d = launch(sc.with_overrides(strategy="dbta"), RunOptions(out=tmp_path / "d", transport="inproc"))
    assert p["strategy"] == "pdbta5" and p["passes"] == 2
    results = {r["node"]: r for r in log_json(tmp_path / "p" / "run.mcap", "result")}
    second = [x for r in results.values() for x in r["rounds"] if x.get("pass") == 1]
    assert second and sum(x["placed"] for x in second) > 0  # robots bid again, seeing the first pass's table
    assert p["route_makespan_s"] < d["route_makespan_s"]
    from analysis import replay

    v = replay.verify(tmp_path / "p" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])


@pytest.mark.parametrize("strategy", ["pdbta", "rdbta"])
def test_extensions_reallocate_a_dead_robots_tasks(strategy):
    from node.launcher import RunOptions, launch

    sc = load("scenarios/paper-static-kill5.toml").with_overrides(strategy=strategy, tasks=40)
    s = launch(sc, RunOptions(transport="inproc", record=False, baseline=False))
    assert s["tasks_completed"] == s["tasks_total"] and s["tasks_lost"] == 0, s["lost"]


@pytest.mark.parametrize("strategy", ["pdbta", "rdbta"])
def test_extensions_over_netflood_are_refused(strategy):
    # by the scenario, so that a run or a sweep's cell is refused before anything starts
    with pytest.raises(ValueError, match=f"--strategy {strategy} .*{strategy.upper()} over netflood is not built"):
        load("scenarios/line.toml").with_overrides(protocol="netflood", strategy=strategy, tasks=4)


@pytest.mark.parametrize("strategy", ["dbta", "ibta", "aata"])
@pytest.mark.parametrize("pattern", ["continuous", "spiking"])
def test_watch_rounds_change_none_of_the_metrics(strategy, pattern):
    # AATA once put off the last arrivals' epoch to the next watch round (it took them for tasks
    # re-pooled by this robot alone): convergence 50.2 s instead of 40.2 s on the paper's
    # continuous scenario with 40 tasks
    from node.launcher import RunOptions, launch

    sc = load(f"scenarios/paper-{pattern}.toml").with_overrides(robots=9, tasks=24, seed=2, strategy=strategy)
    quiet = replace(sc, membership=replace(sc.membership, watch_every_rounds=0))
    w, q = (launch(x, RunOptions(transport="inproc", record=False)) for x in (sc, quiet))
    assert w["watch_rounds"] > 0 and q["watch_rounds"] == 0
    keys = ("convergence_s", "makespan_s", "radio_on_s", "energy_mj", "conflicts", "tasks_completed", "queues")
    assert {k: w[k] for k in keys} == {k: q[k] for k in keys}


def test_rounds_nobody_completed_allocate_nothing_in_the_summary():
    # a line cut in two by a death, with the original Chaos membership (every round waits for
    # every robot): no round completes after it, yet each robot's incomplete round says what it
    # would have allocated; the summary counted those (convergence ran to the run's end)
    from node.scenario import parse

    sc = parse('[robots]\ncount = 6\nlayout = "line"\nspacing_m = 20.0\n[tasks]\ncount = 10\npattern = "continuous"\n'
               'area_m = [200.0, 200.0]\n[allocation]\nstrategy = "dbta"\nmax_rounds = 60\n[membership]\n'
               'enabled = false\n[[faults]]\nkind = "kill"\nrobot = 3\nat_round = 2\n')
    results = inproc.run(sc)
    s = summarise(sc, results)
    rounds = {x["round"]: x for x in s["per_round"]}
    assert all(rounds[r]["nodes_complete"] == 0 for r in range(2, 60))
    assert any(x.get("allocation") for r in results for x in r.result()["rounds"] if x["round"] >= 2)  # (tentative)
    assert all(rounds[r]["tasks_allocated"] == 0 for r in range(2, 60))
    assert s["rounds_with_allocation"] == sum(1 for r in range(2) if rounds[r]["tasks_allocated"])
    assert s["convergence_s"] < 2 * sc.chaos.period_ms / 1000
