// prs3 operator console: the page. Plain ES module, no build step; talks only to the console's
// REST API and its one WebSocket (/api/stream). Units on the wire are SI unless a key says
// otherwise (_deg, _dps, _hz, _s); the page shows mm and deg.

import uPlot from "./vendor/uplot/uPlot.esm.js";
import { initRuns } from "./runs.js";
import { initPatients } from "./patients.js";
import { initScripts } from "./scripts.js";
import { initTwin } from "./twin.js";

const $ = (id) => document.getElementById(id);
const DEG = 180 / Math.PI;
const JOG_REPEAT_MS = 100;       // the server's dead-man holds a jog for jog_hold (0.3 s) unless renewed
const STATUS_POLL_MS = 2000;     // who-am-I (token accepted, lease) is per client: asked over REST
const LEASE_RENEW_MS = 5000;     // the server frees a lease after lease_timeout (15 s) of silence
const WORKSPACE_REFETCH_M = 0.005;
const MAX_WINDOW_S = 60;
const SERIES_COLOURS = ["#4c9be8", "#e0a43a", "#3fb97a"];

// ---------------------------------------------------------------- identity and storage
function randomId() {
  const bytes = new Uint8Array(8);
  crypto.getRandomValues(bytes);
  return "page-" + Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

const clientId = sessionStorage.getItem("prs3.client") || randomId();
sessionStorage.setItem("prs3.client", clientId);   // one id per tab, kept across reloads of that tab

const S = {
  token: localStorage.getItem("prs3.token") || "",
  name: localStorage.getItem("prs3.name") || "",
  robot: null,          // GET /api/robot
  laws: [],             // GET /api/controllers .controllers
  status: null,         // newest ConsoleStatus (stream or REST)
  you: { operator: false, holds_lease: false },
  tokenRejected: false,
  sample: null,         // newest sample frame
  hello: null,
  workspace: null,      // GET /api/workspace answer
  workspaceHeave: null,
  workspaceBusy: false,
  preview: null,        // TrajectoryPreview on the workspace view
  paused: false,
  windowS: 10,
  plotsDirty: false,
  wsDirty: true,
  frames: 0,
};

// ---------------------------------------------------------------- REST
function headers(json) {
  const h = { "X-Prs3-Client": clientId };
  if (S.name) h["X-Prs3-Name"] = S.name;
  if (S.token) h["Authorization"] = "Bearer " + S.token;
  if (json) h["Content-Type"] = "application/json";
  return h;
}

/** Words for a FastAPI error body: a string detail, or a list of {loc, msg} (422). */
function detailText(data, status) {
  const d = data && data.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) {
    return d.map((e) => {
      const loc = Array.isArray(e.loc) ? e.loc.filter((x) => x !== "body").join(".") : "";
      return loc ? `${loc}: ${e.msg}` : e.msg;
    }).join("; ");
  }
  if (d && typeof d === "object") return JSON.stringify(d);
  return `HTTP ${status}`;
}

async function api(method, path, body) {
  const init = { method, headers: headers(body !== undefined), cache: "no-store" };
  if (body !== undefined) init.body = JSON.stringify(body);
  let resp;
  try {
    resp = await fetch(path, init);
  } catch (err) {
    return { ok: false, status: 0, data: null, error: "console unreachable (" + err.message + ")" };
  }
  let data = null;
  try { data = await resp.json(); } catch { data = null; }
  return { ok: resp.ok, status: resp.status, data, error: resp.ok ? "" : detailText(data, resp.status) };
}

const REASONS = { 401: "needs the operator token", 403: "token refused", 409: "refused", 422: "invalid",
                  503: "not ready" };

function feedback(el, ok, text) {
  el.className = el.className.replace(/\b(ok|err)\b/g, "").trim() + (ok ? " ok" : " err");
  el.textContent = text;
  clearTimeout(el._timer);
  if (ok) el._timer = setTimeout(() => { el.textContent = ""; }, 4000);
}

/** Send one command; the answer (or the reason it was refused) is shown at `fb`. */
async function command(fb, path, body = {}, label = path.replace("/api/", "")) {
  const r = await api("POST", path, body);
  if (r.ok) {
    const msg = r.data && r.data.message ? r.data.message : "accepted";
    feedback(fb, true, `${label}: ${msg}`);
  } else {
    const why = REASONS[r.status] ? `${REASONS[r.status]} (${r.status})` : r.status ? `HTTP ${r.status}` : "";
    feedback(fb, false, `${label} ${why}: ${r.error}`);
    if (r.status === 403) { S.tokenRejected = true; renderAccess(); }
  }
  return r;
}

// ---------------------------------------------------------------- theme
function setTheme(theme) {
  document.documentElement.dataset.theme = theme;
  localStorage.setItem("prs3.theme", theme);
  buildPlots();
  S.wsDirty = true;
  setViserSrc(theme);
}

/** True when WebGL is rendered in software (no GPU: SwiftShader, llvmpipe); asked once. */
let softwareGlSeen = null;
function softwareGl() {
  if (softwareGlSeen !== null) return softwareGlSeen;
  softwareGlSeen = false;
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    if (gl) {
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      softwareGlSeen = /swiftshader|llvmpipe|softpipe|software/i.test(name);
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    }
  } catch { /* no WebGL at all: viser says so itself */ }
  return softwareGlSeen;
}
/** Device-pixel ratio of the 3D view without a GPU: a software rasteriser's cost grows with the
 * pixels drawn (`prs3 bench console`), so it draws fewer and the browser scales them up. */
const SOFTWARE_GL_DPR = 0.6;

/** The 3D view's address: viser's client through the console's relay, in the page's theme
 * (the scene is light on the server; `darkMode` asks viser's client for its dark theme);
 * without a GPU, at a fixed lower pixel ratio (viser's `fixedDpr`) and without multisampling
 * (`noAntialias`, read by the relay's script in viser's page). */
