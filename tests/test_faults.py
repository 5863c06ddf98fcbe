"""Membership and faults: views agreed over the radio, scripted kills, restarts and partitions,
allocation that survives them (inproc; the zenoh equivalents are in test_zenoh.py)."""

from __future__ import annotations

import dataclasses
import json
import random
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from analysis import log, replay
from analysis import summary as summary_mod
from node import alloc as alloc_mod
from node.alloc import Entry
from node.allocapp import AataApp, DbtaApp
from node.apps import MaxApp
from node.chaos import HEADER_BYTES, Chaos, NotOurs, RoundState
from node.launcher import RunOptions, launch
from node.protocols.membership import Membership, MembershipConfig, view_id
from node.radio import Outcome, Rx
from node.scenario import ChaosConfig, ScenarioError, load, parse
from node.transport import inproc
from node.wire import LISTEN, TX

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = REPO / "scenarios"


def summarise(sc, robots):
    return summary_mod.build(sc, {r.id: r.result() for r in robots}, transport="inproc", wall_s=0.0,
                             run_id="t", dead=[])


# --- the membership rule, alone ------------------------------------------------------------

def test_a_complete_round_keeps_the_view():
    m = Membership(2, 5)
    assert m.end_round(flags=0b11111, heard=True, complete=True, tainted=False) == 0b11111


def test_a_member_missing_from_two_incomplete_rounds_is_dropped():
    m = Membership(0, 5, MembershipConfig(suspect_rounds=2))
    assert m.end_round(0b10111, True, False, False) == 0b11111  # one miss: a glitch, no change
    assert m.end_round(0b10111, True, False, False) == 0b10111  # two: robot 3 is out
    assert m.view == view_id(0b10111) != view_id(0b11111)


def test_a_robot_heard_in_another_view_comes_in_and_a_heard_member_stays():
    m = Membership(0, 6)
    m.mask = 0b000111
    assert m.end_round(0b111011, True, False, True) == 0b111111  # 3, 4, 5 heard (foreign): in


def test_silence_makes_every_robot_an_initiator_then_isolation_makes_it_alone():
    m = Membership(4, 6, MembershipConfig(isolation_rounds=3), initiator=0)
    assert m.initiator() == 0
    m.end_round(0, heard=False, complete=False, tainted=False)
    assert m.initiator() == 4 and m.mask == 0b111111  # no evidence against anyone yet
    m.end_round(0, False, False, False)
    m.end_round(0, False, False, False)
    assert m.mask == 1 << 4 and m.initiator() == 4


def test_after_a_silent_round_the_self_started_round_drops_the_missing_at_once():
    m = Membership(1, 4, initiator=0)
    m.end_round(0, False, False, False)  # the initiator is gone: silence
    assert m.end_round(0b1110, True, False, False) == 0b1110


def test_view_ids_tell_apart_sets_that_differ_beyond_64_robots():
    big = (1 << 250) - 1
    assert view_id(big) != view_id(big & ~(1 << 200)) != view_id(big & ~(1 << 3))
    assert view_id(big) == view_id((1 << 250) - 1)


def test_membership_disabled_is_the_original_chaos():
    m = Membership(0, 4, MembershipConfig(enabled=False))
    assert m.end_round(0b0001, True, False, True) == 0b1111 and m.view == 0


# --- Chaos with views ------------------------------------------------------------------------

CFG = ChaosConfig(slot_us=4000, period_ms=2000, rounds=3)


def chaos(node: int, n: int = 4) -> Chaos:
    return Chaos(node, n, CFG, MaxApp(node, 1), random.Random(node))


def frame_of(sender: int, flags: int, value: int, members: int, n: int = 4) -> bytes:
    c = chaos(sender, n)
    st_ = RoundState(round=0, start=0, flags=flags, value=value, joined=True, tx_next=False,
                     members=members, view=view_id(members))
    return c.encode(st_, 0)


def test_the_initiator_of_a_smaller_view_bids_before_its_first_frame():
    # robots 0 and 1 are out of robot 2's view: robot 2 opens the round, its flag goes out in
    # slot 0, so its bid must be in that frame (it used to bid at its first reception: robots
    # completed the round without its bid, and those that heard it later held another table)
    sc = parse(SLEEPERS.format(name="v", seed=3, n=4, layout="line", columns="", interference=45.0, tasks=4,
                               pattern="static", area=100.0, strategy="dbta", rounds=10, alloc=""), "v.toml")
    app = DbtaApp(2, sc, sc.task_list(), (40.0, 0.0), sc.chaos.slot_us, False)
    c = Chaos(2, 4, sc.chaos, app, random.Random(2), sc.membership)
    c.membership.mask = 0b1100
    a = c.on_tick(0)
    assert a.kind == TX and c.st.initiator == 2
    assert c.st.value and all(e.winner == 2 for e in c.st.value)
    assert app.decode(a.frame[HEADER_BYTES + c.flags_len:]) == c.st.value
    # and robot 3, not opening it, bids at its first reception, as Algorithm 1 says
    app3 = DbtaApp(3, sc, sc.task_list(), (60.0, 0.0), sc.chaos.slot_us, False)
    c3 = Chaos(3, 4, sc.chaos, app3, random.Random(3), sc.membership)
    c3.membership.mask = 0b1100
    assert c3.on_tick(0).kind == LISTEN and c3.st.value == ()


@pytest.mark.parametrize("entry", [Entry(999, 2, 1, 65000), Entry(1, 9, 1, 65000)])
def test_a_frame_with_an_entry_for_a_task_or_robot_the_run_lacks_is_counted_not_merged(entry):
    # the layout's fields hold far more tasks and robots than a run has: such an entry naming the
    # receiver used to be allocated to it, and its executor crashed on the unknown task
    sc = parse(SLEEPERS.format(name="v", seed=3, n=4, layout="line", columns="", interference=45.0, tasks=4,
                               pattern="static", area=100.0, strategy="dbta", rounds=10, alloc=""), "v.toml")
    def node(k):
        app = DbtaApp(k, sc, sc.task_list(), (20.0 * k, 0.0), sc.chaos.slot_us, k == 0, bid_override={k: {}})
        return Chaos(k, 4, sc.chaos, app, random.Random(k), sc.membership)
    sender, c = node(0), node(2)
    sender.on_tick(0)
    st_ = sender.st
    forged = sender.encode(RoundState(round=0, start=0, flags=0b0001, value=(entry,), joined=True, tx_next=False,
                                      members=st_.members, view=st_.view), 0)
    c.on_tick(0)
    c.on_reception(0, Outcome(Rx.RX, (0,), forged))
    assert c.st.bad_frames == 1 and not c.st.heard and c.st.value == ()
    c.on_reception(0, Outcome(Rx.RX, (0,), sender.encode(st_, 0)))  # the real frame still counts
    assert c.st.heard and c.st.flags & 1


