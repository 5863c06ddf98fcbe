"""Files handed to the tools that are damaged, foreign or the wrong one: a clear error, a failing
verification, and nothing of the user's overwritten."""

from __future__ import annotations

import csv
import json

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


def _copy(log_path, dst, *, meta=None, keep=lambda m: True, data=lambda m: m.data):
    """A copy of a log with its ``run`` metadata changed by ``meta(dict)``, only the messages
    ``keep`` keeps, and each one's bytes ``data(message)``."""
    log = Log.read(log_path)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        for name, md in log.metadata.items():
            w.add_metadata(name, meta(dict(md)) if meta and name == "run" else md)
        channels = {}
        for m in log.messages:
            if keep(m):
                key = (m.topic, m.node)
                if key not in channels:
                    channels[key] = w.register_channel(f"{m.topic}/{m.node}", "msgpack", 0)
                w.add_message(channels[key], log_time=m.log_time_ns, data=data(m), publish_time=m.publish_time_ns)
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
