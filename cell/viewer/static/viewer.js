// servocell viewer: the workspace, a run's tree over its ticks, the cameras' crops, the plots.
// The layout of the tree is d3-hierarchy's tidy tree; everything else is plain DOM.
"use strict";

const app = document.getElementById("app");
const SVG = "http://www.w3.org/2000/svg";
let start = null;          // what the server serves (/api/start)
let page = null;           // the page being shown; has stop()

function el(tag, attrs = {}, ...children) {
  const node = tag.startsWith("svg:") ? document.createElementNS(SVG, tag.slice(4)) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "onclick") node.addEventListener("click", v);
    else if (v !== undefined && v !== null) node.setAttribute(k, v);
  }
  for (const child of children) node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  return node;
}

async function api(path, params = {}) {
  const query = new URLSearchParams(params).toString();
  const response = await fetch(path + (query ? "?" + query : ""));
  if (!response.ok) throw new Error(`${path}: ${response.status} ${await response.text()}`);
  return response.json();
}

const fmt = (v, digits = 3) => (v === null || v === undefined) ? "–" : (typeof v === "number" ? v.toFixed(digits) : String(v));
const fileUrl = (path) => "/api/file?" + new URLSearchParams({ path });

function route() {
  if (page) page.stop();
  page = null;
  const [path, query] = (location.hash.slice(1) || "/").split("?");
  const params = new URLSearchParams(query || "");
  if (path === "/run" && params.get("run")) page = new RunPage(params.get("run"), params);
  else if (path === "/evaluation" && params.get("dir")) page = new EvaluationPage(params.get("dir"));
  else page = new WorkspacePage();
}

// ---------------------------------------------------------------- workspace
class WorkspacePage {
  constructor() { this.show(); }
  stop() {}
  async show() {
    document.getElementById("title").textContent = "workspace";
    const ws = await api("/api/workspace");
    app.replaceChildren(el("h2", {}, "Components"), el("p", { class: "muted" }, ws.root));
    const table = el("table", { id: "components" }, el("tr", {},
      ...["component", "servoing", "model in use", "held-out RMSE (mm)", "dataset", "models", "runs"].map((h) => el("th", {}, h))));
    for (const c of ws.components) {
      const servo = c.servo || {};
      const state = servo.enabled ? `on (${servo.stage})` : "off (spiral search)";
      const models = el("td", {});
      for (const m of c.models) {
        models.append(el("div", {}, el("a", { href: fileUrl(m.id + "/metrics.json"), class: "model-link", "data-model": m.id,
          onclick: (e) => { e.preventDefault(); showTraining(m); } }, m.name), m.in_use ? " ● in use" : "",
          ` ${fmt(m.val_rmse_mm, 4)} mm`));
      }
      const runs = el("td", {});
      for (const r of c.runs.slice().reverse()) {
        runs.append(el("div", {}, el("a", { href: "#/run?" + new URLSearchParams({ run: r.id }), class: "run-link" }, r.name),
          ` ${r.cycles ?? "?"} cycles${r.complete ? "" : " (incomplete)"}`));
      }
      table.append(el("tr", { "data-component": c.name }, el("td", {}, c.name), el("td", { class: "servo-state" }, state),
        el("td", {}, servo.model || "–"), el("td", {}, fmt(servo.val_rmse_mm, 4)),
        el("td", {}, `${c.dataset_insertions} insertions` + (servo.required_insertions ? ` of ${servo.required_insertions}` : "")),
        models, runs));
    }
    app.append(table, el("div", { id: "training" }));
    if (ws.job_runs.length) {
      app.append(el("h2", {}, "Board jobs"));
      for (const r of ws.job_runs) app.append(el("div", {}, el("a", { href: "#/run?" + new URLSearchParams({ run: r.id }) }, r.id)));
    }
    if (ws.evaluations.length) {
      app.append(el("h2", {}, "Evaluations"));
      for (const e of ws.evaluations) app.append(el("div", {}, el("a", { href: "#/evaluation?" + new URLSearchParams({ dir: e }) }, e)));
    }
  }
}

function showTraining(model) {
  const box = document.getElementById("training");
  box.replaceChildren(el("h3", {}, `Training of ${model.id}`),
    el("img", { class: "plot", src: "/plot/training.svg?" + new URLSearchParams({ model: model.id }), alt: "training curve" }));
}

