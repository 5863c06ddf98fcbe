"""Files handed to the tools that are damaged, foreign or the wrong one: a clear error, a failing
verification, and nothing of the user's overwritten."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from mcap.writer import CompressionType, Writer
from typer.testing import CliRunner

from analysis import replay, sweep
from analysis.log import Log
from node.cli import app
from node.launcher import RunOptions, launch
from node.scenario import load


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A small allocation run's log (with its summary.json beside it)."""
    out = tmp_path_factory.mktemp("files") / "run"
    launch(load("scenarios/paper-static.toml").with_overrides(robots=6, tasks=8, strategy="dbta"),
           RunOptions(out=out, transport="inproc"))
    return out / "run.mcap"


def _copy(log_path, dst, *, meta=None, keep=lambda m: True, data=lambda m: m.data,
          topic=lambda m: f"{m.topic}/{m.node}", time=lambda m: m.log_time_ns):
    """A copy of a log with its ``run`` metadata changed by ``meta(dict)``, only the messages
    ``keep`` keeps, each one's bytes ``data(message)``, its channel's topic ``topic(message)``
    and its log time ``time(message)``."""
    log = Log.read(log_path)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        for name, md in log.metadata.items():
            w.add_metadata(name, meta(dict(md)) if meta and name == "run" else md)
        channels = {}
        for m in log.messages:
            if keep(m):
                key = topic(m)
                if key not in channels:
                    channels[key] = w.register_channel(key, "msgpack", 0)
                w.add_message(channels[key], log_time=time(m), data=data(m), publish_time=m.publish_time_ns)
        w.finish()
    return dst


def _cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_an_output_that_is_the_log_itself_is_refused(good, tmp_path):
    log = tmp_path / "run.mcap"
    log.write_bytes(good.read_bytes())
    for args in (["export-foxglove", log, log], ["report", log, "-o", log]):
        res = _cli(*args)
        assert res.exit_code == 2 and "that is the run log itself" in res.output, res.output
        assert log.read_bytes() == good.read_bytes()


def test_a_failed_export_leaves_the_file_it_would_replace_as_it_was(good, tmp_path):
    out = tmp_path / "fox.mcap"
    assert _cli("export-foxglove", good, out).exit_code == 0
    before = out.read_bytes()
    bad = _copy(good, tmp_path / "bad.mcap", meta=lambda md: {**md, "overrides": "[1, 2]"})
    for args in (["export-foxglove", bad, out], ["report", bad, "-o", out], ["replay", bad, "--verify"]):
        res = _cli(*args)
        assert res.exit_code == 2, res.output
        assert "run metadata: overrides: expected a JSON object, got [1, 2]" in res.output, res.output
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "fox.mcap"]  # (no part-written file left)


@pytest.mark.parametrize("field, value, says", [
    ("overrides", '{"tasks": "many"}', "overrides.tasks: expected an integer, got 'many'"),
    ("overrides", "{not json", "overrides: expected a JSON object"),
    ("robots", "six", "robots: expected an integer, got 'six'"),
])
def test_metadata_of_the_wrong_type_is_a_one_line_error(good, tmp_path, field, value, says):
    bad = _copy(good, tmp_path / "bad.mcap", meta=lambda md: {**md, field: value})
    res = _cli("replay", bad, "--verify")
    assert res.exit_code == 2 and says in res.output and "Traceback" not in res.output, res.output


def _first_chunk(data: bytes) -> tuple[int, int]:
    """Where the first chunk record's content starts in an MCAP file, and its length."""
    at = 8  # (the magic)
    while at < len(data):
        opcode, length = data[at], int.from_bytes(data[at + 1:at + 9], "little")
        if opcode == 0x06:
            return at + 9, length
        at += 9 + length
    raise AssertionError("no chunk")


