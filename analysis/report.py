"""``mrta report``: one self-contained HTML page about a run, from its log alone.

- **Rounds, one at a time** (interactive, Plotly with its JavaScript inlined): pick any round (slider,
  arrows, buttons, a click on the overview chart or on a row of the rounds table, or ``#round=N`` in
  the address) and see
  - its topology: who decoded whom in that round (line width grows with the frames decoded over
    the link), which robots completed (all flags set), which had no records (killed, dead), the
    connected components when the fleet is split (partitions), each robot's view (membership);
  - its timeline, like Cooja's timeline window: per robot and slot, radio off, listening, frame lost,
    RX (decoded, with the senders on hover), collision, TX, and the slot where the robot completed;
  zoom by dragging, pan, hover for details, double-click to reset;
- for allocation runs, every robot's route through its queue (hover: task, start, finish; the legend
  hides a robot or, on double-click, shows it alone; "highlight robot" fades all others);
- the metrics table (recomputed from the log by the replay verifier) and the per-round table with
  the membership (views) each round used;
- faults: robots killed (and whether they rejoined), robots that died without a result, and every
  fault with the rounds it took to recover;
- radios that follow the robots (``radio.mobility = "follow"``): every robot's track and the links of
  the rounds at regular intervals (static SVG), and per round the positions in the round view.
The page needs no network access: the data and the scripts are in the file.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import os
from collections import Counter, defaultdict
from importlib import resources
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from node.radio import Rx  # noqa: E402
from node.wire import OFF, TX  # noqa: E402

from . import replay  # noqa: E402
from .foxglove import position_at, robot_colour  # noqa: E402
from .log import Log, check_output, part_file  # noqa: E402

# timeline cell codes (the page's legend shows STATE_NAMES in STATE_COLOURS)
OFF_C, LISTEN_C, LOST_C, RX_C, COLL_C, TX_C = range(6)
STATE_NAMES = ["radio off", "listening (silence)", "frame lost (not decodable)", "RX (decoded)", "collision", "TX"]
KIND_CODE = {Rx.SILENCE: LISTEN_C, Rx.RX: RX_C, Rx.COLLISION: COLL_C, Rx.LOST: LOST_C, Rx.BUSY: LOST_C}
MAX_ROUND_SLOTS = 6000  # a round's timeline longer than this (netflood's long periods) is cut, and says so


def _svg(fig) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _robot_states(sc, results: dict[int, dict]) -> dict[int, str]:
    """robot -> 'dead' (no result: crashed), 'killed', 'rejoined' (killed, then restarted), or ''."""
    out = {}
    for k in range(sc.n):
        lives = results.get(k, {}).get("lives")
        if k not in results:
            out[k] = "dead"
        elif lives and lives[-1]["killed"]:
            out[k] = "killed"
        elif lives and len(lives) > 1:
            out[k] = "rejoined"
        else:
            out[k] = ""
    return out


STATE_LABEL = {"dead": "died (no result)", "killed": "killed (scripted)", "rejoined": "killed, then rejoined"}


def _motion(sc, tracks: dict[int, dict[int, tuple[float, float]]], links: dict[int, Counter],
            rows: list[dict]) -> str:
    """Tracks of every robot, then snapshots of the links at up to 8 rounds spread over the run."""
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(7, 6.5))
    for k in sorted(tracks):
        pts = [tracks[k][r] for r in sorted(tracks[k])]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", lw=1.2, color=cmap(k % 20), alpha=0.85)
        ax.plot(*pts[0], "^", color=cmap(k % 20), ms=5)
        ax.plot(*pts[-1], "o", color=cmap(k % 20), ms=4)
        ax.annotate(str(k), pts[-1], textcoords="offset points", xytext=(3, 3), fontsize=7)
    ax.set_aspect("equal")
    ax.set_title("tracks: radio position per round (triangle: start, dot: end)", fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.2)
    out = _svg(fig)
    by_round = {x["round"]: x for x in rows}
    active = sorted(links) or sorted(by_round)
    if not active:
        return out
    step = max(1, -(-len(active) // 8))
    shown = active[::step][:8]
    cols = min(4, len(shown))
    fig, axes = plt.subplots(-(-len(shown) // cols), cols, figsize=(3.6 * cols, 3.4 * -(-len(shown) // cols)),
                             squeeze=False)
    for ax in axes.flat[len(shown):]:
        ax.axis("off")
    for ax, r in zip(axes.flat, shown):
        here = {k: position_at(t, r) for k, t in tracks.items() if t}
        for (a, b), n in links.get(r, Counter()).items():
            if a in here and b in here:
                ax.plot([here[a][0], here[b][0]], [here[a][1], here[b][1]], "-", color="tab:blue", lw=0.8, alpha=0.6)
        for k, (x, y) in here.items():
            ax.plot(x, y, "o", color=cmap(k % 20), ms=4)
        comps = len(by_round[r]["components"]) if r in by_round else "?"
        ax.set_title(f"round {r} (t = {sc.chaos.round_start_tick(r) * sc.chaos.slot_us / 1e6:.0f} s): "
                     f"{comps} component(s)", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=6)
        ax.grid(alpha=0.2)
    fig.suptitle("links over time: who heard whom in each round, where the robots were", fontsize=10)
    return out + _svg(fig)


def _views_text(row: dict, n: int) -> str:
    def ids(ks: list[int]) -> str:
        if ks == list(range(n)):
            return "all"
        missing = sorted(set(range(n)) - set(ks))
        return f"all but {missing}" if len(missing) < len(ks) else str(ks)
    views = row.get("views") or []
    cell = "; ".join(f"{ids(v['members'])} ({len(v['complete'])}/{len(v['robots'])} complete)" for v in views)
    return cell + (" [watch]" if row.get("watch") else "")


def _table(rows: list[tuple[str, str]]) -> str:
    return "<table>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows) + "</table>"


def _hex(rgb) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


class _Scan:
    """One pass over the log: what the page draws, grouped by robot and round."""

    def __init__(self, log: Log, sc, decoded: list) -> None:
        """``decoded``: the log's messages decoded and checked (:func:`analysis.reexec.decode_all`);
        a malformed one (None) is the verifier's business, the page shows the rest."""
        round_of = sc.chaos.round_of
        n = sc.n
        self.pos: dict[int, tuple[float, float]] = {}
        self.tx: dict[int, dict[int, list[int]]] = defaultdict(lambda: defaultdict(list))
        self.rx: dict[int, dict[int, list]] = defaultdict(lambda: defaultdict(list))  # node -> round -> (t, kind, senders)
        self.results: dict[int, dict] = {}
        self.tracks: dict[int, dict[int, tuple[float, float]]] = defaultdict(dict)  # robot -> round -> position
        self.links: dict[int, Counter] = defaultdict(Counter)  # round -> (a, b) -> frames decoded either way
        # robot -> rounds in which it acted (a record's tick is an action; its horizon only a promise of
        # silence, so a killed robot, which acts no more, is absent until it rejoins), and the rounds
        # a radio-off record spans (a netflood robot off until the end, finished, is not dead)
        self.present: dict[int, set[int]] = defaultdict(set)
        off: list[tuple[int, int, int]] = []
        for m, d in zip(log.messages, decoded):
            if d is None:
                continue
            if m.topic == "air":
                rec = d
                self.pos.setdefault(rec.node, (rec.x_m, rec.y_m))
                self.tracks[rec.node].setdefault(round_of(rec.tick), (rec.x_m, rec.y_m))
                self.present[round_of(rec.tick)].add(rec.node)
                if rec.action == OFF:
                    off.append((rec.node, rec.tick, rec.horizon))
                if rec.action == TX:
                    self.tx[rec.node][round_of(rec.tick)].append(rec.tick)
            elif m.topic == "rx":
                node, entries = d
                for t, kind, senders in entries:
                    self.rx[node][round_of(t)].append((t, kind, senders))
                    if kind == Rx.RX:
                        for s in senders:
                            if 0 <= s < n:
                                self.links[round_of(t)][(min(node, s), max(node, s))] += 1
            elif m.topic == "result":
                self.results.setdefault(m.node, d)  # (the launcher and the verifier keep the first)
        last = max(self.present, default=0)
        for node, t, h in off:
            for r in range(round_of(t), min(round_of(h - 1), last) + 1):
                self.present[r].add(node)


