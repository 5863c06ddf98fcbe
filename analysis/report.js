// The run report's interactive part (analysis/report.py writes the data into the page as JSON).
// One round at a time: the overview chart, the round's topology and its timeline; the routes.
// window.mrtaReport = {ready, drawn, select(round), step(d), pick(robot), current()} lets tests (and
// users' scripts) drive it.
(function () {
  "use strict";
  const D = JSON.parse(document.getElementById("report-data").textContent);
  const CFG = {displaylogo: false, responsive: true, scrollZoom: true};
  const STATE_COLOURS = ["#ffffff", "#dcdcdc", "#f2a03d", "#2ca02c", "#d62728", "#1f5fb4"];
  const $ = (id) => document.getElementById(id);
  const rounds = D.rounds;
  let cur = 0;
  let picked = null; // highlighted robot, or null

  function esc(s) {
    return String(s).replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
  }

  function posOf(R, k) {
    return (R.pos && R.pos[k]) || D.pos[k] || null;
  }

  // --- topology of one round ---------------------------------------------------------------
  const CHAOS = D.protocol === "chaos"; // netflood has no completion, views or agreement to show
  const UNIT = CHAOS ? "slot" : "tick";

  function robotState(R, k) {
    if (k in R.absent) return "absent";
    if (!CHAOS) return "present";
    const slot = R.complete[k];
    if (slot !== undefined && slot !== null) return "complete";
    if (slot === undefined) return "absent";
    return "incomplete";
  }

  function topology(R) {
    const traces = [];
    const top = Math.max(1, ...R.links.map((l) => l[2]));
    const classes = [[], [], []];
    for (const l of R.links) classes[Math.min(2, Math.floor((3 * l[2]) / (top + 1)))].push(l);
    classes.forEach((ls, c) => {
      const x = [], y = [];
      for (const [a, b] of ls) {
        const pa = posOf(R, a), pb = posOf(R, b);
        if (!pa || !pb) continue;
        x.push(pa[0], pb[0], null);
        y.push(pa[1], pb[1], null);
      }
      traces.push({type: "scatter", mode: "lines", x, y, hoverinfo: "skip", legendgroup: "links",
        name: "link (frames decoded this round)", showlegend: c === 0,
        line: {width: 0.8 + 1.8 * c, color: `rgba(31,95,180,${0.25 + 0.25 * c})`}});
    });
    const comps = R.components.length > 1 ? R.components : [];
    const compOf = {};
    comps.forEach((c, i) => c.forEach((k) => (compOf[k] = i)));
    const COMP = ["#8c564b", "#9467bd", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"];
    const styles = {
      complete: {name: "completed (all flags)", color: "#2ca02c", symbol: "circle"},
      incomplete: {name: "did not complete", color: "#f2a03d", symbol: "circle"},
      absent: {name: "killed, dead or not in this round", color: "#d62728", symbol: "x"},
      present: {name: "took part", color: "#1f5fb4", symbol: "circle"},
    };
    for (const st of ["complete", "incomplete", "present", "absent"]) {
      const ks = [];
      for (let k = 0; k < D.n; k++) if (robotState(R, k) === st && posOf(R, k)) ks.push(k);
      const hover = ks.map((k) => {
        const lines = [`<b>robot ${k}</b>`];
        if (st === "absent") lines.push(esc(R.absent[k] || "no records"));
        else {
          if (CHAOS) lines.push(st === "complete" ? `completed in slot ${R.complete[k]}` : "did not complete this round");
          if (R.view_of[k] !== undefined) lines.push(`view ${R.view_of[k]}: members ${esc(R.views[R.view_of[k]].members.join(","))}`);
          if (R.radio_on_s[k] !== undefined) lines.push(`radio on ${R.radio_on_s[k]} s`);
        }
        if (k in compOf) lines.push(`component ${compOf[k]} of ${comps.length}`);
        if (D.robot_states[k]) lines.push(esc(D.robot_states[k]) + " (over the run)");
        return lines.join("<br>");
      });
      traces.push({type: "scatter", mode: "markers+text", name: styles[st].name,
        x: ks.map((k) => posOf(R, k)[0]), y: ks.map((k) => posOf(R, k)[1]),
        text: ks.map(String), textposition: "top right", textfont: {size: 9},
        hovertext: hover, hoverinfo: "text",
        marker: {symbol: styles[st].symbol, size: ks.map((k) => (k === picked ? 17 : 10)), color: styles[st].color,
          line: {width: ks.map((k) => (k in compOf ? 3 : k === picked ? 2 : 0.5)),
            color: ks.map((k) => (k in compOf ? COMP[compOf[k] % COMP.length] : "#222"))}}});
    }
    const b = D.bounds;
    const title = `round ${R.round}: ` + (CHAOS ? `${R.nodes_complete}/${R.robots_in_round} complete, ` : "") + `${R.links.length} links` +
      (comps.length ? `, ${comps.length} components (outline colour)` : "");
    const shapes = [];
    if (D.radio.model === "udg" && picked !== null && posOf(R, picked)) {
      const [px, py] = posOf(R, picked);
      for (const [r, colour] of [[D.radio.range_m, "rgba(44,160,44,0.6)"], [D.radio.interference_range_m, "rgba(214,39,40,0.35)"]])
        shapes.push({type: "circle", x0: px - r, x1: px + r, y0: py - r, y1: py + r, line: {color: colour, dash: "dot"}});
    }
    return [traces, {title: {text: title, font: {size: 13}, x: 0.01, xanchor: "left"}, height: 520, margin: {l: 50, r: 10, t: 40, b: 40},
      xaxis: {range: [b[0], b[1]], title: "x (m)", zeroline: false},
      yaxis: {range: [b[2], b[3]], title: "y (m)", scaleanchor: "x", zeroline: false},
      legend: {orientation: "h", y: -0.12, font: {size: 10}}, shapes, hovermode: "closest"}];
  }

  // --- timeline of one round: robots x slots, like Cooja's timeline window -------------------
  function timeline(R) {
    const z = [], text = [];
    for (let k = 0; k < D.n; k++) {
      const row = R.states[k], zr = new Array(R.len), tr = new Array(R.len);
      const heard = {};
      for (const [slot, from] of R.rx[k]) heard[slot] = from;
      for (let s = 0; s < R.len; s++) {
        const c = row.charCodeAt(s) - 48;
        zr[s] = c;
        tr[s] = `robot ${k}, ${UNIT} ${s} of the round (tick ${R.start_tick + s}): ${D.state_names[c]}` +
          (heard[s] ? ` from ${heard[s].join(",")}` : "") + (R.complete[k] === s ? " · completed" : "");
      }
      z.push(zr);
      text.push(tr);
    }
    const scale = [];
    STATE_COLOURS.forEach((c, i) => scale.push([i / 6, c], [(i + 1) / 6, c]));
    const traces = [{type: "heatmap", z, text, x: [...Array(R.len).keys()], y: [...Array(D.n).keys()],
      zmin: -0.5, zmax: 5.5, colorscale: scale, showscale: false, hovertemplate: "%{text}<extra></extra>",
      xgap: R.len <= 150 ? 1 : 0, ygap: D.n <= 60 ? 1 : 0}];
    for (let c = 0; c < STATE_COLOURS.length; c++)
      traces.push({type: "scatter", mode: "markers", x: [null], y: [null], name: D.state_names[c],
        marker: {symbol: "square", size: 12, color: STATE_COLOURS[c], line: {width: 1, color: "#888"}}, hoverinfo: "skip"});
    const done = Object.entries(R.complete).filter(([, s]) => s !== null);
    traces.push({type: "scatter", mode: "markers", name: "completed (all flags set)",
      x: done.map(([, s]) => s), y: done.map(([k]) => +k), hoverinfo: "skip",
      marker: {symbol: "star", size: 11, color: "#ffd700", line: {width: 1, color: "#222"}}});
    const shapes = [];
    if (picked !== null)
      shapes.push({type: "rect", xref: "paper", x0: 0, x1: 1, y0: picked - 0.5, y1: picked + 0.5,
        line: {color: "#000", width: 2}, fillcolor: "rgba(0,0,0,0)"});
    return [traces, {title: {text: `round ${R.round} timeline: ${R.frames} frames, ${R.collisions} collisions, ` +
      `${R.captures} captures`, font: {size: 13}, x: 0.01, xanchor: "left"},
      height: Math.max(360, 15 * D.n + 190), margin: {l: 50, r: 10, t: 40, b: 40},
      xaxis: {title: `${UNIT} of round ${R.round} (${D.slot_us} us each)`, range: [-0.5, R.len - 0.5], zeroline: false},
      yaxis: {title: "robot", range: [D.n - 0.5, -0.5], dtick: D.n <= 40 ? 1 : undefined, zeroline: false},
      legend: {orientation: "h", y: -0.14 - 12 / Math.max(360, 15 * D.n + 190), font: {size: 10}}, shapes}];
  }

  // --- the overview: every round at a glance, click one to select it ------------------------
  function overview() {
    const x = rounds.map((R) => R.round);
    const hover = rounds.map((R) => `<b>round ${R.round}</b> (t = ${R.t_s} s)<br>${R.nodes_complete}/${R.robots_in_round} complete` +
      `<br>last completion slot ${R.last_completion_slot ?? "-"}<br>radio-on ${R.radio_on_total} s<br>` +
      `${R.frames} frames, ${R.collisions} collisions` + (R.tasks_allocated != null ? `<br>${R.tasks_allocated} tasks allocated` : "") +
      (R.events.length ? "<br>" + R.events.map(esc).join("<br>") : ""));
    const traces = CHAOS ? [
      {type: "bar", x, y: rounds.map((R) => R.nodes_complete), name: "robots complete", hovertext: hover, hoverinfo: "text",
        marker: {color: rounds.map((R) => (R.nodes_complete === R.robots_in_round && R.agree ? "#9fd39f" : "#f4b183"))}},
      {type: "scatter", mode: "lines+markers", x, y: rounds.map((R) => R.last_completion_slot), yaxis: "y2",
        name: "last completion slot", hovertext: hover, hoverinfo: "text", line: {color: "#1f5fb4"}, marker: {size: 5}},
    ] : [
      {type: "bar", x, y: rounds.map((R) => R.frames), name: "frames sent", hovertext: hover, hoverinfo: "text",
        marker: {color: "#9ebcda"}},
      {type: "scatter", mode: "lines+markers", x, y: rounds.map((R) => R.radio_on_total), yaxis: "y2",
        name: "radio-on s (all robots)", hovertext: hover, hoverinfo: "text", line: {color: "#1f5fb4"}, marker: {size: 5}},
    ];
    return [traces, overviewLayout()];
  }

  function overviewLayout() {
    const shapes = [{type: "line", xref: "x", yref: "paper", x0: rounds[cur].round, x1: rounds[cur].round, y0: 0, y1: 1,
      line: {color: "#d62728", width: 2}}];
    for (const R of rounds) if (R.events.length)
      shapes.push({type: "line", xref: "x", yref: "paper", x0: R.round, x1: R.round, y0: 0, y1: 1,
        line: {color: "#7f3fbf", width: 1, dash: "dot"}});
    return {height: 230, margin: {l: 50, r: 50, t: 30, b: 35}, bargap: 0.15,
      title: {text: "every round (click one" + (CHAOS ? "; green bar: every robot completed and agreed" : "") + "; dotted: a fault)", font: {size: 12}, x: 0.01, xanchor: "left"},
      xaxis: {title: "round", type: "category", zeroline: false},
      yaxis: CHAOS ? {title: "complete", range: [0, D.n + 0.5]} : {title: "frames", rangemode: "tozero"},
      yaxis2: {title: CHAOS ? "slot" : "radio-on s", overlaying: "y", side: "right", rangemode: "tozero", showgrid: false},
      legend: {orientation: "h", x: 1, xanchor: "right", y: 1.18, font: {size: 10}}, shapes};
  }

  // --- routes ------------------------------------------------------------------------------
  function routes() {
    const RT = D.routes, traces = [];
    const tasks = {};
    for (const t of RT.tasks) tasks[t.id] = t;
    const free = RT.tasks.filter((t) => t.by.length === 0), twice = RT.tasks.filter((t) => t.by.length > 1);
    traces.push({type: "scatter", mode: "markers", name: `task not done (${free.length})`, x: free.map((t) => t.x), y: free.map((t) => t.y),
      marker: {symbol: "x", size: 8, color: "#777"}, hovertext: free.map((t) => `task ${t.id}: nobody did it`), hoverinfo: "text"});
    for (const r of RT.robots) {
      const k = r.robot, p = D.pos[k];
      if (!p) continue;
      const x = [p[0]], y = [p[1]], hov = [`<b>robot ${k}</b> starts here` + (r.state ? ` (${esc(r.state)})` : "")];
      for (const [t, s, f] of r.queue) {
        x.push(tasks[t].x);
        y.push(tasks[t].y);
        hov.push(`<b>robot ${k}</b>, task ${t}: start ${s} s, finish ${f} s` + (tasks[t].by.length > 1 ? ` (done by ${tasks[t].by.join(" and ")})` : ""));
      }
      const end = r.queue.length ? r.queue[r.queue.length - 1][2] : 0;
      traces.push({type: "scatter", mode: "lines+markers", x, y, hovertext: hov, hoverinfo: "text", legendgroup: String(k),
        name: `robot ${k}: ${r.queue.length} tasks, done at ${end} s` + (r.state ? ` (${r.state})` : ""),
        opacity: picked === null || picked === k ? 1 : 0.12,
        line: {color: D.colours[k], width: picked === k ? 3.5 : 1.6, dash: r.state.startsWith("killed") || r.state.startsWith("died") ? "dot" : "solid"},
        marker: {size: x.map((_, i) => (i === 0 ? 10 : 6)), symbol: x.map((_, i) => (i === 0 ? "triangle-up" : "circle")), color: D.colours[k]}});
    }
    if (twice.length)
      traces.push({type: "scatter", mode: "markers", name: `task done twice (${twice.length})`, x: twice.map((t) => t.x), y: twice.map((t) => t.y),
        marker: {symbol: "circle-open", size: 14, color: "#d62728", line: {width: 2}}, hoverinfo: "skip"});
    return [traces, {height: 720, margin: {l: 60, r: 10, t: 40, b: 50}, hovermode: "closest",
      title: {text: "each robot's route through its queue (legend: click hides a robot, double-click shows it alone)", font: {size: 13}, x: 0.01, xanchor: "left"},
      xaxis: {title: "x (m)", zeroline: false}, yaxis: {title: "y (m)", scaleanchor: "x", zeroline: false},
      legend: {font: {size: 9}}}];
  }

  // --- selection -----------------------------------------------------------------------------
  function info(R) {
    const bits = CHAOS ? [`<b>Round ${R.round}</b> (t = ${R.t_s} s): ${R.nodes_complete}/${R.robots_in_round} robots completed` +
      (R.last_completion_slot != null ? ` (last in slot ${R.last_completion_slot})` : ""),
      `${R.ticks_active} active slots, radio on ${R.radio_on_total} s in all`,
      R.agree ? "their tables agree" : "<span class='warn'>their tables differ</span>"]
      : [`<b>Round ${R.round}</b> (t = ${R.t_s} s, ${D.protocol}): ${R.frames} frames sent, ${R.collisions} collisions`,
        `${R.ticks_active} active ticks, radio on ${R.radio_on_total} s in all`];
    if (R.tasks_allocated != null) bits.push(`${R.tasks_allocated} tasks allocated so far`);
    if (R.watch) bits.push("watch round");
    const lines = [bits.join(" · ")];
    if (CHAOS) lines.push(`Membership: ${esc(R.views_text || "-")}`);
    if (R.components.length > 1) lines.push(`<span class='warn'>Split into ${R.components.length} components:</span> ` +
      R.components.map((c) => "[" + c.join(",") + "]").join(" "));
    const absent = Object.entries(R.absent);
    if (absent.length) lines.push(`<span class='warn'>No records from ${absent.length} robot(s):</span> ` +
      absent.map(([k, why]) => `${k} (${esc(why)})`).join(", "));
    if (R.faults.length) lines.push("Faults in force: " + R.faults.map(esc).join("; "));
    if (R.events.length) lines.push("<span class='warn'>This round:</span> " + R.events.map(esc).join("; "));
    return lines.join("<br>");
  }

  function drawRound() {
    const R = rounds[cur];
    $("round-slider").value = cur;
    $("round-label").textContent = `round ${R.round} (${cur + 1} of ${rounds.length})`;
    $("round-info").innerHTML = info(R);
    document.querySelectorAll("#rounds-table tr.current").forEach((tr) => tr.classList.remove("current"));
    const row = document.querySelector(`#rounds-table tr[data-round='${R.round}']`);
    if (row) row.classList.add("current");
    document.body.dataset.round = R.round;
    const [tt, tl] = topology(R), [lt, ll] = timeline(R);
    api.drawn = Promise.all([Plotly.react("topology", tt, tl, CFG), Plotly.react("timeline", lt, ll, CFG),
      Plotly.relayout("overview", {shapes: overviewLayout().shapes})]).then(() => R.round);
    return api.drawn;
  }

  function select(round) {
    const i = rounds.findIndex((R) => R.round === round);
    if (i < 0) return Promise.reject(new Error(`no round ${round} in this run`));
    cur = i;
    if (history.replaceState) history.replaceState(null, "", `#round=${round}`);
    return drawRound();
  }

  function step(d) {
    return select(rounds[Math.max(0, Math.min(rounds.length - 1, cur + d))].round);
  }

  function pick(k) {
    picked = k;
    const out = [drawRound()];
    if (D.routes) {
      const [rt, rl] = routes();
      out.push(Plotly.react("routes", rt, rl, CFG));
    }
    return Promise.all(out).then(() => picked);
  }

  async function start() {
    if (!rounds.length) {
      $("round-info").textContent = "This run has no rounds to show.";
      return;
    }
    const want = /round=(\d+)/.exec(location.hash);
    if (want && rounds.some((R) => R.round === +want[1])) cur = rounds.findIndex((R) => R.round === +want[1]);
    $("round-slider").max = rounds.length - 1;
    const [ot, ol] = overview();
    await Plotly.newPlot("overview", ot, ol, CFG);
    $("overview").on("plotly_click", (ev) => ev.points.length && select(ev.points[0].x));
    if (D.routes) {
      const [rt, rl] = routes();
      await Plotly.newPlot("routes", rt, rl, CFG);
    }
    await drawRound();
    $("round-slider").addEventListener("input", (ev) => select(rounds[+ev.target.value].round));
    $("prev").addEventListener("click", () => step(-1));
    $("next").addEventListener("click", () => step(1));
    $("robot-pick").addEventListener("change", (ev) => pick(ev.target.value === "" ? null : +ev.target.value));
    document.querySelectorAll("#rounds-table tr[data-round]").forEach((tr) =>
      tr.addEventListener("click", () => { select(+tr.dataset.round); $("explorer").scrollIntoView(); }));
    document.addEventListener("keydown", (ev) => {
      if (ev.target.tagName === "INPUT" || ev.target.tagName === "SELECT") return;
      if (ev.key === "ArrowLeft") step(-1);
      else if (ev.key === "ArrowRight") step(1);
    });
    if (D.notes.length) $("round-info").insertAdjacentHTML("afterend", `<p class='hint'>${D.notes.map(esc).join("; ")}</p>`);
  }

  // drawn: the promise of the latest redraw (a test awaits it after a click)
  const api = {select, step, pick, current: () => rounds[cur].round, drawn: null};
  window.mrtaReport = api;
  api.ready = start();
})();
