// The canhil live view: polls the server's JSON API and draws with uPlot. Series arrive in SI units.
"use strict";
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const POLL_MS = 250, STATE_MS = 500;
const MAX_POINTS = 8000;   // per series on the page: beyond it every other point goes (the whole run, evenly)
const DEG = 180 / Math.PI;
const ROW = ["t", "r", "r_ref", "fyf_demand", "fyf", "steer_request", "steer_cmd", "steer_actual", "status",
             "bus_load", "e2e_rejected", "secoc_rejected"];
const rows = Object.fromEntries(ROW.map(c => [c, []]));
const delays = {t: [], delay_s: []};
let rowsLast = -1, delaysLast = -1, state = null, summary = {};

function sum(obj) {  // every count in a nested dict of counts
  if (obj == null) return 0;
  if (typeof obj === "number") return obj;
  return Object.values(obj).reduce((a, v) => a + sum(v), 0);
}
const get = path => s => path.split(".").reduce((o, k) => (o == null ? undefined : o[k]), s);
const fixed = (digits, scale = 1, unit = "") => v => v == null ? "–" : (v * scale).toFixed(digits) + unit;

// the summary's numbers: [key (the element's id), label, value from the summary, format]
const RUN_NUMBERS = [
  ["rms_yaw_error_deg_s", "yaw-rate error RMS", get("rms_yaw_error_deg_s"), fixed(3, 1, " deg/s")],
  ["peak_yaw_error_deg_s", "yaw-rate error peak", get("peak_yaw_error_deg_s"), fixed(3, 1, " deg/s")],
  ["max_abs_fyf_n", "|Fyf| max", get("max_abs_fyf_n"), fixed(1, 1, " N")],
  ["max_abs_fyf_demand_n", "|Fyf demand| max", get("max_abs_fyf_demand_n"), fixed(1, 1, " N")],
  ["u_max_n", "u_max", get("u_max_n"), fixed(0, 1, " N")],
  ["saturated_fraction", "saturated", get("saturated_fraction"), fixed(1, 100, " %")],
  ["commands_applied", "commands applied", get("commands_applied"), fixed(0)],
  ["loop_delay_median", "loop delay median", get("loop_delay_s.median_s"), fixed(3, 1e3, " ms")],
  ["loop_delay_p99", "loop delay p99", get("loop_delay_s.p99_s"), fixed(3, 1e3, " ms")],
  ["loop_delay_max", "loop delay max", get("loop_delay_s.max_s"), fixed(3, 1e3, " ms")],
  ["delay_bound", "worst-case bound", get("loop_delay_budget.total_s"), fixed(3, 1e3, " ms")],
  ["bus_load_mean", "bus load mean", get("bus_load.mean"), fixed(1, 100, " %")],
  ["bus_load_peak", "bus load peak", get("bus_load.peak"), fixed(1, 100, " %")],
  ["e2e_errors", "E2E errors", s => s.e2e_errors && sum(s.e2e_errors), fixed(0)],
  ["secoc_rejected", "SecOC rejected", s => s.secoc && sum(s.secoc.rejected), fixed(0)],
  ["fallback_events", "fallback events", s => s.fallback_events && sum(s.fallback_events), fixed(0)],
  ["duration_s", "emulated time", get("duration_s"), fixed(2, 1, " s")],
];
const LOG_NUMBERS = [
  ["frames", "frames", get("frames"), fixed(0)],
  ["duration_s", "log duration", get("duration_s"), fixed(3, 1, " s")],
  ["loop_delay_count", "loop delays matched", get("loop_delay_s.count"), fixed(0)],
  ["loop_delay_median", "loop delay median", get("loop_delay_s.median"), fixed(3, 1e3, " ms")],
  ["loop_delay_p99", "loop delay p99", get("loop_delay_s.p99"), fixed(3, 1e3, " ms")],
  ["loop_delay_max", "loop delay max", get("loop_delay_s.max"), fixed(3, 1e3, " ms")],
  ["saturated_fraction", "saturated", get("saturation.fraction"), fixed(1, 100, " %")],
  ["bus_load_mean", "bus load mean", get("bus_load.mean"), fixed(1, 100, " %")],
  ["bus_load_peak", "bus load peak", get("bus_load.peak"), fixed(1, 100, " %")],
  ["error_frames", "error frames", get("error_frames"), fixed(0)],
  ["intrusion_findings", "intrusion findings", s => s.intrusion && s.intrusion.alerts.length, fixed(0)],
];
let numbers = null;

function buildNumbers(list) {
  const box = document.getElementById("numbers");
  box.innerHTML = "";
  for (const [key, label] of list) {
    const div = document.createElement("div");
    div.className = "num";
    div.innerHTML = `<span class="label">${label}</span><span class="value" id="num-${key}">–</span>`;
    box.appendChild(div);
  }
  numbers = list;
}

