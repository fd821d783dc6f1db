// legged-mcl viewer: draws what /api/* serves (tools/viewer/view_cmd.py). No build step.
// Frames are fetched one at a time: while a fetch is out, later frames are
// skipped, so a slow page drops frames instead of queueing them.
// window.viewerState mirrors what is drawn, for tests and for the curious.
"use strict";

const COLORS = { particle: "#3a6fd8", estimate: "#d8412f", truth: "#1d9a3a", ray: "#e3a21a",
                 beacon: "#b03cc8", goal: "#d0b000", marker: "#d05020", carpet: "#dfeedd", line: "#9aa",
                 scan: "#555" };
const STALE_SECONDS = 2.0;  // a live robot whose last pose is older than this is marked stale
const state = { meta: null, series: null, frame: null, index: 0, playing: false, speed: 1,
                playT0: 0, wallT0: 0, inflight: false, liveSeq: -1, liveTrace: [], drawn: 0, dropped: 0 };
window.viewerState = { ready: false };

const $ = (id) => document.getElementById(id);
const world = $("world");
const ctx = world.getContext("2d");
let view = null;  // the world-to-pixel transform
let mapImage = null;  // an occupancy map, drawn once into an offscreen canvas

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`${url}: ${r.status}`);
  return r.json();
}

function setupView(w) {
  const b = w.kind === "field" ? w.carpet : w.bounds;  // xmin, xmax, ymin, ymax (m)
  const pad = 20;
  const s = Math.min((world.width - 2 * pad) / (b[1] - b[0]), (world.height - 2 * pad) / (b[3] - b[2]));
  const ox = (world.width - s * (b[1] - b[0])) / 2, oy = (world.height - s * (b[3] - b[2])) / 2;
  view = { b, s, px: (x) => ox + (x - b[0]) * s, py: (y) => world.height - oy - (y - b[2]) * s };
  if (w.kind === "map") mapImage = renderMap(w);
}

function renderMap(w) {
  const raw = atob(w.cells);
  const off = document.createElement("canvas");
  off.width = w.width; off.height = w.height;
  const c = off.getContext("2d");
  const img = c.createImageData(w.width, w.height);
  for (let r = 0; r < w.height; r++) {  // cells come row by row from the bottom
    for (let col = 0; col < w.width; col++) {
      const v = raw.charCodeAt(r * w.width + col);
      const k = 4 * ((w.height - 1 - r) * w.width + col);
      const g = v === 1 ? 40 : v === 2 ? 200 : 255;
      img.data[k] = img.data[k + 1] = img.data[k + 2] = g;
      img.data[k + 3] = 255;
    }
  }
  c.putImageData(img, 0, 0);
  return off;
}

function drawWorld(w) {
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, world.width, world.height);
  if (w.kind === "field") {
    const c = w.carpet;
    ctx.fillStyle = COLORS.carpet;
    ctx.fillRect(view.px(c[0]), view.py(c[3]), (c[1] - c[0]) * view.s, (c[3] - c[2]) * view.s);
    ctx.strokeStyle = COLORS.line;
    ctx.strokeRect(view.px(-w.length / 2), view.py(w.width / 2), w.length * view.s, w.width * view.s);
    for (const lm of w.landmarks) {  // a goal's colour from its id (goal-blue, goal-yellow) when it names one
      const named = lm.kind === "goal" && ["blue", "yellow"].find((c) => String(lm.id).includes(c));
      ctx.fillStyle = named ? { blue: "#2060d0", yellow: "#d0b000" }[named] : COLORS[lm.kind] || "#555";
      ctx.beginPath();
      ctx.arc(view.px(lm.x), view.py(lm.y), lm.kind === "goal" ? 7 : 5, 0, 2 * Math.PI);
      ctx.fill();
      label(String(lm.id), view.px(lm.x), view.py(lm.y));
    }
  } else {
    const b = w.bounds;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(mapImage, view.px(b[0]), view.py(b[3]), (b[1] - b[0]) * view.s, (b[3] - b[2]) * view.s);
    ctx.fillStyle = COLORS.marker;
    w.markers.forEach(([mx, my], i) => {
      ctx.fillStyle = COLORS.marker;
      ctx.beginPath();
      ctx.moveTo(view.px(mx), view.py(my) - 7);
      ctx.lineTo(view.px(mx) - 6, view.py(my) + 5);
      ctx.lineTo(view.px(mx) + 6, view.py(my) + 5);
      ctx.fill();
      label(`marker ${i}`, view.px(mx), view.py(my));
    });
  }
  window.viewerState.labels = labels.splice(0);
}