function setViserSrc(theme) {
  const frame = document.getElementById("viser-frame");
  const ws = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/viser/ws`;
  const src = `/viser/?websocket=${encodeURIComponent(ws)}${theme === "dark" ? "&darkMode" : ""}` +
    (softwareGl() ? `&fixedDpr=${SOFTWARE_GL_DPR}&noAntialias` : "");
  if (frame && frame.getAttribute("src") !== src) frame.setAttribute("src", src);
}
$("theme-toggle").addEventListener("click", () => {
  setTheme(document.documentElement.dataset.theme === "dark" ? "light" : "dark");
});
const css = (name) => getComputedStyle(document.documentElement).getPropertyValue(name).trim();

// ---------------------------------------------------------------- sample buffers and plots
const COLS = ["t", "z", "zr", "r", "rr", "p", "pr", "e1", "e2", "e3", "v1", "v2", "v3"];
let buf = Object.fromEntries(COLS.map((k) => [k, []]));
let plots = {};
const GROUPS = { pose: ["z", "zr", "r", "rr", "p", "pr"], errors: ["e1", "e2", "e3"], volts: ["v1", "v2", "v3"] };
const plotData = (cols) => [buf.t, ...cols.map((c) => buf[c])];

const mm = (v) => (v == null ? null : v * 1e3);
const deg = (v) => (v == null ? null : v * DEG);
const known = (...vs) => vs.every((v) => v != null && Number.isFinite(v));

function pushSample(s) {
  const t = buf.t;
  if (t.length && s.t < t[t.length - 1]) buf = Object.fromEntries(COLS.map((k) => [k, []]));  // loop restarted
  const row = [s.t, mm(s.pose[0]), mm(s.pose_ref[0]), deg(s.pose[1]), deg(s.pose_ref[1]),
               deg(s.pose[2]), deg(s.pose_ref[2]), mm(s.errors[0]), mm(s.errors[1]), mm(s.errors[2]),
               s.volts[0], s.volts[1], s.volts[2]];
  COLS.forEach((k, i) => buf[k].push(row[i]));
  // Trim the oldest beyond the longest window (new arrays: uPlot keeps its own references).
  const t0 = buf.t[buf.t.length - 1] - MAX_WINDOW_S - 1;
  if (buf.t[0] < t0 && buf.t.length % 64 === 0) {
    const i = buf.t.findIndex((x) => x >= t0);
    for (const k of COLS) buf[k] = buf[k].slice(i);
  }
  S.plotsDirty = true;
}

function axis(stroke, grid, label, scale, side) {
  const a = { scale, stroke, size: 48, space: 22, font: "11px system-ui", labelFont: "11px system-ui",
              grid: { stroke: grid, width: 1 }, ticks: { stroke: grid, width: 1 } };
  if (side != null) a.side = side;
  if (label) { a.label = label; a.labelSize = 16; }
  return a;
}

const fmt = (digits) => (u, v) => (v == null ? "—" : v.toFixed(digits));

function series(label, colour, scale, dash, digits = 2) {
  return { label, stroke: colour, scale, width: dash ? 1 : 1.6, dash: dash ? [5, 4] : undefined,
           value: fmt(digits), points: { show: false } };
}

function plotOptions(el, title, seriesList, axes, scales, hooks, height) {
  return {
    title, width: Math.max(200, el.clientWidth), height, series: [{ label: "t [s]", value: fmt(2) }, ...seriesList],
    axes: [{ ...axis(css("--muted"), css("--line"), "", "x"), size: 26, space: 60 }, ...axes],
    scales: { x: { time: false }, ...scales },
    legend: { live: true }, cursor: { drag: { x: false, y: false } }, hooks,
  };
}

/** The DAC output range [V, V] (the robot answer gives ±V or [low, high]). */
function dacRange() {
  const r = S.robot ? S.robot.dac_range : 10;
  return Array.isArray(r) ? r : [-r, r];
}

function dacRangeHook() {
  return {
    draw: [(u) => {
      const { ctx } = u;
      ctx.save();
      ctx.strokeStyle = css("--bad");
      ctx.setLineDash([6, 4]);
      ctx.lineWidth = 1;
      for (const v of dacRange()) {
        const y = u.valToPos(v, "V", true);
        ctx.beginPath();
        ctx.moveTo(u.bbox.left, y);
        ctx.lineTo(u.bbox.left + u.bbox.width, y);
        ctx.stroke();
      }
      ctx.restore();
    }],
  };
}

/** A y range of the data padded by 8 %, at least `span` wide (a still signal is not blown up to noise). */
function spanAtLeast(span) {
  return (u, min, max) => {
    if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-span / 2, span / 2];
    const mid = (min + max) / 2, half = Math.max(span / 2, ((max - min) / 2) * 1.08);
    return [mid - half, mid + half];
  };
}

function buildPlots() {
  for (const p of Object.values(plots)) p.destroy();
  const muted = css("--muted"), grid = css("--line");
  const [c1, c2, c3] = SERIES_COLOURS;
  const poseEl = $("plot-pose"), errEl = $("plot-errors"), voltEl = $("plot-volts");
  poseEl.textContent = ""; errEl.textContent = ""; voltEl.textContent = "";
  plots.pose = new uPlot(plotOptions(poseEl, "Pose against reference", [
    series("heave [mm]", c1, "mm"), series("heave ref", c1, "mm", true),
    series("roll [deg]", c2, "deg"), series("roll ref", c2, "deg", true),
    series("pitch [deg]", c3, "deg"), series("pitch ref", c3, "deg", true),
  ], [axis(muted, grid, "heave [mm]", "mm", 3), { ...axis(muted, grid, "angle [deg]", "deg", 1), grid: { show: false } }],
  { mm: { range: spanAtLeast(2) }, deg: { range: spanAtLeast(1) } }, {}, 150), plotData(GROUPS.pose), poseEl);
  plots.errors = new uPlot(plotOptions(errEl, "Joint errors", [
    series("e1 [mm]", c1, "mm", false, 3), series("e2 [mm]", c2, "mm", false, 3), series("e3 [mm]", c3, "mm", false, 3),
  ], [axis(muted, grid, "error [mm]", "mm", 3)], { mm: { range: spanAtLeast(0.2) } }, {}, 120), plotData(GROUPS.errors), errEl);
  plots.volts = new uPlot(plotOptions(voltEl, "Drive voltages (DAC range dashed)", [
    series("u1 [V]", c1, "V"), series("u2 [V]", c2, "V"), series("u3 [V]", c3, "V"),
  ], [axis(muted, grid, "volts [V]", "V", 3)], { V: { range: () => { const [lo, hi] = dacRange(); const m = 0.06 * (hi - lo); return [lo - m, hi + m]; } } },
  dacRangeHook(), 120), plotData(GROUPS.volts), voltEl);
  S.plotsDirty = true;
  drawPlots(true);
}

function drawPlots(force = false) {
  if ((!S.plotsDirty || S.paused) && !force) return;
  S.plotsDirty = false;
  const n = buf.t.length;
  if (!n) return;
  const tMax = buf.t[n - 1];
  const xs = { min: tMax - S.windowS, max: tMax };
  for (const [name, cols] of Object.entries(GROUPS)) {
    const p = plots[name];
    p.batch(() => {
      p.setData(plotData(cols), false);
      p.setScale("x", xs);
    });
    // Off the plot the legend shows the newest values; under the cursor, the values there.
    if (p.cursor.left == null || p.cursor.left < 0) p.setLegend({ idx: n - 1 }, false);
  }
}

function resizePlots() {
  for (const [name, el] of [["pose", "plot-pose"], ["errors", "plot-errors"], ["volts", "plot-volts"]]) {
    const p = plots[name];
    if (p) p.setSize({ width: Math.max(200, $(el).clientWidth), height: p.height });
  }
}
new ResizeObserver(() => resizePlots()).observe(document.querySelector(".plots"));

$("plot-window").addEventListener("change", (e) => { S.windowS = Number(e.target.value); drawPlots(true); });
$("plot-pause").addEventListener("click", (e) => {
  S.paused = !S.paused;
  e.target.textContent = S.paused ? "Resume" : "Pause";
  e.target.classList.toggle("held", S.paused);
  if (!S.paused) drawPlots(true);
});

// ---------------------------------------------------------------- workspace view
const wsCanvas = $("ws-canvas");

function wsGeometry() {
  const ws = S.workspace;
  const span = ws ? [ws.roll_deg[0], ws.roll_deg[ws.roll_deg.length - 1], ws.pitch_deg[0],
                     ws.pitch_deg[ws.pitch_deg.length - 1]] : [-25, 25, -25, 25];
  const rect = wsCanvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const size = Math.max(50, Math.round(rect.width));
  if (wsCanvas.width !== size * dpr) { wsCanvas.width = size * dpr; wsCanvas.height = size * dpr; }
  const pad = 34;
  const x = (roll) => pad + ((roll - span[0]) / (span[1] - span[0])) * (size - pad - 6);
  const y = (pitch) => 6 + (1 - (pitch - span[2]) / (span[3] - span[2])) * (size - pad - 6);
  return { span, size, dpr, pad, x, y };
}

function drawWorkspace() {
  const g = wsGeometry();
  const ctx = wsCanvas.getContext("2d");
  ctx.setTransform(g.dpr, 0, 0, g.dpr, 0, 0);
  ctx.clearRect(0, 0, g.size, g.size);
  const ws = S.workspace;
  ctx.fillStyle = css("--unreach");
  ctx.fillRect(g.x(g.span[0]), g.y(g.span[3]), g.x(g.span[1]) - g.x(g.span[0]), g.y(g.span[2]) - g.y(g.span[3]));
  if (ws) {
    const nr = ws.roll_deg.length, np = ws.pitch_deg.length;
    const dr = (g.span[1] - g.span[0]) / Math.max(1, nr - 1), dp = (g.span[3] - g.span[2]) / Math.max(1, np - 1);
    ctx.fillStyle = css("--reach");
    for (let i = 0; i < nr; i++) {
      for (let j = 0; j < np; j++) {
        if (!ws.reachable[i][j]) continue;
        const x0 = g.x(ws.roll_deg[i] - dr / 2), x1 = g.x(ws.roll_deg[i] + dr / 2);
        const y0 = g.y(ws.pitch_deg[j] + dp / 2), y1 = g.y(ws.pitch_deg[j] - dp / 2);
        ctx.fillRect(x0, y0, x1 - x0 + 0.5, y1 - y0 + 0.5);
      }
    }
  }
  // axes through zero, ticks every 10 deg
  ctx.strokeStyle = css("--line");
  ctx.fillStyle = css("--muted");
  ctx.font = "10px system-ui";
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(g.x(g.span[0]), g.y(0)); ctx.lineTo(g.x(g.span[1]), g.y(0));
  ctx.moveTo(g.x(0), g.y(g.span[2])); ctx.lineTo(g.x(0), g.y(g.span[3]));
  ctx.stroke();
  ctx.textAlign = "center";
  for (let v = Math.ceil(g.span[0] / 10) * 10; v <= g.span[1]; v += 10) ctx.fillText(String(v), g.x(v), g.size - 13);
  ctx.textAlign = "right";
  for (let v = Math.ceil(g.span[2] / 10) * 10; v <= g.span[3]; v += 10) ctx.fillText(String(v), g.pad - 4, g.y(v) + 3);
  ctx.textAlign = "left";
  ctx.fillText("roll [deg] →", g.pad + 2, g.size - 1);
  ctx.save();
  ctx.translate(9, g.size / 2 + 20); ctx.rotate(-Math.PI / 2); ctx.fillText("pitch [deg] →", 0, 0);
  ctx.restore();
  // preview path
  const pv = S.preview;
  if (pv && pv.roll_deg.length) {
    ctx.strokeStyle = pv.ok ? css("--ok") : css("--bad");
    ctx.setLineDash([5, 3]);
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    pv.roll_deg.forEach((r, i) => (i ? ctx.lineTo(g.x(r), g.y(pv.pitch_deg[i])) : ctx.moveTo(g.x(r), g.y(pv.pitch_deg[i]))));
    ctx.stroke();
    ctx.setLineDash([]);
  }
  const s = S.sample;
  if (s && known(s.pose_ref[1], s.pose_ref[2])) {
    ctx.strokeStyle = css("--warn");
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(g.x(s.pose_ref[1] * DEG), g.y(s.pose_ref[2] * DEG), 6, 0, 2 * Math.PI);
    ctx.stroke();
  }
  if (s && known(s.pose[1], s.pose[2])) {
    ctx.fillStyle = css("--accent");
    ctx.beginPath();
    ctx.arc(g.x(s.pose[1] * DEG), g.y(s.pose[2] * DEG), 4, 0, 2 * Math.PI);
    ctx.fill();
  } else if (s) {
    ctx.fillStyle = css("--muted");
    ctx.textAlign = "center";
    ctx.fillText("pose unknown (not homed)", g.x((g.span[0] + g.span[1]) / 2), g.y(g.span[3]) + 14);
  }
}

wsCanvas.addEventListener("mousemove", (e) => {
  const g = wsGeometry();
  const r = wsCanvas.getBoundingClientRect();
  const px = e.clientX - r.left, py = e.clientY - r.top;
  const roll = g.span[0] + ((px - g.pad) / (g.size - g.pad - 6)) * (g.span[1] - g.span[0]);
  const pitch = g.span[2] + (1 - (py - 6) / (g.size - g.pad - 6)) * (g.span[3] - g.span[2]);
  let why = "";
  const ws = S.workspace;
  if (ws) {
    const i = nearest(ws.roll_deg, roll), j = nearest(ws.pitch_deg, pitch);
    why = ws.limit[i] ? ws.limit[i][j] : "";
  }
  $("ws-hover").textContent = `roll ${roll.toFixed(1)}°, pitch ${pitch.toFixed(1)}°${why ? " · " + why : ""}`;
});
wsCanvas.addEventListener("mouseleave", () => { $("ws-hover").textContent = ""; });

function nearest(arr, v) {
  let best = 0;
  for (let i = 1; i < arr.length; i++) if (Math.abs(arr[i] - v) < Math.abs(arr[best] - v)) best = i;
  return best;
}

async function fetchWorkspace(heave) {
  if (S.workspaceBusy) return;
  S.workspaceBusy = true;
  const range = S.robot ? S.robot.params.workspace.roll_range : [-0.35, 0.35];
  const span = Math.ceil(Math.max(Math.abs(range[0]), Math.abs(range[1])) * DEG * 1.25);
  const r = await api("GET", `/api/workspace?heave=${heave.toFixed(4)}&steps=41&span_deg=${span}`);
  S.workspaceBusy = false;
  if (r.ok) {
    S.workspace = r.data;
    S.workspaceHeave = heave;
    $("ws-heave").textContent = `at heave ${(r.data.heave * 1e3).toFixed(0)} mm`;
    S.wsDirty = true;
  }
}

// ---------------------------------------------------------------- slider gauges
function buildGauges() {
  const root = $("gauges");
  root.textContent = "";
  for (let i = 0; i < 3; i++) {
    const row = document.createElement("div");
    row.className = "gauge";
    row.innerHTML = `<span class="name">S${i + 1}</span>
      <div class="track" title="slider ${i + 1}: position on its stroke (marker: reference) and speed against the limit">
        <div class="stroke"><div class="pos"></div><div class="refm"></div></div>
        <div class="speed"><div class="fill"></div></div></div>
      <span class="val"><span class="mm">—</span><span class="sp">—</span></span>`;
    root.appendChild(row);
  }
}

function drawGauges() {
  const s = S.sample, rb = S.robot;
  if (!s || !rb) return;
  const [lo, hi] = rb.stroke;
  const rows = $("gauges").children;
  for (let i = 0; i < 3; i++) {
    const row = rows[i];
    const frac = (v) => `${Math.min(100, Math.max(0, ((v - lo) / (hi - lo)) * 100))}%`;
    row.querySelector(".pos").style.left = frac(s.sliders[i]);
    const refm = row.querySelector(".refm");
    refm.hidden = !known(s.slider_ref[i]);
    if (!refm.hidden) refm.style.left = frac(s.slider_ref[i]);
    const speed = Math.abs(s.velocity[i]);
    const r = speed / rb.max_slider_speed;
    const fill = row.querySelector(".fill");
    fill.style.width = `${Math.min(100, r * 100)}%`;
    fill.className = "fill" + (r > 1 ? " over" : r > 0.8 ? " hot" : "");
    row.querySelector(".mm").textContent = `${(s.sliders[i] * 1e3).toFixed(1)} mm`;
    row.querySelector(".sp").textContent = `${(speed * 1e3).toFixed(0)} / ${(rb.max_slider_speed * 1e3).toFixed(0)} mm/s`;
  }
}

// ---------------------------------------------------------------- status
function fmtNum(v, digits, unit) { return v == null || Number.isNaN(v) ? "—" : `${v.toFixed(digits)} ${unit}`; }

function leaseWords(lease) {
  if (!lease) return "free";
  if (lease.holder === clientId) return "you";
  return lease.name || lease.holder;
}

/** The active limit or fault in words: the loop's cause, and the backend's error when there is one. */
function causeWords(loop) {
  const cause = loop.cause || "";
  if (!loop.hardware_error) return cause;
  return cause && cause !== "hardware" ? `${cause} · hardware: ${loop.hardware_error}` : `hardware: ${loop.hardware_error}`;
}

function renderStatus() {
  const st = S.status;
  if (!st) return;
  const loop = st.loop;
  const phase = st.phase;
  const state = phase === "ready" && loop ? loop.state : phase;
  const pill = $("st-state");
  pill.dataset.state = state;
  pill.textContent = state;
  $("st-controller").textContent = loop ? loop.controller : "—";
  $("st-source").textContent = loop ? loop.source : "—";
  $("st-period").textContent = loop ? `${(loop.period * 1e3).toFixed(2)} ms` : "—";
  const jit = loop && loop.timing ? loop.timing.jitter.p99_us : null;
  $("st-jitter").textContent = fmtNum(jit, 0, "µs");
  const ov = loop && loop.timing ? loop.timing.overruns : null;
  $("st-overruns").textContent = ov == null ? "—" : String(ov);
  $("st-overruns").classList.toggle("warn", ov > 0);
  $("st-lease").textContent = leaseWords(st.lease);

  const cause = $("st-cause");
  let words = "";
  if (phase === "failed") words = (loop ? "loop lost: " : "start failed: ") + st.error;
  else if (st.stalled) words = "loop stalled: " + st.stalled;
  else if (phase === "starting") words = st.progress ? st.progress.message || st.progress.stage : "starting";
  else if (phase === "stopping") words = "console is stopping";
  else if (loop) {
    words = causeWords(loop);
    if (!loop.homed && !words) words = "not homed";
  }
  cause.textContent = words;
  cause.title = words;
  cause.className = "cause" + (state === "estop" ? " is-estop"
    : state === "fault" || phase === "failed" || st.stalled ? " is-fault" : "");

  const banner = $("estop-banner");
  if (state === "estop" || state === "fault") {
    banner.hidden = false;
    banner.className = "banner" + (state === "fault" ? " fault" : "");
    const last = st.estops && st.estops.length ? st.estops[st.estops.length - 1] : null;
    const who = last && state === "estop" ? ` — pressed by ${last.who.name || last.who.client || "?"}` : "";
    banner.textContent = `${state === "estop" ? "E-STOP LATCHED" : "FAULT"}: ${causeWords(loop) || "no cause given"}${who}. ` +
      (S.token ? "Press Reset once it is safe." : "Reset needs the operator token.");
  } else {
    banner.hidden = true;
  }
  $("estop-btn").classList.toggle("latched", state === "estop");

  const ov2 = $("startup");
  const box = ov2.querySelector(".overlay-box");
  if (phase === "starting" || phase === "failed" || phase === "stopping") {
    ov2.hidden = false;
    const p = st.progress || { stage: "", done: 0, total: 0, message: "", elapsed_s: 0 };
    box.classList.toggle("failed", phase === "failed");
    $("startup-title").textContent = phase === "failed" ? "The control loop failed to start"
      : phase === "stopping" ? "The console is stopping" : "Starting the control loop";
    const starting = phase === "starting";
    $("startup-stage").textContent = phase === "failed" ? st.error
      : starting ? [p.stage, p.message].filter(Boolean).join(": ")
      : "parking the platform, then 0 V and amplifiers off; the page reconnects when the console is back";
    box.querySelector(".progress").hidden = !starting;
    $("startup-bar").style.width = p.total > 0 ? `${(100 * p.done) / p.total}%` : "0%";
    $("startup-count").textContent = starting && p.total > 0 ? `${p.done} / ${p.total}` : "";
    $("startup-elapsed").textContent = starting && p.elapsed_s != null ? `· ${p.elapsed_s.toFixed(0)} s elapsed` : "";
  } else {
    ov2.hidden = true;
  }

  if (loop) {
    $("ctl-running").textContent = `running: ${loop.controller}`;
    syncGainFields();
  }
  renderAccess();
}

/** Controls are enabled only for an operator who may command now; otherwise the reason is shown. */
function renderAccess() {
  const st = S.status;
  let reason = "";
  if (!S.token) {
    reason = "No operator token: this page is a viewer. To command the robot, paste the operator token " +
      "(prs3 serve names the file that holds it).";
  }
  else if (S.tokenRejected || (S.you && S.you.checked && !S.you.operator)) reason = "The token was refused (403): check it against the token file.";
  else if (st && st.phase !== "ready") reason = `The loop is ${st.phase}: commands wait until it is ready.`;
  else if (st && st.lease && st.lease.holder !== clientId && !S.you.holds_lease)
    reason = `Control is held by ${st.lease.name || st.lease.holder}; press Take control to command.`;
  $("viewer-reason").textContent = reason;
  const operator = !!S.token && !S.tokenRejected;
  const role = $("role");
  role.textContent = operator ? (S.you.holds_lease ? "operator · in control" : "operator") : "viewer";
  role.classList.toggle("operator", operator);
  for (const fs of document.querySelectorAll("fieldset.cmd")) {
    fs.disabled = !!reason;
    fs.title = reason;
  }
  $("lease-take").disabled = !operator;
  $("lease-release").disabled = !operator || !S.you.holds_lease;
  $("reset-btn").title = S.token ? "reset the latched e-stop or fault" : "Reset needs the operator token";
  const lease = st && st.lease;
  $("lease-text").textContent = lease
    ? `lease: ${lease.holder === clientId ? "you" : lease.name || lease.holder}, ${Math.max(0, lease.expires_in_s).toFixed(0)} s left`
    : "lease: free";
  if (reason) jogRelease();
}

async function pollStatus() {
  const r = await api("GET", "/api/status");
  if (r.ok) {
    S.you = { ...r.data.you, checked: !!S.token };
    if (S.token && r.data.you.operator) S.tokenRejected = false;
    applyStatus(r.data);
  }
}

function applyStatus(st) {
  const prevController = S.status && S.status.loop ? S.status.loop.controller : null;
  S.status = st;
  if (st.lease) S.you.holds_lease = st.lease.holder === clientId;
  else S.you.holds_lease = false;
  renderStatus();
  if (st.loop && st.loop.controller !== prevController && !S.userPickedLaw) selectLaw(st.loop.controller);
}

// ---------------------------------------------------------------- stream
let ws = null;
let backoff = 250;

function setConn(state, words) {
  const el = $("st-conn");
  el.dataset.conn = state;
  el.querySelector("span").textContent = words;
}

function connect() {
  const url = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/stream`;
  setConn(backoff > 250 ? "reconnecting" : "connecting", backoff > 250 ? "reconnecting" : "connecting");
  ws = new WebSocket(url);
  ws.onopen = () => { backoff = 250; setConn("live", "live"); };
  ws.onmessage = (ev) => {
    let m;
    try { m = JSON.parse(ev.data); } catch { return; }
    if (m.type === "sample") onSample(m);
    else if (m.type === "status") applyStatus(m);
    else if (m.type === "hello") S.hello = m;
    else if (m.type === "replay" && runsPanel) runsPanel.onReplay(m);
  };
  ws.onclose = () => {
    setConn("offline", `offline · retry in ${(backoff / 1000).toFixed(1)} s`);
    setTimeout(connect, backoff);
    backoff = Math.min(5000, backoff * 2);
  };
  ws.onerror = () => ws.close();
}

