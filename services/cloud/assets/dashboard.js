// ems-cloud dashboard: plain script, no library. Data from the viewer endpoints with the
// token of this tab (sessionStorage) in an Authorization header; live updates from
// /v1/events read with fetch() (an EventSource cannot send the header). Charts are SVG.
"use strict";

const TOKEN_KEY = "ems-dashboard-token";
const SVG_NS = "http://www.w3.org/2000/svg";
const state = {
  view: "fleet",
  fleet: null,
  sortKey: "bus_id",
  sortDir: 1,
  bus: null,
  events: 0,
  stream: null,
  refreshTimer: null,
  pending: false,
  routesLoaded: 0,
};

const $ = (sel) => document.querySelector(sel);

function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

class AuthError extends Error {}

async function api(path) {
  const r = await fetch(path, {
    headers: { Authorization: "Bearer " + token(), Accept: "application/json" },
    cache: "no-store",
  });
  if (r.status === 401 || r.status === 403) {
    throw new AuthError(r.status === 401 ? "the token is not valid" : "this token may not read the dashboard (viewer or admin needed)");
  }
  if (!r.ok) {
    let msg = r.status + " " + r.statusText;
    try {
      const body = await r.json();
      if (body && body.error) msg = body.error.message;
    } catch (_) { /* not JSON */ }
    throw new Error(msg);
  }
  return r.json();
}

// ---- formatting ----
const pct = (x) => (x === null || x === undefined ? "–" : (100 * x).toFixed(1) + " %");
const num = (x, d) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));
function age(s) {
  if (s === null || s === undefined) return "–";
  if (s < 90) return s.toFixed(0) + " s";
  if (s < 5400) return (s / 60).toFixed(0) + " min";
  return (s / 3600).toFixed(1) + " h";
}
const STATUS_TEXT = { planned: "on plan", fell_back: "fell back", lost_contact: "lost contact", report_only: "report only" };
const STATUS_RANK = { lost_contact: 0, fell_back: 1, planned: 2, report_only: 3 };

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function svgEl(tag, attrs) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  return e;
}

// ---- charts ----
function niceTicks(lo, hi, n) {
  if (!(hi > lo)) { hi = lo + 1; }
  const raw = (hi - lo) / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(v);
  return out;
}

// Enough decimals to tell ticks `step` apart.
function fmtTick(v, step) {
  if (Math.abs(v) >= 10000 && step >= 1000) return (v / 1000).toFixed(0) + "k";
  const decimals = Math.min(4, Math.max(0, -Math.floor(Math.log10(step || 1) + 1e-9)));
  return v.toFixed(decimals);
}