const labels = [];  // the labels drawWorld drew (for tests)
function label(text, u, v) {  // a landmark's name beside it, on a light halo so it reads on any background
  ctx.font = "11px system-ui, sans-serif";
  const w = ctx.measureText(text).width;
  const x = u + 8 + w > world.width - 2 ? u - 8 - w : u + 8, y = v - 8 < 12 ? v + 18 : v - 8;  // inside the canvas
  ctx.lineWidth = 3; ctx.strokeStyle = "rgba(255,255,255,0.85)"; ctx.strokeText(text, x, y);
  ctx.fillStyle = "#222"; ctx.fillText(text, x, y);
  ctx.lineWidth = 1;
  labels.push(text);
}

function clipToWorld() {  // rays and scans stop at the field's (or map's) edge
  const b = view.b;
  ctx.save();
  ctx.beginPath();
  ctx.rect(view.px(b[0]), view.py(b[3]), (b[1] - b[0]) * view.s, (b[3] - b[2]) * view.s);
  ctx.clip();
}

function drawPose(x, y, theta, color, filled) {
  const u = view.px(x), v = view.py(y), r = 9;
  ctx.beginPath();
  ctx.moveTo(u + r * Math.cos(theta), v - r * Math.sin(theta));
  ctx.lineTo(u + r * Math.cos(theta + 2.5), v - r * Math.sin(theta + 2.5));
  ctx.lineTo(u + r * Math.cos(theta - 2.5), v - r * Math.sin(theta - 2.5));
  ctx.closePath();
  if (filled) { ctx.fillStyle = color; ctx.fill(); } else { ctx.strokeStyle = color; ctx.lineWidth = 2; ctx.stroke(); ctx.lineWidth = 1; }
}

function landmarkXY(w, id) {
  if (w.kind !== "field") return null;
  const lm = w.landmarks.find((l) => l.id === id) || w.landmarks[id];
  return lm ? [lm.x, lm.y] : null;
}

// f: {x, y, theta, ellipse: [a, b, angle] | null, particles: {x, y, theta}, truth, observations}
function drawFrame(f) {
  const w = state.meta.world;
  drawWorld(w);
  const px = [];
  ctx.fillStyle = COLORS.particle;
  for (let i = 0; i < f.particles.x.length; i++) {
    const u = view.px(f.particles.x[i]), v = view.py(f.particles.y[i]);
    px.push([u, v]);
    ctx.fillRect(u - 1.5, v - 1.5, 3, 3);
  }
  clipToWorld();
  let scanPoints = 0;
  if (f.scan) {  // a laser scan's endpoints, from the estimate
    ctx.fillStyle = COLORS.scan;
    for (let i = 0; i < f.scan.range.length; i++) {
      const a = f.theta + f.scan.bearing[i], r = f.scan.range[i];
      ctx.fillRect(view.px(f.x + r * Math.cos(a)) - 1.5, view.py(f.y + r * Math.sin(a)) - 1.5, 3, 3);
      scanPoints += 1;
    }
  }
  ctx.strokeStyle = COLORS.ray;
  for (const o of f.observations || []) {
    if (o.bearing === null) continue;
    const a = f.theta + o.bearing, len = o.distance !== null ? o.distance : 1.0;
    ctx.setLineDash(o.distance !== null ? [] : [4, 4]);
    ctx.beginPath();
    ctx.moveTo(view.px(f.x), view.py(f.y));
    ctx.lineTo(view.px(f.x + len * Math.cos(a)), view.py(f.y + len * Math.sin(a)));
    ctx.stroke();
  }
  ctx.setLineDash([]);
  ctx.restore();
  if (f.ellipse) {
    const [a, b, ang] = f.ellipse;
    ctx.strokeStyle = COLORS.estimate;
    ctx.beginPath();
    ctx.ellipse(view.px(f.x), view.py(f.y), Math.max(a * view.s, 1), Math.max(b * view.s, 1), -ang, 0, 2 * Math.PI);
    ctx.stroke();
  }
  if (f.truth) drawPose(f.truth[0], f.truth[1], f.truth[2], COLORS.truth, false);
  drawPose(f.x, f.y, f.theta, COLORS.estimate, true);
  state.drawn += 1;
  Object.assign(window.viewerState, {
    ready: true, mode: state.meta.source, frame: state.index, t: f.t,
    estimate: { x: f.x, y: f.y, theta: f.theta, px: [view.px(f.x), view.py(f.y)] },
    particles: { x: f.particles.x, y: f.particles.y, px }, truth: f.truth,
    observations: (f.observations || []).length, drawn: state.drawn, dropped: state.dropped, scanPoints,
    playing: state.playing,
  });
}