function onSample(s) {
  S.sample = s;
  S.frames++;
  pushSample(s);
  S.wsDirty = true;
  // The region at the measured heave (the home heave while the pose is unknown).
  const heave = known(s.pose[0]) ? s.pose[0] : S.robot ? S.robot.home[0] : null;
  if (heave != null && (S.workspaceHeave == null || Math.abs(heave - S.workspaceHeave) > WORKSPACE_REFETCH_M)) {
    fetchWorkspace(heave);
  }
  const p2p = $("p2p-heave");
  if (p2p.value === "" && document.activeElement !== p2p && known(s.pose[0])) p2p.value = (s.pose[0] * 1e3).toFixed(0);
}

function frame() {
  drawPlots();
  if (S.wsDirty) { S.wsDirty = false; drawWorkspace(); drawGauges(); }
  requestAnimationFrame(frame);
}

// Samples per second of loop time over the last 2 s (arrival times are bursty on a busy page).
setInterval(() => {
  const t = buf.t, n = t.length;
  let k = 0;
  while (k < n && t[n - 1 - k] > t[n - 1] - 2) k++;
  $("plot-rate").textContent = n ? `${(k / 2).toFixed(0)} samples/s` : "no samples";
}, 1000);

// ---------------------------------------------------------------- operator, lease
$("token").value = S.token;
$("opname").value = S.name;
$("token").addEventListener("input", (e) => {
  S.token = e.target.value.trim();
  if (S.token) localStorage.setItem("prs3.token", S.token); else localStorage.removeItem("prs3.token");
  S.tokenRejected = false;
  S.you = { operator: false, holds_lease: false };
  renderAccess();
  pollStatus();
});
$("token-clear").addEventListener("click", () => {
  S.token = "";
  $("token").value = "";
  localStorage.removeItem("prs3.token");
  renderAccess();
});
$("opname").addEventListener("change", (e) => {
  S.name = e.target.value.trim().slice(0, 64);
  localStorage.setItem("prs3.name", S.name);
});
$("lease-take").addEventListener("click", async () => {
  const r = await api("POST", "/api/lease", { name: S.name, take_over: true });
  if (r.ok) feedback($("fb-lease"), true, "you have control");
  else feedback($("fb-lease"), false, `take control refused (${r.status}): ${r.error}`);
  pollStatus();
});
$("lease-release").addEventListener("click", async () => {
  const r = await api("DELETE", "/api/lease");
  feedback($("fb-lease"), r.ok, r.ok ? "lease released" : `release refused (${r.status}): ${r.error}`);
  pollStatus();
});