function showNumbers() {
  for (const [key, , value, format] of numbers) {
    const el = document.getElementById("num-" + key);
    const v = value(summary);
    el.textContent = format(v);
    el.dataset.value = JSON.stringify(v === undefined ? null : v);
  }
}

// -- plots --------------------------------------------------------------------------------------------------
function width(el) { return Math.max(300, el.clientWidth - 10); }
function plot(id, series, opts = {}) {
  const el = document.getElementById(id);
  const u = new uPlot({
    width: width(el), height: 190, legend: {live: false}, cursor: {drag: {x: true, y: false}},
    scales: {x: {time: false}, ...(opts.scales || {})},
    axes: opts.axes || [{}, {size: 64}],  // room for "−2,000"
    series: [{label: opts.xlabel || "t (s)"}, ...series],
    hooks: opts.hooks || {},
  }, [[], ...series.map(() => [])], el);
  el.dataset.points = "0";
  return {el, u};
}
const line = (label, stroke, extra = {}) => ({label, stroke, width: 1.5, points: {show: false}, ...extra});
let plots = null;
let boundMs = null;

function buildPlots() {
  const bars = uPlot.paths && uPlot.paths.bars ? uPlot.paths.bars({size: [1, Infinity]}) : undefined;
  const boundLine = {draw: [u => {   // the worst-case bound as a vertical line on the histogram
    if (boundMs == null) return;
    const x = u.valToPos(boundMs, "x", true);
    const ctx = u.ctx;
    ctx.save(); ctx.strokeStyle = "#c62828"; ctx.setLineDash([5, 4]); ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.stroke();
    ctx.restore();
  }]};
  plots = {
    yaw: plot("plot-yaw", [line("r", "#1565c0"), line("r_d", "#888", {dash: [6, 4]})]),
    fyf: plot("plot-fyf", [line("demand", "#ef6c00"), line("applied", "#2e7d32"),
                           line("+u_max", "#c62828", {dash: [4, 4]}), line("−u_max", "#c62828", {dash: [4, 4]})]),
    steer: plot("plot-steer", [line("request", "#888", {dash: [6, 4]}), line("command", "#6a1b9a"),
                               line("actual", "#00838f")]),
    delay: plot("plot-delay", [line("delay", "#1565c0", {width: 0, points: {show: true, size: 3}}),
                               line("bound", "#c62828", {dash: [5, 4]})]),
    hist: plot("plot-hist", [line("commands", "#1565c0", {fill: "#1565c055", paths: bars})],
               {xlabel: "delay (ms)", hooks: boundLine}),
    load: plot("plot-load", [line("load", "#5d4037", {paths: uPlot.paths.stepped({align: 1})})]),
    status: plot("plot-status", [line("E2E", "#c62828"), line("SecOC", "#6a1b9a"),
                                 line("status", "#2e7d32", {scale: "status", paths: uPlot.paths.stepped({align: 1})})],
                 {scales: {status: {range: [-0.2, 2.2]}},
                  axes: [{}, {size: 64}, {scale: "status", side: 1, grid: {show: false}, size: 90,
                                  values: (u, v) => v.map(x => ["driver", "ACTIVE", "SATURATED"][x] || "")}]}),
  };
  addEventListener("resize", () => { for (const p of Object.values(plots)) p.u.setSize({width: width(p.el), height: 190}); });
}

function thin(cols) {  // every other point, when a series holds too many
  if (cols.t.length <= MAX_POINTS) return;
  for (const k of Object.keys(cols)) cols[k] = cols[k].filter((_, i) => i % 2 === 0);
}

function set(p, data) {
  p.u.setData(data);
  p.el.dataset.points = String(data[0].length);
}

function draw() {
  const t = rows.t, deg = a => a.map(v => v == null ? null : v * DEG);
  const uMax = state && state.meta.u_max_n;
  set(plots.yaw, [t, deg(rows.r), deg(rows.r_ref)]);
  set(plots.fyf, [t, rows.fyf_demand, rows.fyf, t.map(() => uMax == null ? null : uMax),
                  t.map(() => uMax == null ? null : -uMax)]);
  set(plots.steer, [t, deg(rows.steer_request), deg(rows.steer_cmd), deg(rows.steer_actual)]);
  set(plots.delay, [delays.t, delays.delay_s.map(v => v * 1e3), delays.t.map(() => boundMs)]);
  set(plots.load, [t, rows.bus_load.map(v => v == null ? null : v * 100)]);
  set(plots.status, [t, rows.e2e_rejected, rows.secoc_rejected, rows.status]);
  const h = state && state.histogram;
  if (h) {
    const centres = h.counts.map((_, i) => (h.edges_s[i] + h.edges_s[i + 1]) / 2 * 1e3);
    set(plots.hist, [centres, h.counts]);
  }
}

