// prs3 operator console: motion scripts in the Trajectory panel. The picker lists the scripts
// the console finds (GET /api/scripts), grouped by application, plus a TOML file uploaded from
// this computer (its text goes in the request: nothing is stored on the console). Preview
// (POST /api/scripts/preview) plots heave, roll and pitch over time with the segment boundaries,
// lists the limits the script would break, and draws its roll–pitch path in the workspace view
// as a trajectory preview is drawn (the console also draws the platform joints' paths in the 3D
// view; Clear preview takes them out: DELETE /api/scripts/preview). Run (POST /api/scripts/run: token and lease) starts it from
// the present reference pose; the progress bar follows GET /api/scripts/progress (loop time,
// present segment); Stop is the console's ordinary stop (POST /api/stop). Live telemetry
// (POST|GET|DELETE /api/live) cues UDP datagrams through the loop's streamed reference. SI on the
// wire; the page shows mm and deg.

const $ = (id) => document.getElementById(id);
const COLOURS = ["#4c9be8", "#e0a43a", "#3fb97a"];
const RUN_POLL_MS = 250;       // progress while a script runs
const IDLE_POLL_MS = 3000;     // a script another operator started shows within this
const MAX_UPLOAD_CHARS = 60000;
const UPLOAD = "upload:";

const SC = {
  list: [],          // GET /api/scripts .scripts
  upload: null,      // {filename, text} of the uploaded file
  preview: null,     // POST /api/scripts/preview answer shown
  shown: null,       // its path as given to the workspace view
  progress: null,    // newest GET /api/scripts/progress answer
  previews: 0,
  polls: 0,
};

let ctx = null;
let plot = null;
let pollTimer = null;

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const fixed = (v, d) => (v == null || !Number.isFinite(v) ? "—" : v.toFixed(d));

// ---------------------------------------------------------------- list and picker
async function loadScripts() {
  const r = await ctx.api("GET", "/api/scripts");
  if (!r.ok) { ctx.feedback($("fb-script"), false, `scripts: ${r.error}`); return; }
  SC.list = r.data.scripts || [];
  renderPicker();
}

function renderPicker() {
  const sel = $("script-select");
  const keep = sel.value;
  sel.textContent = "";
  const groups = new Map();
  for (const s of SC.list) {
    if (!groups.has(s.application)) groups.set(s.application, []);
    groups.get(s.application).push(s);
  }
  for (const [app, scripts] of [...groups.entries()].sort((a, b) => a[0].localeCompare(b[0]))) {
    const og = document.createElement("optgroup");
    og.label = app;
    for (const s of scripts) {
      const o = document.createElement("option");
      o.value = s.path;
      o.textContent = s.name;
      o.title = `${s.description || s.name}\n${s.path}`;
      og.appendChild(o);
    }
    sel.appendChild(og);
  }
  if (SC.upload) {
    const og = document.createElement("optgroup");
    og.label = "uploaded";
    const o = document.createElement("option");
    o.value = UPLOAD + SC.upload.filename;
    o.textContent = SC.upload.filename;
    og.appendChild(o);
    sel.appendChild(og);
  }
  if (!sel.options.length) {
    const o = document.createElement("option");
    o.value = "";
    o.textContent = "no scripts found";
    sel.appendChild(o);
  }
  if ([...sel.options].some((o) => o.value === keep)) sel.value = keep;
  describe();
}

function describe() {
  const v = $("script-select").value;
  const s = SC.list.find((x) => x.path === v);
  $("script-desc").textContent = s ? `${s.application} · ${s.description || ""}`
    : v.startsWith(UPLOAD) ? `uploaded file ${SC.upload.filename} (${SC.upload.text.length} characters)` : "";
}

/** The request body naming the picked script (a listed path, or the uploaded text). */
function source() {
  const v = $("script-select").value;
  if (!v) throw new Error("pick a script (or upload a TOML file)");
  if (v.startsWith(UPLOAD)) return { text: SC.upload.text, filename: SC.upload.filename };
  return { path: v };
}