// ---------------------------------------------------------------- machine buttons, e-stop, reset
for (const b of document.querySelectorAll("#machine [data-cmd]")) {
  b.addEventListener("click", () => {
    const cmd = b.dataset.cmd;
    const body = cmd === "home" ? { method: $("home-method").value } : {};
    command($("fb-machine"), `/api/${cmd}`, body, cmd.replace("_", " "));
  });
}

async function estop(cause) {
  jogRelease();
  // keepalive: the request is sent even if the page is being closed
  const init = { method: "POST", headers: headers(true), body: JSON.stringify({ cause }), keepalive: true };
  try {
    const resp = await fetch("/api/estop", init);
    let data = null;
    try { data = await resp.json(); } catch { data = null; }
    feedback($("fb-stop"), resp.ok, resp.ok ? `E-STOP sent (${cause})` : `E-STOP answer ${resp.status}: ${detailText(data, resp.status)}`);
  } catch (err) {
    feedback($("fb-stop"), false, "E-STOP could not reach the console: " + err.message);
  }
  pollStatus();
}
$("estop-btn").addEventListener("click", () => estop("e-stop button (console page)"));
$("reset-btn").addEventListener("click", () => {
  if (!S.token) { feedback($("fb-stop"), false, "Reset needs the operator token (Operator panel)."); return; }
  command($("fb-stop"), "/api/reset", {}, "reset").then(pollStatus);
});

