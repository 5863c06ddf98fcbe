"""Random scenario files (analysis.scenario_fuzz): none crashes a run, and no allocation run has
robots of one view complete a round with different tables. The study runs hundreds; these are
its first cases, so that a change that breaks either shows here."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from analysis import scenario_fuzz
from node.scenario import ScenarioError, load


@pytest.mark.parametrize("i", range(24))
def test_a_random_scenario_runs_and_keeps_one_table_per_view(i, tmp_path):
    what, detail = scenario_fuzz.check(i, tmp_path)
    assert what in ("ok", "refused"), detail


def test_the_cases_cover_what_they_claim(tmp_path):
    seen = {"protocol": set(), "strategy": set(), "faults": 0, "loss": 0, "mobile": 0, "refused": 0}
    for i in range(120):
        (tmp_path / "c.toml").write_text(scenario_fuzz.scenario_text(i))
        try:
            sc = load(str(tmp_path / "c.toml"))
        except ScenarioError:  # refusals are counted, not hidden
            seen["refused"] += 1
            continue
        seen["protocol"].add(sc.protocol)
        seen["strategy"].add(sc.allocation.kind)
        seen["faults"] += bool(sc.faults)
        seen["loss"] += sc.radio.loss_prob > 0
        seen["mobile"] += sc.radio.mobility == "follow"
    assert seen["protocol"] == {"chaos", "netflood"}
    assert {"dbta", "ibta", "aata", "pdbta", "rdbta"} <= seen["strategy"]
    assert min(seen["faults"], seen["loss"], seen["mobile"]) > 0
    assert seen["refused"] < 30  # most files are valid: the study runs what it generates


def test_perfect_cases_have_no_loss_faults_or_moving_radios(tmp_path):
    for i in range(60):
        (tmp_path / "c.toml").write_text(scenario_fuzz.scenario_text(i, perfect=True))
        try:
            sc = load(str(tmp_path / "c.toml"))
        except ScenarioError:
            continue
        assert sc.radio.loss_prob == 0 and not sc.faults and sc.radio.mobility != "follow"
        assert sc.radio.model == "udg"
        if sc.protocol == "chaos":
            assert sc.chaos.max_slots == 127 and (sc.chaos.timeout_min_slots, sc.chaos.timeout_max_slots) == (3, 7)
            if sc.allocation.strategy != "none":
                assert sc.allocation.max_rounds == 60


def test_a_fleet_whose_radios_do_not_reach_each_other_is_not_one_network():
    # what --perfect skips (Scenario.hop_diameter is None)
    base = load("scenarios/line.toml")
    assert base.hop_diameter() is not None
    assert replace(base, radio=replace(base.radio, range_m=base.robots.spacing_m / 2,
                                       interference_range_m=base.robots.spacing_m / 2)).hop_diameter() is None


def test_a_random_scenario_gives_the_same_rounds_over_zenoh(tmp_path):
    # case 3: 3 robots, DBTA (robot processes and an embedded router, against the in-process run)
    assert scenario_text_is(3, strategy="dbta", robots=3, tmp_path=tmp_path)
    what, detail = scenario_fuzz.check(3, tmp_path, zenoh=True)
    assert (what, detail) == ("ok", "the same over zenoh"), detail
    z = json.loads((tmp_path / "case3" / "zenoh" / "summary.json").read_text())  # it did run over Zenoh
    assert z["transport"] == "zenoh" and len(scenario_fuzz._rows(z)) > 0  # and had rounds to compare


def scenario_text_is(i: int, strategy: str, robots: int, tmp_path) -> bool:
    (tmp_path / "c.toml").write_text(scenario_fuzz.scenario_text(i))
    sc = load(str(tmp_path / "c.toml"))
    return sc.allocation.strategy == strategy and sc.n == robots and sc.protocol == "chaos"


@pytest.mark.parametrize("i", range(40))
def test_a_wide_random_scenario_is_refused_in_one_line_or_runs(i, tmp_path):
    what, detail = scenario_fuzz.check(i, tmp_path, wide=True)
    assert what in ("ok", "refused"), detail
    assert what == "ok" or ("\n" not in detail and ": expected " in detail), detail


def test_the_wide_cases_draw_every_field_of_the_file(tmp_path):
    import tomllib

    from node.scenario import SCHEMA

    drawn, loaded = set(), 0
    for i in range(300):
        text = scenario_fuzz.wide_text(i)
        for section, table in tomllib.loads(text).items():
            if section != "faults":
                drawn |= {(section, key) for key in table}
        (tmp_path / "c.toml").write_text(text)
        try:
            load(str(tmp_path / "c.toml"))
            loaded += 1
        except ScenarioError:
            pass
    left = {(s, k) for s, checks in SCHEMA.items() for k in checks} - drawn
    assert left == {("scenario", "name"), ("scenario", "description"), ("robots", "file"), ("tasks", "file"),
                    ("chaos", "app")}, left  # (names, and files, which tests/test_scenario.py reads)
    assert loaded > 150  # most files load: the study runs what it draws


# --- run logs with messages changed at random (analysis.log_fuzz) ------------------------------

@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    from node.launcher import RunOptions, launch

    out = tmp_path_factory.mktemp("logfuzz") / "base"
    launch(load("scenarios/line.toml").with_overrides(strategy="dbta", tasks=3, robots=4),
           RunOptions(out=out, transport="inproc"))
    return out / "run.mcap"


@pytest.mark.parametrize("i", range(10))
def test_a_log_with_messages_changed_is_flagged_or_read_without_a_crash(i, small_log, tmp_path):
    from analysis import log_fuzz

    what, detail = log_fuzz.check(i, small_log, tmp_path)
    assert what in ("flagged", "inert", "unchecked"), detail


def test_what_the_log_study_counts_as_inert_or_unchecked():
    from analysis.log_fuzz import inert, unchecked
    from node.wire import LISTEN, OFF, AirRecord, encode_air

    rec = AirRecord(2, 40, 41, LISTEN, None, 20.0, 0.0, 0.0)
    air = encode_air(rec)
    as_int = air[:-9] + b"\x00"  # (the power 0.0 written as the integer 0)
    assert inert([("air/2", air, as_int)]) and unchecked([("air/2", air, as_int)])
    off = encode_air(rec._replace(action=OFF))  # (listening or not: the reception reports say)
    assert not inert([("air/2", air, off)]) and unchecked([("air/2", air, off)])
    moved = encode_air(rec._replace(y_m=2.0))  # (replay --verify must flag this one)
    assert not unchecked([("air/2", air, moved)]) and not unchecked([("air/2", air, off), ("air/2", air, moved)])
    assert not unchecked([("metadata run.overrides", b"{}", b"[]")])
    assert unchecked([("metadata run.transport", b"zenoh", b"nan")])