def test_line_faults_keep_one_table_per_view():
    # the scenario whose kills, restart and partition made views' initiators bid late
    sc = load(SCENARIOS / "line-faults.toml")
    s = summarise(sc, inproc.run(sc))
    assert sum(r["nodes_complete"] for r in s["per_round"]) > 0
    views_agreed(s)


def test_a_foreign_frame_brings_flags_not_payload_and_taints_the_round():
    c = chaos(1)
    assert c.on_tick(0).kind == LISTEN
    c.on_reception(0, Outcome(Rx.RX, (2,), frame_of(2, 0b1101, 0xFFFFFFFF, members=0b0111)))
    assert c.st.flags == 0b1111 and c.st.tainted
    assert c.st.value == MaxApp(1, 1).initial(0)  # the foreign maximum was not merged
    assert not c.st.complete  # all flags set, but tainted: never complete
    a = c.on_tick(1)
    assert a.kind == TX and a.frame[7] & 0x02  # the taint travels on


def test_a_round_completes_on_the_members_of_the_view_only():
    c = chaos(0)
    c.membership.mask = 0b0011  # robots 2 and 3 are out of the view
    c.on_tick(0)  # initiator: transmits
    c.on_tick(1)
    c.on_reception(1, Outcome(Rx.RX, (1,), frame_of(1, 0b0011, 5, members=0b0011)))
    assert c.st.complete and c.st.members == 0b0011


# --- scenario files --------------------------------------------------------------------------

LINE = (SCENARIOS / "line.toml").read_text()


@pytest.mark.parametrize("faults, field", [
    ('kind = "explode"', "faults[0].kind"),
    ('kind = "kill"\nrobot = 8\nat_round = 1', "faults[0].robot"),
    ('kind = "kill"\nrobot = 1', "faults[0].at_s"),
    ('kind = "kill"\nrobot = 1\nat_s = 1.0\nat_round = 1', "faults[0].at_s"),
    ('kind = "kill"\nrobot = 1\nat_s = -1.0', "faults[0].at_s"),
    ('kind = "kill"\nrobot = 1\nat_s = 1e300', "faults[0].at_s"),
    ('kind = "kill"\nrobot = 1\nat_round = 2', "faults[0].at_round"),  # line.toml runs 2 rounds
    ('kind = "kill"\nrobot = true\nat_round = 1', "faults[0].robot"),
    ('kind = "kill"\nrobot = 1\nat_round = 1\ncolour = "red"', "faults[0].colour"),
    ('kind = "restart"\nrobot = 1\nat_round = 1', "faults[0]"),
    ('kind = "partition"\ngroups = [[0, 1]]\nfrom_s = 0.0', "faults[0].groups"),
    ('kind = "partition"\ngroups = [[0, 1], [1, 2]]\nfrom_s = 0.0', "faults[0].groups"),
    ('kind = "partition"\ngroups = [[0, 1], []]\nfrom_s = 0.0', "faults[0].groups"),
    ('kind = "partition"\ngroups = [[0, 1], [2]]\nfrom_s = 2.0\nto_s = 1.0', "faults[0].to_s"),
    ('kind = "partition"\ngroups = [[0, 1], [2]]\nrobot = 1\nfrom_s = 0.0', "faults[0]"),
])
def test_bad_faults_name_the_field(faults, field):
    with pytest.raises(ScenarioError) as e:
        parse(LINE + "\n[[faults]]\n" + faults + "\n", "bad.toml")
    assert e.value.field == field and str(e.value).startswith("bad.toml: ")


def test_faults_are_checked_again_when_the_fleet_shrinks():
    sc = parse(LINE + '\n[[faults]]\nkind = "kill"\nrobot = 7\nat_round = 1\n', "f.toml")
    with pytest.raises(ScenarioError, match="faults\\[0\\].robot"):
        sc.with_overrides(robots=5)


def test_fault_plan_lives_and_cuts():
    sc = parse(LINE.replace("rounds = 2", "rounds = 10") + """
[[faults]]
kind = "kill"
robot = 3
at_round = 2
[[faults]]
kind = "restart"
robot = 3
at_s = 9.0
[[faults]]
kind = "partition"
groups = [[0, 1], [5, 6]]
from_round = 4
to_round = 6
""", "f.toml")
    plan = sc.fault_plan()
    assert plan.lives(3) == [(0, 1000), (2250, sc.chaos.end_tick)]
    assert plan.lives(2) == [(0, sc.chaos.end_tick)]
    assert plan.cut(2000, 1, 5) and plan.cut(2999, 6, 0) and not plan.cut(3000, 1, 5)
    assert not plan.cut(2500, 1, 0) and not plan.cut(2500, 3, 5)  # same group / in no group


# --- whole runs ----------------------------------------------------------------------------

def completions_by_the_living(sc, s) -> None:
    """Every task completed by some robot, or counted lost with a reason."""
    done = set()
    for k, q in s["queues"].items():
        for t in q:
            done.add(t)
    assert done | {x["task"] for x in s["lost"]} == {t.id for t in sc.task_list()}
    assert all(x["reason"] for x in s["lost"])
    assert s["tasks_completed"] == len(done) and s["tasks_lost"] == len(s["lost"])


def views_agreed(s) -> None:
    """No round claims a membership that some robot completing it did not use, and robots that
    completed a round in one view hold one table."""
    assert s.get("rounds_disagreeing", 0) == 0, [(r["round"], r["split_views"]) for r in s["per_round"]
                                                 if r.get("split_views")]
    for row in s["per_round"]:
        used = {k: tuple(v["members"]) for v in row["views"] for k in v["robots"]}
        for v in row["views"]:
            for k in v["complete"]:
                for m in v["members"]:
                    if m in used:
                        assert used[m] == tuple(v["members"]), (row["round"], k, m)


