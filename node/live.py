"""``mrta run --foxglove``: a running fleet on Foxglove's WebSocket protocol, live.

A :class:`LiveView` serves (with Foxglove's own SDK) what the launcher learns while the robots
run, on the topics the export uses: ``/log`` (``foxglove.Log``: every event as it arrives,
faults as warnings), ``/scene`` (``foxglove.SceneUpdate``: the robots where they started, grey
once dead, at every round start) and ``/metrics`` (JSON: per round, robots done and complete,
tasks allocated so far). Open Foxglove, "Open connection", ``ws://HOST:PORT``. The launcher
sees events and results, not the radio: links, positions that follow the robots and routes
are in the export of the finished run (``mrta export-foxglove``).
"""

from __future__ import annotations

import json
import threading
import time

from .scenario import Scenario

METRICS_SCHEMA = {"type": "object", "title": "mrta.live_round", "properties": {
    "round": {"type": "integer"}, "robots_done": {"type": "integer"}, "robots_complete": {"type": "integer"},
    "tasks_allocated": {"type": "integer"}}, "required": ["round", "robots_done", "robots_complete"]}


class Subscriptions:
    """Counts the channel subscriptions of a Foxglove server's clients (its ``listener``)."""

    def __init__(self):
        import foxglove

        self._cond = threading.Condition()
        self.count = 0  # subscriptions ever made
        self.active = 0  # subscriptions now (a client that disconnects unsubscribes)
        counter = self

        class Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel) -> None:
                with counter._cond:
                    counter.count += 1
                    counter.active += 1
                    counter._cond.notify_all()

            def on_unsubscribe(self, client, channel) -> None:
                with counter._cond:
                    counter.active -= 1
                    counter._cond.notify_all()

        self.listener = Listener()

    def wait(self, count: int, timeout_s: float | None) -> bool:
        """Until clients have subscribed to ``count`` channels (False on timeout)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.count >= count, timeout_s)

    def wait_idle(self, timeout_s: float | None) -> bool:
        """Until every client has unsubscribed or gone (False on timeout)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.active <= 0, timeout_s)


class LiveView:
    def __init__(self, scenario: Scenario, port: int = 8765, host: str = "127.0.0.1"):
        import foxglove
        from foxglove.channels import LogChannel, SceneUpdateChannel

        self.sc = scenario
        self.ctx = foxglove.Context()
        self.subscriptions = Subscriptions()  # (tests wait on it)
        self.server = foxglove.start_server(name=f"mrta {scenario.name}", host=host, port=port, context=self.ctx,
                                            server_listener=self.subscriptions.listener)
        self.log_ch = LogChannel("/log", context=self.ctx)
        self.scene_ch = SceneUpdateChannel("/scene", context=self.ctx)
        schema = foxglove.Schema(name=METRICS_SCHEMA["title"], encoding="jsonschema",
                                 data=json.dumps(METRICS_SCHEMA).encode())
        self.metrics_ch = foxglove.Channel("/metrics", schema=schema, message_encoding="json", context=self.ctx)
        self.dead: set[int] = set()  # (the launcher puts its own set of dead robots here)
        self.rounds: dict[int, list[int]] = {}  # round -> [robots done, robots complete]
        self.known = 0
        self._scene_round = -1
        self._lock = threading.Lock()
        self.sent = {"log": 0, "scene": 0, "metrics": 0}

    def wait_subscribed(self, count: int, timeout_s: float) -> bool:
        return self.subscriptions.wait(count, timeout_s)

    @property
    def port(self) -> int:
        return self.server.port

    def close(self) -> None:
        self.server.stop()

    def _ns(self, ev: dict) -> int:
        t = ev.get("tick")
        return (t if type(t) is int and t >= 0 else 0) * self.sc.tick_us * 1000

    def on_event(self, ev: dict) -> None:
        """An event the launcher accepted (checked: node, kind and ints are of the run)."""
        from analysis.foxglove import event_log

        with self._lock:
            ns = self._ns(ev)
            kind = str(ev.get("kind"))
            self.log_ch.log(event_log(ev, ns), log_time=time.time_ns())
            self.sent["log"] += 1
            r = ev.get("round")
            if kind == "round_start" and type(r) is int and r > self._scene_round:
                self._scene_round = r
                self._scene(ns)
            elif kind == "off" and type(r) is int:
                row = self.rounds.setdefault(r, [0, 0])
                row[0] += 1
                row[1] += bool(ev.get("complete"))
                if type(ev.get("known")) is int:
                    self.known = max(self.known, ev["known"])
                self.metrics_ch.log(json.dumps({"round": r, "robots_done": row[0], "robots_complete": row[1],
                                                "tasks_allocated": self.known}).encode(), log_time=time.time_ns())
                self.sent["metrics"] += 1

    def _scene(self, ns: int) -> None:
        from foxglove.messages import SceneUpdate

        from analysis.foxglove import marker_size, robot_entity

        size = marker_size(self.sc)
        ents = [robot_entity(k, self.sc.n, x, y, k in self.dead, ns, size) for k, (x, y) in enumerate(self.sc.positions())]
        self.scene_ch.log(SceneUpdate(entities=ents), log_time=time.time_ns())
        self.sent["scene"] += 1
