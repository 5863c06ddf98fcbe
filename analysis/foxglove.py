"""``mrta export-foxglove``: a run as Foxglove shows robotics data, with Foxglove's own schemas.

Written with Foxglove's Python SDK (``foxglove-sdk``: its well-known message schemas, protobuf
encoded, and its MCAP writer, zstd chunks):

- ``/scene`` (``foxglove.SceneUpdate``), one update per round at the round's start: every robot
  (a sphere where its radio was that round, labelled; grey once it is dead), every task that has
  arrived (a cube: grey while unallocated, its robot's colour once allocated, green once done),
  the radio links of the round (who decoded whom) and each robot's route so far. Open it in a 3D
  panel.
- ``/log`` (``foxglove.Log``): every event (round starts and ends, neighbours lost and back,
  malformed records, kills) for the Log panel, warnings for faults.
- ``/metrics`` (JSON, with a JSON Schema): per round, robots complete, tasks allocated, radio-on
  time, frames sent, collisions and captures: plottable series for the Plot panel.
- ``/air/<k>``, ``/rx/<k>``, ``/event/<k>``, ``/result/<k>`` (JSON, with JSON Schemas): the raw
  traffic as before (air records with the frame as hex, one message per reception).

``docs/foxglove-layout.json`` opens these in a 3D, a Log and a Plot panel. :func:`serve` sends
the same channels live over Foxglove's WebSocket protocol (``mrta replay --foxglove PORT``).
"""

from __future__ import annotations

import colorsys
import contextlib
import json
import os
from pathlib import Path

from node.radio import Rx
from node.wire import ACTION_NAMES, MAX_LOG_TIME_NS

from . import summary as summary_mod
from .log import Log, check_output, part_file
from .reexec import decode_all
from .replay import scenario_of

SCHEMAS = {
    "air": {"type": "object", "title": "mrta.air", "properties": {
        "node": {"type": "integer"}, "tick": {"type": "integer"}, "horizon": {"type": "integer"},
        "action": {"type": "string", "enum": ["off", "listen", "tx"]}, "frame_hex": {"type": ["string", "null"]},
        "frame_bytes": {"type": "integer"}, "x_m": {"type": "number"}, "y_m": {"type": "number"},
        "tx_power_dbm": {"type": "number"}},
        "required": ["node", "tick", "horizon", "action", "frame_bytes", "x_m", "y_m", "tx_power_dbm"]},
    "rx": {"type": "object", "title": "mrta.rx", "properties": {
        "node": {"type": "integer"}, "tick": {"type": "integer"},
        "kind": {"type": "string", "enum": [k.name.lower() for k in Rx]},
        "senders": {"type": "array", "items": {"type": "integer"}}}, "required": ["node", "tick", "kind", "senders"]},
    "event": {"type": "object", "title": "mrta.event", "properties": {
        "node": {"type": "integer"}, "tick": {"type": "integer"}, "kind": {"type": "string"}},
        "required": ["node", "kind"]},
    "result": {"type": "object", "title": "mrta.result", "properties": {
        "node": {"type": "integer"}, "rounds": {"type": "array"}}, "required": ["node", "rounds"]},
    "metrics": {"type": "object", "title": "mrta.round_metrics", "properties": {
        "round": {"type": "integer"}, "robots": {"type": "integer"}, "nodes_complete": {"type": "integer"},
        "tasks_allocated": {"type": "integer"}, "radio_on_s": {"type": "number"}, "frames_sent": {"type": "integer"},
        "collisions": {"type": "integer"}, "captures": {"type": "integer"}},
        "required": ["round", "robots", "nodes_complete", "radio_on_s", "frames_sent", "collisions", "captures"]},
}
WARN_EVENTS = {"neighbour_lost", "malformed", "sigkill"}


def position_at(track: dict[int, tuple[float, float]], r: int, before=None):
    """Where a robot's radio was in round ``r`` (``track``: round -> position, the rounds it was
    heard in): its latest position at or before ``r``; before its first, ``before`` if given, else
    that first position."""
    past = [e for e in track if e <= r]
    if past:
        return track[max(past)]
    return before if before is not None else track[min(track)]


def robot_colour(k: int, n: int) -> tuple[float, float, float]:
    """Distinct colours for n robots: hues spread evenly, two lightness bands."""
    h = (k * 0.618033988749895) % 1.0  # golden-ratio steps: neighbours in id differ most
    return colorsys.hls_to_rgb(h, 0.45 if k % 2 == 0 else 0.6, 0.85)


# --- messages the export and the live view (node.live) share ------------------------------------

DEAD_GREY = (0.55, 0.55, 0.55)


MAX_TIMESTAMP_NS = (1 << 32) * 1_000_000_000 - 1  # the latest a foxglove.Timestamp holds (its seconds are 32 bits)


