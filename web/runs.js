// prs3 operator console: the Runs panel. The catalog (GET /api/runs), one run's plots, error
// table and gain history (GET /api/runs/{id}), tags/note/pin (PATCH), CSV/Parquet downloads,
// compare of 2–4 runs aligned at their trajectory start (GET /api/runs/compare), and the replay
// of a run in the 3D view (POST /api/replay...; its position arrives as `replay` stream frames).
// Traces come decimated from the server (≤ 2000 points, min/max envelope). SI on the wire; the
// page shows mm, deg, V.

const $ = (id) => document.getElementById(id);
const DEG = 180 / Math.PI;
const COLOURS = ["#4c9be8", "#e0a43a", "#3fb97a", "#c77dde"];
const LIST_POLL_MS = 5000;
const FIGURES = [["sum_error", "Σe"], ["rss", "√Σe²"], ["rms", "RMS"], ["max_abs", "max|e|"]];

const R = {
  runs: [],            // the list shown (RunEntry dicts)
  open: null,          // GET /api/runs/{id} answer
  compare: null,       // GET /api/runs/compare answer
  checked: new Set(),  // ids ticked for compare
  replay: null,        // newest replay frame
  scrubbing: false,
  loads: 0,
};

let ctx = null;
let detailPlots = {};
let comparePlot = null;

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const fixed = (v, d) => (v == null || !Number.isFinite(v) ? "—" : v.toFixed(d));
const mmOf = (v) => (v == null ? null : v * 1e3);
const degOf = (v) => (v == null ? null : v * DEG);