function onUpload(e) {
  const file = e.target.files && e.target.files[0];
  if (!file) return;
  const reader = new FileReader();
  reader.onload = () => {
    const text = String(reader.result || "");
    if (!text.trim()) { ctx.feedback($("fb-script"), false, `${file.name}: the file is empty`); return; }
    if (text.length > MAX_UPLOAD_CHARS) {
      ctx.feedback($("fb-script"), false, `${file.name}: ${text.length} characters, at most ${MAX_UPLOAD_CHARS}`);
      return;
    }
    SC.upload = { filename: file.name, text };
    renderPicker();
    $("script-select").value = UPLOAD + file.name;
    describe();
    clearPreview();
    ctx.feedback($("fb-script"), true, `${file.name} loaded: Preview checks it`);
  };
  reader.onerror = () => ctx.feedback($("fb-script"), false, `${file.name}: cannot be read`);
  reader.readAsText(file);
  e.target.value = "";
}

// ---------------------------------------------------------------- preview
function axis(label, scale, side) {
  const a = { scale, stroke: ctx.css("--muted"), size: 52, space: 22, font: "11px system-ui", labelFont: "11px system-ui",
              grid: { stroke: ctx.css("--line"), width: 1 }, ticks: { stroke: ctx.css("--line"), width: 1 } };
  if (side != null) { a.side = side; a.grid = { show: false }; }
  if (label) { a.label = label; a.labelSize = 14; }
  return a;
}

const fmt = (digits) => (u, v) => (v == null ? "—" : v.toFixed(digits));

function line(label, colour, scale, digits) {
  return { label, stroke: colour, scale, width: 1.4, value: fmt(digits), points: { show: false } };
}

/** A y range of the data padded by 8 %, at least `span` wide. */
function spanAtLeast(span) {
  return (u, min, max) => {
    if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-span / 2, span / 2];
    const mid = (min + max) / 2, half = Math.max(span / 2, ((max - min) / 2) * 1.08);
    return [mid - half, mid + half];
  };
}

/** Segment boundaries (dotted), the first violation of each kind (red) and, while it runs, where the run is. */
function marksHook() {
  return {
    draw: [(u) => {
      const pv = SC.preview;
      if (!pv) return;
      const c = u.ctx, top = u.bbox.top, h = u.bbox.height;
      const vline = (t, colour, dash, width) => {
        const x = u.valToPos(t, "x", true);
        if (!Number.isFinite(x)) return;
        c.save();
        c.strokeStyle = colour; c.lineWidth = width; c.setLineDash(dash);
        c.beginPath(); c.moveTo(x, top); c.lineTo(x, top + h); c.stroke();
        c.restore();
      };
      for (const seg of pv.segments || []) if (seg.t0_s > 0) vline(seg.t0_s, ctx.css("--muted"), [2, 3], 1);
      for (const v of pv.violations || []) if (v.t_s != null) vline(v.t_s, ctx.css("--bad"), [], 1.5);
      const p = SC.progress;
      if (p && p.state === "running" && p.script === pv.name) vline(p.elapsed_s, ctx.css("--warn"), [], 2);
    }],
  };
}

function buildPlot() {
  if (plot) { plot.destroy(); plot = null; }
  const el = $("script-plot");
  el.textContent = "";
  const pv = SC.preview;
  if (!pv || !pv.t_s || !pv.t_s.length) return;
  const [c1, c2, c3] = COLOURS;
  const opts = {
    title: `${pv.name} · heave, roll, pitch`, width: Math.max(200, el.clientWidth), height: 150,
    series: [{ label: "t [s]", value: fmt(2) }, line("heave [mm]", c1, "mm", 1), line("roll [deg]", c2, "deg", 2),
             line("pitch [deg]", c3, "deg", 2)],
    axes: [{ ...axis("", "x"), size: 24, space: 50 }, axis("heave [mm]", "mm"), axis("angle [deg]", "deg", 1)],
    scales: { x: { time: false }, mm: { range: spanAtLeast(2) }, deg: { range: spanAtLeast(1) } },
    legend: { live: true }, cursor: { drag: { x: true, y: false } }, hooks: marksHook(),
  };
  plot = new ctx.uPlot(opts, [pv.t_s, pv.heave_m.map((v) => v * 1e3), pv.roll_deg, pv.pitch_deg], el);
}