// ---------------------------------------------------------------- controller and gains
const gainsRoot = $("gains");
let shownLaw = null;

function lawByName(name) { return S.laws.find((l) => l.name === name); }

function selectLaw(name) {
  const sel = $("ctl-select");
  if (!lawByName(name)) return;
  sel.value = name;
  buildGainFields(name);
}

function upperOf(g) { return g.stable_upper != null ? Math.min(g.upper, g.stable_upper) : g.upper; }

function fmtGain(v) {
  if (v == null) return "";
  const a = Math.abs(v);
  return a !== 0 && (a >= 1e6 || a < 1e-3) ? v.toExponential(3) : String(Number(v.toPrecision(6)));
}

function buildGainFields(name) {
  const law = lawByName(name);
  shownLaw = name;
  gainsRoot.textContent = "";
  $("ctl-summary").textContent = law ? `${law.summary || ""}` : "";
  if (!law) return;
  for (const g of law.gains) {
    const label = document.createElement("label");
    label.className = "gname";
    label.htmlFor = `gain-${g.name}`;
    label.innerHTML = `${g.symbol || g.name}<small>${g.name}</small>`;
    const cell = document.createElement("div");
    cell.className = "gfield";
    const input = document.createElement("input");
    input.type = "number";
    input.id = `gain-${g.name}`;
    input.dataset.gain = g.name;
    input.step = "any";
    input.title = g.description || g.name;
    const bounds = document.createElement("span");
    bounds.className = "gbounds";
    const stable = g.stable_upper != null && g.stable_upper < g.upper ? " (stable)" : "";
    bounds.textContent = `${g.positive ? ">" : "≥"} ${fmtGain(g.lower)} … ≤ ${fmtGain(upperOf(g))}${stable}  ${g.unit}`;
    input.addEventListener("input", () => { input.dataset.dirty = "1"; validateGain(input, g, bounds); });
    cell.append(input, bounds);
    gainsRoot.append(label, cell);
  }
  syncGainFields(true);
}