// ---------------------------------------------------------------- evaluation
class EvaluationPage {
  constructor(dir) { this.dir = dir; this.show(); }
  stop() {}
  async show() {
    document.getElementById("title").textContent = "evaluation " + this.dir;
    const report = await api("/api/evaluation", { evaluation: this.dir });
    app.replaceChildren(el("h2", {}, "Fig. 7: insertion time against the initial error"),
      el("img", { class: "plot", id: "fig7", src: fileUrl(report.figure), alt: "Fig. 7" }),
      el("h2", {}, "Table I"), el("pre", { id: "evaluation-md" }, report.markdown || "(no evaluation.md)"));
  }
}

// ---------------------------------------------------------------- a run
const STATUS_NAMES = { S: "SUCCESS", F: "FAILURE", R: "RUNNING", I: "INVALID" };

class RunPage {
  constructor(run, params) {
    this.run = run;
    this.ticks = [];
    this.cycles = [];
    this.events = [];
    this.index = Math.max(0, parseInt(params.get("i") || "0", 10));
    this.follow = start.live;
    this.playing = null;
    this.selected = null;
    this.tab = params.get("tab") || "cameras";
    this.requested = null;
    this.stopped = false;
    this.build();
    this.load();
  }

  stop() { this.stopped = true; clearInterval(this.poller); clearInterval(this.playing); clearInterval(this.plotTimer); }

  build() {
    document.getElementById("title").textContent = "run " + this.run;
    document.getElementById("live-badge").hidden = !start.live;
    const button = (id, text, action, title) => el("button", { id, title, onclick: action }, text);
    this.info = el("span", { id: "tick-info" });
    this.eventSelect = el("select", { id: "events" }, el("option", { value: "" }, "jump to event…"));
    this.eventSelect.addEventListener("change", () => { const v = this.eventSelect.value; if (v !== "") this.go(parseInt(v, 10)); this.eventSelect.value = ""; });
    this.speed = el("select", { id: "speed" }, ...[1, 10, 100].map((s) => el("option", { value: s }, `${s} ticks/s`)));
    this.followBox = el("input", { type: "checkbox", id: "follow" });
    this.followBox.checked = this.follow;
    this.followBox.addEventListener("change", () => { this.follow = this.followBox.checked; if (this.follow) this.go(this.ticks.length - 1); });
    this.scrub = el("input", { type: "range", id: "scrub", min: 0, max: 0, value: 0 });
    this.scrub.addEventListener("input", () => { this.follow = this.followBox.checked = false; this.go(parseInt(this.scrub.value, 10)); });
    this.strip = el("svg:svg", { id: "cycle-strip", preserveAspectRatio: "none" });
    this.strip.addEventListener("click", (e) => {
      const box = this.strip.getBoundingClientRect();
      this.go(Math.round((e.clientX - box.left) / box.width * Math.max(0, this.ticks.length - 1)));
    });
    const timeline = el("section", { id: "timeline" },
      button("step-first", "first", () => this.go(0), "first tick"),
      button("step-prev", "◀", () => this.go(this.index - 1), "previous tick"),
      button("play", "play", () => this.togglePlay(), "play / pause"),
      button("step-next", "▶|", () => this.go(this.index + 1), "next tick"),
      button("step-last", "last", () => this.go(this.ticks.length - 1), "last tick"),
      this.speed,
      button("prev-failure", "◀ failed cycle", () => this.jumpFailure(-1)),
      button("next-failure", "failed cycle ▶", () => this.jumpFailure(+1)),
      this.eventSelect,
      el("label", {}, this.followBox, " follow the newest tick"),
      this.info, this.scrub, this.strip);
    this.treeSvg = el("svg:svg", { id: "tree" });
    this.details = el("aside", { id: "details" }, el("p", { class: "muted" }, "click a node for its feedback and the blackboard entries it wrote"));
    const tabs = el("nav", { class: "tabs" },
      ...["cameras", "plots", "py_trees_js"].map((t) => el("button", { id: "tab-" + t, onclick: () => this.showTab(t) }, t)));
    this.panel = el("section", { id: "panel" });
    app.replaceChildren(timeline, el("section", { id: "tree-area" }, el("div", { id: "tree-box" }, this.treeSvg), this.details), tabs, this.panel);
  }

  async load() {
    const timeline = await api("/api/timeline", { run: this.run, since: 0 });
    this.structure = timeline.structure;
    this.geometry = await api("/api/crop-geometry", { run: this.run });
    if (this.structure) this.drawTree();
    this.merge(timeline);
    this.go(this.follow ? this.ticks.length - 1 : Math.min(this.index, this.ticks.length - 1), true);
    this.showTab(this.tab);
    if (start.live) this.poller = setInterval(() => this.poll(), 1000);
  }