def test_the_issue_kill_allocates_and_completes_everything_with_survivors_only():
    sc = load(SCENARIOS / "paper-static-kill5.toml")
    victims = {3, 7, 11, 17, 22}
    robots = inproc.run(sc)
    s = summarise(sc, robots)
    assert s["killed"] == sorted(victims)
    assert s["tasks_total"] == s["tasks_completed"] == 140 and s["tasks_lost"] == 0
    assert all(not s["queues"][str(v)] for v in victims)  # they died before finishing anything
    for f in s["faults"]:
        assert f["rounds_to_recover"] is not None and f["rounds_to_recover"] <= 3
    # the victims cut the grid in two: each half keeps allocating, so tasks get done twice
    left, right = {0, 1, 2, 5, 6, 10, 15, 16, 20, 21}, {4, 8, 9, 12, 13, 14, 18, 19, 23, 24}
    split = 0
    for row in s["per_round"][4:]:
        done = [set(v["members"]) for v in row["views"] if v["complete"]]
        assert all(d <= left or d <= right for d in done)
        split += sorted(map(sorted, done)) == [sorted(left), sorted(right)]
    assert split >= 5  # rounds in which both halves completed, each in its own view
    assert s["duplicated_tasks"] == s["conflicts"] > 0
    views_agreed(s)
    completions_by_the_living(sc, s)


# killed once they hold tasks: IBTA allocates one or two tasks a round, AATA's first epoch of
# 60 tasks takes 30 rounds
@pytest.mark.parametrize("strategy, kill_round", [("dbta", 5), ("ibta", 20), ("aata", 35), ("dbta3", 5)])
def test_connected_survivors_reallocate_every_task_of_the_dead(strategy, kill_round):
    text = (SCENARIOS / "paper-static.toml").read_text().replace("count = 140", "count = 60")
    for v in (6, 8, 12, 16, 18):  # an X across the grid: the 20 survivors stay connected
        text += f'\n[[faults]]\nkind = "kill"\nrobot = {v}\nat_round = {kill_round}\n'
    sc = parse(text, str(SCENARIOS / "x.toml")).with_overrides(strategy=strategy)
    robots = inproc.run(sc)
    s = summarise(sc, robots)
    assert s["tasks_completed"] == 60 and s["tasks_lost"] == 0 and s["unallocated"] == 0
    held = {t for v in (6, 8, 12, 16, 18) for life in robots[v].result()["lives"] for t in life["unfinished"]}
    assert held and s["tasks_reallocated"] >= len(held)  # what the victims held went to survivors
    for t in held:
        assert any(t in s["queues"][str(k)] for k in range(sc.n) if k not in (6, 8, 12, 16, 18))
    for f in s["faults"]:
        assert f["rounds_to_recover"] <= 3
    views_agreed(s)
    completions_by_the_living(sc, s)
    # after the re-pool, survivors' complete rounds never wait for a victim again
    for row in s["per_round"]:
        if row["round"] >= kill_round + 3:
            assert all(not set(v["members"]) & {6, 8, 12, 16, 18} for v in row["views"] if v["complete"])


def test_line_kill_restart_partition_heal(tmp_path):
    sc = load(SCENARIOS / "line-faults.toml")
    s = launch(sc, RunOptions(transport="inproc", out=tmp_path))
    assert s["baseline"]["tasks_completed"] == s["tasks_total"]
    assert s["makespan_penalty_s"] == pytest.approx(s["makespan_s"] - s["baseline"]["makespan_s"])
    kinds = [f["kind"] for f in s["faults"]]
    assert kinds == ["kill", "restart", "partition", "heal"]
    assert all(f["rounds_to_recover"] is not None and f["rounds_to_recover"] <= 3 for f in s["faults"])
    rows = {row["round"]: row for row in s["per_round"]}
    part = [r for r in rows if 15 <= r < 25 and r - 15 >= 3]
    # during the cut: two components, each completing in its own view
    for r in part:
        done = sorted(tuple(v["members"]) for v in rows[r]["views"] if v["complete"])
        assert done == [(0, 1, 2, 3), (4, 5, 6, 7)], (r, rows[r]["views"])
    # after the heal one view again, and the restarted robot 3 worked in its second life
    assert [v["members"] for v in rows[28]["views"]] == [list(range(8))]
    assert s["tasks_completed"] == s["tasks_total"] and s["tasks_lost"] == 0
    results = {r["node"]: r for r in log.json_messages(tmp_path / "run.mcap", "result")}
    lives = results[3]["lives"]
    assert [life["killed"] for life in lives] == [True, False] and lives[1]["queue"]
    # conflicting claims from the two sides were repaired (what could not be is counted)
    assert sum(len(r["repairs"]) for r in results.values()) > 0
    assert s["duplicated_tasks"] == s["conflicts"]
    views_agreed(s)
    completions_by_the_living(sc, s)
    v = replay.verify(tmp_path / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])
    assert v.receptions > 0
    # the report marks the rejoined robot and the partition, lists the faults and each round's views
    from analysis import report

    page = report.build(tmp_path / "run.mcap")
    assert "<h2>Faults</h2>" in page and "3: rejoined" in page
    assert "[0, 1, 2] (3/3 complete)" in page and "[watch]" in page
    data = json.loads(re.search(r"<script type='application/json' id='report-data'>(.*?)</script>", page).group(1))
    assert data["robot_states"]["3"] == "killed, then rejoined"
    split = [R for R in data["rounds"] if len(R["components"]) > 1]
    # the line split only while robot 3 was dead or cut, or asleep after its restart at round 8
    # (a later life sleeps to the next watch round, 10)
    assert split and all(R["faults"] or 8 <= R["round"] < 10 for R in split), [R["round"] for R in split]
    assert any(f.startswith("partition") for R in split for f in R["faults"])


def test_a_robot_dead_from_the_start_holds_nobody():
    sc = load(SCENARIOS / "demo.toml")
    robots = inproc.run(sc, crash={24: 0})
    s = summarise(sc, [r for r in robots if r.id != 24])
    assert [row["nodes_complete"] for row in s["per_round"]] == [0, 0, 24]
    assert s["per_round"][2]["agree"]


# --- a property over random fault schedules ------------------------------------------------

SMALL = """
[scenario]
name = "prop"
seed = {seed}
[robots]
count = {n}
layout = "{layout}"
spacing_m = 20.0
[radio]
range_m = 25.0
interference_range_m = 35.0
[chaos]
slot_us = 4500
[tasks]
count = 10
pattern = "{pattern}"
area_m = [150.0, 150.0]
[allocation]
strategy = "{strategy}"
layout = "20x13"
max_rounds = 40
"""