// -- polling ------------------------------------------------------------------------------------------------
async function json(url, init) {
  const r = await fetch(url, init);
  return [r.status, await r.json()];
}

async function pollSeries() {
  try {
    const [, s] = await json(`/api/series?since=${rowsLast}&delays_since=${delaysLast}`);
    for (const c of ROW) rows[c].push(...s.rows.columns[c]);
    delays.t.push(...s.delays.columns.t);
    delays.delay_s.push(...s.delays.columns.delay_s);
    rowsLast = s.rows.last; delaysLast = s.delays.last;
    thin(rows); thin(delays);
    if (plots) draw();
  } catch (e) { /* the server went away: the page keeps what it has */ }
  setTimeout(pollSeries, POLL_MS);
}

async function pollState() {
  try {
    const [, st] = await json(`/api/state?token=${encodeURIComponent(TOKEN)}`);
    const [, sm] = await json("/api/summary");
    state = st; summary = sm;
    showState();
  } catch (e) { document.getElementById("state").textContent = "disconnected"; }
  setTimeout(pollState, STATE_MS);
}

function showState() {
  const m = state.meta;
  if (!m.command) return;
  if (!numbers) {
    buildNumbers(m.command === "trace view" ? LOG_NUMBERS : RUN_NUMBERS);
    buildControls(m);
  }
  boundMs = m.delay_bound_s == null ? null : m.delay_bound_s * 1e3;
  const speed = m.speed == null ? "" : m.speed > 0 ? `, played at ${m.speed}×` : ", unpaced";
  document.getElementById("run").textContent =
    `canhil ${m.command}: ${m.scenario || m.log || ""} on ${m.bus || "?"} (${m.mode}${speed})`;
  const badge = document.getElementById("state");
  const word = state.final ? "done" : state.paused ? "paused" : "running";
  badge.textContent = word; badge.className = "badge " + word;
  const t = rows.t.length ? rows.t[rows.t.length - 1] : 0;
  document.getElementById("clock").textContent = `t = ${t.toFixed(2)} s` +
    (state.dropped ? ` (${state.dropped} batches dropped)` : "");
  document.getElementById("access").textContent = state.controls ? "controls" : "watch only";
  document.getElementById("controls").hidden = !state.controls || state.final;
  showNumbers();
  const ol = document.getElementById("actions");
  ol.innerHTML = "";
  for (const a of state.actions) {
    const li = document.createElement("li");
    li.textContent = `t = ${a.t_s.toFixed(3)} s: ${a.action} ${a.what}`;
    ol.appendChild(li);
  }
  document.getElementById("errors").textContent = state.errors.join("; ");
}

// -- controls -----------------------------------------------------------------------------------------------
function options(id, values) {
  document.getElementById(id).innerHTML = values.map(v => `<option>${v}</option>`).join("");
}

async function control(msg) {
  const box = document.getElementById("control-message");
  try {
    const [status, r] = await json("/api/control", {method: "POST", body: JSON.stringify(msg),
      headers: {"Content-Type": "application/json", "X-Canhil-Token": TOKEN}});
    box.textContent = status === 202 ? "" : r.error;
  } catch (e) { box.textContent = String(e); }
}

function buildControls(m) {
  const c = m.controls || {};
  options("fault-message", c.messages || []);
  options("fault-kind", c.fault_kinds || []);
  options("attack-kind", c.attack_kinds || []);
  document.getElementById("pause-group").hidden = !c.pause;
  document.getElementById("load-group").hidden = !c.load;
  for (const g of ["fault", "attack"]) {
    if (!(c[g === "fault" ? "messages" : "attack_kinds"] || []).length) document.getElementById(`${g}-start`).parentNode.hidden = true;
  }
  const val = id => document.getElementById(id).value;
  const on = (id, f) => document.getElementById(id).addEventListener("click", f);
  on("fault-start", () => control({do: "fault", message: val("fault-message"), kind: val("fault-kind"), on: true}));
  on("fault-stop", () => control({do: "fault", message: val("fault-message"), kind: val("fault-kind"), on: false}));
  on("attack-start", () => control({do: "attack", kind: val("attack-kind"), options: val("attack-options"), on: true}));
  on("attack-stop", () => control({do: "attack", kind: val("attack-kind"), on: false}));
  on("load-apply", () => control({do: "load", scale: Number(val("load-scale"))}));
  on("pause", () => control({do: "pause", on: true}));
  on("resume", () => control({do: "pause", on: false}));
}

buildPlots();
pollState();
pollSeries();