function when(unix) {
  const d = new Date(unix * 1000);
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

function worstRms(entry) {
  const e = entry.errors;
  if (!e || !e.rms) return null;
  const vals = e.rms.filter((v) => v != null && Number.isFinite(v));
  return vals.length ? Math.max(...vals) * 1e3 : null;
}

// ---------------------------------------------------------------- list
function query() {
  const q = new URLSearchParams();
  const text = $("runs-text").value.trim();
  if (text) q.set("text", text);
  if ($("runs-controller").value) q.set("controller", $("runs-controller").value);
  if ($("runs-outcome").value) q.set("outcome", $("runs-outcome").value);
  const tag = $("runs-tag").value.trim();
  if (tag) q.set("tag", tag);
  const since = $("runs-since").value;
  if (since) q.set("since", String(new Date(since + "T00:00:00").getTime() / 1000));
  q.set("limit", "200");
  return q.toString();
}

export async function loadRuns() {
  const r = await ctx.api("GET", "/api/runs?" + query());
  if (!r.ok) { ctx.feedback($("fb-runs"), false, `runs: ${r.error}`); return; }
  R.runs = r.data.runs || [];
  R.loads++;
  renderList();
}

function renderControllers() {
  const sel = $("runs-controller");
  const have = new Set([...sel.options].map((o) => o.value));
  const names = new Set([...(ctx.state.laws || []).map((l) => l.name), ...R.runs.map((e) => e.controller).filter(Boolean)]);
  for (const name of names) {
    if (have.has(name)) continue;
    const o = document.createElement("option");
    o.value = name; o.textContent = name;
    sel.appendChild(o);
  }
}

function renderList() {
  renderControllers();
  const body = $("runs-rows");
  body.textContent = "";
  $("runs-count").textContent = `${R.runs.length} run${R.runs.length === 1 ? "" : "s"}`;
  const ids = new Set(R.runs.map((e) => e.id));
  for (const id of [...R.checked]) if (!ids.has(id)) R.checked.delete(id);
  if (!R.runs.length) {
    const tr = document.createElement("tr");
    tr.innerHTML = `<td class="empty" colspan="8">no runs match (every motion of the robot is recorded here)</td>`;
    body.appendChild(tr);
  }
  for (const e of R.runs) {
    const tr = document.createElement("tr");
    tr.dataset.id = e.id;
    if (R.open && R.open.id === e.id) tr.classList.add("open");
    const tags = (e.tags || []).map((t) => `<span class="tag">${esc(t)}</span>`).join("");
    tr.innerHTML = `<td><input type="checkbox" aria-label="compare ${esc(e.id)}" ${R.checked.has(e.id) ? "checked" : ""}></td>
      <td title="${esc(e.id)}">${esc(when(e.started_unix))}</td><td>${esc(e.controller || "—")}</td>
      <td title="${esc(e.trajectory)}">${esc(e.trajectory || e.kind)}</td>
      <td><span class="pill" data-outcome="${esc(e.outcome)}" title="${esc(e.reason)}">${esc(e.outcome)}</span></td>
      <td class="num">${fixed(worstRms(e), 3)}</td><td>${tags}</td><td class="pin">${e.pinned ? "★" : ""}</td>`;
    const box = tr.querySelector("input");
    box.addEventListener("click", (ev) => ev.stopPropagation());
    box.addEventListener("change", () => {
      if (box.checked) R.checked.add(e.id); else R.checked.delete(e.id);
      if (R.checked.size > 4) { R.checked.delete(e.id); box.checked = false; ctx.feedback($("fb-runs"), false, "compare takes 2 to 4 runs"); }
      renderCompareButton();
    });
    tr.addEventListener("click", () => openRun(e.id));
    body.appendChild(tr);
  }
  renderCompareButton();
}

function renderCompareButton() {
  const n = R.checked.size;
  const b = $("runs-compare");
  b.disabled = n < 2 || n > 4;
  b.textContent = n ? `Compare ${n}` : "Compare";
}

// ---------------------------------------------------------------- plots
function axis(label, scale, side) {
  const a = { scale, stroke: ctx.css("--muted"), size: 48, space: 22, font: "11px system-ui", labelFont: "11px system-ui",
              grid: { stroke: ctx.css("--line"), width: 1 }, ticks: { stroke: ctx.css("--line"), width: 1 } };
  if (side != null) a.side = side;
  if (label) { a.label = label; a.labelSize = 16; }
  return a;
}

const fmt = (digits) => (u, v) => (v == null ? "—" : v.toFixed(digits));

function line(label, colour, scale, dash, digits = 2) {
  return { label, stroke: colour, scale, width: dash ? 1 : 1.4, dash: dash ? [5, 4] : undefined, value: fmt(digits),
           points: { show: false }, spanGaps: true };
}

/** A y range of the data padded by 8 %, at least `span` wide (a still signal is not blown up to noise). */
function spanAtLeast(span) {
  return (u, min, max) => {
    if (min == null || max == null || !Number.isFinite(min) || !Number.isFinite(max)) return [-span / 2, span / 2];
    const mid = (min + max) / 2, half = Math.max(span / 2, ((max - min) / 2) * 1.08);
    return [mid - half, mid + half];
  };
}
const SPANS = { mm: 2, deg: 1, V: 1 };

function options(el, title, series, axes, height) {
  const scales = { x: { time: false } };
  for (const s of series) if (SPANS[s.scale]) scales[s.scale] = { range: spanAtLeast(SPANS[s.scale]) };
  return {
    title, width: Math.max(200, el.clientWidth), height, series: [{ label: "t [s]", value: fmt(3) }, ...series],
    axes: [{ ...axis("", "x"), size: 26, space: 60 }, ...axes], scales,
    legend: { live: true }, cursor: { drag: { x: true, y: false } },
  };
}

function destroyDetailPlots() {
  for (const p of Object.values(detailPlots)) p.destroy();
  detailPlots = {};
}

function buildDetailPlots() {
  destroyDetailPlots();
  const run = R.open;
  if (!run) return;
  const tr = run.traces;
  const [c1, c2, c3] = COLOURS;
  const t = tr.t_s;
  const pe = $("rd-plot-pose"), ee = $("rd-plot-errors"), ve = $("rd-plot-volts");
  pe.textContent = ""; ee.textContent = ""; ve.textContent = "";
  detailPlots.pose = new ctx.uPlot(options(pe, "Pose against reference", [
    line("heave [mm]", c1, "mm"), line("heave ref", c1, "mm", true),
    line("roll [deg]", c2, "deg"), line("roll ref", c2, "deg", true),
    line("pitch [deg]", c3, "deg"), line("pitch ref", c3, "deg", true),
  ], [axis("heave [mm]", "mm", 3), { ...axis("angle [deg]", "deg", 1), grid: { show: false } }], 150),
  [t, tr.pose[0].map(mmOf), tr.pose_ref[0].map(mmOf), tr.pose[1].map(degOf), tr.pose_ref[1].map(degOf),
   tr.pose[2].map(degOf), tr.pose_ref[2].map(degOf)], pe);
  detailPlots.errors = new ctx.uPlot(options(ee, "Joint errors", [
    line("e1 [mm]", c1, "mm", false, 3), line("e2 [mm]", c2, "mm", false, 3), line("e3 [mm]", c3, "mm", false, 3),
  ], [axis("error [mm]", "mm", 3)], 120), [t, ...tr.errors.map((s) => s.map(mmOf))], ee);
  detailPlots.volts = new ctx.uPlot(options(ve, "Drive voltages", [
    line("u1 [V]", c1, "V"), line("u2 [V]", c2, "V"), line("u3 [V]", c3, "V"),
  ], [axis("volts [V]", "V", 3)], 120), [t, ...tr.volts], ve);
}

function compareSeries(trace, signal) {
  const k = Number(signal[1]);
  if (signal[0] === "e") return trace.errors[k].map(mmOf);
  if (signal[0] === "v") return trace.volts[k];
  return trace.pose[k].map(k === 0 ? mmOf : degOf);
}

function compareUnit(signal) {
  if (signal[0] === "e") return "mm";
  if (signal[0] === "v") return "V";
  return signal[1] === "0" ? "mm" : "deg";
}

function buildComparePlot() {
  if (comparePlot) { comparePlot.destroy(); comparePlot = null; }
  const cmp = R.compare;
  if (!cmp) return;
  const signal = $("rc-signal").value;
  const unit = compareUnit(signal);
  const name = $("rc-signal").selectedOptions[0].textContent;
  const tables = cmp.traces.map((tr) => [tr.t_s, compareSeries(tr, signal)]);
  const data = ctx.uPlot.join(tables);
  const el = $("rc-plot");
  el.textContent = "";
  const series = cmp.runs.map((e, i) => line(`${e.id} · ${e.controller} [${unit}]`, COLOURS[i % COLOURS.length], unit, false, 3));
  comparePlot = new ctx.uPlot(options(el, `${name} from the trajectory start`, series, [axis(`${name} [${unit}]`, unit, 3)], 200),
    data, el);
}

function rebuildPlots() {
  if (R.open && !$("run-detail").hidden) buildDetailPlots();
  if (R.compare && !$("run-compare").hidden) buildComparePlot();
}

function resizePlots() {
  const sizes = { pose: "rd-plot-pose", errors: "rd-plot-errors", volts: "rd-plot-volts" };
  for (const [k, id] of Object.entries(sizes)) {
    const p = detailPlots[k];
    if (p) p.setSize({ width: Math.max(200, $(id).clientWidth), height: p.height });
  }
  if (comparePlot) comparePlot.setSize({ width: Math.max(200, $("rc-plot").clientWidth), height: comparePlot.height });
}

// ---------------------------------------------------------------- tables
function figuresTable(errors) {
  if (!errors) return `<p class="muted small-text">no error figures (recording, or no samples)</p>`;
  let rows = "";
  for (const [key, label] of FIGURES) {
    rows += `<tr><td>${label}</td>${[0, 1, 2].map((j) => `<td>${fixed(mmOf(errors[key][j]), 3)}</td>`).join("")}</tr>`;
  }
  rows += `<tr><td>peak |V|</td><td colspan="3">${fixed(errors.peak_volts, 2)} V</td></tr>`;
  rows += `<tr><td>saturated</td><td colspan="3">${fixed(errors.saturated_s, 3)} s</td></tr>`;
  rows += `<tr><td>samples</td><td colspan="3">${errors.samples}</td></tr>`;
  return `<table class="figures"><thead><tr><th>[mm]</th><th>s1</th><th>s2</th><th>s3</th></tr></thead><tbody>${rows}</tbody></table>`;
}

function gainsText(gains) {
  return Object.entries(gains || {}).map(([k, v]) => {
    const vs = Array.isArray(v) ? v : [v];
    const same = vs.every((x) => x === vs[0]);
    return `${esc(k)} = ${same ? Number(vs[0].toPrecision(5)) : vs.map((x) => Number(x.toPrecision(5))).join(" / ")}`;
  }).join(", ");
}

function gainHistory(run) {
  const t0 = run.traces ? run.traces.t0 : 0;
  const rows = [{ t: null, controller: run.controller, gains: run.gains }, ...(run.gain_changes || [])];
  const body = rows.map((g) => `<tr><td>${g.t == null ? "start" : fixed(g.t - t0, 2) + " s"}</td>` +
    `<td style="text-align:left">${esc(g.controller)}: ${gainsText(g.gains)}</td></tr>`).join("");
  return `<table class="figures"><tbody>${body}</tbody></table>`;
}

// ---------------------------------------------------------------- one run
export async function openRun(id) {
  const r = await ctx.api("GET", `/api/runs/${encodeURIComponent(id)}`);
  if (!r.ok) { ctx.feedback($("fb-runs"), false, `run ${id}: ${r.error}`); return; }
  R.open = r.data;
  const run = r.data;
  $("run-detail").hidden = false;
  $("rd-id").textContent = run.id;
  const pill = $("rd-outcome");
  pill.textContent = run.outcome;
  pill.dataset.outcome = run.outcome;
  pill.title = run.reason || "";
  const dur = run.traces && run.traces.t_s.length ? run.traces.t_s[run.traces.t_s.length - 1] : 0;
  $("rd-summary").textContent = `${run.kind} · ${run.controller} · ${run.trajectory || "—"} · ${dur.toFixed(1)} s · ` +
    `${run.samples} samples · ${run.backend}${run.reason ? " · " + run.reason : ""}`;
  $("rd-csv").href = `/api/runs/${encodeURIComponent(run.id)}/export?format=csv`;
  $("rd-parquet").href = `/api/runs/${encodeURIComponent(run.id)}/export?format=parquet`;
  $("rd-errors").innerHTML = figuresTable(run.errors);
  $("rd-gains").innerHTML = gainHistory(run);
  $("rd-tags").value = (run.tags || []).join(", ");
  $("rd-note").value = run.note || "";
  $("rd-pinned").checked = !!run.pinned;
  for (const tr of $("runs-rows").children) tr.classList.toggle("open", tr.dataset.id === run.id);
  buildDetailPlots();
}

async function saveRun() {
  if (!R.open) return;
  const tags = $("rd-tags").value.split(",").map((t) => t.trim()).filter(Boolean);
  const body = { tags, note: $("rd-note").value, pinned: $("rd-pinned").checked };
  const r = await ctx.api("PATCH", `/api/runs/${encodeURIComponent(R.open.id)}`, body);
  ctx.feedback($("fb-runs"), r.ok, r.ok ? `run ${R.open.id} saved` : `save ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`);
  if (r.ok) { R.open = { ...R.open, ...r.data }; loadRuns(); }
}

async function deleteRun() {
  if (!R.open) return;
  const id = R.open.id;
  if (!window.confirm(`Delete run ${id} and its file?`)) return;
  const r = await ctx.api("DELETE", `/api/runs/${encodeURIComponent(id)}`);
  ctx.feedback($("fb-runs"), r.ok, r.ok ? `run ${id} deleted` : `delete ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`);
  if (r.ok) { closeRun(); R.checked.delete(id); loadRuns(); }
}

function closeRun() {
  R.open = null;
  $("run-detail").hidden = true;
  destroyDetailPlots();
  for (const tr of $("runs-rows").children) tr.classList.remove("open");
}

// ---------------------------------------------------------------- compare
export async function compareRuns(ids = [...R.checked]) {
  const r = await ctx.api("GET", `/api/runs/compare?ids=${ids.map(encodeURIComponent).join(",")}`);
  if (!r.ok) { ctx.feedback($("fb-runs"), false, `compare: ${r.error}`); return; }
  R.compare = r.data;
  $("run-compare").hidden = false;
  $("rc-ids").textContent = r.data.runs.map((e) => e.id).join(" · ");
  $("rc-tables").innerHTML = r.data.runs.map((e, i) =>
    `<div data-run="${esc(e.id)}"><h3><i style="background:${COLOURS[i % COLOURS.length]}"></i>${esc(e.id)}</h3>` +
    `<p class="muted small-text">${esc(e.controller)} · ${esc(e.trajectory || e.kind)} · ${esc(e.outcome)}</p>` +
    `${figuresTable(e.errors)}</div>`).join("");
  buildComparePlot();
}

// ---------------------------------------------------------------- replay
async function replayCall(path, body) {
  const r = await ctx.api("POST", path, body);
  if (!r.ok) ctx.feedback($("fb-runs"), false, `replay ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`);
  else onReplay(r.data);
  return r;
}

export function onReplay(frame) {
  R.replay = frame;
  const bar = $("replay-bar");
  const active = frame.state !== "stopped";
  bar.hidden = !active;
  if (!active) return;
  const scrub = $("replay-scrub");
  scrub.max = String(frame.duration_s || 0);
  if (!R.scrubbing) scrub.value = String(frame.t_s);
  $("replay-time").textContent = `${frame.t_s.toFixed(1)} / ${frame.duration_s.toFixed(1)} s`;
  $("replay-toggle").textContent = frame.state === "playing" ? "Pause" : "Play";
  $("replay-id").textContent = `${frame.id} · ${frame.state}`;
  const speed = $("replay-speed");
  if (document.activeElement !== speed) {
    const want = String(frame.speed);
    if (![...speed.options].some((o) => o.value === want)) {
      const o = document.createElement("option");
      o.value = want; o.textContent = `${want}×`;
      speed.appendChild(o);
    }
    speed.value = want;
  }
}

// ---------------------------------------------------------------- start
export function initRuns(context) {
  ctx = context;
  $("runs-refresh").addEventListener("click", loadRuns);
  let typing = null;
  for (const id of ["runs-text", "runs-tag"]) {
    $(id).addEventListener("input", () => { clearTimeout(typing); typing = setTimeout(loadRuns, 250); });
  }
  for (const id of ["runs-controller", "runs-outcome", "runs-since"]) $(id).addEventListener("change", loadRuns);
  $("runs-compare").addEventListener("click", () => compareRuns());
  $("rd-close").addEventListener("click", closeRun);
  $("rd-save").addEventListener("click", saveRun);
  $("rd-delete").addEventListener("click", deleteRun);
  $("rc-close").addEventListener("click", () => {
    R.compare = null;
    $("run-compare").hidden = true;
    if (comparePlot) { comparePlot.destroy(); comparePlot = null; }
  });
  $("rc-signal").addEventListener("change", buildComparePlot);
  $("rd-replay").addEventListener("click", () => {
    if (!R.open) return;
    replayCall("/api/replay", { id: R.open.id, speed: Number($("replay-speed").value) || 1, t_s: 0 });
  });
  $("replay-toggle").addEventListener("click", () => {
    const playing = R.replay && R.replay.state === "playing";
    replayCall(playing ? "/api/replay/pause" : "/api/replay/play", {});
  });
  const scrub = $("replay-scrub");
  scrub.addEventListener("input", () => { R.scrubbing = true; $("replay-time").textContent = `${Number(scrub.value).toFixed(1)} s`; });
  scrub.addEventListener("change", async () => {
    await replayCall("/api/replay/seek", { t_s: Number(scrub.value) });
    R.scrubbing = false;
  });
  $("replay-speed").addEventListener("change", (e) => replayCall("/api/replay/speed", { speed: Number(e.target.value) }));
  $("replay-stop").addEventListener("click", () => replayCall("/api/replay/stop", {}));
  new MutationObserver(rebuildPlots).observe(document.documentElement, { attributes: true, attributeFilter: ["data-theme"] });
  new ResizeObserver(resizePlots).observe($("runs"));
  loadRuns();
  ctx.api("GET", "/api/replay").then((r) => { if (r.ok) onReplay(r.data); });
  setInterval(() => { if (!document.hidden) loadRuns(); }, LIST_POLL_MS);
  const hooks = { state: R, plots: () => ({ ...detailPlots, compare: comparePlot }), load: loadRuns, open: openRun,
                  compare: compareRuns };
  if (window.prs3) window.prs3.runs = hooks;
  return { onReplay, loadRuns };
}
