"""Replay verification: every reception recomputed from the air records, the summary from the log."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import pytest
import zenoh
from mcap.writer import CompressionType, Writer
from typer.testing import CliRunner

from analysis import replay
from analysis.log import Log
from analysis.log import json_messages as log_json
from node.cli import app
from node.launcher import RunOptions, free_port, launch
from node.radio import Rx
from node.scenario import load
from node.transport.zenoh_bus import make_config
from node.wire import decode_rx, encode_rx


def run(tmp_path, name, transport="inproc", **over):
    path = over.pop("path", "scenarios/paper-static.toml")
    sc = load(path).with_overrides(**over)
    launch(sc, RunOptions(out=tmp_path / name, transport=transport))
    return tmp_path / name / "run.mcap"


@pytest.mark.parametrize("strategy", ["dbta", "ibta", "aata", "dbta3"])
def test_verification_passes_for_every_strategy(tmp_path, strategy):
    v = replay.verify(run(tmp_path, strategy, strategy=strategy, tasks=12, robots=9, pattern="continuous"))
    assert v.receptions > 100 and v.records > 100
    assert v.mismatches == [] and v.metric_diffs == [] and v.summary_checked and v.ok


def test_verification_passes_on_a_max_run_and_over_zenoh(tmp_path):
    for transport in ("inproc", "zenoh"):
        v = replay.verify(run(tmp_path, transport, transport=transport, path="scenarios/line.toml"))
        assert v.ok and v.summary_checked and v.receptions > 50, (transport, v.mismatches[:3], v.metric_diffs[:3])


def test_verification_of_a_run_with_a_crash(tmp_path):
    sc = load("scenarios/line.toml")
    launch(sc, RunOptions(out=tmp_path / "k", transport="zenoh", kill={3: 1}))
    v = replay.verify(tmp_path / "k" / "run.mcap")
    assert v.ok, (v.mismatches[:3], v.metric_diffs[:3], [str(d) for d in v.divergences[:3]])
    # the robots' own logs tell the run: start, each round, the neighbour lost, the end
    text = (tmp_path / "k" / "logs" / "robot-2.log").read_text()
    for says in ("started run", "round 0 complete", "neighbour lost 3", "finished at tick", "exit code 0"):
        assert says in text, (says, text[-600:])


def _rewrite(src, dst, change):
    """Copy a log, passing every message through ``change(topic, node, data) -> data``."""
    log = Log.read(src)
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        for name, meta in log.metadata.items():
            w.add_metadata(name, meta)
        channels = {}
        for m in log.messages:
            key = (m.topic, m.node)
            if key not in channels:
                channels[key] = w.register_channel(f"{m.topic}/{m.node}", "msgpack", 0)
            w.add_message(channels[key], log_time=m.log_time_ns, data=change(m.topic, m.node, m.data),
                          publish_time=m.publish_time_ns)
        w.finish()


def test_a_corrupted_reception_fails_and_names_tick_and_node(tmp_path):
    good = run(tmp_path, "good", strategy="dbta", tasks=8, robots=9)
    shutil.copy(good.with_name("summary.json"), tmp_path / "summary.json")
    done = {}

    def change(topic, node, data):
        if topic == "rx" and not done:
            n, entries = decode_rx(data)
            for i, (t, k, s) in enumerate(entries):
                if k == Rx.RX:
                    entries[i] = (t, Rx.COLLISION, ())
                    done["at"] = (t, n)
                    return encode_rx(n, entries)
        return data

    bad = tmp_path / "run.mcap"
    _rewrite(good, bad, change)
    assert replay.verify(tmp_path / "run.mcap").ok is False
    tick, node = done["at"]
    v = replay.verify(bad)
    assert [(m.tick, m.node) for m in v.mismatches] == [(tick, node)]
    assert v.mismatches[0].reported == (int(Rx.COLLISION), ()) and v.mismatches[0].recomputed[0] == int(Rx.RX)
    res = CliRunner().invoke(app, ["replay", str(bad), "--verify"])
    assert res.exit_code == 1
    assert f"tick {tick} robot {node}" in res.output
    ok = CliRunner().invoke(app, ["replay", str(good), "--verify"])
    assert ok.exit_code == 0, ok.output


def test_a_truncated_log_is_read_up_to_the_cut(tmp_path):
    good = run(tmp_path, "t", strategy="dbta", tasks=12, robots=9)
    full = replay.verify(good)
    assert good.stat().st_size > 4 * 16 * 1024  # several of the recorder's small chunks
    data = good.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # as if the recorder died mid-write
    v = replay.verify(cut, summary_path=None)
    assert v.truncated
    assert 0 < v.receptions < full.receptions
    assert v.mismatches == []  # what it could verify, it verified
    res = CliRunner().invoke(app, ["replay", str(cut), "--verify", "--summary", str(good.with_name("summary.json"))])
    assert "ends early" in res.output
    assert res.exit_code == 1  # the cut log cannot reproduce the whole summary


def test_publish_puts_the_recorded_traffic_back_in_time_order(tmp_path):
    good = run(tmp_path, "p", path="scenarios/line.toml")
    ordered = sorted(Log.read(good).messages, key=lambda m: m.log_time_ns)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: list[tuple[str, bytes]] = []
    all_in = threading.Event()

    def on_sample(s):
        got.append((str(s.key_expr), s.payload.to_bytes()))
        if len(got) == len(ordered):
            all_in.set()

    with zenoh.open(make_config("router", listen=[endpoint])) as router:
        sub = router.declare_subscriber("mrta/replayed/**", on_sample)
        assert replay.publish(good, [endpoint], speed=0, run_id="replayed") == len(ordered)
        assert all_in.wait(60), f"{len(got)} of {len(ordered)} arrived"
        sub.undeclare()
    assert [d for _, d in got] == [m.data for m in ordered]
    assert [k for k, _ in got] == [f"mrta/replayed/{m.topic}/{m.node}" for m in ordered]


def _decoders(reader):
    """A message class per protobuf schema of an MCAP file, built from the schema's own descriptors."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    out = {}
    for sid, schema in reader.get_summary().schemas.items():
        if schema.encoding == "protobuf":
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            out[sid] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return out