@st.composite
def schedules(draw):
    n = draw(st.integers(4, 7))
    faults = []
    for k in draw(st.lists(st.integers(0, n - 1), max_size=3, unique=True)):
        kill = draw(st.integers(0, 20))
        faults.append(f'[[faults]]\nkind = "kill"\nrobot = {k}\nat_round = {kill}\n')
        if draw(st.booleans()):
            faults.append(f'[[faults]]\nkind = "restart"\nrobot = {k}\nat_round = {kill + draw(st.integers(1, 10))}\n')
    if draw(st.booleans()):
        cut = draw(st.integers(1, n - 1))
        a = draw(st.integers(0, 25))
        faults.append(f'[[faults]]\nkind = "partition"\ngroups = [{list(range(cut))}, {list(range(cut, n))}]\n'
                      f'from_round = {a}\nto_round = {a + draw(st.integers(1, 10))}\n')
    text = SMALL.format(seed=draw(st.integers(1, 50)), n=n, layout=draw(st.sampled_from(["line", "grid"])),
                        pattern=draw(st.sampled_from(["static", "continuous"])),
                        strategy=draw(st.sampled_from(["dbta", "ibta", "aata"])))
    return text + "\n".join(faults)


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(schedules())
def test_random_fault_schedules_keep_the_invariants(text):
    sc = parse(text, "prop.toml")
    robots = inproc.run(sc)
    s = summarise(sc, robots)
    completions_by_the_living(sc, s)
    views_agreed(s)
    # nobody did work while dead: every task a robot finished, it started and finished in a life
    plan, slot, end = sc.fault_plan(), sc.chaos.slot_us, sc.chaos.end_tick
    for r in robots:
        for t, s0, f in r.result()["queue"]:
            assert any(a * slot <= s0 and (f <= b * slot or b == end) for a, b in plan.lives(r.id)), (r.id, t)


def test_the_fault_studys_table_says_never_for_a_run_that_never_recovered():
    from analysis.fault_study import FIELDS, markdown

    rows = [{**{k: "1" for k in FIELDS}, "case": "c", "strategy": "dbta", "rounds_to_recover_max": v} for v in ("2", "")]
    assert "| c | dbta | never |" in markdown(rows)
    assert "| c | dbta | 2 |" in markdown(rows[:1])


@pytest.mark.parametrize("protocol", ["chaos", "netflood"])
def test_a_joining_robot_promises_silence_up_to_its_join_tick_exactly(protocol):
    # mrta node --rejoin: join_at(start, 0). Its silence [0, start) was once extended by the
    # first listening slot before it was published, so re-execution (which reads the join tick
    # from that record) joined a tick late and every non-realtime restart failed replay --verify
    sc = parse(Path("scenarios/line.toml").read_text(), "line.toml").with_overrides(protocol=protocol)
    from node.robot import Robot
    from node.wire import OFF, decode_air

    r = Robot(sc, 3)
    start = sc.chaos.round_start_tick(4)
    r.shim.join_at(start, 0)
    air = [decode_air(d) for topic, d in r.advance() if topic == "air"]
    assert (air[0].tick, air[0].horizon, air[0].action) == (0, start, OFF)
    assert air[1:] and air[1].tick == start  # what it does from the join on, in a record of its own


def test_a_round_that_completed_before_a_fault_in_its_midst_is_no_recovery_from_it(tmp_path):
    # robot 2 dies at 3 s, after round 1 (from 2 s) had completed: that round once counted as
    # the recovery, 1 s before the fault (recovered_after_s -1.0), though rounds 2 and 3 failed
    p = tmp_path / "m1.toml"
    p.write_text('[scenario]\nseed = 1\n[robots]\ncount = 3\nlayout = "line"\nspacing_m = 20.0\n'
                 '[radio]\nrange_m = 25.0\ninterference_range_m = 45.0\n[chaos]\napp = "max"\nrounds = 4\n'
                 '[[faults]]\nkind = "kill"\nrobot = 2\nat_s = 3.0\n')
    s = launch(load(p), RunOptions(out=tmp_path / "run", transport="inproc"))
    (f,) = s["faults"]
    rows = {r["round"]: r for r in s["per_round"]}
    assert f["round"] == 1 and rows[1]["nodes_complete"] == 3  # (completed, before the fault)
    assert rows[2]["nodes_complete"] == rows[3]["nodes_complete"] == 0
    assert f["recovered_round"] is None and f["recovered_after_s"] is None


def test_the_initiator_and_a_neighbour_killed_in_one_round_replay_as_they_ran(tmp_path):
    # robot 0 sends its round-1 frame, decides to listen, and dies waiting for robot 1, which
    # died at the same tick: re-execution once asked the log for robot 1's next record
    s = launch(load("scenarios/line.toml"), RunOptions(out=tmp_path, transport="inproc", kill={0: 1, 1: 1}))
    assert s["dead"] == [0, 1]
    v = replay.verify(tmp_path / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])
    assert v.reexecuted["frames"] > 0


def test_a_kill_after_the_last_round_that_runs_is_not_applied(tmp_path):
    # the line's 2 rounds are 0 and 1: --kill 3@1 lands, and a kill at a round no robot starts
    # (what --kill K@R becomes when R falls between watch rounds at the end) lands nowhere
    sc = load("scenarios/line.toml")
    s = launch(sc, RunOptions(out=tmp_path / "a", transport="inproc", kill={3: 1}))
    (f,) = s["external_faults"]
    assert s["dead"] == [3] and s["killed_at_round"] == {"3": 1} and f["applied"] and f["round"] == 1
    from node.transport import inproc as inproc_mod

    killed: dict[int, int] = {}
    robots = inproc_mod.run(sc, kill={3: 5}, killed=killed)  # (no round 5 in this run)
    assert killed == {} and all(r.done for r in robots)


# --- sleepers, watch rounds and views that differ (found by probes, 2026-12-18) ------------