def test_a_damaged_log_fails_verification_and_says_so(good, tmp_path):
    data = good.read_bytes()
    assert Log.read(good).damaged is None
    # a bit flipped in a chunk's compressed records (the chunk's checksum, or its decompression,
    # finds it), and one in the run's metadata, which is written outside chunks (the data
    # section's checksum, which the recorder writes)
    start, length = _first_chunk(data)
    name_at = data.index(b"scenario_name") + len("scenario_name") + 4  # (the value's first letter)
    plain = _copy(good, tmp_path / "plain.mcap").read_bytes()  # (chunks not compressed: the checksum alone)
    p_start, p_length = _first_chunk(plain)
    for name, src, at in (("chunk", data, start + length - 8), ("metadata", data, name_at),
                          ("plain chunk", plain, p_start + p_length // 2)):
        b = bytearray(src)
        b[at] ^= 0x04
        bad = tmp_path / f"{name}.mcap"
        bad.write_bytes(bytes(b))
        assert Log.read(bad).damaged, name
        v = replay.verify(bad, summary_path=None)
        assert not v.ok and any("the log is damaged" in p for p in v.problems), (name, v.problems)
        res = _cli("replay", bad, "--verify")
        assert res.exit_code == 1 and "problem: the log is damaged" in res.output, res.output
    # a log cut short (a recorder killed mid-write) is not damaged: what it holds is verified
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = Log.read(cut)
    assert log.truncated and log.damaged is None


def test_verification_with_nothing_to_verify_fails(good, tmp_path):
    empty = _copy(good, tmp_path / "empty.mcap", keep=lambda m: False)
    v = replay.verify(empty, summary_path=None)
    assert v.records == 0 and not v.ok and any("nothing to verify" in p for p in v.problems)
    foreign = tmp_path / "fox.mcap"
    assert _cli("export-foxglove", good, foreign).exit_code == 0
    res = _cli("replay", foreign, "--verify")
    assert res.exit_code == 1 and "nothing to verify" in res.output, res.output


def test_a_summary_with_fields_left_out_does_not_pass(good, tmp_path):
    s = json.loads(good.with_name("summary.json").read_text())
    assert replay.verify(good).ok
    for name, text in (("some", json.dumps({k: v for k, v in s.items() if k not in ("makespan_s", "per_round")})),
                       ("none", "{}")):
        path = tmp_path / f"{name}.json"
        path.write_text(text)
        v = replay.verify(good, summary_path=path)
        assert not v.ok and "makespan_s: recomputed, not in summary.json" in v.metric_diffs, v.metric_diffs[:5]
    for text, says in (("", "it is not JSON"), ("[1]", "got a list")):
        path = tmp_path / "odd.json"
        path.write_text(text)
        res = _cli("replay", good, "--verify", "--summary", path)
        assert res.exit_code == 2 and says in res.output and "Traceback" not in res.output, res.output
    res = _cli("replay", good, "--verify", "--summary", tmp_path / "absent.json")
    assert res.exit_code == 2 and "no such file" in res.output


def test_a_realtime_claim_in_the_metadata_alone_does_not_switch_re_execution_off(good, tmp_path):
    said = _copy(good, tmp_path / "said.mcap", meta=lambda md: {**md, "realtime": "true"})
    v = replay.verify(said, summary_path=None)
    assert v.reexecuted["processes"] == 6 and v.ok, v.incomplete
    assert any("metadata says the robots were --realtime" in w for w in v.incomplete), v.incomplete


def test_report_and_export_draw_only_checked_messages(good, tmp_path):
    # results whose fields have the wrong types, and a log whose metadata has fewer robots than
    # the log holds: the messages that are not the run's are left out, not a crash
    from node.wire import encode_json

    bad_result = encode_json({"node": 0, "rounds": [{"round": "zero", "complete": "yes"}]})
    odd = _copy(good, tmp_path / "odd.mcap", data=lambda m: bad_result if m.topic == "result" else m.data)
    fewer = _copy(good, tmp_path / "fewer.mcap",
                  meta=lambda md: {**md, "overrides": json.dumps({**json.loads(md["overrides"]), "robots": 3})})
    for src in (odd, fewer):
        res = _cli("export-foxglove", src, tmp_path / "out.mcap")
        assert res.exit_code == 0 and "skipped" in res.output, res.output
        res = _cli("report", src, "-o", tmp_path / "out.html")
        assert res.exit_code == 0, res.output


@pytest.mark.parametrize("tick", [-1, 2 ** 61])
def test_reception_reports_at_ticks_no_run_has_are_exported_or_skipped_not_a_crash(good, tmp_path, tick):
    # a report at a negative tick (malformed: skipped) or far past the run (decodes: its log
    # time is clamped to the latest an MCAP file holds); before, both stopped export-foxglove
    # with an OverflowError
    import msgpack

    def far(m):
        if m.topic != "rx":
            return m.data
        ver, node, entries = msgpack.unpackb(m.data)
        return msgpack.packb([ver, node, [[tick, entries[0][1], entries[0][2]]] + entries[1:]])

    src = _copy(good, tmp_path / "far.mcap", data=far)
    res = _cli("export-foxglove", src, tmp_path / "out.mcap")
    assert res.exit_code == 0 and res.exception is None, res.output
    assert ("skipped" in res.output) == (tick < 0), res.output
    assert _cli("report", src, "-o", tmp_path / "out.html").exit_code == 0
    res = _cli("replay", src, "--verify")
    assert res.exit_code == 1 and res.exception is None or isinstance(res.exception, SystemExit), res.output


# --- what the 2026-12-24 probe of the log tools found ----------------------------------------

def test_a_summary_field_of_the_wrong_type_is_a_difference_not_a_crash(good, tmp_path):
    # a number where summary.json has a string, a list, an object, a boolean or an integer too
    # large for a float: before, a TypeError or OverflowError in the comparison
    s = json.loads(good.with_name("summary.json").read_text())
    recomputed = replay.verify(good).recomputed
    for value, shown in (("12", "'12'"), ([1, 2], "[1, 2]"), ({"a": 1}, "{'a': 1}"), (True, "True"),
                         (10 ** 400, "1000")):
        path = tmp_path / "odd.json"
        path.write_text(json.dumps({**s, "makespan_s": value}))
        diffs = replay._compare(replay.read_summary(path), recomputed)
        assert len(diffs) == 1 and diffs[0].startswith(f"makespan_s: summary.json {shown}"), diffs
        assert len(diffs[0]) < 200  # (a value is shown cut short)
    path.write_text(json.dumps({**s, "rounds": str(s["rounds"])}))  # (an integer field as a string)
    assert replay._compare(replay.read_summary(path), recomputed) == [
        f"rounds: summary.json '{s['rounds']}', recomputed {s['rounds']}"]
    res = _cli("replay", good, "--verify", "--summary", path)
    assert res.exit_code == 1 and "differs rounds: summary.json" in res.output, res.output
    assert isinstance(res.exception, SystemExit), res.exception  # (typer's exit, no traceback)
    # a summary nested deeper than JSON is read: refused in one line naming it
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 200_000)
    res = _cli("replay", good, "--verify", "--summary", deep)
    assert res.exit_code == 2 and f"{deep}: expected a run's summary.json" in res.output, res.output
    # report verifies against the summary.json beside the log: a wrong type there is no crash either
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.mcap").write_bytes(good.read_bytes())
    (run / "summary.json").write_text(json.dumps({**s, "makespan_s": "12"}))
    res = _cli("report", run / "run.mcap", "-o", tmp_path / "out.html")
    assert res.exit_code == 0, res.output


def test_log_times_no_reader_takes_are_clamped_in_the_export(good, tmp_path):
    # an event at log time 2^64 - 1: before, export-foxglove stopped with an OverflowError (a
    # foxglove.Timestamp's seconds are 32 bits)
    src = _copy(good, tmp_path / "late.mcap", time=lambda m: 2 ** 64 - 1 if m.topic == "event" else m.log_time_ns)
    events = sum(1 for m in Log.read(src).messages if m.topic == "event")
    res = _cli("export-foxglove", src, tmp_path / "out.mcap")
    assert res.exit_code == 0 and res.exception is None, res.output
    assert f"{events} clamped" in res.output and "skipped" not in res.output, res.output
    from mcap.reader import make_reader

    from node.wire import MAX_LOG_TIME_NS

    with open(tmp_path / "out.mcap", "rb") as f:
        assert max(m.log_time for _s, _c, m in make_reader(f).iter_messages()) == MAX_LOG_TIME_NS
    assert _cli("report", src, "-o", tmp_path / "out.html").exit_code == 0
    assert _cli("replay", src, "--verify").exit_code == 0


def test_a_topic_whose_robot_is_not_a_number_as_written_is_skipped_not_the_end_of_the_log(good, tmp_path):
    # robot 3's channels named "air/³" (a superscript: str.isdigit() says yes, int() no): before,
    # reading stopped there ("log ends early") and the tools used the 6 messages before it
    src = _copy(good, tmp_path / "sup.mcap", topic=lambda m: f"{m.topic}/" + ("\u00b3" if m.node == 3 else str(m.node)))
    full, log = Log.read(good), Log.read(src)
    assert log.truncated is None and log.damaged is None and len(log.messages) == len(full.messages)
    theirs = sum(1 for m in full.messages if m.node == 3)
    assert sum(1 for m in log.messages if m.node == -1) == theirs
    v = replay.verify(src, summary_path=None)
    assert not v.ok and v.malformed == theirs and v.records == len(full.messages)
    res = _cli("export-foxglove", src, tmp_path / "out.mcap")
    assert res.exit_code == 0 and f"{theirs} skipped" in res.output, res.output
    from analysis.log import robot_of  # (what a topic's robot is: as the recorder writes it, or none)

    assert [robot_of(t) for t in ("0", "3", "25", "4095")] == [0, 3, 25, 4095]
    assert {robot_of(t) for t in ("\u00b3", "\u0663", "03", "-1", "+1", " 1", "", "1.0", "9" * 5000)} == {-1}


def test_a_log_cut_anywhere_ends_early_and_is_not_damaged(good, tmp_path):
    # a recorder killed mid-write stops the file at any byte: inside a record's opcode or length,
    # inside a small record, between two. Before, about 40 % of such cuts were "damaged" (the
    # reader's struct.error: "unpack requires a buffer of 8 bytes"), verify exit 1 for the wrong reason
    data = good.read_bytes()
    full = Log.read(good).messages
    cut = tmp_path / "cut.mcap"
    points = list(range(0, 20_000, 41)) + [len(data) * k // 37 for k in range(1, 37)]
    for at in points:
        cut.write_bytes(data[:at])
        log = Log.read(cut)
        assert log.truncated and log.damaged is None, (at, log.truncated)
        assert log.messages == full[:len(log.messages)], at  # (what it holds, as written)
    at = next(at for at in range(4_000, 20_000) if _struct_error_before(data[:at]))
    cut.write_bytes(data[:at])
    res = _cli("replay", cut, "--verify")
    assert "warning: the log ends early" in res.output and "damaged" not in res.output, res.output
    # damage inside a file cut short is still damage: a chunk's byte, or a length no record has
    start, length = _first_chunk(data)
    b = bytearray(data[: len(data) // 2])
    b[start + length // 2] ^= 0x10
    cut.write_bytes(bytes(b))
    assert Log.read(cut).damaged
    b = bytearray(data[: len(data) // 2])
    last = _last_record(bytes(b))  # (the record cut by the end claims 2^60 bytes: no writer's)
    b[last + 1:last + 9] = (1 << 60).to_bytes(8, "little")
    cut.write_bytes(bytes(b))
    assert "is not one a writer writes" in Log.read(cut).damaged


def _struct_error_before(raw: bytes) -> bool:
    """Whether the SDK's own reading of ``raw`` stops with a struct.error (a cut the reader took
    for damage before analysis.log framed the records itself)."""
    import io
    import struct

    from mcap.stream_reader import StreamReader

    try:
        for _ in StreamReader(io.BytesIO(raw), validate_crcs=True).records:
            pass
    except struct.error:
        return True
    except Exception:
        return False
    return False


def _last_record(raw: bytes) -> int:
    """Where the record an MCAP file cut short ends in starts."""
    at = 8
    while True:
        length = int.from_bytes(raw[at + 1:at + 9], "little")
        if at + 9 + length > len(raw):
            return at
        at += 9 + length


def test_a_log_cut_short_before_any_result_does_not_verify_and_says_what_was_checked(good, tmp_path):
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 10])
    v = replay.verify(cut, summary_path=None)
    assert v.mismatches == [] and v.divergences == [] and not v.ok
    assert any("holds no robot's result" in p and "up to tick" in p for p in v.problems), v.problems
    res = _cli("replay", cut, "--verify")
    assert res.exit_code == 1 and "results of 0 of 6 robots" in res.output, res.output
    # cut after the data section (every result in it): verified, with the warning
    footer = len(data) - 8 - 29
    cut.write_bytes(data[: int.from_bytes(data[footer + 9:footer + 17], "little")])
    res = _cli("replay", cut, "--verify")
    assert res.exit_code == 0 and "results of 6 of 6 robots" in res.output, res.output


def test_a_summary_section_that_differs_from_the_data_section_is_damage(good, tmp_path):
    # indexed readers (mcap's make_reader, Foxglove) take the channels from the summary section:
    # one flipped bit there renamed a channel and sent its messages to another robot's, and
    # replay --verify, which reads the data section, said nothing
    data = bytearray(good.read_bytes())
    footer = len(data) - 8 - 29
    summary_start = int.from_bytes(data[footer + 9:footer + 17], "little")
    at = data.index(b"air/", summary_start) + 4
    data[at] = ord("1") if data[at] != ord("1") else ord("2")  # (air/0 named air/1 there)
    bad = tmp_path / "summ.mcap"
    bad.write_bytes(bytes(data))
    with open(good, "rb") as f, open(bad, "rb") as g:  # (what an indexed reader sees)
        assert _topics(f) != _topics(g)
    assert "summary section's checksum" in Log.read(bad).damaged
    res = _cli("replay", bad, "--verify")
    assert res.exit_code == 1 and "problem: the log is damaged" in res.output, res.output
    # without the footer's checksum (0: not written), the channels are compared
    data[footer + 25:footer + 29] = bytes(4)
    bad.write_bytes(bytes(data))
    assert "summary section's channel" in Log.read(bad).damaged


def _topics(f) -> dict[int, str]:
    from mcap.reader import make_reader

    return {i: c.topic for i, c in make_reader(f).get_summary().channels.items()}


def test_an_error_in_the_logs_scenario_names_the_log_not_the_users_file(good, tmp_path):
    bad = _copy(good, tmp_path / "toml.mcap", meta=lambda md: {**md, "scenario_toml": "[[["})
    res = _cli("replay", bad, "--verify")
    assert res.exit_code == 2, res.output
    assert res.output.startswith(f"error: {bad}: the scenario recorded in the log (from scenarios/paper-static.toml):"
                                 " (syntax): expected valid TOML"), res.output
    bad = _copy(good, tmp_path / "opt.mcap",
                meta=lambda md: {**md, "overrides": json.dumps({**json.loads(md["overrides"]), "strategy": "best"})})
    for args in (["replay", bad, "--verify"], ["report", bad, "-o", tmp_path / "o.html"],
                 ["export-foxglove", bad, tmp_path / "o.mcap"]):
        res = _cli(*args)
        assert res.exit_code == 2 and f"{bad}: run metadata: the run's options as recorded: --strategy" in res.output, \
            res.output


def test_output_paths_that_cannot_be_written_are_one_line_naming_them(good, tmp_path):
    from node.errors import os_error_line

    text = tmp_path / "text.mcap"
    text.write_text("mine")
    for args in (["report", good, "-o", text / "x.html"], ["export-foxglove", good, text / "x.mcap"]):
        res = _cli(*args)
        assert res.exit_code == 2 and f"{text} is a file, not a folder" in res.output, res.output
    assert text.read_text() == "mine"
    for args in (["report", tmp_path, "-o", tmp_path / "x.html"], ["export-foxglove", tmp_path, tmp_path / "x.mcap"],
                 ["replay", tmp_path, "--verify"]):
        res = _cli(*args)
        assert res.exit_code == 2 and f"error: {tmp_path}: is a folder" in res.output, res.output
    for args in (["report", good, "-o", tmp_path], ["export-foxglove", good, tmp_path]):
        res = _cli(*args)
        assert res.exit_code == 2 and f"error: {tmp_path}: is a folder; expected a file to write" in res.output
    # a file the system will not let us write beside (a proc file: even root cannot): the OS's
    # reason, naming the path given (main() prints it, exit 1), before the page is made
    if Path("/proc/version").is_file():
        for args in (["report", good, "-o", "/proc/version"], ["export-foxglove", good, "/proc/version"]):
            res = _cli(*args)
            assert isinstance(res.exception, OSError), res.output
            assert os_error_line(res.exception).startswith("error: /proc/version: cannot write a file there ("), \
                os_error_line(res.exception)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["text.mcap"]  # (no part file left)


def test_the_summary_verification_reads_is_never_written_over(good, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.mcap").write_bytes(good.read_bytes())
    before = good.with_name("summary.json").read_bytes()
    (run / "summary.json").write_bytes(before)
    (tmp_path / "link.json").symlink_to(run / "summary.json")
    for out in (run / "summary.json", tmp_path / "link.json"):
        for args in (["report", run / "run.mcap", "-o", out], ["export-foxglove", run / "run.mcap", out]):
            res = _cli(*args)
            assert res.exit_code == 2 and "that is the run's summary.json" in res.output, res.output
    assert (run / "summary.json").read_bytes() == before


# --- sweep tables -------------------------------------------------------------------------------

GRID = dict(strategies=["dbta"], patterns=["static"], tasks=[4], seeds=[1, 2], robots=4)


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "t.csv"
    sweep.sweep(sweep.grid(**GRID), out, jobs=1)
    return out.read_text()


@pytest.mark.parametrize("name, content", [
    ("other columns", "name,value,notes\nalpha,1,keep me\n"),
    ("an extra column", None),
    ("semicolons", None),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00garbage\nmore"),
    ("text without a newline", "line one\nline two"),
])
def test_a_file_that_is_not_a_sweep_table_is_never_changed(tmp_path, table, name, content):
    if name == "an extra column":
        rows = list(csv.reader(table.splitlines()))
        content = "\n".join(",".join(r + ["note" if i == 0 else "keep me"]) for i, r in enumerate(rows)) + "\n"
    elif name == "semicolons":
        content = table.replace(",", ";")
    path = tmp_path / "mine.csv"
    (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    before = path.read_bytes()
    res = _cli("sweep", "-o", path, "--strategies", "dbta", "--patterns", "static", "--tasks", "4", "--seeds", "1",
               "--robots", "4", "--jobs", "1")
    assert res.exit_code == 2 and "expected a sweep's CSV table" in res.output, res.output
    assert path.read_bytes() == before


def test_a_sweep_resumes_a_table_saved_with_a_bom_and_leaves_bad_rows_as_they_are(tmp_path, table):
    lines = table.splitlines()
    header, first, second = lines[0], lines[1], lines[2]
    nan_row = first.split(",")
    nan_row[sweep.COLUMNS.index("makespan_s")] = "nan"
    path = tmp_path / "t.csv"
    path.write_text("\ufeff" + "\n".join([header, ",".join(nan_row), second]) + "\n", encoding="utf-8")
    notes: list[str] = []
    ran, skipped = sweep.sweep(sweep.grid(**GRID), path, jobs=1, notes=notes)
    assert (ran, skipped) == (1, 1)  # the BOM's header is the table's; the nan row's cell runs again
    assert any("makespan_s 'nan' is not a finite number" in n for n in notes), notes
    text = path.read_text(encoding="utf-8-sig")
    assert ",".join(nan_row) in text  # left as it was
    read_notes: list[str] = []
    rows = sweep.read(path, read_notes)
    assert len(rows) == 2 and all(r["makespan_s"] > 0 for r in rows)
    assert any("not as a sweep writes them" in n for n in read_notes), read_notes


def test_figures_use_the_first_row_of_a_cell_and_say_so(tmp_path, table):
    lines = table.splitlines()
    twice = lines[1].split(",")
    twice[sweep.COLUMNS.index("makespan_s")] = "99999"
    path = tmp_path / "t.csv"
    path.write_text("\n".join(lines + [",".join(twice)]) + "\n")
    notes: list[str] = []
    rows = sweep.read(path, notes)
    assert len(rows) == 2 and 99999 not in [r["makespan_s"] for r in rows]
    assert any("of a cell read before (line 4)" in n for n in notes), notes


def test_a_whole_log_that_holds_no_robots_result_does_not_verify(good, tmp_path):
    # what an interrupted run leaves: its recorder closed the log (footer and all) before any
    # robot finished; its records are consistent, and the run's outcome was never checked
    import itertools

    n, k = len(Log.read(good).messages), itertools.count()  # the first tenth, in the recorder's order
    early = _copy(good, tmp_path / "early.mcap", keep=lambda m: next(k) < n // 10)
    assert Log.read(early).truncated is None and not any(m.topic == "result" for m in Log.read(early).messages)
    v = replay.verify(early, summary_path=None)
    assert v.mismatches == [] and v.divergences == [] and not v.ok, [str(d) for d in v.divergences[:3]]
    res = _cli("replay", early, "--verify")
    text = " ".join(res.output.split())  # (rich wraps lines)
    assert res.exit_code == 1 and text.count("problem:") == 1, res.output
    said = text.split("problem: ")[1].split(" messages, ")[0]
    assert "holds no robot's result" in said and "interrupted" in said and "up to tick" in said, said
    assert replay.verify(good).ok  # (a whole run's log still verifies)