// series: [{name, points: [[x, y]...], dots}], opts: {xLabel, yMin, yMax, xMin, xMax, xFmt}
function lineChart(box, series, opts) {
  opts = opts || {};
  const W = opts.width || 640, H = opts.height || 220, L = 48, R = 12, T = 10, B = 30;
  const svg = svgEl("svg", { class: "chart", viewBox: `0 0 ${W} ${H}`, role: "img" });
  const all = series.flatMap((s) => s.points).filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]));
  box.replaceChildren();
  if (all.length === 0) {
    const t = svgEl("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "empty" });
    t.textContent = opts.empty || "no data yet";
    svg.appendChild(t);
    box.appendChild(svg);
    return;
  }
  let x0 = opts.xMin ?? Math.min(...all.map((p) => p[0]));
  let x1 = opts.xMax ?? Math.max(...all.map((p) => p[0]));
  let y0 = opts.yMin ?? Math.min(...all.map((p) => p[1]));
  let y1 = opts.yMax ?? Math.max(...all.map((p) => p[1]));
  if (x1 <= x0) { x1 = x0 + 1; }
  if (y1 <= y0) {
    // A flat series: open the range upwards from a given floor, else around the value.
    const pad = Math.abs(y0) * 0.1 || 1;
    if (opts.yMin === undefined) y0 -= pad;
    y1 = y0 + 2 * pad;
  }
  const sx = (x) => L + ((x - x0) / (x1 - x0)) * (W - L - R);
  const sy = (y) => T + (1 - (y - y0) / (y1 - y0)) * (H - T - B);
  const yTicks = niceTicks(y0, y1, 4), xTicks = niceTicks(x0, x1, 6);
  const yStep = yTicks.length > 1 ? yTicks[1] - yTicks[0] : 1;
  const xStep = xTicks.length > 1 ? xTicks[1] - xTicks[0] : 1;
  for (const v of yTicks) {
    svg.appendChild(svgEl("line", { class: "grid", x1: L, x2: W - R, y1: sy(v), y2: sy(v) }));
    const t = svgEl("text", { x: L - 6, y: sy(v) + 4, "text-anchor": "end" });
    t.textContent = fmtTick(v, yStep);
    svg.appendChild(t);
  }
  for (const v of xTicks) {
    const t = svgEl("text", { x: sx(v), y: H - B + 15, "text-anchor": "middle" });
    t.textContent = opts.xFmt ? opts.xFmt(v) : fmtTick(v, xStep);
    svg.appendChild(t);
  }
  svg.appendChild(svgEl("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }));
  svg.appendChild(svgEl("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }));
  if (opts.xLabel) {
    const t = svgEl("text", { x: W - R, y: H - 3, "text-anchor": "end" });
    t.textContent = opts.xLabel;
    svg.appendChild(t);
  }
  series.forEach((s, i) => {
    const pts = s.points.filter((p) => Number.isFinite(p[0]) && Number.isFinite(p[1]));
    if (pts.length === 0) return;
    const d = pts.map((p, k) => (k ? "L" : "M") + sx(p[0]).toFixed(1) + " " + sy(p[1]).toFixed(1)).join(" ");
    const path = svgEl("path", { class: `series s${i}`, d: d, "data-points": String(pts.length) });
    const title = svgEl("title", {});
    title.textContent = s.name;
    path.appendChild(title);
    svg.appendChild(path);
    if (s.dots || pts.length === 1) {
      for (const p of pts) svg.appendChild(svgEl("circle", { class: `s${i}`, cx: sx(p[0]), cy: sy(p[1]), r: 3 }));
    }
  });
  box.appendChild(svg);
  if (series.length > 1) {
    const lg = el("div", { class: "legend" });
    series.forEach((s, i) => lg.appendChild(el("span", { class: `k${i}` }, s.name)));
    box.appendChild(lg);
  }
}

function downsample(points, max) {
  if (points.length <= max) return points;
  const step = Math.ceil(points.length / max);
  return points.filter((_, i) => i % step === 0 || i === points.length - 1);
}

// ---- views ----
function sortValue(b, key) {
  switch (key) {
    case "status": return STATUS_RANK[b.status];
    case "fallback": return b.current_trip ? b.current_trip.fallback_s : -1;
    case "rejected": return b.current_trip ? b.current_trip.rejected_plans : -1;
    case "cost_so_far": return b.current_trip ? b.current_trip.cost_usd : -1;
    default: {
      const v = b[key];
      return v === null || v === undefined ? -Infinity : v;
    }
  }
}

function renderFleet() {
  const f = state.fleet;
  if (!f) return;
  const buses = [...f.buses].sort((a, b) => {
    const x = sortValue(a, state.sortKey), y = sortValue(b, state.sortKey);
    if (x < y) return -state.sortDir;
    if (x > y) return state.sortDir;
    return a.bus_id < b.bus_id ? -1 : 1;
  });
  const tbody = $("#fleet-table tbody");
  const rows = buses.map((b) => {
    const tr = el("tr", { "data-bus-id": b.bus_id, class: "status-" + b.status });
    // The trip the bus is driving, as of its last plan request (null: no progress sent).
    const t = b.current_trip;
    const cells = [
      [b.bus_id, ""], [STATUS_TEXT[b.status] || b.status, "status"], [b.route_id, ""],
      [b.vehicle_type || "–", ""], [pct(b.soc_sc), "num"], [pct(b.soc_bat), "num"],
      [pct(b.soh), "num"], [pct(b.predicted_plf), "num"], [pct(b.observed_plf), "num"],
      [age(b.last_plan_age_s), "num"], [b.plf_source || "–", ""], [b.rule_source || "–", ""],
      [t ? t.fallback_s.toFixed(0) + " s" : "–", "num fallback"],
      [t ? String(t.rejected_plans) : "–", "num rejected"],
      [t ? "$" + t.cost_usd.toFixed(3) : "–", "num cost-so-far"],
      ["$" + b.cost_last_hour_usd.toFixed(2), "num"],
    ];
    for (const [text, cls] of cells) tr.appendChild(el("td", cls ? { class: cls } : {}, text));
    tr.addEventListener("click", () => { state.bus = b.bus_id; show("bus"); });
    return tr;
  });
  tbody.replaceChildren(...rows);
  for (const th of document.querySelectorAll("#fleet-table th")) {
    th.classList.toggle("sorted-asc", th.dataset.key === state.sortKey && state.sortDir > 0);
    th.classList.toggle("sorted-desc", th.dataset.key === state.sortKey && state.sortDir < 0);
  }
  const count = (s) => f.buses.filter((b) => b.status === s).length;
  const sum = $("#fleet-summary");
  sum.replaceChildren();
  for (const [label, value] of [["buses", f.buses.length], ["on plan", count("planned")],
    ["fell back", count("fell_back")], ["lost contact", count("lost_contact")]]) {
    const s = el("span", {}, label + " ");
    s.appendChild(el("b", { id: "sum-" + label.replace(" ", "-") }, String(value)));
    sum.appendChild(s);
  }
  sum.appendChild(el("span", { class: "note" }, "as of " + f.generated_at.slice(11, 19) + " UTC"));
  fillBusSelect();
}

function fillBusSelect() {
  const sel = $("#bus-select");
  const ids = state.fleet ? state.fleet.buses.map((b) => b.bus_id) : [];
  if (!state.bus && ids.length) state.bus = ids[0];
  const current = [...sel.options].map((o) => o.value).join("\n");
  if (current !== ids.join("\n")) {
    sel.replaceChildren(...ids.map((id) => el("option", { value: id }, id)));
  }
  if (state.bus) sel.value = state.bus;
}

async function loadFleet() {
  state.fleet = await api("/v1/fleet");
  renderFleet();
}

async function loadBus() {
  fillBusSelect();
  if (!state.bus) {
    lineChart($("#chart-bus-soc"), [], { empty: "no bus seen in the last hour" });
    return;
  }
  const d = await api("/v1/fleet/" + encodeURIComponent(state.bus));
  const plans = d.plans;
  $("#bus-info").textContent = (d.route_id ? "route " + d.route_id + " · " : "") + plans.length + " plans this trip";
  const ref = d.reference ? d.reference.position_s.map((x, i) => [x, d.reference.soc_sc_ref[i]]) : [];
  lineChart($("#chart-bus-soc"), [
    { name: "SOC_sc sent by the bus", points: plans.map((p) => [p.position_s, p.soc_sc]), dots: true },
    { name: "planned reference", points: ref },
  ], { xLabel: "trip position, s", width: 1000, height: 250 });
  lineChart($("#chart-bus-slope"), [
    { name: "slope", points: plans.filter((p) => p.rule_slope !== null).map((p) => [p.position_s, p.rule_slope]), dots: true },
  ], { xLabel: "slope vs trip position, s", width: 560 });
  lineChart($("#chart-bus-intercept"), [
    { name: "intercept, kW", points: plans.filter((p) => p.rule_intercept_w !== null).map((p) => [p.position_s, p.rule_intercept_w / 1000]), dots: true },
  ], { xLabel: "intercept kW vs trip position, s", width: 560 });
}

async function loadPlf() {
  const d = await api("/v1/plf-by-hour");
  const box = $("#plf-charts");
  const routes = [...new Set(d.hours.map((h) => h.route_id))];
  if (routes.length === 0) {
    box.replaceChildren(el("p", { class: "note" }, "no trips in the last day"));
    return;
  }
  box.replaceChildren(...routes.map((r) => {
    const card = el("div", { class: "card" });
    card.appendChild(el("h3", {}, "Line " + r));
    const chart = el("div", { class: "chart-box plf-chart", "data-route-id": r });
    card.appendChild(chart);
    const hs = d.hours.filter((h) => h.route_id === r);
    lineChart(chart, [
      { name: "predicted", points: hs.filter((h) => h.predicted_plf !== null).map((h) => [h.hour, 100 * h.predicted_plf]), dots: true },
      { name: "observed", points: hs.filter((h) => h.observed_plf !== null).map((h) => [h.hour, 100 * h.observed_plf]), dots: true },
    ], { xMin: 0, xMax: 24, yMin: 0, yMax: 100, xLabel: "hour of day, PLF %", xFmt: (v) => v.toFixed(0) + "h", width: 440 });
    return card;
  }));
}

async function loadService() {
  const d = await api("/v1/service/samples");
  const s = d.samples;
  const now = s.length ? s[s.length - 1].t_ms : 0;
  const x = (p) => (p.t_ms - now) / 1000;
  const span = s.length ? -x(s[0]) : 0;
  const ago = (v) => {
    if (Math.abs(v) < 1e-9) return "now";
    if (span < 10) return v.toFixed(1) + " s";
    if (span < 180) return v.toFixed(0) + " s";
    return (v / 60).toFixed(span < 600 ? 1 : 0) + " min";
  };
  const opts = (yMin) => ({ xLabel: "time ago", xFmt: ago, yMin: yMin, width: 560 });
  lineChart($("#chart-plans"), [{ name: "plans/s", points: s.map((p) => [x(p), p.plans_per_s]) }], opts(0));
  lineChart($("#chart-p99"), [{ name: "p99, ms", points: s.filter((p) => p.p99_latency_ms !== null).map((p) => [x(p), p.p99_latency_ms]) }], opts(0));
  lineChart($("#chart-hits"), [{ name: "hit rate, %", points: s.filter((p) => p.cache_hit_rate !== null).map((p) => [x(p), 100 * p.cache_hit_rate]) }], { ...opts(0), yMax: 100 });
  lineChart($("#chart-queue"), [{ name: "queue depth", points: s.map((p) => [x(p), p.queue_depth]) }], opts(0));
  const over = s.reduce((a, p) => a + p.overloads, 0);
  $("#service-overloads").textContent = over + " plan(s) refused for overload in the last hour";
}

async function loadRoutes() {
  const list = await api("/v1/routes");
  const box = $("#routes");
  const cards = await Promise.all(list.routes.map(async (r) => {
    const [detail, versions] = await Promise.all([
      api("/v1/routes/" + encodeURIComponent(r.id)),
      api("/v1/routes/" + encodeURIComponent(r.id) + "/versions"),
    ]);
    const card = el("div", { class: "card route", "data-route-id": r.id });
    card.appendChild(el("h3", {}, `${r.id} · v${r.version}`));
    card.appendChild(el("p", { class: "note" },
      `${(r.duration_s / 60).toFixed(1)} min, ${(r.distance_m / 1000).toFixed(2)} km, mean ${(r.mean_speed_mps * 3.6).toFixed(1)} km/h`));
    const chart = el("div", { class: "chart-box" });
    card.appendChild(chart);
    const pts = downsample(detail.speed_mps.map((v, i) => [i, v * 3.6]), 600);
    lineChart(chart, [{ name: "speed, km/h", points: pts }], { yMin: 0, xLabel: "time, s (km/h)", height: 200, width: 440 });
    const ul = el("ul", { class: "note" });
    for (const v of versions.versions) ul.appendChild(el("li", {}, `v${v.version}: ${v.samples} samples, ${v.source}, ${v.created_at.slice(0, 19).replace("T", " ")} UTC`));
    card.appendChild(ul);
    return card;
  }));
  box.replaceChildren(...(cards.length ? cards : [el("p", { class: "note" }, "no routes")]));
  state.routesLoaded = Date.now();
}

const LOADERS = { fleet: loadFleet, bus: loadBus, plf: loadPlf, service: loadService, routes: loadRoutes };

async function refresh() {
  try {
    if (state.view !== "fleet") await loadFleet();
    await LOADERS[state.view]();
  } catch (e) {
    handleError(e);
  }
}

// Many events a second would mean many reloads: at most one refresh per second.
function scheduleRefresh() {
  if (state.pending) return;
  state.pending = true;
  setTimeout(() => { state.pending = false; if (state.view !== "routes") refresh(); }, 1000);
}

function handleError(e) {
  if (e instanceof AuthError) {
    signOut(e.message);
  } else {
    $("#last-event").textContent = "error: " + e.message;
  }
}

function show(view) {
  state.view = view;
  for (const b of document.querySelectorAll("#nav button")) b.classList.toggle("active", b.dataset.view === view);
  for (const s of document.querySelectorAll(".view")) s.hidden = s.id !== "view-" + view;
  refresh();
}

// ---- live events over fetch() ----
function onEvent(name, data) {
  if (name === "hello") {
    $("#live-dot").classList.remove("off");
    return;
  }
  state.events += 1;
  $("#event-count").textContent = String(state.events);
  let what = name;
  try {
    const e = JSON.parse(data);
    if (e.bus_id) what += " · " + e.bus_id;
    if (e.candidate_version !== undefined) {
      what += " · model v" + e.candidate_version + (e.promoted ? " promoted" : " not promoted");
    }
  } catch (_) { /* keep the name */ }
  // UTC like every other time on the page (the service's clock, not the viewer's zone).
  $("#last-event").textContent = new Date().toISOString().slice(11, 19) + " UTC " + what;
  scheduleRefresh();
}

async function streamEvents(ctrl) {
  while (!ctrl.signal.aborted) {
    try {
      const r = await fetch("/v1/events", {
        headers: { Authorization: "Bearer " + token(), Accept: "text/event-stream" },
        signal: ctrl.signal,
        cache: "no-store",
      });
      if (r.status === 401 || r.status === 403) { signOut("the token is not valid"); return; }
      if (!r.ok || !r.body) throw new Error("events: " + r.status);
      const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += value.replace(/\r\n/g, "\n");
        let cut;
        while ((cut = buf.indexOf("\n\n")) >= 0) {
          const block = buf.slice(0, cut);
          buf = buf.slice(cut + 2);
          let name = "message", data = [];
          for (const line of block.split("\n")) {
            if (line.startsWith("event:")) name = line.slice(6).trim();
            else if (line.startsWith("data:")) data.push(line.slice(5).trimStart());
          }
          if (data.length) onEvent(name, data.join("\n"));
        }
      }
    } catch (e) {
      if (ctrl.signal.aborted) return;
    }
    $("#live-dot").classList.add("off");
    await new Promise((res) => setTimeout(res, 2000));
  }
}

// ---- sign in / out ----
function signOut(message) {
  sessionStorage.removeItem(TOKEN_KEY);
  if (state.stream) state.stream.abort();
  state.stream = null;
  clearInterval(state.refreshTimer);
  $("#nav").hidden = true;
  $("#live").hidden = true;
  for (const s of document.querySelectorAll(".view")) s.hidden = true;
  $("#login-view").hidden = false;
  $("#login-error").textContent = message || "";
}

async function signIn() {
  try {
    await loadFleet();
  } catch (e) {
    if (e instanceof AuthError) { signOut(e.message); return; }
    $("#login-error").textContent = e.message;
    return;
  }
  $("#login-view").hidden = true;
  $("#nav").hidden = false;
  $("#live").hidden = false;
  show(state.view);
  state.stream = new AbortController();
  streamEvents(state.stream);
  // Ages and the service samples move without events too.
  state.refreshTimer = setInterval(() => { if (state.view !== "routes") refresh(); }, 10000);
}

function init() {
  $("#login-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const t = $("#token").value.trim();
    $("#token").value = "";
    if (!t) return;
    sessionStorage.setItem(TOKEN_KEY, t);
    signIn();
  });
  $("#logout").addEventListener("click", () => signOut(""));
  for (const b of document.querySelectorAll("#nav button")) b.addEventListener("click", () => show(b.dataset.view));
  for (const th of document.querySelectorAll("#fleet-table th")) {
    th.addEventListener("click", () => {
      if (state.sortKey === th.dataset.key) state.sortDir = -state.sortDir;
      else { state.sortKey = th.dataset.key; state.sortDir = 1; }
      renderFleet();
    });
  }
  $("#bus-select").addEventListener("change", (ev) => { state.bus = ev.target.value; refresh(); });
  if (token()) signIn();
}

init();