  async poll() {
    if (this.stopped) return;
    let timeline;
    try {
      timeline = await api("/api/timeline", { run: this.run, since: this.ticks.length });
    } catch (error) {
      // `cell run --view` stops serving when its run ends: what was shown stays, replay with `cell view`
      clearInterval(this.poller);
      document.getElementById("live-badge").textContent = "disconnected (the run ended or was stopped)";
      return;
    }
    if (!this.structure && timeline.structure) { this.structure = timeline.structure; this.drawTree(); }
    const grew = timeline.ticks.length > 0;
    this.merge(timeline);
    if (grew && this.follow) this.go(this.ticks.length - 1);
    if (timeline.finished) { clearInterval(this.poller); document.getElementById("live-badge").textContent = "finished"; }
  }

  merge(timeline) {
    this.ticks.push(...timeline.ticks);
    this.cycles = timeline.cycles;
    this.events = timeline.events;
    this.scrub.max = Math.max(0, this.ticks.length - 1);
    this.drawStrip();
    const options = this.events.filter((e) => e.tick_index !== null).map((e) =>
      el("option", { value: e.tick_index }, `${e.event} @ tick ${this.ticks[e.tick_index]?.[0] ?? "?"}`));
    this.eventSelect.replaceChildren(el("option", { value: "" }, `jump to event… (${options.length})`), ...options);
  }

  drawStrip() {
    const n = Math.max(1, this.ticks.length);
    this.strip.setAttribute("viewBox", `0 0 ${n} 10`);
    const parts = this.cycles.map((c) => el("svg:rect", {
      x: c.first, width: Math.max(1, c.last - c.first + 1), y: 0, height: 10, "data-cycle": c.cycle,
      class: c.success === null ? "running" : (!c.success ? "failed" : (c.servo_used ? "servoed" : "inserted")),
    }, el("svg:title", {}, `cycle ${c.cycle}: ${c.outcome ?? "in progress"}${c.servo_used ? ", servoed" : ""}`)));
    for (const e of this.events) if (e.tick_index !== null) parts.push(el("svg:line", { class: "event", x1: e.tick_index, x2: e.tick_index, y1: 0, y2: 10 }, el("svg:title", {}, e.event)));
    this.cursor = el("svg:line", { class: "cursor", x1: this.index, x2: this.index, y1: 0, y2: 10 });
    this.strip.replaceChildren(...parts, this.cursor);
  }

  failedTicks() { return this.cycles.filter((c) => c.failed_at !== null).map((c) => c.failed_at); }

  jumpFailure(direction) {
    const failed = this.failedTicks();
    const target = direction > 0 ? failed.find((i) => i > this.index) : failed.filter((i) => i < this.index).pop();
    if (target !== undefined) { this.follow = this.followBox.checked = false; this.go(target); }
  }

  togglePlay() {
    const play = document.getElementById("play");
    if (this.playing) { clearInterval(this.playing); this.playing = null; play.textContent = "play"; return; }
    play.textContent = "pause";
    this.follow = this.followBox.checked = false;
    this.playing = setInterval(() => {
      if (this.index >= this.ticks.length - 1) { if (!start.live) this.togglePlay(); return; }
      this.go(this.index + 1);
    }, 1000 / parseInt(this.speed.value, 10));
  }