def test_a_partial_round_lets_robots_in_and_concludes_nothing_else():
    m = Membership(0, 5, MembershipConfig(suspect_rounds=1, isolation_rounds=1))
    m.mask = 0b00111
    # robots 1 and 2 missing (asleep), robot 4 heard: it comes in, nobody goes out
    assert m.end_round(0b10001, True, False, True, partial=True) == 0b10111
    assert m.missing == {} and not m.self_start
    # silence in such a round is no evidence of a cut either (isolation_rounds = 1 would isolate)
    assert m.end_round(0, False, False, False, partial=True) == 0b10111
    assert m.silent == 0 and not m.self_start and m.initiator() == 0
    # the same rounds, not partial: robot 1 and 2 out at once, then alone
    assert m.end_round(0b10001, True, False, True) == 0b10001
    assert m.end_round(0, False, False, False) == 0b00001


SLEEPERS = """
[scenario]
name = "{name}"
seed = {seed}

[robots]
count = {n}
layout = "{layout}"
spacing_m = 20.0
{columns}

[radio]
model = "udg"
range_m = 25.0
interference_range_m = {interference}

[chaos]
slot_us = 4500

[tasks]
count = {tasks}
pattern = "{pattern}"
area_m = [{area}, {area}]

[allocation]
strategy = "{strategy}"
max_rounds = {rounds}
{alloc}
"""


def run_sleepers(**kw):
    text = SLEEPERS.format(**{"alloc": "", **kw}) + kw.get("faults", "")
    sc = parse(text, f"{kw['name']}.toml")
    s = summarise(sc, inproc.run(sc))
    views_agreed(s)
    completions_by_the_living(sc, s)
    return sc, s


def kill_restart(robot, at_round, back_at_round):
    return (f'\n[[faults]]\nkind = "kill"\nrobot = {robot}\nat_round = {at_round}\n'
            f'\n[[faults]]\nkind = "restart"\nrobot = {robot}\nat_round = {back_at_round}\n')


def test_a_robot_that_stopped_is_taken_back_when_a_restart_sets_the_others_allocating():
    # the cut vertex of a 5-robot line dies and comes back; robot 4 had stopped (its half done)
    # when the others took up allocating again: it was dropped from their view, and at watch
    # round 20 it woke into a view the others had left; the views merged only at round 40
    sc, s = run_sleepers(name="line5", seed=3, n=5, layout="line", columns="", interference=45.0, tasks=12,
                         pattern="static", area=300.0, strategy="dbta", rounds=40, alloc='layout = "20x13"', faults=kill_restart(2, 1, 10))
    later = [row for row in s["per_round"] if row["round"] >= 15]
    assert later and all(len(row["views"]) == 1 and row["views"][0]["members"] == list(range(5))
                         and row["nodes_complete"] == 5 for row in later), \
        [(row["round"], row["views"]) for row in later]
    assert s["tasks_lost"] == 0


@pytest.mark.parametrize("strategy", ["dbta", "ibta"])
def test_a_healed_partition_merges_the_robots_that_had_stopped_on_each_side(strategy):
    # one robot on each side stopped before the heal: the others dropped them, then took them
    # back at every watch round and dropped them again (a 10-round cycle to the end of the run)
    sc, s = run_sleepers(name="grid8", seed=72, n=8, layout="grid", columns="columns = 4", interference=35.0,
                         tasks=12, pattern="continuous", area=200.0, strategy=strategy, rounds=40, faults="""
[[faults]]
kind = "partition"
groups = [[0, 1, 4, 5], [2, 3, 6, 7]]
from_round = 1
to_round = 15
""")
    rows = {row["round"]: row for row in s["per_round"]}
    whole = [r for r, row in rows.items() if r > 15 and row["nodes_complete"] == 8]
    assert whole and min(whole) <= 22, sorted(whole)
    # once whole, the fleet stays whole: every round from then on completes for all eight
    assert all(rows[r]["nodes_complete"] == 8 for r in rows if r >= min(whole)), \
        [(r, rows[r]["nodes_complete"]) for r in sorted(rows) if r >= min(whole)]


def test_aata_after_a_restart_agrees_again_and_runs_no_epoch_it_cannot_complete():
    # robot 1 comes back with no memory: it used to start an epoch on the tasks the others hold
    # (page rounds against their watch rounds), and no round completed again
    sc, s = run_sleepers(name="aata2", seed=33, n=2, layout="line", columns="", interference=35.0, tasks=2,
                         pattern="static", area=200.0, strategy="aata", rounds=60, faults=kill_restart(1, 2, 7))
    later = [row for row in s["per_round"] if row["round"] >= 10]
    assert later and all(row["watch"] and row["nodes_complete"] == 2 for row in later), \
        [(row["round"], row["nodes_complete"], row["watch"]) for row in later]
    # nobody noticed the death (everyone slept through it) and the new life cannot know the task
    # robot 1 held: it waits for it, and a watch round hands it over (it was lost before)
    assert s["tasks_lost"] == 0 and s["tasks_completed"] == 2, s["lost"]


@pytest.mark.parametrize("strategy", ["dbta", "ibta", "aata"])
@pytest.mark.parametrize("at_round, back_at_round", [(2, 7), (12, 17)])
def test_a_restarted_robot_gets_back_the_task_nobody_holds(strategy, at_round, back_at_round):
    # the AATA case above, and the same with the death and the return between two watch rounds
    # (everyone asleep). DBTA, IBTA: the new life bids for every task it sees, the holder
    # defends its own, and the task nobody holds any more is won back and done. AATA: the new
    # life waits for its tasks, and the others hand them over in watch rounds
    sc, s = run_sleepers(name="two", seed=33, n=2, layout="line", columns="", interference=35.0, tasks=2,
                         pattern="static", area=200.0, strategy=strategy, rounds=60,
                         faults=kill_restart(1, at_round, back_at_round))
    assert s["tasks_lost"] == 0 and s["tasks_completed"] == 2, s
    rows = {row["round"]: row for row in s["per_round"]}
    assert max(rows) > back_at_round + 4 and rows[max(rows)]["nodes_complete"] == 2