def test_export_foxglove_uses_foxglove_schemas_and_every_message_validates(tmp_path):
    import json

    import jsonschema
    from mcap.reader import make_reader

    good = run(tmp_path, "f", strategy="dbta", tasks=8, robots=9)
    out = tmp_path / "fox.mcap"
    res = CliRunner().invoke(app, ["export-foxglove", str(good), str(out)])
    assert res.exit_code == 0, res.output
    log = Log.read(good)
    n_air = sum(1 for m in log.messages if m.topic == "air")
    n_rx = sum(len(decode_rx(m.data)[1]) for m in log.messages if m.topic == "rx")
    n_ev = sum(1 for m in log.messages if m.topic == "event")
    seen: dict[str, int] = {}
    scenes, levels = [], set()
    with open(out, "rb") as f:
        reader = make_reader(f)
        decoders = _decoders(reader)
        for schema, channel, msg in reader.iter_messages():
            topic = channel.topic.split("/")[1]
            seen[topic] = seen.get(topic, 0) + 1
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                obj = json.loads(msg.data)
                jsonschema.validate(obj, json.loads(schema.data))  # every JSON message against its schema
                if topic == "rx":
                    assert msg.log_time == obj["tick"] * 4500 * 1000  # (paper-static: 4.5 ms slots)
            else:  # Foxglove's well-known schemas, protobuf: every message parses against its schema
                assert channel.message_encoding == "protobuf" and schema.name in ("foxglove.SceneUpdate", "foxglove.Log")
                m = decoders[schema.id].FromString(msg.data)
                assert m.ListFields(), topic
                if schema.name == "foxglove.SceneUpdate":
                    scenes.append(m)
                else:
                    levels.add(m.level)
    assert seen["air"] == n_air and seen["rx"] == n_rx and seen["result"] == 9 and seen["log"] == n_ev == seen["event"]
    summary = json.loads(good.with_name("summary.json").read_text())
    assert seen["scene"] == seen["metrics"] == len(summary["per_round"])
    first, last = scenes[0], scenes[-1]
    ids = [e.id for e in first.entities]
    assert sum(i.startswith("robot/") for i in ids) == 9 and sum(i.startswith("task/") for i in ids) == 8
    # by the end every task is some robot's, on a route that starts at that robot
    last_ids = {e.id for e in last.entities}
    assert {f"route/{k}" for k, q in summary["queues"].items() if q} <= last_ids
    assert any(e.id == "links" and e.lines and e.lines[0].points for e in first.entities)
    # the layout in docs/ is Foxglove's own layout classes' output, and shows what the export holds:
    # its panels' topics are channels of the export, its plotted fields are in every metrics message
    from analysis.foxglove import SCHEMAS, layout_text

    text = (Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json").read_text()
    assert text == layout_text()
    panels, stack = [], [json.loads(text)["content"]]
    while stack:
        node = stack.pop()
        if node["type"] == "panel":
            panels.append(node)
        else:
            stack += [item["content"] for item in node["items"]]
    assert sorted(p["panelType"] for p in panels) == ["Log", "Plot", "ThreeDee"]
    by_type = {p["panelType"]: p["config"] for p in panels}
    assert set(by_type["ThreeDee"]["topics"]) == {"/scene"} and by_type["ThreeDee"]["fixedFrame"] == "world"
    assert by_type["Log"]["topicToRender"] == "/log"
    fields = [s["value"].removeprefix("/metrics.") for s in by_type["Plot"]["paths"]]
    assert fields and set(fields) <= set(SCHEMAS["metrics"]["properties"])
    assert {"scene", "log", "metrics"} <= set(seen)



# --- re-execution: what the robots did, not only what they heard ---------------------------------

def _first_tx(log_path, node, skip=0):
    from node.wire import TX, decode_air

    seen = 0
    for m in Log.read(log_path).messages:
        if m.topic == "air" and m.node == node:
            rec = decode_air(m.data)
            if rec.action == TX:
                if seen == skip:
                    return rec
                seen += 1
    raise AssertionError("no frame")


def test_every_robot_is_re_executed_and_everything_it_output_checked(tmp_path):
    good = run(tmp_path, "g", strategy="dbta", tasks=10, robots=9, pattern="continuous")
    v = replay.verify(good)
    assert v.ok, [str(d) for d in v.divergences[:3]]
    c = v.reexecuted
    assert c["processes"] == 9 and c["results"] == 9 and c["frames"] > 100 and c["events"] > 9
    assert c["receptions"] == v.receptions  # every reported reception re-executed too


def test_a_forged_frame_is_flagged_at_its_tick_and_robot(tmp_path):
    # a frame whose bytes were changed (a byte of its payload): every reception report stays
    # true (who was heard does not depend on the bytes), so only re-execution can tell
    from collections import Counter

    from node.wire import TX, decode_air, encode_air

    good = run(tmp_path, "g", strategy="dbta", tasks=8, robots=9)
    shutil.copy(good.with_name("summary.json"), tmp_path / "summary.json")
    txs = [decode_air(m.data) for m in Log.read(good).messages if m.topic == "air"]
    txs = [r for r in txs if r.action == TX]
    alone = Counter(r.tick for r in txs)
    # a frame nobody else sent in its slot (so no constructive interference depends on its bytes)
    target = [r for r in txs if alone[r.tick] == 1][3]
    node = target.node

    def change(topic, node, data):
        if topic == "air":
            rec = decode_air(data)
            if rec.tick == target.tick and rec.node == target.node:
                frame = bytearray(rec.frame)
                frame[-1] ^= 0x5A
                return encode_air(rec._replace(frame=bytes(frame)))
        return data

    bad = tmp_path / "run.mcap"
    _rewrite(good, bad, change)
    v = replay.verify(bad)
    assert v.mismatches == []  # the receptions alone look right
    assert not v.ok
    first = min(v.divergences, key=lambda d: d.tick)
    assert (first.tick, first.node) == (target.tick, node) and "frame differs" in first.what, \
        [str(d) for d in v.divergences[:5]]
    res = CliRunner().invoke(app, ["replay", str(bad), "--verify"])
    assert res.exit_code == 1 and f"tick {target.tick} robot {node}" in res.output, res.output
    # the count says divergences, and in how many robots (before: "N robots diverge", N the divergences)
    said = " ".join(res.output.split())
    assert f"results checked; {replay.divergence_count(v.divergences)} diverges tick" in said, said


def test_the_divergence_count_says_how_many_and_in_how_many_robots():
    from analysis.reexec import Divergence

    assert replay.divergence_count([]) == "0 divergences"
    assert replay.divergence_count([Divergence(5, 3, "x")]) == "1 divergence (robot 3)"
    assert replay.divergence_count([Divergence(t, 3, "x") for t in range(4)]) == "4 divergences (robot 3)"
    assert replay.divergence_count([Divergence(t, t % 4, "x") for t in range(12)]) == "12 divergences in 4 robots"


def test_a_frame_the_robot_never_sent_is_flagged(tmp_path):
    from node.wire import LISTEN, TX, decode_air, encode_air

    good = run(tmp_path, "g", path="scenarios/line.toml")
    real = _first_tx(good, 2)
    done = {}

    def change(topic, node, data):
        # robot 5's first LISTEN record becomes a transmission of robot 2's frame
        if topic == "air" and node == 5 and not done:
            rec = decode_air(data)
            if rec.action == LISTEN:
                done["tick"] = rec.tick
                return encode_air(rec._replace(action=TX, frame=real.frame))
        return data

    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, change)
    v = replay.verify(bad, summary_path=good.with_name("summary.json"))
    ours = [d for d in v.divergences if d.node == 5]
    assert ours and ours[0].tick == done["tick"] and "did not send" in ours[0].what, [str(d) for d in v.divergences]