  drawTree() {
    const nodes = this.structure.map((n, index) => ({ ...n, index, children: [] }));
    const stack = [];
    for (const node of nodes) {
      while (stack.length && stack[stack.length - 1].depth >= node.depth) stack.pop();
      if (stack.length) stack[stack.length - 1].children.push(node);
      stack.push(node);
    }
    const root = d3.hierarchy(nodes[0]);
    const rowHeight = 24, columnWidth = 190, boxWidth = 170;
    d3.tree().nodeSize([rowHeight, columnWidth])(root);
    let minX = Infinity, maxX = -Infinity;
    root.each((d) => { minX = Math.min(minX, d.x); maxX = Math.max(maxX, d.x); });
    const width = (root.height + 1) * columnWidth, height = maxX - minX + rowHeight * 2;
    this.treeSvg.setAttribute("width", width);
    this.treeSvg.setAttribute("height", height);
    this.treeSvg.setAttribute("viewBox", `-10 ${minX - rowHeight} ${width} ${height}`);
    this.links = [];
    this.nodeEls = [];
    const links = el("svg:g"), groups = el("svg:g");
    for (const link of root.links()) {
      const sx = link.source.y + boxWidth, tx = link.target.y, mx = (sx + tx) / 2;
      const path = el("svg:path", { class: "link", d: `M${sx},${link.source.x} C${mx},${link.source.x} ${mx},${link.target.x} ${tx},${link.target.x}` });
      this.links.push([link.target.data.index, path]);
      links.append(path);
    }
    for (const d of root.descendants()) {
      const marker = { sequence: "→ ", selector: "? ", parallel: "⇉ ", decorator: "◇ " }[d.data.kind] || "";
      const title = el("svg:title");
      const rect = el("svg:rect", { x: 0, y: -9, width: boxWidth, height: 18, class: "status-INVALID" });
      const g = el("svg:g", { class: "node", transform: `translate(${d.y},${d.x})`, "data-index": d.data.index, "data-name": d.data.name,
        "data-status": "INVALID", onclick: () => { this.selected = d.data.index; this.showDetails(); this.paintSelection(); } },
        rect, el("svg:text", { x: 5, y: 0 }, (marker + d.data.name).slice(0, 28)), title);
      this.nodeEls[d.data.index] = { g, rect, title };
      groups.append(g);
    }
    this.treeSvg.replaceChildren(links, groups);
  }

  paintSelection() { this.nodeEls.forEach((n, i) => n.g.classList.toggle("selected", i === this.selected)); }

  go(index, force = false) {
    if (!this.ticks.length) { this.info.textContent = "no ticks yet"; return; }
    index = Math.max(0, Math.min(this.ticks.length - 1, index));
    if (index === this.index && !force && this.snapshot) return;
    this.index = index;
    this.scrub.value = index;
    if (this.cursor) { this.cursor.setAttribute("x1", index); this.cursor.setAttribute("x2", index); }
    const [tick, cycle, root, sim] = this.ticks[index];
    this.info.textContent = `tick ${tick} (${index + 1}/${this.ticks.length}) · cycle ${cycle} · sim ${sim.toFixed(3)} s · root ${STATUS_NAMES[root] || root}`;
    this.info.dataset.index = index;
    history.replaceState(null, "", "#/run?" + new URLSearchParams({ run: this.run, i: index, tab: this.tab }));
    this.fetchTick(index);
  }

  async fetchTick(index) {
    this.requested = index;
    const snapshot = await api("/api/tick", { run: this.run, index });
    if (this.requested !== index || this.stopped) return;   // a newer tick was asked for meanwhile
    this.snapshot = snapshot;
    this.paintTree();
    this.showDetails();
    if (this.tab !== "plots") this.showTab(this.tab, true);
  }

  paintTree() {
    if (!this.nodeEls) return;
    const nodes = this.snapshot.nodes;
    nodes.forEach((node, i) => {
      const n = this.nodeEls[i];
      if (!n) return;
      n.rect.setAttribute("class", "status-" + node.status);
      n.g.setAttribute("data-status", node.status);
      n.title.textContent = `${node.name} (${node.type}): ${node.status}${node.feedback ? "\n" + node.feedback : ""}`;
    });
    for (const [child, path] of this.links) path.classList.toggle("running", nodes[child].status === "RUNNING");
    this.paintSelection();
    this.treeSvg.dataset.tickIndex = this.snapshot.index;
  }

  showDetails() {
    const s = this.snapshot;
    if (!s) return;
    const written = (name) => Object.entries(s.blackboard_state).filter(([, v]) => v.by === name);
    const entries = (list) => list.length ? list.map(([k, v]) => el("div", {}, el("b", {}, k), ` (tick ${v.tick})`, el("pre", {}, JSON.stringify(v.value)))) : [el("p", { class: "muted" }, "none")];
    if (this.selected === null) {
      this.details.replaceChildren(el("h3", {}, "This tick"),
        el("div", {}, `${s.blackboard.length} blackboard change(s)`),
        ...s.blackboard.map((c) => el("div", {}, el("b", {}, c.key), ` ← ${c.by}`, el("pre", {}, JSON.stringify(c.value)))),
        el("h3", {}, "Components"), el("pre", {}, JSON.stringify(s.components_state, null, 1)),
        ...(s.truth ? [el("h3", {}, "Simulator truth"), el("pre", {}, JSON.stringify(s.truth))] : []));
      return;
    }
    const node = s.nodes[this.selected];
    this.details.replaceChildren(el("h3", { id: "detail-name" }, node.name),
      el("div", {}, `${node.type} (${node.kind}) · `, el("b", { id: "detail-status" }, node.status)),
      el("h4", {}, "Feedback"), el("pre", { id: "detail-feedback" }, node.feedback || "–"),
      el("h4", {}, "Blackboard entries it wrote"), ...entries(written(node.name)),
      el("p", {}, el("button", { onclick: () => { this.selected = null; this.showDetails(); this.paintSelection(); } }, "back to the tick")));
  }