def timestamp(ns: int):
    """A time in ns as Foxglove's, clamped to what one holds (a log time past 2106: an altered log)."""
    from foxglove.messages import Timestamp

    ns = min(max(ns, 0), MAX_TIMESTAMP_NS)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def pose(x: float, y: float, z: float = 0.0):
    from foxglove.messages import Pose, Quaternion, Vector3

    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=0, y=0, z=0, w=1))


def colour(rgb, a: float = 1.0):
    from foxglove.messages import Color

    return Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)


def marker_size(sc) -> float:
    """Robots' and tasks' size in the scene (m): visible at the scale of the radio range."""
    return max(2.0, sc.radio.range_m / 8)


def event_log(ev: dict, ns: int):
    """An event as a ``foxglove.Log`` (faults as warnings)."""
    from foxglove.messages import Log, LogLevel

    kind = str(ev.get("kind"))
    extra = " ".join(f"{k}={v}" for k, v in ev.items() if k not in ("node", "kind", "tick"))
    return Log(timestamp=timestamp(ns), level=LogLevel.Warning if kind in WARN_EVENTS else LogLevel.Info,
               message=f"{kind} {extra}", name=f"robot {ev.get('node')}")


def robot_entity(k: int, n: int, x: float, y: float, dead: bool, ns: int, size: float):
    """Robot k as a labelled sphere at (x, y), grey once dead."""
    from foxglove.messages import SceneEntity, SpherePrimitive, TextPrimitive, Vector3

    return SceneEntity(timestamp=timestamp(ns), frame_id="world", id=f"robot/{k}",
                       spheres=[SpherePrimitive(pose=pose(x, y, size / 2), size=Vector3(x=size, y=size, z=size),
                                                color=colour(DEAD_GREY if dead else robot_colour(k, n)))],
                       texts=[TextPrimitive(pose=pose(x, y, size * 1.5), billboard=True, font_size=12.0,
                                            scale_invariant=True, color=colour((1, 1, 1)),
                                            text=f"{k}" + (" (dead)" if dead else ""))])


class _Kept:
    """A channel whose messages are kept, to be sent later in time order (serve)."""

    def __init__(self, channel, kept: list):
        self.channel, self.kept = channel, kept

    def log(self, msg, log_time: int) -> None:
        self.kept.append((log_time, len(self.kept), self.channel, msg))


def export(src: str | Path, dst: str | Path) -> dict[str, int]:
    """Write the Foxglove MCAP of the run log ``src`` to ``dst``; returns the messages per channel kind."""
    import foxglove

    src, dst = Path(src), Path(dst)
    check_output(dst, src, "output path")
    log = Log.read(src)
    sc = scenario_of(log)  # (before anything is written: a log that is not a run's leaves dst as it was)
    part = part_file(dst)  # written in full, then renamed over dst
    ctx = foxglove.Context()
    writer = None
    try:
        try:
            writer = foxglove.open_mcap(str(part), allow_overwrite=True, context=ctx)
            for name, meta in log.metadata.items():
                writer.write_metadata(name, meta)
            counts = _build(log, ctx, None, sc)
            writer.close()
            os.replace(part, dst)
        except OSError as e:  # (the SDK's name no file; the part file is ours, dst the user's)
            raise OSError(e.errno, f"cannot write it ({e.strerror or e})", str(dst)) from None
    except BaseException:
        with contextlib.suppress(Exception):
            if writer is not None:
                writer.close()
        part.unlink(missing_ok=True)
        raise
    return counts


def serve(src: str | Path, port: int = 8765, speed: float = 1.0, host: str = "127.0.0.1",
          on_ready=None, on_message=None, subscribers: int = 1, wait_s: float | None = None) -> dict[str, int]:
    """Serve the same channels live over Foxglove's WebSocket protocol, in virtual-time order at
    ``speed`` times real time (0: as fast as possible), once clients have subscribed to
    ``subscribers`` channels (waiting ``wait_s`` at most; None: as long as it takes).
    ``on_ready(server)`` is called once the server listens; ``on_message(sent, total)`` after
    each message."""
    import time

    import foxglove

    from node.live import Subscriptions

    log = Log.read(src)
    ctx = foxglove.Context()
    subs = Subscriptions()
    server = foxglove.start_server(name=f"mrta replay {Path(src).name}", host=host, port=port, context=ctx,
                                   server_listener=subs.listener)
    try:
        kept: list = []
        counts = _build(log, ctx, kept)
        kept.sort(key=lambda k: (k[0], k[1]))
        if on_ready is not None:
            on_ready(server)
        if subscribers and not subs.wait(subscribers, wait_s):
            raise TimeoutError(f"no Foxglove client subscribed within {wait_s:g} s")
        start = time.monotonic()
        first = kept[0][0] if kept else 0
        for sent, (ns, _seq, channel, msg) in enumerate(kept, 1):
            if speed > 0:
                delay = start + (ns - first) / 1e9 / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # pacing to the wall clock is the point of --speed
            channel.log(msg, log_time=ns)
            if on_message is not None:
                on_message(sent, len(kept))
        # everything is sent: keep serving until the clients have gone (stopping at once could
        # drop what is still on its way to them)
        subs.wait_idle(wait_s)
    finally:
        server.stop()
    return counts