def test_only_a_watch_round_that_heard_another_view_keeps_robots_on_for_the_next_round():
    sc = parse(SLEEPERS.format(name="a", seed=1, n=3, layout="line", columns="", interference=45.0, tasks=6,
                               pattern="static", area=100.0, strategy="dbta", rounds=40, alloc=""), "a.toml")
    every = sc.membership.watch_every_rounds
    app = DbtaApp(0, sc, sc.task_list(), (0.0, 0.0), 4500, True)
    app._watch = True
    # failed within one view (the radio's doing): its robots that completed it sleep through
    # the next round, which could not complete; the next watch round tries again
    app.on_round_end(every, 0b011, 0b011, False, False)
    assert app.rewatch == 0 and not app.watching(every + 1, 0)
    # it heard another view's frames, or a robot out of its view: the views differ
    app.on_round_end(every, 0b011, 0b011, False, True)
    assert app.rewatch == 1 and app.watching(every + 1, 0) and app.partial_round(every + 1)
    app.on_round_end(every + 1, 0b111, 0b011, False, False)  # the partial round failed too
    assert app.rewatch == 0 and not app.watching(every + 2, 0)
    app.on_round_end(2 * every, 0b111, 0b011, False, False)
    assert app.rewatch == 1
    app.on_round_end(2 * every + 1, 0b111, 0b111, True, False)
    assert app.rewatch == 0
    # AATA does not take part in that round (a watch frame fails an epoch's page round)
    aata = AataApp(0, sc, sc.task_list(), (0.0, 0.0), 4500, True)
    aata.on_round_end(every, 0b111, 0b011, False, True)
    assert aata.rewatch == 0 and not aata.watching(every + 1, 0)


def test_aata_watch_frames_agree_whatever_pages_ran_before_and_are_not_pages():
    sc = parse(SLEEPERS.format(name="a", seed=1, n=3, layout="line", columns="", interference=45.0, tasks=6,
                               pattern="static", area=100.0, strategy="aata", rounds=4, alloc=""), "a.toml")
    a, b, c = (AataApp(k, sc, sc.task_list(), (0.0, 0.0), 4500, k == 0) for k in range(3))
    a.epoch, c.epoch = [0, 1, 2], [0, 1, 2]  # page 0 of the same epoch: its bids are read
    frame = a.encode(a.initial(0, 0))
    assert c.decode(frame) == a.initial(0, 0)
    c.page = 1
    with pytest.raises(NotOurs):
        c.decode(frame)  # another page
    with pytest.raises(NotOurs):
        b.decode(frame)  # b runs no epoch (a watch round): a page is not a watch frame
    a.epoch, a.page = [], 5  # watch frames agree whatever page each robot's last epoch reached
    watch = a.encode(a.initial(0, 0))
    assert b.decode(watch) == a.initial(0, 0)
    with pytest.raises(NotOurs):
        c.decode(watch)  # and a robot in an epoch does not read a watch frame as its page
    c.page = 255  # (page numbers wrap at 255: page 255 is not taken for a watch frame)
    with pytest.raises(NotOurs):
        c.decode(watch)


# --- AATA: a restarted robot is handed its last life's tasks in watch rounds ----------------------

def aata_fleet_apps(n: int, tasks: int = 6):
    sc = parse(SLEEPERS.format(name="a", seed=4, n=n, layout="line", columns="", interference=45.0, tasks=tasks,
                               pattern="static", area=400.0, strategy="aata", rounds=200, alloc=""), "a.toml")
    return sc, [AataApp(k, sc, sc.task_list(), (0.0, 0.0), 4500, k == 0) for k in range(n)]


def run_watch_round(apps, r: int, complete: bool = True) -> bytes:
    """Watch round ``r`` among ``apps``, every robot hearing every other: each one's value, the
    OR of them all (Chaos's merge, in any order), its end."""
    full = (1 << len(apps)) - 1
    for a in apps:
        assert a.wants_round(r, r * 2_000_000) and a._watch
    values = [a.initial(r, 0) for a in apps]
    merged = values[0]
    for v in values[1:]:
        merged = apps[0].merge(merged, v)
    for a in apps:
        assert a.decode(a.encode(values[0])) == values[0]
        a.on_round_end(r, full, full, complete, False)
        a.finish(r, merged, complete, r * 2_000_000)
    return merged


def holders_of(apps, owners: dict[int, int], heard_until: int) -> None:
    """Every robot but the restarted ones knows the allocation ``owners`` (task -> robot, made in
    round 0) and heard every robot in rounds 0..heard_until."""
    full = (1 << len(apps)) - 1
    for a in apps:
        a._begin_life(0)  # (their first life, begun at round 0)
        a.apply(dict(owners), 0, round_no=0)
        for r in range(heard_until + 1):
            a.on_round_end(r, full, full, True, False)