def _restart_sleeps(sc) -> dict[int, list[tuple[int, int]]]:
    """Robot -> (first round, watch round it wakes in) of each restart whose new life sleeps to
    the next watch round (DBTA, IBTA, PDBTA, RDBTA: node.allocapp.wakes_in)."""
    from node.allocapp import wakes_in

    if sc.chaos.app != "alloc" or sc.allocation.kind == "aata":
        return {}
    c = sc.chaos
    out: dict[int, list[tuple[int, int]]] = defaultdict(list)
    for f, (t0, _t1) in zip(sc.faults, sc.fault_plan().ticks):
        if f.kind == "restart":
            first = c.round_of(t0) + (c.round_start_tick(c.round_of(t0)) != t0)
            wake = wakes_in(sc, first)
            if wake > first:
                out[f.robot].append((first, wake))
    return out


def _fault_windows(sc) -> list[tuple[str, int, int | None, int | None]]:
    """(description, first round, round it ended or None, robot or None) of every kill and partition:
    a kill lasts until the robot's next restart."""
    round_of = sc.chaos.round_of
    plan = list(zip(sc.faults, sc.fault_plan().ticks))
    out = []
    for f, (t0, t1) in plan:
        if f.kind == "kill":
            back = [t for g, (t, _) in plan if g.kind == "restart" and g.robot == f.robot and t >= t0]
            out.append((f.describe(), round_of(t0), round_of(min(back)) if back else None, f.robot))
        elif f.kind == "partition":
            out.append((f.describe(), round_of(t0), round_of(t1) if t1 is not None else None, None))
    return out