def _build(log: Log, ctx, kept: list | None, sc=None) -> dict[str, int]:
    """Every message of the export, logged on ``ctx``'s channels (or kept, with ``kept``)."""
    import foxglove
    from foxglove.channels import LogChannel, SceneUpdateChannel
    from foxglove.messages import CubePrimitive, LinePrimitive, LinePrimitiveLineType, Point3, SceneEntity, SceneUpdate, \
        Vector3

    def chan(c):
        return c if kept is None else _Kept(c, kept)

    sc = sc if sc is not None else scenario_of(log)
    cfg = sc.chaos
    tick_ns = sc.tick_us * 1000
    counts: dict[str, int] = {}
    schemas = {t: foxglove.Schema(name=s["title"], encoding="jsonschema", data=json.dumps(s).encode())
               for t, s in SCHEMAS.items()}
    raw: dict[str, object] = {}

    def put(topic: str, node: int | None, obj: dict, log_ns: int) -> None:
        name = f"/{topic}" + (f"/{node}" if node is not None else "")
        ch = raw.get(name)
        if ch is None:
            ch = raw[name] = chan(foxglove.Channel(name, schema=schemas[topic], message_encoding="json", context=ctx))
        ch.log(json.dumps(obj, separators=(",", ":")).encode(), log_time=log_ns)
        counts[topic] = counts.get(topic, 0) + 1

    scene = chan(SceneUpdateChannel("/scene", context=ctx))
    logs = chan(LogChannel("/log", context=ctx))
    results: dict[int, dict] = {}
    track: dict[int, dict[int, tuple[float, float]]] = {}  # robot -> round -> position
    events = []

    def clamped(ns: int) -> int:
        """A log time as an MCAP reader takes it (the latest, as the recorder clamps a tick's; a
        later one is an altered log's): counted."""
        if ns <= MAX_LOG_TIME_NS:
            return ns
        counts["clamped"] = counts.get("clamped", 0) + 1
        return MAX_LOG_TIME_NS

    for m, d in zip(log.messages, decode_all(sc, log.messages)):
        if d is None:
            counts["skipped"] = counts.get("skipped", 0) + 1  # (malformed: the verifier's business)
            continue
        if m.log_time_ns > MAX_LOG_TIME_NS:
            m = m._replace(log_time_ns=clamped(m.log_time_ns))
        if m.topic == "air":
            r = d
            track.setdefault(r.node, {}).setdefault(cfg.round_of(r.tick), (r.x_m, r.y_m))
            put("air", m.node, {"node": r.node, "tick": r.tick, "horizon": r.horizon,
                                "action": ACTION_NAMES[r.action], "frame_hex": r.frame.hex() if r.frame else None,
                                "frame_bytes": len(r.frame or b""), "x_m": r.x_m, "y_m": r.y_m,
                                "tx_power_dbm": r.tx_power_dbm}, m.log_time_ns)
        elif m.topic == "rx":
            node, entries = d
            for t, kind, senders in entries:
                put("rx", node, {"node": node, "tick": t, "kind": Rx(kind).name.lower(), "senders": list(senders)},
                    clamped(t * tick_ns))
        else:
            put(m.topic, m.node, d, m.log_time_ns)
            if m.topic == "event":
                events.append((m.log_time_ns, d))
            else:
                results.setdefault(m.node, d)

    for ns, ev in events:
        logs.log(event_log(ev, ns), log_time=ns)
        counts["log"] = counts.get("log", 0) + 1

    summary = summary_mod.build(sc, results, transport="export", wall_s=0.0, run_id="", dead=[])
    metrics = chan(foxglove.Channel("/metrics", schema=schemas["metrics"], message_encoding="json", context=ctx))
    tasks = {t.id: t for t in sc.task_list()} if cfg.app == "alloc" else {}
    won: dict[int, tuple[int, int]] = {}  # task -> (round allocated, winner)
    finish: dict[int, int] = {}  # task -> finish us
    for k, res in results.items():
        for x in res["rounds"]:
            for t, w in (x.get("allocation") or {}).items() if x.get("applied", True) else ():
                if str(t).isdigit() and int(t) not in won:
                    won[int(t)] = (x["round"], w)
        for q in res.get("queue") or []:
            finish[q[0]] = min(finish.get(q[0], q[2]), q[2])
    queues = {int(k): q for k, q in (summary.get("queues") or {}).items()}
    starts = sc.positions()
    n = sc.n
    colours = [robot_colour(k, n) for k in range(n)]
    last_round_of = {k: max(track[k]) if k in track else -1 for k in range(n)}
    size = marker_size(sc)
    for row in summary["per_round"]:
        r = row["round"]
        ns = cfg.round_start_tick(r) * tick_ns
        now_us = cfg.round_start_tick(r) * cfg.slot_us
        stamp = timestamp(ns)
        ents = []
        where = {}
        for k in range(n):
            x, y = position_at(track.get(k, {}), r, before=starts[k])
            where[k] = (x, y)
            ents.append(robot_entity(k, n, x, y, last_round_of[k] < r, ns, size))
        for t, task in tasks.items():
            if task.arrival_us > now_us:
                continue
            if t in finish and finish[t] <= now_us:
                rgb, a = (0.2, 0.8, 0.2), 0.6
            elif t in won and won[t][0] < r:
                rgb, a = colours[won[t][1]] if 0 <= won[t][1] < n else (0.5, 0.5, 0.5), 1.0
            else:
                rgb, a = (0.6, 0.6, 0.6), 1.0
            ents.append(SceneEntity(timestamp=stamp, frame_id="world", id=f"task/{t}", cubes=[
                CubePrimitive(pose=pose(task.x_m, task.y_m, size / 2), size=Vector3(x=size, y=size, z=size),
                              color=colour(rgb, a))]))
        pts = []
        for a_, b_ in row.get("links") or []:
            if a_ in where and b_ in where:
                pts += [Point3(x=where[a_][0], y=where[a_][1], z=0.2), Point3(x=where[b_][0], y=where[b_][1], z=0.2)]
        ents.append(SceneEntity(timestamp=stamp, frame_id="world", id="links", lines=[
            LinePrimitive(type=LinePrimitiveLineType.LineList, pose=pose(0, 0), thickness=1.5, scale_invariant=True,
                          points=pts, color=colour((0.3, 0.6, 1.0), 0.8))] if pts else []))
        for k, q in queues.items():
            so_far = [t for t in q if t in won and won[t][0] < r and t in tasks]
            if not so_far:
                continue
            route = [Point3(x=starts[k][0], y=starts[k][1], z=0.1)] + \
                [Point3(x=tasks[t].x_m, y=tasks[t].y_m, z=0.1) for t in so_far]
            ents.append(SceneEntity(timestamp=stamp, frame_id="world", id=f"route/{k}", lines=[
                LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=pose(0, 0), thickness=2.0,
                              scale_invariant=True, points=route, color=colour(colours[k], 0.9))]))
        scene.log(SceneUpdate(entities=ents), log_time=ns)
        counts["scene"] = counts.get("scene", 0) + 1
        metrics.log(json.dumps({
            "round": r, "robots": len(row["completion_slots"]), "nodes_complete": row["nodes_complete"],
            "tasks_allocated": row.get("tasks_allocated", 0), "radio_on_s": round(sum(row["radio_on_s"].values()), 6),
            "frames_sent": row["frames_sent"], "collisions": row["collisions"], "captures": row["captures"]}).encode(),
            log_time=ns)
        counts["metrics"] = counts.get("metrics", 0) + 1
    return counts