@pytest.mark.parametrize("field, value", [("y_m", 2.0), ("tx_power_dbm", 1e-9)])
def test_a_listening_record_moved_or_given_another_power_is_flagged(tmp_path, field, value):
    # replay recomputes a reception from the listener's logged position: a listening record
    # moved by 2 m changes no reception here (or by a denormal power), so only re-execution,
    # which knows where the robot was at every tick, can tell (it checked frames alone before)
    from node.wire import LISTEN, decode_air, encode_air

    good = run(tmp_path, "g", path="scenarios/line.toml")
    checked = replay.verify(good).reexecuted
    assert checked["positions"] > checked["frames"] > 0  # (every record: listening ones too)
    done = {}

    def change(topic, node, data):
        if topic == "air" and node == 4 and not done:
            rec = decode_air(data)
            if rec.action == LISTEN and rec.tick > 100:
                done["tick"] = rec.tick
                return encode_air(rec._replace(**{field: getattr(rec, field) + value}))
        return data

    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, change)
    v = replay.verify(bad)
    assert v.mismatches == [] and not v.ok
    assert [(d.tick, d.node) for d in v.divergences] == [(done["tick"], 4)], [str(d) for d in v.divergences]
    assert "position or power differs" in v.divergences[0].what


def test_a_robots_last_frame_missing_from_the_log_is_flagged(tmp_path):
    # where the logged frames end before the re-executed ones: re-execution named the missing
    # frame from the wrong side and crashed (TypeError) instead of flagging it (found by
    # analysis.log_fuzz on an AATA log)
    from node.wire import LISTEN, TX, decode_air, encode_air

    good = run(tmp_path, "g", path="scenarios/line.toml")
    last_tx = max(r.tick for r in (decode_air(m.data) for m in Log.read(good).messages if m.topic == "air"
                                   and m.node == 3) if r.action == TX)

    def change(topic, node, data):
        if topic == "air" and node == 3:
            rec = decode_air(data)
            if rec.tick == last_tx:
                return encode_air(rec._replace(action=LISTEN, frame=None))
        return data

    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, change)
    v = replay.verify(bad)
    ours = [d for d in v.divergences if d.node == 3]
    assert ours and ours[0].tick == last_tx and "the robot sent a frame the log does not hold" in ours[0].what, \
        [str(d) for d in v.divergences]