def _round_data(sc, s: dict, scan: _Scan, mobile: bool) -> tuple[list[dict], list[str]]:
    n = sc.n
    windows = _fault_windows(sc)
    asleep = _restart_sleeps(sc)
    notes = []
    rounds = []
    for x in s["per_round"]:
        r, start = x["round"], x["start_tick"]
        last = start
        for k in range(n):
            last = max([last] + [t for t, _kind, _s in scan.rx.get(k, {}).get(r, [])] + scan.tx.get(k, {}).get(r, []))
        length = max(last - start + 1, 10)
        if length > MAX_ROUND_SLOTS:
            notes.append(f"round {r}: timeline cut at slot {MAX_ROUND_SLOTS} of {length}")
            length = MAX_ROUND_SLOTS
        states, senders = [], []
        for k in range(n):
            row = bytearray(b"0" * length)
            heard = []
            for t, kind, snd in scan.rx.get(k, {}).get(r, []):
                if 0 <= t - start < length:
                    row[t - start] = ord("0") + KIND_CODE.get(kind, LOST_C)
                    if kind == Rx.RX:
                        heard.append([t - start, list(snd)])
            for t in scan.tx.get(k, {}).get(r, []):
                if 0 <= t - start < length:
                    row[t - start] = ord("0") + TX_C
            states.append(row.decode())
            senders.append(heard)
        views = x.get("views") or []
        view_of = {}
        for i, v in enumerate(views):
            for k in v["robots"]:
                view_of[k] = i
        in_force = [(d, rob) for d, r0, r1, rob in windows if r0 <= r and (r1 is None or r < r1)]
        absent = {}
        for k in range(n):
            if k not in scan.present.get(r, set()):
                why = [d for d, rob in in_force if rob == k]
                wake = [w for r0, w in asleep.get(k, []) if r0 <= r < w]
                absent[k] = (f"killed ({why[0]})" if why else
                             f"restarted, asleep until watch round {wake[0]}" if wake else
                             "no records (crashed, or not started)")
        pos = None
        if mobile:
            pos = {k: [round(c, 2) for c in position_at(t, r)] for k, t in scan.tracks.items() if t}
        rounds.append({
            "round": r, "start_tick": start, "t_s": round(start * sc.chaos.slot_us / 1e6, 3), "len": length,
            "states": states, "rx": senders,
            "complete": {int(k): v for k, v in x["completion_slots"].items()},
            "nodes_complete": x["nodes_complete"], "robots_in_round": len(x["completion_slots"]),
            "last_completion_slot": x["last_completion_slot"], "ticks_active": x["ticks_active"],
            "radio_on_s": {int(k): v for k, v in x["radio_on_s"].items()},
            "radio_on_total": round(sum(x["radio_on_s"].values()), 4),
            "frames": x["frames_sent"], "collisions": x["collisions"], "captures": x["captures"],
            "tasks_allocated": x.get("tasks_allocated"), "agree": x["agree"], "watch": bool(x.get("watch")),
            "views": views, "view_of": view_of, "views_text": _views_text(x, n),
            "components": x["components"],
            "links": [[a, b, c] for (a, b), c in sorted(scan.links.get(r, Counter()).items())],
            "absent": absent, "pos": pos,
            "faults": [d for d, _rob in in_force],
            "events": [f"{f['kind']}: {f['fault']}" for f in s.get("faults", []) if f["round"] == r],
        })
    return rounds, notes