  showTab(tab, quiet = false) {
    this.tab = tab;
    document.querySelectorAll("nav.tabs button").forEach((b) => b.classList.toggle("active", b.id === "tab-" + tab));
    clearInterval(this.plotTimer);
    if (tab === "plots") {
      this.showPlots();
      if (start.live) this.plotTimer = setInterval(() => this.showPlots(), 5000);
    } else if (tab === "py_trees_js") {
      if (this.snapshot) this.panel.replaceChildren(el("p", {}, "This tick in py_trees_js's snapshot shape:"), el("pre", { id: "pytrees-js" }, JSON.stringify(this.snapshot.py_trees_js, null, 1)));
    } else if (!quiet || this.cameraCycle !== this.snapshot?.cycle || !this.snapshot?.record) {
      this.showCameras();
    }
    if (!quiet) history.replaceState(null, "", "#/run?" + new URLSearchParams({ run: this.run, i: this.index, tab }));
  }

  showPlots() {
    const stamp = Date.now();
    const component = this.run.split("/runs/")[0];
    const images = [
      el("h3", {}, "Cycles"), el("img", { class: "plot", id: "plot-cycles", src: "/plot/cycles.svg?" + new URLSearchParams({ run: this.run, t: stamp }) }),
      el("h3", {}, "Time split (Gantt)"), el("img", { class: "plot", id: "plot-phases", src: "/plot/phases.svg?" + new URLSearchParams({ run: this.run, t: stamp }) }),
      el("h3", {}, "Drift monitor"), el("img", { class: "plot", id: "plot-monitor", src: "/plot/monitor.svg?" + new URLSearchParams({ run: this.run, t: stamp }) }),
      el("h3", {}, "Training curves"), el("div", { id: "training-curves" }),
    ];
    this.panel.replaceChildren(...images);
    api("/api/workspace").then((ws) => {
      const entry = ws.components.find((c) => c.name === component);
      const box = document.getElementById("training-curves");
      if (!box) return;
      if (!entry || !entry.models.length) { box.append(el("p", { class: "muted" }, "no models for this component")); return; }
      for (const m of entry.models) box.append(el("div", {}, el("b", {}, m.name + (m.in_use ? " (in use)" : "")),
        el("br"), el("img", { class: "plot training", src: "/plot/training.svg?" + new URLSearchParams({ model: m.id, t: stamp }) })));
    });
  }

  showCameras() {
    const s = this.snapshot;
    if (!s) return;
    this.cameraCycle = s.cycle;
    const record = s.record;
    const iterations = record ? record.servo_iterations : (Object.entries(s.blackboard_state).find(([k]) => k.endsWith("/servo_iterations"))?.[1].value || []);
    const parts = [el("h3", {}, `Cycle ${s.cycle}` + (record ? `: ${record.outcome}, ${fmt(record.time_s)} s, ${record.attempts} attempt(s) (the whole cycle's record)` : " (in progress: the iterations so far)"))];
    if (record && record.failure_reason) parts.push(el("p", { class: "failure" }, "failed: " + record.failure_reason));
    if (record && record.failure_follow_ups && record.failure_follow_ups.length) {
      parts.push(el("p", { class: "failure-follow-ups muted" }, "then, while its fault was latched: " + record.failure_follow_ups.join("; ")));
    }
    if (!iterations || !iterations.length) parts.push(el("p", { class: "muted" }, "no servo iterations in this cycle"));
    const component = this.run.split("/runs/")[0];
    const geometry = this.geometry[component.split("/").pop()] || {};
    (iterations || []).forEach((it) => parts.push(this.iteration(it, geometry)));
    if (record && record.collected_insertion !== null && record.collected_insertion !== undefined) {
      const strip = el("div", { class: "strip", id: "collected-strip" });
      parts.push(el("h3", {}, `Collected insertion ${record.collected_insertion}`), strip);
      api("/api/insertion", { component, insertion: record.collected_insertion }).then((data) => {
        strip.before(el("p", { class: "muted" }, `first ${data.samples.length} of ${data.total} samples; label: the offset q (mm) along each camera's error direction`));
        for (const sample of data.samples) {
          strip.append(el("figure", {}, ...Object.entries(sample.cameras).map(([, c]) => el("img", { src: fileUrl(c.image) })),
            el("figcaption", {}, `#${sample.sample} ` + Object.entries(sample.cameras).map(([n, c]) => `${n.replace("cam_", "")} ${fmt(c.q_mm)}`).join(" · "))));
        }
      }).catch((e) => strip.append(el("p", { class: "muted" }, String(e))));
    }
    this.panel.replaceChildren(...parts);
  }