def test_a_result_missing_from_the_log_of_a_robot_that_finished_is_flagged(tmp_path):
    # a robot's result replaced by JSON that is not one (dropped as malformed): the summary
    # is recomputed from the re-executed result, so nothing else showed it (analysis.log_fuzz)
    good = run(tmp_path, "g", path="scenarios/line.toml")
    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, lambda topic, node, data: b"Infinity" if topic == "result" and node == 2 else data)
    v = replay.verify(bad)
    assert [(d.node, "holds no result" in d.what) for d in v.divergences] == [(2, True)], [str(d) for d in v.divergences]
    assert replay.verify(good).ok


def test_a_forged_result_is_flagged_and_the_summary_recomputed_from_what_the_robots_did(tmp_path):
    import json

    good = run(tmp_path, "g", strategy="dbta", tasks=8, robots=9)
    summary = json.loads(good.with_name("summary.json").read_text())
    busy = min(r["node"] for r in log_json(good, "result") if r["queue"])

    def change(topic, node, data):
        if topic == "result" and node == busy:
            r = json.loads(data)
            r["queue"] = []  # a robot that worked "did nothing"
            return json.dumps(r).encode()
        return data

    bad = tmp_path / "run.mcap"
    _rewrite(good, bad, change)
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    v = replay.verify(bad)
    assert [(d.node, "result differs" in d.what) for d in v.divergences] == [(busy, True)], \
        [str(d) for d in v.divergences]
    assert v.metric_diffs == []  # the summary is the re-executed robots', which the real one matches