def _route_data(sc, scan: _Scan, states: dict[int, str]) -> dict:
    tasks = sc.task_list()
    robots = []
    done_by = defaultdict(list)
    for k in sorted(scan.results):
        q = scan.results[k].get("queue", [])
        for t, _s, _f in q:
            done_by[t].append(k)
        robots.append({"robot": k, "queue": [[t, round(st / 1e6, 2), round(f / 1e6, 2)] for t, st, f in q],
                       "state": STATE_LABEL.get(states.get(k, ""), "")})
    return {"tasks": [{"id": t.id, "x": t.x_m, "y": t.y_m, "release_s": round(getattr(t, "release_s", 0.0), 2),
                       "by": done_by.get(t.id, [])} for t in tasks],
            "robots": robots}


def _data(sc, s: dict, scan: _Scan, states: dict[int, str]) -> dict:
    mobile = sc.radio.mobility == "follow"
    rounds, notes = _round_data(sc, s, scan, mobile)
    pts = list(scan.pos.values()) + [tuple(p) for x in rounds for p in (x["pos"] or {}).values()]
    xs, ys = [p[0] for p in pts] or [0.0], [p[1] for p in pts] or [0.0]
    pad = max(5.0, 0.08 * max(max(xs) - min(xs), max(ys) - min(ys)))
    out = {
        "name": sc.name, "n": sc.n, "protocol": sc.protocol, "slot_us": sc.chaos.slot_us, "mobile": mobile,
        "radio": {"model": sc.radio.model, "range_m": sc.radio.range_m,
                  "interference_range_m": sc.radio.interference_range_m},
        "pos": {k: [round(x, 2), round(y, 2)] for k, (x, y) in scan.pos.items()},
        "bounds": [min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad],
        "colours": [_hex(robot_colour(k, sc.n)) for k in range(sc.n)],
        "state_names": STATE_NAMES, "robot_states": {k: STATE_LABEL[v] for k, v in states.items() if v},
        "rounds": rounds, "notes": notes,
    }
    if "makespan_s" in s:
        out["routes"] = _route_data(sc, scan, states)
    return out


def _json_script(id_: str, obj) -> str:
    """A JSON island: ``</`` is escaped so no string in the data can close the script element."""
    text = json.dumps(obj, separators=(",", ":")).replace("</", "<\\/")
    return f"<script type='application/json' id='{id_}'>{text}</script>"


CSS = """body{font-family:sans-serif;max-width:1500px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f3f3f3;text-align:left}section{margin-bottom:2.5em}svg{max-width:100%;height:auto}
.controls{display:flex;gap:.6em;align-items:center;flex-wrap:wrap;position:sticky;top:0;background:#fff;
padding:.5em 0;z-index:10;border-bottom:1px solid #ddd}.controls input[type=range]{flex:1;min-width:200px}
.controls button{font-size:1.1em;padding:.1em .7em}#round-label{font-weight:bold;min-width:7em}
#round-info{margin:.6em 0;line-height:1.5}#round-info .warn{color:#b00}
.pair{display:grid;grid-template-columns:minmax(0,2fr) minmax(0,3fr);gap:1em}
@media (max-width:1100px){.pair{grid-template-columns:1fr}}
#rounds-table tr[data-round]{cursor:pointer}#rounds-table tr.current td{background:#fff3c4}
.hint{color:#666;font-size:.9em}"""