// -- strip charts ------------------------------------------------------------------
function chart(id, title, series, cursorT) {
  const c = $(id), g = c.getContext("2d");
  g.fillStyle = "#fff"; g.fillRect(0, 0, c.width, c.height);
  g.fillStyle = "#333"; g.fillText(title, 6, 12);
  const all = series.flatMap((s) => s.t.map((t, i) => [t, s.v[i]])).filter((p) => p[1] !== null && p[1] !== undefined);
  if (!all.length) { g.fillStyle = "#999"; g.fillText("no data", 6, 44); drawKey(g, c, id, series); return; }
  const t0 = Math.min(...all.map((p) => p[0])), t1 = Math.max(...all.map((p) => p[0]), t0 + 1e-6);
  const v1 = Math.max(...all.map((p) => p[1])) || 1;
  const X = (t) => 30 + (t - t0) / (t1 - t0) * (c.width - 36), Y = (v) => c.height - 14 - v / v1 * (c.height - 46);
  g.fillStyle = "#666"; g.fillText(v1.toPrecision(3), 2, 40);
  for (const s of series) {
    g.strokeStyle = s.color; g.beginPath();
    let pen = false;
    s.t.forEach((t, i) => {
      const v = s.v[i];
      if (v === null || v === undefined) { pen = false; return; }
      if (pen) g.lineTo(X(t), Y(v)); else g.moveTo(X(t), Y(v));
      pen = true;
    });
    g.stroke();
  }
  drawKey(g, c, id, series);
  if (cursorT !== undefined) { g.strokeStyle = "#000"; g.beginPath(); g.moveTo(X(cursorT), 30); g.lineTo(X(cursorT), c.height - 12); g.stroke(); }
  g.fillStyle = "#666"; g.fillText(`${t0.toFixed(1)} s`, 30, c.height - 2); g.fillText(`${t1.toFixed(1)} s`, c.width - 50, c.height - 2);
}

function drawKey(g, c, id, series) {  // every series' colour and name, in a row under the title
  let x = 6;
  const keys = [];
  g.font = "10px system-ui, sans-serif";
  for (const s of series) {
    g.fillStyle = s.color; g.fillRect(x, 18, 9, 9);
    g.fillStyle = "#333"; g.fillText(s.label, x + 12, 26);
    x += 12 + g.measureText(s.label).width + 10;
    keys.push(s.label);
  }
  g.font = "10px sans-serif";
  (window.viewerState.keys = window.viewerState.keys || {})[id] = keys;
}

const STAGE_COLORS = ["#d8412f", "#3a6fd8", "#1d9a3a", "#e3a21a", "#8a3ab9", "#555", "#0aa", "#b5651d", "#e377c2"];