def test_aata_hands_a_restarted_robot_the_tasks_its_last_life_may_not_have_finished():
    sc, apps = aata_fleet_apps(3)
    every = sc.membership.watch_every_rounds
    owners = {0: 1, 1: 1, 2: 1, 3: 0, 4: 2, 5: 0}
    scratch = AataApp(0, sc, sc.task_list(), (0.0, 0.0), 4500, True)
    scratch.apply(dict(owners), 0, round_no=0)
    bounds = dict(scratch.replay_plan(1))  # robot 1's finish bounds, as the others know them
    # robot 1 was last heard in a round that started after its first task's finish bound
    slot = sc.chaos.slot_us
    heard_until = next(r for r in range(1000) if sc.chaos.round_start_tick(r) * slot >= min(bounds.values()))
    assert sc.chaos.round_start_tick(heard_until) * slot < max(bounds.values())
    holders_of(apps, owners, heard_until)
    later = [t for t, f in bounds.items() if f > sc.chaos.round_start_tick(heard_until) * slot]
    assert 0 < len(later) < 3
    born = (heard_until // every + 1) * every + 3  # died after it, back 3 rounds after a watch round
    apps[1] = AataApp(1, sc, sc.task_list(), (0.0, 0.0), 4500, False)  # no memory
    assert not apps[1].wants_round(born, born * 2_000_000) and apps[1].waiting
    first = (born // every + 1) * every
    run_watch_round(apps, first)  # it asks; everyone who completed the round knows
    assert apps[0]._serve == apps[2]._serve == (1, born) and apps[1].waiting and not apps[1].allocated
    run_watch_round(apps, first + every)  # they hand over; it takes them
    assert not apps[1].waiting and sorted(apps[1].allocated) == sorted(later)
    assert all(apps[1].exec.holds(t) for t in later)
    assert apps[1].handed_over == [{"round": first + every, "window": 0, "tasks": sorted(later)}]
    # the holders' replay of its route now starts from its new life: a later re-pooling of these
    # tasks takes their finish bounds from there
    assert [t for t, _f in apps[0].replay_plan(1)] == sorted(later)
    run_watch_round(apps, first + 2 * every)  # (it still asked in the last one: served again, ignored)
    assert run_watch_round(apps, first + 3 * every) == bytes(apps[0]._value_bytes)  # the frame as before


def test_aata_two_restarted_robots_are_served_one_after_the_other():
    sc, apps = aata_fleet_apps(4)
    every = sc.membership.watch_every_rounds
    holders_of(apps, {0: 1, 1: 2, 2: 1, 3: 0, 4: 2, 5: 3}, 0)
    for k in (1, 2):
        apps[k] = AataApp(k, sc, sc.task_list(), (0.0, 0.0), 4500, False)
        assert not apps[k].wants_round(5, 10_000_000)
    run_watch_round(apps, every)  # both ask at once: the requests OR-ed together fail their check
    assert apps[0]._serve is None and apps[0]._waiting_seen == 0b0110
    served = {}
    for w in range(2, 12):
        run_watch_round(apps, w * every)
        for k in (1, 2):
            if not apps[k].waiting:
                served.setdefault(k, w)
    assert served.keys() == {1, 2} and served[1] < served[2]  # the lower-numbered first
    assert sorted(apps[1].allocated) == [0, 2] and sorted(apps[2].allocated) == [1, 4]


def test_aata_a_handover_is_taken_only_from_a_complete_watch_round():
    sc, apps = aata_fleet_apps(3)
    every = sc.membership.watch_every_rounds
    holders_of(apps, {0: 1, 1: 0, 2: 2, 3: 1, 4: 0, 5: 2}, 0)
    apps[1] = AataApp(1, sc, sc.task_list(), (0.0, 0.0), 4500, False)
    apps[1].wants_round(5, 10_000_000)
    run_watch_round(apps, every, complete=False)
    assert apps[0]._serve is None  # an incomplete round's value may lack the request
    run_watch_round(apps, 2 * every)
    run_watch_round(apps, 3 * every, complete=False)
    assert apps[1].waiting and not apps[1].allocated
    run_watch_round(apps, 4 * every)
    assert not apps[1].waiting and sorted(apps[1].allocated) == [0, 3]


def test_aata_a_task_another_robot_knows_was_given_to_someone_else_is_not_handed_over():
    # robot 2 had not re-pooled robot 1's tasks when the others had and gave task 0 to robot 0:
    # robot 2 alone would hand task 0 over, and it would be done twice
    sc, apps = aata_fleet_apps(3)
    every = sc.membership.watch_every_rounds
    holders_of(apps, {0: 1, 1: 0, 2: 2, 3: 1, 4: 0, 5: 2}, 0)
    apps[0].apply({0: 0}, 0, round_no=1)
    apps[1] = AataApp(1, sc, sc.task_list(), (0.0, 0.0), 4500, False)
    apps[1].wants_round(5, 10_000_000)
    run_watch_round(apps, every)
    run_watch_round(apps, 2 * every)
    assert not apps[1].waiting and sorted(apps[1].allocated) == [3]


def test_aata_a_handover_of_more_tasks_than_a_frame_holds_takes_a_window_per_watch_round():
    sc, apps = aata_fleet_apps(30, tasks=400)  # 176 tasks a window at 30 robots: 3 windows
    every = sc.membership.watch_every_rounds
    assert apps[0]._windows == 3
    mine = list(range(0, 400, 7))  # in every window
    holders_of(apps, {t: 1 if t in mine else 0 for t in range(400)}, 0)
    apps[1] = AataApp(1, sc, sc.task_list(), (0.0, 0.0), 4500, False)
    apps[1].wants_round(5, 10_000_000)
    for w in range(1, 5):
        run_watch_round(apps, w * every)
        assert apps[1].waiting == (w < 4), w  # asked at 10; windows at 20, 30, 40
    assert sorted(apps[1].allocated) == mine and len(apps[1].handed_over) == 3


# --- DBTA/IBTA: a restarted robot does not take tasks others are doing -----------------------------

def dbta_app(node: int = 0, protocol: str = "chaos"):
    sc = parse(SLEEPERS.format(name="d", seed=4, n=3, layout="line", columns="", interference=45.0, tasks=6,
                               pattern="static", area=400.0, strategy="dbta", rounds=200, alloc=""), "d.toml")
    sc = dataclasses.replace(sc, protocol=protocol)
    return sc, DbtaApp(node, sc, sc.task_list(), (0.0, 0.0), 4500, node == 0)


@pytest.mark.parametrize("protocol", ["chaos", "netflood"])
def test_a_held_task_competes_with_the_completion_its_holder_has_left(protocol):
    sc, app = dbta_app(protocol=protocol)
    first, second = sc.task_list()[:2]
    # won on poor bids in round 0: it sets out for the first at once, the second comes after
    app.apply({first.id: 0, second.id: 0}, 0, {first.id: Entry(first.id, 0, 1, 1000),
                                                second.id: Entry(second.id, 0, 2, 900)}, 0)
    (_a, s1, f1), (_b, s2, f2) = app.exec.done
    assert s1 == 0 and s2 == f1
    now = f1 // 2  # half way to the first task
    app.initial(40, now)
    left = alloc_mod.utility((f2 - now) / 1e6)
    later = Entry(second.id, 1, 1, left - 5)  # a newcomer that would finish the second later
    sooner = Entry(second.id, 1, 1, left + 5)
    beaten = [app._beaten((e,)) for e in (later, sooner, Entry(first.id, 1, 1, 65_000))]
    if protocol == "chaos":
        # a hold (priority 0) with what the holder has left; the best bid for a task under way
        assert beaten == [[Entry(second.id, 0, 0, left)], [], [Entry(first.id, 0, 0, alloc_mod.MAX_BID)]]
    else:  # netflood's asynchronous robots keep the bids as they were made (measured that way)
        assert beaten == [[], [], []]


def test_a_restarted_dbta_robot_sleeps_to_the_next_watch_round_and_sets_out_a_round_late():
    sc, first = dbta_app(1)
    every = sc.membership.watch_every_rounds
    assert first.wants_round(0, 0)  # a first life takes part at once
    _sc, later = dbta_app(1)
    born = 2 * every + 3
    period = sc.chaos.period_ms * 1000
    assert not any(later.wants_round(r, r * period) for r in range(born, 3 * every))
    assert later.wants_round(3 * every, 3 * every * period)
    later.initial(3 * every, 3 * every * period)
    task = sc.task_list()[0]  # arrived before it woke: someone may be doing it
    later.apply({task.id: 1}, 3 * every * period + 10_000, {task.id: Entry(task.id, 1, 1, 60_000)}, 3 * every)
    (_t, start, _f), = later.exec.done
    assert start == later._latest_assign_us(3 * every + 1)  # after the round in which a defence comes
    # a defence in that round gives the task back to its holder: dropped, not done twice
    later.apply({task.id: 0}, (3 * every + 1) * period + 300_000, {task.id: Entry(task.id, 0, 1, 61_000)},
                3 * every + 1)
    assert not later.exec.done and later.repairs[-1]["what"] == "dropped"


def test_a_restarted_robot_alone_for_good_still_does_the_tasks_nobody_else_can():
    # everyone else is dead: after repool_rounds watch rounds in which it heard nobody, the new
    # life bids for the tasks that arrived before it woke, and does them (again, maybe: it cannot
    # know which the dead finished)
    faults = kill_restart(1, 3, 7) + '\n[[faults]]\nkind = "kill"\nrobot = 0\nat_round = 2\n'
    sc, s = run_sleepers(name="alone", seed=33, n=2, layout="line", columns="", interference=35.0, tasks=4,
                         pattern="static", area=200.0, strategy="dbta", rounds=90, faults=faults)
    assert s["tasks_lost"] == 0 and s["tasks_completed"] == 4, s["lost"]
    robot = next(r for r in inproc.run(sc) if r.id == 1).result()
    later = robot["lives"][1]["from_tick"]
    starts = [s0 for _t, s0, _f in robot["queue"] if s0 >= later * sc.chaos.slot_us]
    # it set out only after watch rounds 10, 20 and 30 heard nobody
    assert len(starts) == 4 and min(starts) >= sc.chaos.round_start_tick(30) * sc.chaos.slot_us
    # without watch rounds nobody would ever come to hear it: it bids at once, and does them all
    sc, s = run_sleepers(name="alone", seed=33, n=2, layout="line", columns="", interference=35.0, tasks=4,
                         pattern="static", area=200.0, strategy="dbta", rounds=90,
                         faults=faults + "\n[membership]\nwatch_every_rounds = 0\n")
    assert s["tasks_lost"] == 0 and s["tasks_completed"] == 4, s["lost"]


# small fleets of the agreement study's --restarts (one robot killed and restarted, watch rounds
# on) in which the new life and another robot did a task twice: with DBTA or IBTA before
# 2026-12-24, or with a build of the fix that lacked one of its rules (DBTA: the first two without
# holds refreshed to what the holder has left or without setting out a round late; the third
# also when not bidding until the watch round instead of sleeping to it; the fifth without
# priority-0 holds; the sixth with the best bid for a task under way taken from anyone's replay;
# the last two without waiting for 3 lonely watch rounds alone in its view)
RESTARTED = [(2, 7, 857, "continuous", 1, 14, 38), (6, 12, 5063, "spiking", 4, 37, 39),
             (9, 14, 8780, "static", 8, 13, 15), (3, 8, 1655, "static", 0, 9, 25),
             (5, 10, 487, "static", 4, 33, 38), (6, 1, 9803, "spiking", 0, 3, 20),
             (7, 19, 6350, "static", 5, 26, 46), (5, 26, 8387, "continuous", 4, 12, 19)]


@pytest.mark.parametrize("strategy", ["dbta", "ibta"])
@pytest.mark.parametrize("case", RESTARTED)
def test_a_restarted_robot_leaves_alone_the_tasks_others_are_doing(strategy, case):
    from analysis.agreement_study import restarted

    s = restarted(strategy, *case)
    assert s["duplicated_tasks"] == s["tasks_lost"] == s["unallocated"] == s["rounds_disagreeing"] == 0, s
    assert s["tasks_completed"] == case[1]


@pytest.mark.parametrize("strategy, seed", [("dbta", 1), ("dbta", 3), ("rdbta", 1), ("ibta", 1)])
def test_without_watch_rounds_a_robot_killed_while_busy_has_its_tasks_repooled(strategy, seed):
    # robot 0 dies holding tasks while tasks still arrive; the survivors completed 2 rounds
    # without it, had nothing left to bid on, and stopped for good before the 3rd that would
    # re-pool its tasks (DBTA and RDBTA lost 4-5 of 20; IBTA already re-pooled in time)
    sc = parse('[scenario]\nname = "w0"\n[robots]\ncount = 4\nlayout = "grid"\nspacing_m = 15\n[tasks]\ncount = 20\n'
               'pattern = "spiking"\narea_m = [500, 500]\n[allocation]\nstrategy = "dbta"\nlayout = "20x13"\n'
               'max_rounds = 100\n[membership]\nwatch_every_rounds = 0\n'
               '[[faults]]\nkind = "kill"\nrobot = 0\nat_round = 7\n', "w0.toml").with_overrides(strategy=strategy,
                                                                                              seed=seed)
    s = summarise(sc, inproc.run(sc))
    assert s["tasks_lost"] == 0 and s["tasks_completed"] == 20 and s["duplicated_tasks"] == 0, s["lost"]
    assert s["tasks_reallocated"] >= 1


def test_a_killed_rdbta_robot_lists_the_wins_it_had_not_yet_set_out_for_as_unfinished():
    # RDBTA sets out only once routes are refined: robot 0 died holding 4 wins outside its route,
    # and its life said it held nothing (the summary then blamed "not in its queue")
    sc = parse('[scenario]\nname = "mk"\nseed = 70\n[robots]\ncount = 4\nlayout = "grid"\nspacing_m = 15\n'
               '[radio]\nmodel = "logdistance"\nrange_m = 25\ninterference_range_m = 35\nloss_prob = 0.3\n'
               '[tasks]\ncount = 20\npattern = "spiking"\narea_m = [500, 500]\n[allocation]\nstrategy = "rdbta"\n'
               'max_rounds = 40\nlayout = "20x13"\n[membership]\nwatch_every_rounds = 0\nsuspect_rounds = 1\n'
               '[[faults]]\nkind = "kill"\nrobot = 0\nat_round = 7\n', "mk.toml")
    results = {r.id: r.result() for r in inproc.run(sc)}
    (life,) = results[0]["lives"]
    repooled = {d["task"] for k in (1, 2, 3) for d in results[k]["repooled"] if d["from"] == 0}
    assert life["killed"] and not life["queue"] and len(repooled) == 4
    assert set(life["unfinished"]) == repooled