def build(path: str | Path, log: Log | None = None) -> str:
    """The page of the run log at ``path`` (``log``: the same log, already read)."""
    from plotly.offline import get_plotlyjs

    log = log if log is not None else Log.read(path)
    v = replay.verify(path, log=log)
    sc = replay.scenario_of(log)
    scan = _Scan(log, sc, v.decoded)
    s = v.recomputed
    meta = log.metadata.get("run", {})
    metrics = [("scenario", f"{sc.name} ({meta.get('scenario_source', '')})"), ("robots", str(sc.n)),
               ("seed", str(sc.seed)), ("transport", meta.get("transport", "?")),
               ("rounds", str(s.get("rounds"))), ("active ticks", str(s.get("active_ticks"))),
               ("radio-on s (all robots)", f"{s.get('radio_on_s', 0):.3f}"), ("energy mJ", f"{s.get('energy_mj', 0):.1f}"),
               ("frames sent", str(sum(x["frames_sent"] for x in s["per_round"]))),
               ("collisions", str(sum(x["collisions"] for x in s["per_round"]))),
               ("captures", str(sum(x["captures"] for x in s["per_round"]))),
               ("replay verification", f"{v.receptions} receptions, {len(v.mismatches)} mismatches"
                + (f", log truncated ({v.truncated})" if v.truncated else "")
                + "".join(f"; {why}" for why in v.problems))]
    mobile = sc.radio.mobility == "follow"
    if mobile:
        metrics.insert(1, ("radio mobility", f"follow (rounds with more than one component: "
                                             f"{sum(1 for x in s['per_round'] if len(x['components']) > 1)} "
                                             f"of {len(s['per_round'])})"))
    if "makespan_s" in s:
        metrics[1:1] = [("strategy", f"{s['strategy']} ({s['layout']}, {s['rule']})"), ("pattern", s["pattern"]),
                        ("tasks allocated / total", f"{s['tasks_allocated']}/{s['tasks_total']}"),
                        ("makespan s", f"{s['makespan_s']:.1f}"),
                        ("convergence s", f"{s['convergence_s']:.2f}" if s["convergence_s"] is not None else "-"),
                        ("conflicts / unallocated", f"{s['conflicts']} / {s['unallocated']}"),
                        *([("rounds complete with differing tables", f"{s['rounds_disagreeing']}: robots of "
                                                                     "one view should agree (a protocol fault)")]
                          if s.get("rounds_disagreeing") else [])]
    states = _robot_states(sc, scan.results)
    data = _data(sc, s, scan, states)
    per_round = "".join(
        f"<tr data-round='{x['round']}'><td>{x['round']}</td><td>{x['nodes_complete']}/{len(x['completion_slots'])}</td>"
        f"<td>{x['last_completion_slot'] if x['last_completion_slot'] is not None else '-'}</td>"
        f"<td>{x['ticks_active']}</td><td>{sum(x['radio_on_s'].values()):.3f}</td><td>{x['frames_sent']}</td>"
        f"<td>{x['collisions']}</td><td>{x['captures']}</td><td>{x.get('tasks_allocated', '')}</td>"
        f"<td>{'yes' if x['agree'] else 'no'}</td><td>{len(x['links'])}</td><td>{len(x['components'])}</td>"
        f"<td>{html.escape(_views_text(x, sc.n))}</td></tr>" for x in s["per_round"])
    robot_options = "".join(f"<option value='{k}'>robot {k}</option>" for k in range(sc.n))
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>mrta report: {html.escape(sc.name)}</title>", f"<style>{CSS}</style>", "</head><body>",
        f"<h1>Run report: {html.escape(sc.name)}</h1>",
        f"<p>{html.escape(str(log.path))}: {v.records} messages.</p>",
        "<section><h2>Metrics</h2>", _table(metrics), "</section>",
        "<section id='explorer'><h2>Rounds, one at a time</h2>",
        "<div class='controls'><button id='prev' title='previous round (left arrow)'>&#9664;</button>"
        "<input type='range' id='round-slider' min='0' value='0' step='1' aria-label='round'>"
        "<button id='next' title='next round (right arrow)'>&#9654;</button><span id='round-label'></span>"
        f"<label>highlight <select id='robot-pick'><option value=''>no robot</option>{robot_options}</select></label>"
        "</div>",
        "<div id='round-info'></div>",
        "<p class='hint'>Click a round in the chart below or in the rounds table, or use the slider or the arrow "
        "keys. In the plots: drag to zoom, double-click to reset, hover for details.</p>",
        "<div id='overview'></div>",
        "<div class='pair'><div id='topology'></div><div id='timeline'></div></div>",
        "</section>",
    ]
    if mobile:
        parts += ["<section><h2>Motion</h2>", _motion(sc, scan.tracks, scan.links, s["per_round"]), "</section>"]
    if s.get("faults") or s.get("dead"):
        rows = "".join(
            f"<tr><td>{html.escape(f['fault'])}</td><td>{html.escape(f['kind'])}</td><td>{f['round']}</td>"
            f"<td>{f['recovered_round'] if f['recovered_round'] is not None else '-'}</td>"
            f"<td>{f['rounds_to_recover'] if f['rounds_to_recover'] is not None else '-'}</td></tr>"
            for f in s.get("faults", []))
        marks = ", ".join(f"{k}: {st}" for k, st in sorted(states.items()) if st) or "none"
        parts += ["<section><h2>Faults</h2>", f"<p>Robots: {html.escape(marks)}.</p>",
                  "<table><tr><th>fault</th><th>event</th><th>round</th><th>recovered at round</th>"
                  "<th>failed rounds</th></tr>", rows, "</table>"]
        if "tasks_reallocated" in s:
            parts.append(_table([("tasks re-allocated", str(s["tasks_reallocated"])),
                                 ("tasks lost", str(s["tasks_lost"])),
                                 ("tasks done twice", f"{s['duplicated_tasks']} ({s['duplicated_work_s']:.0f} s of work)")]))
        parts.append("</section>")
    if "makespan_s" in s:
        parts += ["<section><h2>Allocation</h2><div id='routes'></div></section>"]
    parts += ["<section><h2>Rounds</h2><table id='rounds-table'><tr><th>round</th><th>complete</th>"
              "<th>last completion slot</th><th>active ticks</th><th>radio-on s</th><th>frames</th><th>collisions</th>"
              "<th>captures</th><th>tasks allocated</th><th>agree</th><th>links</th><th>components</th>"
              "<th>membership (views: members, completed)</th></tr>",
              per_round, "</table></section>",
              _json_script("summary", s), _json_script("report-data", data),
              f"<script>{get_plotlyjs()}</script>",
              f"<script>{resources.files(__package__).joinpath('report.js').read_text()}</script>",
              "</body></html>"]
    return "\n".join(parts)


def write(path: str | Path, out: str | Path) -> Path:
    """Write the page of the run log at ``path`` to ``out``: in full to a part file beside it,
    then renamed over it (a page that cannot be made or written leaves ``out`` as it was)."""
    out = Path(out)
    check_output(out, path, "--out")
    log = Log.read(path)
    replay.scenario_of(log)  # (a log that is not a run's: refused before anything is written)
    part = part_file(out)  # (and a folder that cannot be written in, before the page is made)
    try:
        page = build(path, log)
        try:
            part.write_text(page, encoding="utf-8")
            os.replace(part, out)
        except OSError as e:
            raise OSError(e.errno, f"cannot write it ({e.strerror or e})", str(out)) from None
    except BaseException:
        with contextlib.suppress(OSError):
            part.unlink(missing_ok=True)
        raise
    return out