function drawCharts(s, cursorT) {
  chart("chart-error", "position error (m)", [{ t: s.t, v: s.error, color: COLORS.estimate, label: "estimate - truth" }], cursorT);
  chart("chart-confidence", "confidence", [{ t: s.t, v: s.confidence, color: COLORS.particle, label: "best cluster" }], cursorT);
  const stages = Object.keys(s.stats).filter((k) => k.endsWith("_ms_median"));
  const timing = stages.length
    ? stages.map((k, i) => ({ t: s.stats.t, v: s.stats[k], color: STAGE_COLORS[i % STAGE_COLORS.length],
                              label: k.replace("_ms_median", "") }))
    : [{ t: s.t, v: s.filter_ms, color: "#555", label: "filter (this replay)" }];
  chart("chart-timing", stages.length ? "cycle time, median ms" : "filter time per frame, ms", timing, cursorT);
  chart("chart-overruns", "overruns", [{ t: s.stats.t, v: s.stats.overruns || [], color: "#b00", label: "cumulative" }], cursorT);
}

// -- a log: play, pause, speed, seek ---------------------------------------------------
async function showFrame(i) {
  if (state.inflight) { state.dropped += 1; return; }
  state.inflight = true;
  try {
    const f = await getJSON(`api/frame?i=${i}`);
    state.index = i; state.frame = f;
    drawFrame(f);
    $("slider").value = i;
    $("clock").textContent = `${f.t.toFixed(2)} s`;
    if (state.series) drawCharts(state.series, f.t);
  } finally { state.inflight = false; }
}

function frameAt(t) {  // the last frame at or before time t
  const ts = state.series.t;
  let lo = 0, hi = ts.length - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (ts[mid] <= t) lo = mid; else hi = mid - 1; }
  return lo;
}

function tick(now) {
  if (state.playing) {
    const t = state.playT0 + (now - state.wallT0) / 1000 * state.speed;
    const i = frameAt(t);
    if (i !== state.index && !state.inflight) showFrame(i);
    if (i >= state.series.t.length - 1) pause();
  }
  requestAnimationFrame(tick);
}

function play() {
  if (state.index >= state.series.t.length - 1) state.index = 0;
  state.playing = true; state.playT0 = state.series.t[state.index]; state.wallT0 = performance.now();
  $("play").textContent = "Pause";
}
function pause() { state.playing = false; $("play").textContent = "Play"; }

async function startLog(meta, first) {
  $("controls").hidden = false;
  if (first) { state.index = 0; state.frame = first; drawFrame(first); }  // drawn before any fetch
  state.series = await getJSON("api/series");
  const slider = $("slider");
  slider.max = meta.frames - 1;
  slider.addEventListener("input", () => {  // seek
    const i = Number(slider.value);
    if (state.playing) { state.playT0 = state.series.t[i]; state.wallT0 = performance.now(); }
    showFrame(i);
  });
  $("play").addEventListener("click", () => (state.playing ? pause() : play()));
  $("speed").addEventListener("change", (e) => {
    if (state.playing) { state.playT0 = state.series.t[state.index]; state.wallT0 = performance.now(); }
    state.speed = Number(e.target.value);
  });
  if (!first) await showFrame(0);
  drawCharts(state.series, state.frame ? state.frame.t : undefined);
  if (!new URLSearchParams(location.search).has("paused")) play();  // plays on open (?paused: starts paused)
  requestAnimationFrame(tick);
}