  iteration(it, geometry) {
    const flags = [it.while_moving ? "captured while moving" : "captured at rest", it.refused ? "REFUSED" : null,
      it.stopped_below_mm !== undefined ? `stopped: |c| ≤ ${fmt(it.stopped_below_mm, 4)} mm` : null].filter(Boolean).join(" · ");
    const crops = el("div", { class: "crops" });
    for (const [camera, path] of Object.entries(it.crops || {})) {
      const g = geometry[camera];
      const q = it.q_mm[camera];
      const svg = el("svg:svg", { viewBox: `0 0 ${g ? g.size_px : 128} ${g ? g.size_px : 128}` });
      if (g && q !== undefined) {
        const c = g.size_px / 2, [dx, dy] = g.error_direction_px_per_mm;
        svg.append(el("svg:defs", {}, el("svg:marker", { id: `head-${it.iteration}-${camera}`, viewBox: "0 0 10 10", refX: 9, refY: 5, markerWidth: 4, markerHeight: 4, orient: "auto" },
          el("svg:path", { d: "M0,0 L10,5 L0,10 z", fill: "#ffeb3b" }))),
          el("svg:circle", { cx: c - dx * q, cy: c - dy * q, r: 1.5, fill: "#ffeb3b" }),
          el("svg:line", { x1: c - dx * q, y1: c - dy * q, x2: c, y2: c, stroke: "#ffeb3b", "stroke-width": 1.5, "marker-end": `url(#head-${it.iteration}-${camera})` }));
      }
      crops.append(el("figure", { class: "crop" }, el("img", { class: "crop-image", src: fileUrl(this.run + "/" + path), alt: `${camera} crop` }), svg,
        el("figcaption", {}, `${camera}: predicted q = ${fmt(q, 4)} mm (arrow: that correction at the crop's scale, ending at the nominal hole)`)));
    }
    if (!it.crops) crops.append(el("p", { class: "muted" }, "no crops kept for this iteration (recorded without snapshots, or by an older version)"));
    const move = it.refused ? "no move (refused: spiral search from here)" : it.tcp_after_mm
      ? `move to [${it.tcp_after_mm.map((v) => v.toFixed(3)).join(", ")}] mm, ${fmt(it.target_change_mm ?? it.correction_norm_mm, 4)} mm` + (it.move_s !== undefined ? `, ${fmt(it.move_s)} s` : "")
      : "no move (servoing ended here)";
    return el("div", { class: "iteration", "data-iteration": it.iteration },
      el("b", {}, `Iteration ${it.iteration}`), ` · ${flags} · correction [${it.correction_mm.map((v) => v.toFixed(4)).join(", ")}] mm, |c| ${fmt(it.correction_norm_mm, 4)} mm · inference ${fmt(it.inference_s * 1000, 1)} ms`,
      crops, el("div", { class: "move" }, "then: " + move));
  }
}

async function main() {
  start = await api("/api/start");
  if (!location.hash) {
    if (start.live) {
      while (!start.run) { await new Promise((r) => setTimeout(r, 500)); start = await api("/api/start"); }
      location.hash = "#/run?" + new URLSearchParams({ run: start.run });
    } else if (start.kind === "run") location.hash = "#/run?" + new URLSearchParams({ run: start.run });
    else if (start.kind === "evaluation") location.hash = "#/evaluation?" + new URLSearchParams({ dir: start.evaluation });
  }
  window.addEventListener("hashchange", route);
  route();
}
main().catch((e) => { app.replaceChildren(el("pre", { class: "failure" }, String(e))); });