def test_a_netflood_log_is_verified_by_re_execution(tmp_path):
    good = run(tmp_path, "n", path="scenarios/line.toml", protocol="netflood")
    v = replay.verify(good)
    assert v.ok, ([str(d) for d in v.divergences[:3]], v.metric_diffs[:3])
    assert v.reexecuted["frames"] > 0 and v.receptions > 0 and v.summary_checked
    from node.wire import encode_rx

    def change(topic, node, data):
        if topic == "rx" and node == 3:
            n, entries = decode_rx(data)
            if entries:
                t, k, s = entries[0]
                entries[0] = (t, int(Rx.COLLISION) if k != Rx.COLLISION else int(Rx.RX), ())
                return encode_rx(n, entries)
        return data

    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, change)
    v = replay.verify(bad, summary_path=None)
    assert [d.node for d in v.divergences] == [3] and "reception" in v.divergences[0].what


def test_logs_and_exports_are_zstd_compressed_and_read_as_before(tmp_path):
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    good = run(tmp_path, "c", strategy="dbta", tasks=8, robots=9)
    out = tmp_path / "fox.mcap"
    assert CliRunner().invoke(app, ["export-foxglove", str(good), str(out)]).exit_code == 0
    for path in (good, out):
        with open(path, "rb") as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
        assert chunks and {c.compression for c in chunks} == {"zstd"}, path
        assert sum(len(c.data) for c in chunks) < sum(c.uncompressed_size for c in chunks) / 2  # it pays
    assert replay.verify(good).ok