// -- live: the latest state, as fast as the page draws (at most one request out) ------------
async function liveTick() {
  if (!state.inflight) {
    state.inflight = true;
    try {
      const live = await getJSON("api/live");
      if (!state.meta.world && live.world_known) { state.meta = await getJSON("api/meta"); setupView(state.meta.world); }
      if (state.meta.world && live.pose && live.seq !== state.liveSeq) {
        if (state.liveSeq >= 0 && live.seq > state.liveSeq + 1) state.dropped += live.seq - state.liveSeq - 1;
        state.liveSeq = live.seq;
        drawLive(live);
      }
      const age = live.age && live.age.pose !== undefined ? live.age.pose : null;
      const stale = age === null || age > STALE_SECONDS;
      const status = $("status");
      status.textContent = (stale ? (age === null ? "STALE: no pose received yet; " : `STALE: no pose for ${age.toFixed(1)} s; `) : "live; ")
        + `${live.seq} poses received; ${state.dropped} skipped by the page`;
      status.className = stale ? "stale" : "";
      window.viewerState.stale = stale;
      window.viewerState.poseAge = age;
    } catch (e) {
      $("status").textContent = String(e);
    } finally { state.inflight = false; }
  }
  requestAnimationFrame(liveTick);
}

function drawLive(live) {
  const p = live.pose, parts = live.particles || { x: [], y: [], theta: [] };
  const cov = [[p.sigma_x * p.sigma_x, p.cov_xy || 0], [p.cov_xy || 0, p.sigma_y * p.sigma_y]];
  const tr = live.truth ? [live.truth.x, live.truth.y, live.truth.theta] : null;
  const obs = [];
  if (live.observations) {
    const o = live.observations;
    for (let i = 0; i < (o.count || 0); i++) obs.push({ bearing: o.bearing[i], distance: Number.isFinite(o.distance[i]) ? o.distance[i] : null });
  }
  let scan = null;
  if (live.scan) {  // evenly strided beams; 0: no return
    const sc = live.scan;
    scan = { bearing: [], range: [] };
    sc.ranges.forEach((r, i) => { if (r > 0) { scan.bearing.push(sc.angle_min + i * sc.angle_increment); scan.range.push(r); } });
  }
  drawFrame({ t: p.t, x: p.x, y: p.y, theta: p.theta, ellipse: ellipseOf(cov), particles: parts, truth: tr, observations: obs, scan });
  const trace = state.liveTrace;
  trace.push({ t: p.t, error: tr ? Math.hypot(p.x - tr[0], p.y - tr[1]) : null, confidence: p.confidence, stats: live.stats });
  if (trace.length > 3000) trace.shift();
  const statTrace = [], seen = new Set();
  for (const r of trace) if (r.stats && !seen.has(r.stats.t)) { seen.add(r.stats.t); statTrace.push(r.stats); }
  const stats = { t: statTrace.map((s) => s.t) };
  for (const k of Object.keys(live.stats || {})) if (k.endsWith("_ms_median") || k === "overruns") stats[k] = statTrace.map((s) => s[k]);
  drawCharts({ t: trace.map((r) => r.t), error: trace.map((r) => r.error), confidence: trace.map((r) => r.confidence),
               filter_ms: [], stats }, undefined);
}

function ellipseOf(c) {  // 2-sigma ellipse of a 2x2 covariance: [a, b, angle]
  const tr = c[0][0] + c[1][1], det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
  const d = Math.sqrt(Math.max(tr * tr / 4 - det, 0));
  const l1 = tr / 2 + d, l2 = Math.max(tr / 2 - d, 0);
  const ang = Math.abs(c[0][1]) > 1e-12 ? Math.atan2(l1 - c[0][0], c[0][1]) : (c[0][0] >= c[1][1] ? 0 : Math.PI / 2);
  return [2 * Math.sqrt(l1), 2 * Math.sqrt(l2), ang];
}

async function main() {
  // the server puts the world and a log's first frame into the page itself (window.INITIAL), so
  // the page draws as it loads, before any fetch: a screenshot tool sees a drawn page
  const initial = window.INITIAL || {};
  const meta = initial.meta || await getJSON("api/meta");
  state.meta = meta;
  $("source").textContent = `${meta.source}: ${meta.name}` + (meta.warning ? ` (${meta.warning})` : "");
  if (meta.world) { setupView(meta.world); drawWorld(meta.world); }
  if (meta.source === "log") await startLog(meta, initial.frame);
  else requestAnimationFrame(liveTick);
}

main().catch((e) => { $("status").textContent = String(e); });
