"""The run report: one self-contained HTML page; its round explorer works in headless Chromium."""

from __future__ import annotations

import io
import json
import re
from html.parser import HTMLParser

import matplotlib.image as mpimg
import numpy as np
import pytest
from typer.testing import CliRunner

from node.cli import app
from node.launcher import RunOptions, launch
from node.scenario import load
from tests.browser import CHROMIUM, Browser

needs_chromium = pytest.mark.skipif(CHROMIUM is None,
                                    reason="headless Chromium is not installed (./dev test installs it as root)")


@pytest.fixture(scope="module")
def alloc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    sc = load("scenarios/paper-static.toml").with_overrides(strategy="dbta", tasks=16, robots=9)
    launch(sc, RunOptions(out=out, transport="inproc"))
    return out / "run.mcap"


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    """8 robots on a line: robot 3 killed at round 2 and restarted at round 8, a partition 30-50 s."""
    out = tmp_path_factory.mktemp("faults")
    launch(load("scenarios/line-faults.toml"), RunOptions(out=out, transport="inproc"))
    return out / "run.mcap"


def island(page: str, id_: str):
    m = re.search(rf"<script type='application/json' id='{id_}'>(.*?)</script>", page, re.S)
    return json.loads(m.group(1))


class Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs, self.tags = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.refs += [v for k, v in attrs if k in ("src", "href", "data", "action") and v]


def test_report_holds_every_part_and_every_round(alloc_run, tmp_path):
    out = tmp_path / "report.html"
    res = CliRunner().invoke(app, ["report", str(alloc_run), "-o", str(out)])
    assert res.exit_code == 0, res.output
    page = out.read_text()
    for part in ("<h2>Metrics</h2>", "<h2>Rounds, one at a time</h2>", "id='timeline'", "id='topology'",
                 "<h2>Allocation</h2>", "id='routes'", "<h2>Rounds</h2>", "makespan s", "0 mismatches"):
        assert part in page
    summary, data = island(page, "summary"), island(page, "report-data")
    assert [x["round"] for x in data["rounds"]] == [x["round"] for x in summary["per_round"]]
    assert len(data["rounds"]) > 4  # every round, not the first four
    for R, row in zip(data["rounds"], summary["per_round"]):
        assert len(R["states"]) == 9 and all(len(s) == R["len"] for s in R["states"])
        # the timeline's TX cells are the frames the round sent
        assert sum(s.count("5") for s in R["states"]) == row["frames_sent"]
        assert sum(len(heard) for heard in R["rx"]) == sum(s.count("3") for s in R["states"])
    assert {r["robot"] for r in data["routes"]["robots"]} == set(range(9))
    assert sum(len(r["queue"]) for r in data["routes"]["robots"]) >= summary["tasks_allocated"]
    # self-contained: no element loads anything
    refs = Refs()
    refs.feed(page)
    assert refs.refs == [] and "link" not in refs.tags and "img" not in refs.tags and "iframe" not in refs.tags
    assert CliRunner().invoke(app, ["report", str(tmp_path / "nope.mcap")]).exit_code == 2


def test_each_round_shows_who_was_dead_and_the_partition(fault_run):
    from analysis import report

    data = island(report.build(fault_run), "report-data")
    rounds = {R["round"]: R for R in data["rounds"]}
    # robot 3 has no records from its kill (round 2) until its restart (round 8), and the page says why
    assert "3" not in rounds[1]["absent"]
    for r in range(3, 8):
        assert rounds[r]["absent"]["3"].startswith("killed (kill robot 3"), rounds[r]["absent"]
        assert set(rounds[r]["states"][3]) == {"0"}  # an empty timeline row
    # then, restarted, it sleeps to the next watch round (DBTA), and the page says that too
    assert [rounds[r]["absent"]["3"] for r in (8, 9)] == ["restarted, asleep until watch round 10"] * 2
    assert "3" not in rounds[10]["absent"]
    assert data["robot_states"]["3"] == "killed, then rejoined"
    # the partition: no component across the cut and the fault in force while it lasts (a side can
    # split further in a round whose frames collided), one component after the heal
    cut = [r for r, R in rounds.items() if any(f.startswith("partition") for f in R["faults"])]
    assert cut and min(cut) == 15 and max(cut) == 24
    for r in cut:
        assert not any(set(c) & {0, 1, 2, 3} and set(c) & {4, 5, 6, 7} for c in rounds[r]["components"]), r
    assert sum(len(rounds[r]["components"]) == 2 for r in cut) >= len(cut) - 2
    assert len(rounds[max(cut) + 2]["components"]) == 1
    assert any("heal" in e for e in rounds[25]["events"])


def _png(data: bytes) -> np.ndarray:
    return mpimg.imread(io.BytesIO(data), format="png")[..., :3]


def _not_blank(img: np.ndarray) -> None:
    assert img.std() > 0.02
    assert (img.mean(axis=2) < 0.97).mean() > 0.01  # drawn on: cells, lines, markers
    assert (img.mean(axis=2) < 0.5).mean() > 0.002  # some ink: text, axes


