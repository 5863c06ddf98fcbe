"""Scenario files: the shipped ones load, bad ones raise ScenarioError naming file and field.

Also the CLI contract: ``mrta run BAD.toml`` exits with code 2 and prints that message.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from node import scenario as scenario_mod
from node.cli import app
from node.scenario import ScenarioError

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
ALL = sorted(SCENARIOS.glob("*.toml"))


# --- the shipped scenarios ----------------------------------------------------------------------

def test_there_are_scenarios_to_check():
    assert {p.name for p in ALL} >= {"demo.toml", "line.toml"}


@pytest.mark.parametrize("path", ALL, ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path):
    sc = scenario_mod.load(path)
    assert sc.source == str(path)
    assert sc.n >= 1 and len(sc.positions()) == sc.n
    assert 0 <= sc.chaos.initiator < sc.n
    assert sc.radio.interference_range_m >= sc.radio.range_m
    assert sc.hop_diameter() is not None, "a shipped scenario must be connected"
    assert sc.text == path.read_text()


def test_demo_is_25_robots_and_multi_hop():
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    assert sc.name == "demo"
    assert sc.n == 25
    assert sc.hop_diameter() >= 4
    assert sc.hop_diameter() == 8  # 5 x 5 grid, 4-neighbour connectivity: corner to corner
    # diagonals (28.3 m) are not heard but do interfere
    comm, inter = sc.comm_neighbours(), sc.interference_neighbours()
    assert sorted(comm[0]) == [1, 5]
    assert sorted(inter[0]) == [1, 5, 6]


def test_line_is_a_chain():
    sc = scenario_mod.load(SCENARIOS / "line.toml")
    assert sc.n == 8 and sc.hop_diameter() == 7
    assert sc.comm_neighbours()[3] == [2, 4]


def test_explicit_layout_count_defaults_to_the_number_of_positions(tmp_path):
    p = tmp_path / "explicit.toml"
    p.write_text('[robots]\nlayout = "explicit"\npositions_m = [[0.0, 0.0], [10.0, 0.0], [20, 0]]\n')
    sc = scenario_mod.load(p)
    assert sc.n == 3 and sc.positions() == [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)]


@pytest.mark.parametrize("strategy", ["dbta", "ibta", "aata", "rdbta3"])
def test_an_allocation_file_that_leaves_the_slot_out_gets_one_its_frames_fit(tmp_path, strategy):
    # the shortest allocation file a user would write: its 126-byte frames take 4224 us on air,
    # longer than the default 4000 us slot (it used to be refused with chaos.slot_us)
    from node.radio import airtime_us

    p = tmp_path / "alloc.toml"
    p.write_text(f'[robots]\ncount = 4\n[tasks]\ncount = 5\n[allocation]\nstrategy = "{strategy}"\n')
    sc = scenario_mod.load(p)
    assert airtime_us(scenario_mod.largest_frame(sc)) <= sc.chaos.slot_us == 4500
    assert sc.with_overrides(robots=9, seed=4).chaos.slot_us == 4500
    # a slot the file gives is the file's: too short is still refused, and said of the field
    p.write_text(p.read_text() + "[chaos]\nslot_us = 4000\n")
    with pytest.raises(ScenarioError, match="chaos.slot_us"):
        scenario_mod.load(p)


@pytest.mark.parametrize("layout", ["2x103", "20x13"])
def test_the_loader_counts_the_frames_of_a_packet_as_chaos_does(layout):
    from node.robot import Robot

    base = scenario_mod.parse(f'[robots]\ncount = 4\n[tasks]\ncount = 5\n[allocation]\nlayout = "{layout}"\n')
    for strategy in ("dbta1", "dbta2", "dbta3", "dbta4", "dbta5", "ibta", "aata", "pdbta", "pdbta2", "rdbta4"):
        sc = base.with_overrides(strategy=strategy)
        assert Robot(sc, 0).protocol.fps == scenario_mod.frames_per_packet(sc), (strategy, layout)
    assert Robot(base, 0).protocol.fps == scenario_mod.frames_per_packet(base) == 1  # (the max application)
    assert max(scenario_mod.frames_per_packet(base.with_overrides(strategy=f"dbta{i}")) for i in range(1, 6)) \
        == (3 if layout == "2x103" else 1)


def test_a_round_of_multi_frame_packets_that_outlasts_the_period_is_refused_at_load(tmp_path):
    # DBTA_3 on the 2x103 layout sends 2 frames a slot: 127 slots take 254 ticks of 4500 us,
    # more than a 1000 ms period's 222 (it used to load and fail in every robot as it started)
    p = tmp_path / "dbta3.toml"
    text = '[robots]\ncount = 4\n[tasks]\ncount = 5\n[allocation]\nstrategy = "dbta3"\nmax_rounds = 4\n'
    p.write_text(text + "[chaos]\nperiod_ms = 1000\n")
    with pytest.raises(ScenarioError, match=r"chaos.max_slots: expected fewer than 111 slots: .* 2 frames") as e:
        scenario_mod.load(p)
    assert "\n" not in str(e.value)
    p.write_text(text + "[chaos]\nperiod_ms = 1000\nmax_slots = 110\n")  # 220 ticks of 222: it fits, and runs
    from node.launcher import RunOptions, launch

    s = launch(scenario_mod.load(p), RunOptions(transport="inproc", record=False))
    assert s["rounds"] == 4 and not s["dead"]


def test_a_file_that_leaves_the_slot_out_gets_the_default_unless_its_frames_need_more(tmp_path):
    p = tmp_path / "max.toml"
    p.write_text("[robots]\ncount = 4\n[tasks]\ncount = 5\n")
    sc = scenario_mod.load(p)
    assert sc.chaos.app == "max" and sc.chaos.slot_us == scenario_mod.ChaosConfig().slot_us == 4000
    assert sc.with_overrides(strategy="dbta").chaos.slot_us == 4500  # (--strategy: the frames it sends)
    assert sc.with_overrides(protocol="netflood").chaos.slot_us == 320  # (netflood's backoff unit)
    with pytest.raises(ScenarioError, match="chaos.slot_us"):  # (demo.toml sets slot_us = 4000 itself)
        scenario_mod.load("scenarios/demo.toml").with_overrides(strategy="dbta", tasks=5)


# --- bad inputs ---------------------------------------------------------------------------------

BAD = {
    "unknown section": ("[radios]\nrange_m = 25.0\n", "radios"),
    "unknown field": ("[robots]\ncnt = 3\n", "robots.cnt"),
    "unknown field in chaos": ("[chaos]\nslot_ms = 4\n", "chaos.slot_ms"),
    "wrong type: string count": ('[robots]\ncount = "25"\n', "robots.count"),
    "wrong type: float rounds": ("[chaos]\nrounds = 1.5\n", "chaos.rounds"),
    "wrong type: bool count": ("[robots]\ncount = true\n", "robots.count"),
    "wrong type: string range": ('[radio]\nrange_m = "far"\n', "radio.range_m"),
    "wrong type: section is a value": ("robots = 5\n", "robots"),
    "unknown model": ('[radio]\nmodel = "free-space"\n', "radio.model"),
    "negative range": ("[radio]\nrange_m = -5.0\n", "radio.range_m"),
    "zero range": ("[radio]\nrange_m = 0\n", "radio.range_m"),
    "negative spacing": ("[robots]\nspacing_m = -1.0\n", "robots.spacing_m"),
    "negative seed": ("[scenario]\nseed = -1\n", "scenario.seed"),
    "interference below range": ("[radio]\nrange_m = 30.0\ninterference_range_m = 20.0\n",
                                 "radio.interference_range_m"),
    "initiator out of range": ("[robots]\ncount = 4\n[chaos]\ninitiator = 4\n", "chaos.initiator"),
    "negative initiator": ("[chaos]\ninitiator = -1\n", "chaos.initiator"),
    "explicit count mismatch": ('[robots]\ncount = 3\nlayout = "explicit"\npositions_m = [[0, 0], [10, 0]]\n',
                                "robots.count"),
    "positions without explicit layout": ('[robots]\ncount = 2\npositions_m = [[0, 0], [10, 0]]\n',
                                          "robots.positions_m"),
    "bad position": ('[robots]\nlayout = "explicit"\npositions_m = [[0, 0], [10]]\n', "robots.positions_m"),
    "timeout window reversed": ("[chaos]\ntimeout_min_slots = 7\ntimeout_max_slots = 3\n",
                                "chaos.timeout_max_slots"),
    "max_slots beyond a period": ("[chaos]\nslot_us = 4000\nperiod_ms = 100\nmax_slots = 26\n", "chaos.max_slots"),
    "a period of a slot": ("[chaos]\nslot_us = 4000\nperiod_ms = 1\n", "chaos.period_ms"),
    "seed beyond 64 bits": ("[scenario]\nseed = 18446744073709551619\n", "scenario.seed"),
    "fault time past any run": ('[[faults]]\nkind = "kill"\nrobot = 1\nat_s = 1e303\n', "faults[0].at_s"),
    "speed of nearly nothing": ("[allocation]\nspeed_mps = 1e-308\n", "allocation.speed_mps"),
    "netflood originator not a robot": ('[scenario]\nprotocol = "netflood"\n[robots]\ncount = 4\n'
                                        '[netflood]\noriginators = [4]\n', "netflood.originators"),
    "backoff exponents reversed": ("[netflood]\nmin_be = 5\nmax_be = 1\n", "netflood.max_be"),
    "task positions without explicit pattern": ('[tasks]\ncount = 2\npositions_m = [[0, 0], [1, 1]]\n',
                                                "tasks.positions_m"),
    "a task arriving after the last round": ('[allocation]\nstrategy = "dbta"\nmax_rounds = 10\n[tasks]\n'
                                             'pattern = "explicit"\npositions_m = [[0, 0], [1, 1]]\n'
                                             'arrivals_s = [0, 100]\n', "tasks.arrivals_s"),
    "PDBTA over netflood": ('[scenario]\nprotocol = "netflood"\n[allocation]\nstrategy = "pdbta"\n[tasks]\n'
                            'count = 4\n', "allocation.strategy"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scenarios_raise_an_error_naming_file_and_field(tmp_path, case):
    text, field = BAD[case]
    p = tmp_path / "bad_scenario.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(p)
    e = ei.value
    assert e.source == str(p)
    assert e.field == field
    msg = str(e)
    assert msg.startswith(f"{p}: {field}: expected "), msg
    assert e.expected and e.expected in msg


@pytest.mark.parametrize("section, data, says", [
    ("tasks", "{}", "an object with one key, 'tasks'"),
    ("tasks", '{"taks": [[0, 0]]}', "an object with one key, 'tasks'"),
    ("tasks", "[]", "at least one task"),
    ("tasks", "[[1, 2, 3, 4, 5]]", "task 0: [x, y] or [x, y, arrival_s]"),
    ("tasks", '[{"x_m": 1, "y_m": 2, "arival_s": 3}]', "task 0: keys x_m, y_m"),
    ("tasks", "[" * 100_000 + "]" * 100_000, "recursion"),
    ("robots", "[[0, 0], [20, 0, 5]]", "a list of [x, y] pairs"),
    ("robots", "[" * 100_000 + "]" * 100_000, "recursion"),
])
def test_a_task_or_robot_file_is_read_whole_or_refused(tmp_path, section, data, says):
    (tmp_path / "f.json").write_text(data)
    p = tmp_path / "s.toml"
    p.write_text('[allocation]\nstrategy = "dbta"\n[tasks]\npattern = "explicit"\nfile = "f.json"\n' if section == "tasks"
                 else '[robots]\nfile = "f.json"\n')
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(p)
    assert ei.value.field == f"{section}.file" and says in str(ei.value), str(ei.value)


def test_a_scenario_saved_with_a_bom_loads(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes("\ufeff[robots]\ncount = 4\n".encode())
    assert scenario_mod.load(p).n == 4


def test_an_override_that_breaks_a_limit_is_said_of_the_option():
    sc = scenario_mod.load(SCENARIOS / "paper-static.toml")
    for kw, starts in ((dict(seed=-1), "--seed: scenario.seed"), (dict(tasks=10**10), "--tasks: tasks.count"),
                       (dict(robots=5000), "--robots: robots.count"),
                       (dict(tasks=0), f"--tasks 0 (with {sc.source}): tasks.count")):
        with pytest.raises(ScenarioError) as ei:
            sc.with_overrides(**kw)
        assert str(ei.value).startswith(starts), str(ei.value)


def test_tasks_given_beside_an_explicit_list_must_be_its_length(tmp_path):
    # --tasks 3 on a file listing 2 tasks once ran the 2 and said nothing
    p = tmp_path / "explicit.toml"
    p.write_text('[robots]\ncount = 2\nlayout = "line"\nspacing_m = 10.0\n[chaos]\nslot_us = 4500\n'
                 '[tasks]\npattern = "explicit"\npositions_m = [[50.0, 0.0], [0.0, 50.0]]\n'
                 '[allocation]\nstrategy = "dbta"\n')
    sc = scenario_mod.load(p)
    with pytest.raises(ScenarioError) as ei:
        sc.with_overrides(tasks=3)
    assert str(ei.value).startswith(f"--tasks 3 (with {p}): tasks.count: expected 2"), str(ei.value)
    assert len(sc.with_overrides(tasks=2).task_list()) == 2  # (what the launcher hands its robots)


def test_a_scenario_error_crosses_processes_whole():
    import pickle

    e = ScenarioError("f.toml", "robots.count", "at most 53 robots", 60)
    back = pickle.loads(pickle.dumps(e))
    assert (type(back), str(back), back.field, back.expected, back.got) == (ScenarioError, str(e), e.field, e.expected, 60)
    e = ScenarioError("f.toml", "robots.positions_m", "no positions", has_got=False)
    assert str(pickle.loads(pickle.dumps(e))) == str(e)


def test_the_error_says_what_was_expected_and_what_was_given(tmp_path):
    p = tmp_path / "neg.toml"
    p.write_text("[radio]\nrange_m = -5.0\n")
    with pytest.raises(ScenarioError, match=r"radio\.range_m: expected a number > 0 and <= 1000000 \(metres\), got -5\.0"):
        scenario_mod.load(p)


def test_unknown_field_lists_the_known_ones(tmp_path):
    p = tmp_path / "typo.toml"
    p.write_text("[robots]\ncnt = 3\n")
    with pytest.raises(ScenarioError, match="count") as ei:
        scenario_mod.load(p)
    assert "spacing_m" in str(ei.value)


def test_toml_syntax_error_names_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[robots\ncount = \n")
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: ") and "TOML" in msg
    assert "line 1" in msg  # where the syntax error is


def test_missing_file_is_a_scenario_error(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(p)
    assert str(p) in str(ei.value)


def test_parse_names_its_source():
    with pytest.raises(ScenarioError, match=r"^inline: robots\.count: "):
        scenario_mod.parse("[robots]\ncount = 0\n", "inline")


def test_overrides_are_validated():
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    assert sc.with_overrides(robots=9).n == 9
    with pytest.raises(ScenarioError, match="robots.count"):
        sc.with_overrides(robots=0)
    with pytest.raises(ScenarioError, match="chaos.initiator"):
        scenario_mod.parse("[chaos]\ninitiator = 5\n", "x").with_overrides(robots=5)


# --- the CLI ------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["unknown field", "negative range", "interference below range",
                                  "initiator out of range", "explicit count mismatch"])
def test_cli_run_with_a_bad_scenario_exits_2_with_the_message(tmp_path, case):
    text, field = BAD[case]
    p = tmp_path / "bad.toml"
    p.write_text(text)
    result = CliRunner().invoke(app, ["run", str(p), "--transport", "inproc", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert f"{p}: {field}: expected" in result.output
    assert not (tmp_path / "out").exists(), "nothing may run on a bad scenario"


def test_cli_run_with_a_toml_syntax_error_exits_2(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("this is = = not toml\n")
    result = CliRunner().invoke(app, ["run", str(p), "--transport", "inproc", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert str(p) in result.output and "TOML" in result.output


# --- mutated scenarios: one line and exit 2, or a run that completes ---------------------------

NASTY = [-1, 0, 1, 3, 0.5, -1e308, 1e308, 10 ** 18, 2 ** 63, float("nan"), float("inf"), "x", "", True,
         [], [1.0], [[1.0, 2.0]], [-5.0, 100.0], [1e300, 1.0], "dbta", "explicit", "logdistance", "follow"]


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else ("-inf" if v == -float("inf") else repr(v)))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return str(v)


def _mutate(text: str, section: str, key: str, value) -> str:
    lines = [ln for ln in text.splitlines() if not (ln.startswith(f"{key} =") and _section_of(text, ln) == section)]
    line = f"{key} = {_toml(value)}"
    if f"[{section}]" in lines:
        lines.insert(lines.index(f"[{section}]") + 1, line)
    else:
        lines += [f"[{section}]", line]
    return "\n".join(lines) + "\n"


def _section_of(text: str, line: str) -> str | None:
    current = None
    for ln in text.splitlines():
        if ln.startswith("[") and not ln.startswith("[["):
            current = ln.strip("[]")
        if ln == line:
            return current
    return None


FIELDS = [(sec, key) for sec, checks in scenario_mod.SCHEMA.items() for key in checks if key != "file"]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(p.name for p in SCENARIOS.glob("*.toml"))), st.sampled_from(FIELDS),
       st.sampled_from(NASTY))
def test_a_mutated_scenario_is_refused_in_one_line_or_runs(name, field, value):
    from dataclasses import replace

    from node.launcher import RunOptions, launch

    section, key = field
    text = _mutate((SCENARIOS / name).read_text(), section, key, value)
    try:
        sc = scenario_mod.parse(text, str(SCENARIOS / name))
    except ScenarioError as e:
        msg = str(e)
        assert "\n" not in msg and ": expected " in msg, msg
        return
    # it loaded: its first rounds run to the end (whatever fails mid-run fails there)
    sc = replace(sc, chaos=replace(sc.chaos, rounds=min(sc.chaos.rounds, 3)),
                 allocation=replace(sc.allocation, max_rounds=min(sc.allocation.max_rounds, 3)),
                 tasks=replace(sc.tasks, count=min(sc.tasks.count, 300)), faults=())
    s = launch(sc, RunOptions(transport="inproc", record=False))
    assert s["rounds"] >= 0 and not s["dead"]


@pytest.mark.parametrize("name,robots", [("demo.toml", 60), ("paper-static.toml", 25), ("line.toml", 8)])
def test_one_robots_interferers_are_its_row_of_the_whole_table(name, robots):
    # a robot process computes only its own row (n links, not n x n): the same neighbours
    sc = scenario_mod.load(f"scenarios/{name}").with_overrides(robots=robots)
    table = sc.interference_neighbours()
    assert all(sc.interferers_of(i) == table[i] for i in range(sc.n))


# --- files a scenario names, and what a run records of them ---------------------------------------

FILES_TOML = ('[scenario]\nname = "files"\ndescription = "a \\"quoted\\" ünïcode line"\n[robots]\nfile = "r.json"\n'
              '[radio]\nrange_m = 25.0\ninterference_range_m = 35.0\n[tasks]\npattern = "explicit"\nfile = "t.json"\n'
              '[allocation]\nstrategy = "dbta"\nmax_rounds = 20\n[[faults]]\nkind = "kill"\nrobot = 1\nat_round = 3\n')


def test_a_scenario_that_names_files_records_what_they_held(tmp_path):
    # a run records the scenario's text: it held only the file names, so its log replayed with
    # whatever the files held by then (or not at all, once they were gone)
    (tmp_path / "r.json").write_text("[[0, 0], [20, 0], [0, 20], [20, 20]]")
    (tmp_path / "t.json").write_text('[[900, 900], [800, 20, 1.5], {"x_m": 30, "y_m": 700.25}]')
    p = tmp_path / "s.toml"
    p.write_text(FILES_TOML)
    sc = scenario_mod.load(p)
    (tmp_path / "r.json").unlink()
    (tmp_path / "t.json").write_text("[[1, 1]]")
    again = scenario_mod.parse(sc.text, sc.source, read_files=False)
    assert again.task_list() == sc.task_list() and len(sc.task_list()) == 3
    assert again.positions() == sc.positions() == [(0.0, 0.0), (20.0, 0.0), (0.0, 20.0), (20.0, 20.0)]
    assert (again.name, again.description, again.faults, again.allocation) == \
        (sc.name, sc.description, sc.faults, sc.allocation)
    body = again.text.split("\n", 1)[1]  # (after the comment naming the source)
    assert "r.json" not in body and "t.json" not in body and "file =" not in body


def test_a_logs_scenario_that_names_a_file_is_refused_without_opening_it(tmp_path):
    (tmp_path / "t.json").write_text("[[1, 1]]")
    for section, text in (("tasks", '[allocation]\nstrategy = "dbta"\n[tasks]\npattern = "explicit"\nfile = "t.json"\n'),
                          ("robots", '[robots]\nfile = "t.json"\n')):
        with pytest.raises(ScenarioError) as ei:
            scenario_mod.parse(text, str(tmp_path / "s.toml"), read_files=False)
        assert ei.value.field == f"{section}.file" and "a log's scenario holds what its files held" in str(ei.value)


@pytest.mark.parametrize("what", ["fifo", "device", "directory", "huge"])
def test_a_scenario_or_a_file_it_names_that_is_not_a_small_regular_file_is_refused(tmp_path, what, monkeypatch):
    # a FIFO hung the loader (it waited for a writer), /dev/zero filled the memory
    import os

    from node import tasks as tasks_mod

    if what == "fifo":
        target = tmp_path / "fifo"
        os.mkfifo(target)
    elif what == "device":
        target = Path("/dev/zero")
    elif what == "directory":
        target = tmp_path / "dir"
        target.mkdir()
    else:
        target = tmp_path / "big.json"
        target.write_text("[" + ", ".join(["[1, 1]"] * 2000) + "]")
        monkeypatch.setattr(tasks_mod, "SIDE_FILE_LIMIT", 1000)
        monkeypatch.setattr(tasks_mod.read_side_file, "__defaults__", (1000,))
    for section, text in (("tasks", f'[allocation]\nstrategy = "dbta"\n[tasks]\npattern = "explicit"\nfile = "{target}"\n'),
                          ("robots", f'[robots]\nfile = "{target}"\n')):
        p = tmp_path / "s.toml"
        p.write_text(text)
        with pytest.raises(ScenarioError) as ei:
            scenario_mod.load(p)
        assert ei.value.field == f"{section}.file", str(ei.value)
    with pytest.raises(ScenarioError) as ei:  # the scenario itself
        scenario_mod.load(target)
    assert ei.value.field == "(file)", str(ei.value)


def test_two_ways_to_give_the_tasks_are_refused(tmp_path):
    (tmp_path / "t.json").write_text("[[1, 1]]")
    p = tmp_path / "s.toml"
    p.write_text('[allocation]\nstrategy = "dbta"\n[tasks]\npattern = "explicit"\nfile = "t.json"\n'
                 'positions_m = [[2.0, 2.0]]\n')
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(p)
    assert ei.value.field == "tasks.file" and "not both" in str(ei.value)


_toml_scalars = st.one_of(st.booleans(), st.integers(-2**63, 2**63 - 1),
                          st.floats(allow_nan=False), st.text(max_size=20))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(["scenario", "robots", "weird key", "ü"]),
                       st.dictionaries(st.text(min_size=1, max_size=8),
                                       st.one_of(_toml_scalars, st.lists(st.lists(_toml_scalars, max_size=3),
                                                                         max_size=3)), max_size=4), max_size=3),
       st.lists(st.dictionaries(st.text(min_size=1, max_size=5), _toml_scalars, max_size=3), max_size=2),
       st.text(max_size=30))
def test_the_toml_a_run_records_reads_back_as_its_data(sections, faults, comment):
    import tomllib

    data = {**sections, **({"faults": faults} if faults else {})}
    assert tomllib.loads(scenario_mod.toml_text(data, comment)) == data


def test_settings_no_channel_can_make_work_are_warned_of():
    line = '[robots]\ncount = 12\nlayout = "line"\nspacing_m = 20.0\n[chaos]\nmax_slots = {slots}\n'
    # robot 0 at one end: robot 11's flag reaches robot 0 only after 11 hops out and 11 back
    # (measured: at 20 slots 10 of 12 robots complete a round, at 22 all do)
    for slots, warned in ((20, True), (21, True), (22, False)):
        w = scenario_mod.parse(line.format(slots=slots)).warnings()
        assert (len(w) == 1 and "at least 22 slots" in w[0]) if warned else w == [], (slots, w)
    w = scenario_mod.parse(line.format(slots=127) + "timeout_min_slots = 4\ntimeout_max_slots = 4\n").warnings()
    assert len(w) == 1 and "fixed timeout" in w[0]
    for path in ALL:  # the shipped scenarios warn of nothing
        assert scenario_mod.load(path).warnings() == [], path


def test_mrta_run_prints_the_warnings(tmp_path):
    p = tmp_path / "short.toml"
    p.write_text('[robots]\ncount = 12\nlayout = "line"\nspacing_m = 20.0\n[chaos]\nmax_slots = 20\nrounds = 1\n')
    res = CliRunner().invoke(app, ["run", str(p), "--transport", "inproc", "--out", str(tmp_path / "out"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "warning" in res.output and "chaos.max_slots = 20" in " ".join(res.output.split())


def test_an_error_the_options_cause_together_is_said_of_them():
    # the slot that fits the frames follows robots and strategy: it was blamed on the file
    sc = scenario_mod.load(SCENARIOS / "demo.toml")
    with pytest.raises(ScenarioError) as ei:
        sc.with_overrides(robots=1, strategy="aata", tasks=3)
    assert str(ei.value).startswith(f"--robots 1 --tasks 3 --strategy aata (with {sc.source}): chaos.slot_us"), \
        str(ei.value)
    # --strategy none on a scenario that allocates named a field the file does not hold
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.load(SCENARIOS / "paper-static.toml").with_overrides(strategy="none")
    assert str(ei.value).startswith("--strategy none (with ") and "allocates tasks" in str(ei.value), str(ei.value)


def test_tasks_generated_to_arrive_after_the_allocation_ends_are_warned_of():
    base = '[robots]\ncount = 6\nlayout = "line"\nspacing_m = 20.0\n[tasks]\n{tasks}\n[allocation]\n{alloc}\n'
    w = scenario_mod.parse(base.format(tasks='count = 10\npattern = "continuous"',
                                       alloc='strategy = "dbta"\nmax_rounds = 1')).warnings()
    assert len(w) == 1 and w[0].startswith("6 of 10 tasks arrive after round 0 starts"), w
    assert scenario_mod.parse(base.format(tasks='count = 10\npattern = "continuous"',
                                          alloc='strategy = "dbta"\nmax_rounds = 4')).warnings() == []
    # AATA needs a round more (measured: arriving at 36 s of 20 rounds it allocated, at 36.5 s not)
    for at, warned in ((36.0, False), (36.5, True)):
        w = scenario_mod.parse(base.format(tasks=f'pattern = "explicit"\npositions_m = [[10, 10], [50, 50]]\n'
                                                 f'arrivals_s = [0.0, {at}]',
                                           alloc='strategy = "aata"\nmax_rounds = 20')).warnings()
        assert bool(w) == warned and (not w or "AATA cannot allocate" in w[0]), (at, w)


def test_a_netflood_send_window_longer_than_the_period_is_refused():
    # a robot's own packet goes out at a random time in the first spread_ms of a period: with
    # spread_ms over the period most never did (a run sent 0 frames)
    with pytest.raises(ScenarioError) as ei:
        scenario_mod.parse('[scenario]\nprotocol = "netflood"\n[robots]\ncount = 4\n[tasks]\ncount = 4\n'
                           '[allocation]\nstrategy = "dbta"\n[netflood]\nspread_ms = 3600000\n')
    assert ei.value.field == "netflood.spread_ms" and "less than chaos.period_ms" in str(ei.value)