/** Fill the gain fields from the running law's gains (or the defaults); never over a field being edited. */
function syncGainFields(force = false) {
  const law = lawByName(shownLaw);
  if (!law) return;
  const loop = S.status && S.status.loop;
  const running = loop && loop.controller === shownLaw ? loop.gains : null;
  for (const g of law.gains) {
    const input = $(`gain-${g.name}`);
    if (!input || (!force && (input.dataset.dirty || document.activeElement === input))) continue;
    const v = running && running[g.name] ? running[g.name] : null;
    const same = v && v.every((x) => x === v[0]);
    input.value = fmtGain(v ? v[0] : g.default);
    if (v && !same) input.title = `per slider: ${v.map(fmtGain).join(" / ")} (Apply sets all three)`;
    delete input.dataset.dirty;
    input.classList.remove("invalid");
  }
}

function validateGain(input, g, boundsEl) {
  const v = Number(input.value);
  let err = "";
  if (input.value.trim() === "" || !Number.isFinite(v)) err = `${g.name} must be a number [${g.unit}]`;
  else if (g.positive && v <= 0) err = `${g.name} must be > 0 ${g.unit}`;
  else if (v < g.lower) err = `${g.name} must be ≥ ${fmtGain(g.lower)} ${g.unit}`;
  else if (v > upperOf(g)) err = `${g.name} must be ≤ ${fmtGain(upperOf(g))} ${g.unit}` +
    (g.stable_upper != null && v <= g.upper ? " (stability bound at this period)" : "");
  input.classList.toggle("invalid", !!err);
  if (boundsEl) boundsEl.classList.toggle("bad", !!err);
  return err;
}

$("ctl-select").addEventListener("change", (e) => { S.userPickedLaw = true; buildGainFields(e.target.value); });
$("gains-reset").addEventListener("click", () => {
  const law = lawByName(shownLaw);
  if (!law) return;
  for (const g of law.gains) { const i = $(`gain-${g.name}`); i.value = fmtGain(g.default); i.dataset.dirty = "1"; }
});
$("gains-apply").addEventListener("click", async () => {
  const fb = $("fb-controller");
  const law = lawByName(shownLaw);
  if (!law) return;
  const gains = {};
  const errors = [];
  for (const g of law.gains) {
    const input = $(`gain-${g.name}`);
    const err = validateGain(input, g, input.nextElementSibling);
    if (err) errors.push(err);
    else gains[g.name] = Number(input.value);
  }
  if (errors.length) { feedback(fb, false, errors.join("; ")); return; }
  const loop = S.status && S.status.loop;
  if (!loop || loop.controller !== law.name) {
    const r = await command(fb, "/api/controller", { name: law.name }, `switch to ${law.name}`);
    if (!r.ok) return;
  }
  const r = await command(fb, "/api/gains", { gains }, `gains of ${law.name}`);
  if (r.ok) { S.userPickedLaw = false; for (const i of gainsRoot.querySelectorAll("input")) delete i.dataset.dirty; }
  pollStatus();
});

// ---------------------------------------------------------------- trajectory
let trajKind = "point_to_point";
for (const tab of document.querySelectorAll("#trajectory [data-tab]")) {
  tab.addEventListener("click", () => {
    trajKind = tab.dataset.tab;
    for (const t of document.querySelectorAll("#trajectory [data-tab]")) t.setAttribute("aria-selected", String(t === tab));
    for (const p of document.querySelectorAll("#trajectory [data-pane]")) p.hidden = p.dataset.pane !== trajKind;
  });
}
$("p2p-mode").addEventListener("change", (e) => {
  $("p2p-unit").textContent = e.target.value === "duration" ? "s" : "mm/s";
  $("p2p-value").value = e.target.value === "duration" ? "2" : "20";
});
$("sine-axis").addEventListener("change", (e) => {
  const u = e.target.value === "heave" ? "mm" : "deg";
  $("sine-unit").textContent = u;
  $("sine-offunit").textContent = u;
});

function addComponent(axis = "roll", amp = 2, f = 0.3, phase = 0) {
  const tr = document.createElement("tr");
  tr.innerHTML = `<td><select><option>heave</option><option>roll</option><option>pitch</option></select></td>
    <td><input type="number" step="any" value="${amp}" title="mm for heave, deg for roll/pitch"></td>
    <td><input type="number" step="any" value="${f}"></td><td><input type="number" step="any" value="${phase}"></td>
    <td><button type="button" class="small" title="remove">×</button></td>`;
  tr.querySelector("select").value = axis;
  tr.querySelector("button").addEventListener("click", () => tr.remove());
  $("ms-rows").appendChild(tr);
}
addComponent("roll", 3, 0.2, 0);
addComponent("pitch", 2, 0.35, 90);
$("ms-add").addEventListener("click", () => addComponent());