@needs_chromium
def test_the_round_explorer_in_headless_chromium(alloc_run, tmp_path):
    out = tmp_path / "report.html"
    CliRunner().invoke(app, ["report", str(alloc_run), "-o", str(out)])
    data = island(out.read_text(), "report-data")
    first, second = data["rounds"][0]["round"], data["rounds"][1]["round"]
    with Browser(tmp_path / "profile") as b:
        p = b.open(out.as_uri())
        p.eval("window.mrtaReport.ready")
        assert p.eval("window.mrtaReport.current()") == first
        z0 = p.eval("JSON.stringify(document.getElementById('timeline').data[0].z)")
        t0 = p.eval("document.getElementById('topology').layout.title.text")
        shot0 = _png(p.screenshot("#explorer"))
        _not_blank(shot0)
        # a real click on "next round" redraws the round's timeline and topology
        p.click("#next")
        assert p.eval("window.mrtaReport.drawn") == second
        assert p.eval("document.getElementById('round-label').textContent").startswith(f"round {second} ")
        assert p.eval("JSON.stringify(document.getElementById('timeline').data[0].z)") != z0
        assert p.eval("document.getElementById('topology').layout.title.text") != t0
        shot1 = _png(p.screenshot("#explorer"))
        assert shot1.shape == shot0.shape and np.abs(shot1 - shot0).mean() > 0.001
        # the arrow keys step back; a row of the rounds table selects its round
        p.key("ArrowLeft", 37)
        assert p.eval("window.mrtaReport.drawn") == first
        last = data["rounds"][-1]["round"]
        p.click(f"#rounds-table tr[data-round='{last}']")
        assert p.eval("window.mrtaReport.drawn") == last
        assert p.eval("location.hash") == f"#round={last}"
        # hover over a timeline cell shows what that robot did in that slot
        p.eval(f"window.mrtaReport.select({first})")
        x, y, w, h = p.box("#timeline .nsewdrag")
        p.mouse("mouseMoved", x + w * 0.3, y + h * 0.5)
        hover = p.eval("Array.from(document.querySelectorAll('#timeline .hovertext')).map(e => e.textContent).join(' ')")
        assert re.search(r"robot \d+, slot \d+ of the round \(tick \d+\): \w", hover), hover
        # dragging across the timeline zooms in on those slots
        before = p.eval("document.getElementById('timeline').layout.xaxis.range")
        p.mouse("mousePressed", x + w * 0.2, y + h * 0.5, buttons=1)
        for f in (0.25, 0.3, 0.35, 0.4):
            p.mouse("mouseMoved", x + w * f, y + h * 0.5, buttons=1)
        p.mouse("mouseReleased", x + w * 0.4, y + h * 0.5)
        after = p.eval("document.getElementById('timeline').layout.xaxis.range")
        assert after[1] - after[0] < 0.5 * (before[1] - before[0]), (before, after)
        # highlighting a robot fades every other route
        p.eval("window.mrtaReport.pick(4)")
        opac = p.eval("document.getElementById('routes').data.filter(t => t.legendgroup).map(t => [t.legendgroup, t.opacity])")
        assert dict(opac)["4"] == 1 and all(o < 0.5 for g, o in opac if g != "4")
        _not_blank(_png(p.screenshot("#routes")))
        # a link with a round in it opens on that round
        p2 = b.open(out.as_uri() + f"#round={second}")
        assert p2.eval("window.mrtaReport.ready.then(() => window.mrtaReport.current())") == second
        assert p.errors() == [] and p2.errors() == []
        # nothing was fetched but the page itself (and images Plotly draws into data: URLs)
        assert all(u.startswith(("file:", "data:", "blob:")) for u in p.requests() + p2.requests()), p.requests()


@needs_chromium
def test_a_fault_run_draws_the_dead_robot_and_the_components(fault_run, tmp_path):
    from analysis import report

    out = report.write(fault_run, tmp_path / "report.html")
    with Browser(tmp_path / "profile") as b:
        p = b.open(out.as_uri() + "#round=5")
        p.eval("window.mrtaReport.ready")
        names = p.eval("document.getElementById('topology').data.map(t => [t.name, t.text || []])")
        absent = [text for name, text in names if name.startswith("killed")]
        assert absent == [["3"]]
        assert "No records from 1 robot(s)" in p.eval("document.getElementById('round-info').textContent")
        p.eval("window.mrtaReport.select(20)")
        assert "Split into 2 components" in p.eval("document.getElementById('round-info').textContent")
        assert "2 components" in p.eval("document.getElementById('topology').layout.title.text")
        _not_blank(_png(p.screenshot("#explorer")))
        assert p.errors() == []


def test_the_report_of_moving_radios_shows_tracks_links_over_time_and_components(tmp_path):
    from analysis import report

    sc = load("scenarios/mobile-small.toml")
    launch(sc, RunOptions(out=tmp_path / "run", transport="inproc"))
    page = report.build(tmp_path / "run" / "run.mcap")
    motion = page[page.index("<h2>Motion</h2>"):page.index("<h2>Faults</h2>")]
    assert "tracks: radio position per round" in motion and "links over time" in motion
    assert len(re.findall(r"round \d+ \(t = \d+ s\): \d+ component", motion)) >= 6  # snapshots over the run
    # each round of the explorer draws the robots where they were in that round
    data = island(page, "report-data")
    assert data["mobile"]
    tracks = {json.dumps(R["pos"], sort_keys=True) for R in data["rounds"]}
    assert len(tracks) > len(data["rounds"]) // 2
    assert max(len(R["components"]) for R in data["rounds"]) > 1
    assert "radio mobility</th><td>follow" in page