# --- the layout (docs/foxglove-layout.json) -----------------------------------------------------

METRIC_SERIES = (("nodes_complete", "robots complete"), ("tasks_allocated", "tasks allocated"),
                 ("radio_on_s", "radio-on s"), ("collisions", "collisions"))


def layout(extent_m: float = 1000.0):
    """The layout that opens an export or a live view ready to watch, built with Foxglove's own
    layout classes (``foxglove.layouts``), so it is in the format Foxglove reads: the 3D panel on
    ``/scene`` seen from above over the task area, the Log panel on ``/log``, and the per-round
    metrics plotted."""
    from foxglove import layouts as fl

    half = extent_m / 2
    scene = fl.ThreeDeePanel(title="fleet", config=fl.ThreeDeeConfig(
        topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        fixed_frame="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=extent_m * 1.6, perspective=False, phi=0.0, theta_offset=0.0,
                                            target=(half, half, 0.0), target_offset=(0.0, 0.0, 0.0),
                                            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.5,
                                            far=extent_m * 10)))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/log", min_log_level=1))
    metrics = fl.PlotPanel(title="per round", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"/metrics.{field}", label=label, enabled=True, timestamp_method="receiveTime")
        for field, label in METRIC_SERIES]))
    side = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=events), fl.SplitItem(content=metrics)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.6, content=scene), fl.SplitItem(proportion=1, content=side)]))


def layout_text() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"