function showPreview(pv) {
  SC.preview = pv;
  // the roll–pitch path in the workspace view, drawn as a trajectory preview is (a trajectory
  // preview shown there since is left alone)
  if (pv) {
    SC.shown = { ok: pv.ok, roll_deg: pv.roll_deg, pitch_deg: pv.pitch_deg };
    ctx.state.preview = SC.shown;
  } else if (ctx.state.preview === SC.shown) {
    ctx.state.preview = null;
  }
  ctx.state.wsDirty = true;
  const info = $("script-info");
  const list = $("script-violations");
  list.textContent = "";
  buildPlot();
  if (!pv) { info.textContent = ""; info.className = "preview-info"; return; }
  info.className = "preview-info " + (pv.ok ? "ok" : "bad");
  const speed = pv.peak_slider_speed_mps != null ? `${fixed(pv.peak_slider_speed_mps * 1e3, 0)} mm/s` : "—";
  const nSegments = (pv.segments || []).length;
  const accel = pv.peak_slider_accel_mps2 != null ? `${fixed(pv.peak_slider_accel_mps2, 2)} m/s²` : "—";
  info.textContent = `${pv.ok ? "Within limits" : "Would be refused"} · ${fixed(pv.duration_s, 1)} s · ` +
    `${nSegments} segment${nSegments === 1 ? "" : "s"} · peak slider ${speed}, ${accel}` +
    (pv.start_from === "home" ? " · from the home pose (the present pose is not known)" : "");
  for (const v of pv.violations || []) {
    const li = document.createElement("li");
    li.textContent = `t = ${fixed(v.t_s, 2)} s: ${v.message}`;
    li.dataset.axis = v.axis || "";
    list.appendChild(li);
  }
}

/** No preview: neither on the page nor (the token given) in the 3D view. */
function clearPreview() {
  const had = SC.preview !== null;
  showPreview(null);
  if (had && ctx.state.token) ctx.api("DELETE", "/api/scripts/preview");
}

async function preview() {
  const fb = $("fb-script");
  let body;
  try { body = source(); } catch (err) { ctx.feedback(fb, false, err.message); return; }
  // the preview's own line (the status line below belongs to the run's progress: a preview asked
  // for by Run must not blank it while the run goes on)
  $("script-info").textContent = "previewing…";
  const r = await ctx.api("POST", "/api/scripts/preview", body);
  if ($("script-info").textContent === "previewing…") $("script-info").textContent = "";
  SC.previews++;
  if (r.ok) { showPreview(r.data); fb.textContent = ""; }
  else { clearPreview(); ctx.feedback(fb, false, `preview ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`); }
}

// ---------------------------------------------------------------- run, progress, stop
async function run() {
  const fb = $("fb-script");
  let body;
  try {
    body = source();
    const raw = $("script-force").value.trim();
    if (raw !== "") {
      const f = Number(raw);
      if (!Number.isFinite(f) || f <= 0) throw new Error("force limit must be a number > 0 N");
      body.force_limit_n = f;
    }
  } catch (err) { ctx.feedback(fb, false, err.message); return; }
  const r = await ctx.command(fb, "/api/scripts/run", body, "script");
  if (r.ok) {
    if (!SC.preview || SC.preview.name !== r.data.script) await preview();
    await pollProgress();
  }
}

function renderProgress() {
  const p = SC.progress;
  const bar = $("script-progress");
  const status = $("script-status");
  if (!p || p.state === "idle") { bar.hidden = true; return; }
  bar.hidden = false;
  bar.dataset.state = p.state;
  $("script-bar").style.width = `${Math.min(100, Math.max(0, p.fraction * 100)).toFixed(1)}%`;
  const seg = p.segment ? ` · ${p.segment}` : "";
  const words = { running: "running", done: "done", stopped: "stopped" }[p.state] || p.state;
  let extra = "";
  if (p.mode === "active_assisted" && p.phase) {
    extra += ` · ${p.phase}`;
    const a = p.assist;
    if (p.phase === "assist" && a && a.offset_deg) {
      extra += ` (patient leads: roll ${fixed(a.offset_deg[0], 1)}°, pitch ${fixed(a.offset_deg[1], 1)}°` +
        (a.at_bound ? `, at ${a.at_bound}` : "") + ")";
    }
  }
  if (p.force_latch) extra += ` · ${p.force_latch}`;
  if (p.visit != null && p.therapy) {
    const r = p.therapy.range_reached_deg || {};
    const ranges = Object.entries(r).map(([k, v]) => `${k} ${fixed(v, 1)}°`).join(", ");
    extra += ` · visit ${p.visit}: ${p.therapy.repetitions_done}/${p.therapy.repetitions_planned} repetitions` +
      (ranges ? `, ${ranges}` : "") + `, peak force ${fixed(p.therapy.peak_force_n, 0)} N`;
  } else if (p.visit_error) extra += ` · no visit recorded: ${p.visit_error}`;
  else if (p.visit_state === "pending" && p.state !== "running") extra += " · recording the visit…";
  status.textContent = `${p.script}: ${words} · ${fixed(p.elapsed_s, 1)} / ${fixed(p.duration_s, 1)} s${seg}` +
    (p.state === "stopped" && p.cause ? ` (${p.cause})` : "") + extra;
  if (plot) plot.redraw(false, false);
}