/** Read a number field; a problem names the field and its unit, and marks the field. */
function num(input, name, unit, { min = -Infinity, max = Infinity, gt = null, optional = false, integer = false } = {}) {
  const raw = input.value.trim();
  input.classList.remove("invalid");
  if (raw === "" && optional) return null;
  const v = Number(raw);
  let err = "";
  if (raw === "" || !Number.isFinite(v)) err = `${name} must be a number [${unit}]`;
  else if (integer && !Number.isInteger(v)) err = `${name} must be a whole number`;
  else if (gt != null && v <= gt) err = `${name} must be > ${gt} ${unit}`;
  else if (v < min) err = `${name} must be ≥ ${min} ${unit}`;
  else if (v > max) err = `${name} must be ≤ ${max} ${unit}`;
  if (err) { input.classList.add("invalid"); throw new Error(err); }
  return v;
}

function trajectoryRequest() {
  if (trajKind === "point_to_point") {
    const byDuration = $("p2p-mode").value === "duration";
    const ws = S.robot ? S.robot.params.workspace : null;
    const hr = ws ? ws.heave_range.map((x) => x * 1e3) : [-Infinity, Infinity];
    const rr = ws ? ws.roll_range.map((x) => +(x * DEG).toFixed(2)) : [-90, 90];
    const pr = ws ? ws.pitch_range.map((x) => +(x * DEG).toFixed(2)) : [-90, 90];
    const v = num($("p2p-value"), byDuration ? "duration" : "max speed", byDuration ? "s" : "mm/s", { gt: 0 });
    return {
      kind: "point_to_point",
      heave_m: num($("p2p-heave"), "heave", "mm", { min: hr[0], max: hr[1] }) / 1e3,
      roll_deg: num($("p2p-roll"), "roll", "deg", { min: rr[0], max: rr[1] }),
      pitch_deg: num($("p2p-pitch"), "pitch", "deg", { min: pr[0], max: pr[1] }),
      duration_s: byDuration ? v : null,
      max_speed_mps: byDuration ? null : v / 1e3,
    };
  }
  if (trajKind === "sine") {
    const axisName = $("sine-axis").value;
    const scale = axisName === "heave" ? 1e-3 : 1;
    const unit = axisName === "heave" ? "mm" : "deg";
    const req = {
      kind: "sine", axis: axisName,
      amplitude: num($("sine-amp"), "amplitude", unit, { gt: 0 }) * scale,
      frequency_hz: num($("sine-freq"), "frequency", "Hz", { gt: 0, max: 50 }),
      cycles: num($("sine-cycles"), "cycles", "cycles", { min: 1, integer: true }),
    };
    const off = num($("sine-offset"), "offset", unit, { optional: true });
    if (off != null) req.offset = off * scale;
    return req;
  }
  const components = [...$("ms-rows").children].map((tr, k) => {
    const [amp, f, ph] = tr.querySelectorAll("input");
    const axisName = tr.querySelector("select").value;
    const unit = axisName === "heave" ? "mm" : "deg";
    return {
      axis: axisName,
      amplitude: num(amp, `component ${k + 1} amplitude`, unit, { gt: 0 }) * (axisName === "heave" ? 1e-3 : 1),
      frequency_hz: num(f, `component ${k + 1} frequency`, "Hz", { gt: 0, max: 50 }),
      phase_deg: num(ph, `component ${k + 1} phase`, "deg", { min: -360, max: 360 }),
    };
  });
  if (!components.length) throw new Error("add at least one component");
  return { kind: "multisine", components, duration_s: num($("ms-duration"), "duration", "s", { gt: 0 }) };
}

function showPreview(pv) {
  S.preview = pv;
  S.wsDirty = true;
  const info = $("traj-info");
  const list = $("traj-violations");
  list.textContent = "";
  if (!pv) { info.textContent = ""; info.className = "preview-info"; return; }
  info.className = "preview-info " + (pv.ok ? "ok" : "bad");
  info.textContent = `${pv.ok ? "Within limits" : "Would be refused"} · ${pv.duration_s.toFixed(1)} s · ` +
    `peak slider speed ${(pv.peak_slider_speed_mps * 1e3).toFixed(0)} mm/s`;
  for (const v of pv.violations || []) {
    const li = document.createElement("li");
    li.textContent = `t = ${v.t_s.toFixed(2)} s: ${v.message}`;
    list.appendChild(li);
  }
}

$("traj-preview").addEventListener("click", async () => {
  const fb = $("fb-trajectory");
  let req;
  try { req = trajectoryRequest(); } catch (err) { feedback(fb, false, err.message); return; }
  const r = await api("POST", "/api/trajectory/preview", req);
  if (r.ok) { showPreview(r.data); fb.textContent = ""; }
  else feedback(fb, false, `preview ${REASONS[r.status] || ""} (${r.status}): ${r.error}`);
});
$("traj-send").addEventListener("click", async () => {
  const fb = $("fb-trajectory");
  let req;
  try { req = trajectoryRequest(); } catch (err) { feedback(fb, false, err.message); return; }
  await command(fb, "/api/trajectory", req, "trajectory");
});
$("traj-clear").addEventListener("click", () => showPreview(null));

// ---------------------------------------------------------------- jog with dead-man
// Every held source (a button under the pointer, a key) adds its direction; while any is held
// the page renews POST /api/jog every 100 ms; on release, blur or hidden page it sends zero.
const jog = { held: new Map(), timer: null, active: false };
const JOG_KEYS = { KeyW: ["heave", 1], KeyS: ["heave", -1], ArrowLeft: ["roll", -1], ArrowRight: ["roll", 1],
                   ArrowUp: ["pitch", 1], ArrowDown: ["pitch", -1] };

function jogVector() {
  const hs = Number($("jog-heave-speed").value) / 1e3 || 0;
  const as = Number($("jog-angle-speed").value) || 0;
  const v = { heave_mps: 0, roll_dps: 0, pitch_dps: 0 };
  for (const [axisName, sign] of jog.held.values()) {
    if (axisName === "heave") v.heave_mps += sign * hs;
    else v[`${axisName}_dps`] += sign * as;
  }
  v.heave_mps = Math.max(-0.5, Math.min(0.5, v.heave_mps));
  return v;
}

async function jogSend() {
  if (!jog.held.size) return;
  const r = await api("POST", "/api/jog", jogVector());
  if (!r.ok && jog.held.size) {
    feedback($("fb-jog"), false, `jog ${REASONS[r.status] || ""} (${r.status}): ${r.error}`);
    jogRelease();   // a refused jog is not retried until the operator presses again
  }
}