def test_a_live_run_is_served_to_a_foxglove_websocket_client(tmp_path):
    # a real WebSocket client on Foxglove's protocol: it sees the server, the channels advertised,
    # subscribes, and receives the run's messages while the run goes on (the run starts once the
    # server has the subscription: no sleeping to synchronise)
    import json

    import websockets.sync.client as wsc

    from node.live import LiveView

    sc = load("scenarios/line.toml")
    live = LiveView(sc, port=0)
    got: dict[str, int] = {}
    try:
        with wsc.connect(f"ws://127.0.0.1:{live.port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            info = json.loads(ws.recv(timeout=30))
            assert info["op"] == "serverInfo" and info["name"].startswith("mrta")
            channels = {}
            while set(channels) != {"/log", "/scene", "/metrics"}:
                msg = json.loads(ws.recv(timeout=30))
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            assert channels["/log"]["schemaName"] == "foxglove.Log"
            assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())]}))
            assert live.wait_subscribed(3, 30)
            by_sub = {i: t for i, t in enumerate(channels)}
            launch(sc, RunOptions(out=tmp_path / "run", transport="inproc", live=live))
            # every message the view sent reaches the client: binary messageData (opcode 1, then
            # the subscription id)
            want = sum(live.sent.values())
            for _ in range(want):
                data = ws.recv(timeout=30)
                assert isinstance(data, bytes) and data[0] == 1
                topic = by_sub[int.from_bytes(data[1:5], "little")]
                got[topic] = got.get(topic, 0) + 1
    finally:
        live.close()
    events = sum(1 for m in Log.read(tmp_path / "run" / "run.mcap").messages if m.topic == "event")
    assert got["/log"] == events and got["/scene"] == sc.chaos.rounds and got["/metrics"] == sc.n * sc.chaos.rounds


def test_a_recorded_run_is_served_to_a_foxglove_client_in_time_order(tmp_path):
    import json
    import threading

    import websockets.sync.client as wsc

    from analysis import foxglove

    good = run(tmp_path, "s", path="scenarios/line.toml")
    ready = threading.Event()
    port = {}

    def on_ready(server):  # (serve then waits for the client's subscription before sending)
        port["p"] = server.port
        ready.set()

    counts = {}
    t = threading.Thread(target=lambda: counts.update(foxglove.serve(good, port=0, speed=0, on_ready=on_ready,
                                                                      wait_s=60)))
    t.start()
    assert ready.wait(60)
    got = 0
    with wsc.connect(f"ws://127.0.0.1:{port['p']}", subprotocols=["foxglove.sdk.v1"]) as ws:
        channels = {}
        while "/scene" not in channels or "/log" not in channels or "/metrics" not in channels:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/scene"]}]}))
        times = []
        while len(times) < 2:  # line.toml: 2 rounds, one scene each
            data = ws.recv(timeout=30)
            if isinstance(data, bytes) and data[0] == 1:
                times.append(int.from_bytes(data[5:13], "little"))
                got += 1
    t.join(60)
    assert got == counts["scene"] == 2 and times == sorted(times)


def test_a_logs_scenario_never_makes_replay_open_a_file_it_names(tmp_path):
    # a log is untrusted: its scenario named tasks.file, and replay, report and export opened
    # that path on this machine (a FIFO hung them, /dev/zero filled the memory). A run records
    # what its files held (node.scenario._self_contained), so no log of this version names one
    from types import SimpleNamespace

    from analysis.replay import scenario_of

    (tmp_path / "t.json").write_text("[[1, 1]]")
    text = '[allocation]\nstrategy = "dbta"\n[tasks]\npattern = "explicit"\nfile = "t.json"\n'
    log = SimpleNamespace(path=tmp_path / "run.mcap", damaged=None, truncated=None,
                          metadata={"run": {"scenario_toml": text, "scenario_source": str(tmp_path / "s.toml")}})
    with pytest.raises(ValueError) as ei:
        scenario_of(log)
    assert "the scenario recorded in the log" in str(ei.value) and "tasks.file" in str(ei.value)
    assert "a log's scenario holds what its files held" in str(ei.value)