async function pollProgress() {
  clearTimeout(pollTimer);
  const r = await ctx.api("GET", "/api/scripts/progress");
  SC.polls++;
  if (r.ok) { SC.progress = r.data; renderProgress(); }
  const running = r.ok && (r.data.state === "running" || r.data.visit_state === "pending");
  pollTimer = setTimeout(pollProgress, running ? RUN_POLL_MS : IDLE_POLL_MS);
}

async function stop() {
  await ctx.command($("fb-script"), "/api/stop", {}, "stop");
  await pollProgress();
}

// ---------------------------------------------------------------- live telemetry (/api/live)
let liveTimer = null;

function renderLive(l) {
  const el = $("live-status");
  if (!l || l.state === "idle") { el.textContent = "not running"; return; }
  const stream = l.stream ? ` · loop stream ${l.stream.phase}, ${l.stream.samples} poses, ${l.stream.rejected} refused` : "";
  const bad = l.malformed ? ` · ${l.malformed} malformed (${l.last_malformed})` : "";
  el.textContent = `${l.state} · UDP 127.0.0.1:${l.port} · profile ${l.profile} · ${l.datagrams} datagrams${bad}${stream}` +
    (l.reason ? ` · ${l.reason}` : "");
}

async function pollLive() {
  clearTimeout(liveTimer);
  const r = await ctx.api("GET", "/api/live");
  if (r.ok) renderLive(r.data);
  const active = r.ok && (r.data.state === "streaming" || r.data.state === "silent");
  liveTimer = setTimeout(pollLive, active ? RUN_POLL_MS * 2 : IDLE_POLL_MS);
}

async function liveStart() {
  const port = Number($("live-port").value);
  if (!Number.isInteger(port) || port < 0 || port > 65535) {
    ctx.feedback($("fb-live"), false, "UDP port must be an integer in [0, 65535]");
    return;
  }
  const r = await ctx.command($("fb-live"), "/api/live", { port, profile: $("live-profile").value.trim() || "default" }, "live");
  if (r.ok) renderLive(r.data);
  await pollLive();
}

async function liveStop() {
  const r = await ctx.api("DELETE", "/api/live");
  ctx.feedback($("fb-live"), r.ok, r.ok ? "live: stopped, gliding to neutral" : `live: ${r.error}`);
  await pollLive();
}

// ---------------------------------------------------------------- start
export function initScripts(context) {
  ctx = context;
  $("script-select").addEventListener("change", () => { describe(); clearPreview(); });
  $("script-file").addEventListener("change", onUpload);
  $("script-preview").addEventListener("click", preview);
  $("script-run").addEventListener("click", run);
  $("script-stop").addEventListener("click", stop);
  $("script-clear").addEventListener("click", clearPreview);
  $("script-refresh").addEventListener("click", loadScripts);
  new MutationObserver(buildPlot).observe(document.documentElement, { attributes: true, attributeFilter: ["data-theme"] });
  new ResizeObserver(() => { if (plot) plot.setSize({ width: Math.max(200, $("script-plot").clientWidth), height: plot.height }); })
    .observe($("script-plot"));
  $("live-start").addEventListener("click", liveStart);
  $("live-stop").addEventListener("click", liveStop);
  loadScripts();
  pollProgress();
  pollLive();
  const hooks = { state: SC, plot: () => plot, load: loadScripts, preview, run, stop, progress: pollProgress };
  if (window.prs3) window.prs3.scripts = hooks;
  return hooks;
}