function jogPress(source, axisName, sign) {
  if ($("jog").disabled || jog.held.has(source)) return;
  jog.held.set(source, [axisName, sign]);
  $("fb-jog").textContent = "";
  markJogButtons();
  jogSend();
  if (!jog.timer) jog.timer = setInterval(jogSend, JOG_REPEAT_MS);
  jog.active = true;
}

function jogUnpress(source) {
  if (!jog.held.delete(source)) return;
  markJogButtons();
  if (jog.held.size) jogSend();
  else jogStop();
}

function jogRelease() {
  if (!jog.active && !jog.held.size) return;
  jog.held.clear();
  markJogButtons();
  jogStop();
}

function jogStop() {
  clearInterval(jog.timer);
  jog.timer = null;
  if (jog.active) { jog.active = false; api("POST", "/api/jog", { heave_mps: 0, roll_dps: 0, pitch_dps: 0 }); }
}

function markJogButtons() {
  const held = new Set([...jog.held.values()].map(([a, s]) => `${a},${s > 0 ? "+1" : "-1"}`));
  for (const b of document.querySelectorAll("[data-jog]")) b.classList.toggle("held", held.has(b.dataset.jog));
}

for (const b of document.querySelectorAll("[data-jog]")) {
  const [axisName, sign] = b.dataset.jog.split(",");
  const source = "btn:" + b.dataset.jog;
  b.addEventListener("pointerdown", (e) => { e.preventDefault(); jogPress(source, axisName, Number(sign)); });
  for (const ev of ["pointerup", "pointerleave", "pointercancel", "lostpointercapture"]) {
    b.addEventListener(ev, () => jogUnpress(source));
  }
  b.addEventListener("contextmenu", (e) => e.preventDefault());
}
window.addEventListener("pointerup", () => { for (const k of [...jog.held.keys()]) if (k.startsWith("btn:")) jogUnpress(k); });
window.addEventListener("blur", jogRelease);
document.addEventListener("visibilitychange", () => { if (document.hidden) jogRelease(); });
window.addEventListener("pagehide", jogRelease);

// ---------------------------------------------------------------- keys
function isTextEntry(el) {
  return el && (el.tagName === "TEXTAREA" || el.tagName === "SELECT" || (el.tagName === "INPUT"));
}

function onKeyDown(e) {
  // Escape always stops; Space stops everywhere except inside the free-text fields (the
  // operator's name; the runs panel's search, tags and note: [data-free-text]), and never
  // activates the focused button instead.
  const freeText = e.target.id === "opname" || (e.target.dataset && "freeText" in e.target.dataset);
  if (e.key === "Escape" || (e.code === "Space" && !freeText)) {
    e.preventDefault();
    e.stopPropagation();
    if (!e.repeat) estop(e.key === "Escape" ? "Escape key (console page)" : "Space key (console page)");
    return;
  }
  const jk = JOG_KEYS[e.code];
  if (!jk || e.ctrlKey || e.altKey || e.metaKey || isTextEntry(e.target)) return;
  e.preventDefault();
  if (!e.repeat) jogPress("key:" + e.code, jk[0], jk[1]);
}

function onKeyUp(e) {
  if (JOG_KEYS[e.code]) jogUnpress("key:" + e.code);
}
window.addEventListener("keydown", onKeyDown, true);
window.addEventListener("keyup", onKeyUp, true);

// ---------------------------------------------------------------- 3D view
const frameEl = $("viser-frame");
setViserSrc(document.documentElement.dataset.theme);
frameEl.addEventListener("load", () => {
  // Same origin: the e-stop keys work while the 3D view has the focus too.
  try {
    frameEl.contentWindow.addEventListener("keydown", (e) => {
      if (e.key === "Escape" || e.code === "Space") onKeyDown(e);
    }, true);
  } catch { /* not same-origin: the parent's keys still work once it has focus */ }
});

/** The robot readout: the real robot's backend, or the virtual robot and its plant ([sim] preset). */
function renderRobot() {
  const r = S.robot;
  if (!r) return;
  const sim = (r.params && r.params.sim) || {};
  const el = $("st-robot");
  if (r.backend !== "sim") {
    el.textContent = `real · ${r.backend}`;
    el.title = "the real robot, through its cards";
    return;
  }
  el.textContent = `virtual · ${sim.preset || "ideal"}`;
  el.title = sim.preset === "prototype"
    ? "the virtual robot as imperfect as the paper's prototype ([sim] preset = \"prototype\")"
    : "the virtual robot ([sim] preset = \"" + (sim.preset || "ideal") + "\")";
}

// ---------------------------------------------------------------- start
async function loadStatic() {
  if (!S.robot) {
    const robot = await api("GET", "/api/robot");
    if (robot.ok) { S.robot = robot.data; buildPlots(); S.wsDirty = true; renderRobot(); }
  }
  if (!S.laws.length) {
    const laws = await api("GET", "/api/controllers");
    if (laws.ok && laws.data.controllers && laws.data.controllers.length) {
      S.laws = laws.data.controllers;
      const sel = $("ctl-select");
      sel.textContent = "";
      for (const law of S.laws) {
        const o = document.createElement("option");
        o.value = law.name;
        o.textContent = law.title && law.title !== law.name ? `${law.name} — ${law.title}` : law.name;
        sel.appendChild(o);
      }
      const current = S.status && S.status.loop ? S.status.loop.controller : S.laws[0].name;
      selectLaw(current);
    }
  }
  return !!S.robot && S.laws.length > 0;
}

async function start() {
  buildGauges();
  buildPlots();
  renderAccess();
  connect();
  requestAnimationFrame(frame);
  await pollStatus();
  // The robot and the laws are known once the console answers; retry until they are.
  while (!(await loadStatic())) await new Promise((r) => setTimeout(r, 1000));
  setInterval(pollStatus, STATUS_POLL_MS);
  setInterval(renewLease, LEASE_RENEW_MS);
}

/** An operator in control keeps the lease while the page is open and visible (a hidden tab lets it lapse). */
async function renewLease() {
  if (!S.token || !S.you.holds_lease || document.hidden) return;
  await api("POST", "/api/lease", { name: S.name, take_over: false });
}

// For the browser tests and for debugging from the console: read-only views of the page state.
window.prs3 = { state: S, plots: () => plots, buffers: () => buf, clientId };
// the Runs panel (web/runs.js), the Twin panel (web/twin.js), motion scripts (web/scripts.js)
const runsPanel = initRuns({ api, feedback, command, state: S, uPlot, css, REASONS });
initTwin({ api, feedback, command, state: S, trajectoryRequest, pollStatus, REASONS });
initScripts({ api, feedback, command, state: S, uPlot, css, REASONS });  // web/scripts.js
initPatients({ api, feedback, command, state: S, REASONS });  // web/patients.js
start();
