// prs3 operator console: the Twin panel. "Try on twin" runs the trajectory of the Trajectory
// panel on the digital twin (POST /api/twin) with the law and gains of the Controller panel,
// from the robot's present sliders, and shows the prediction beside the last real run of the
// same trajectory; "Apply gains" and "Send for real" then use the ordinary commands
// (/api/controller, /api/gains, /api/trajectory). A gain sweep (POST /api/sweeps) searches a
// grid or a log-uniform random sample of one law's gains and ranks them by an objective.

const $ = (id) => document.getElementById(id);
const POLL_MS = 400;

const T = {
  job: null,         // GET /api/twin/{job} answer
  tried: null,       // {controller, gains, trajectory} of the job shown
  sweep: null,       // GET /api/sweeps/{id} answer
  sweepLaw: null,
  polls: 0,
};

let ctx = null;

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const fixed = (v, d) => (v == null || !Number.isFinite(v) ? "—" : v.toFixed(d));
const mm = (v) => (v == null ? null : v * 1e3);
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function fmtGain(v) {
  if (v == null || !Number.isFinite(v)) return "";
  const a = Math.abs(v);
  return a !== 0 && (a >= 1e6 || a < 1e-3) ? v.toExponential(3) : String(Number(v.toPrecision(6)));
}

/** The law and gains shown in the Controller panel (the proposed change). */
function proposed() {
  const controller = $("ctl-select").value;
  const gains = {};
  for (const input of document.querySelectorAll("#gains input[data-gain]")) {
    const v = Number(input.value);
    if (input.value.trim() === "" || !Number.isFinite(v)) throw new Error(`gain ${input.dataset.gain} must be a number`);
    gains[input.dataset.gain] = v;
  }
  return { controller, gains };
}

function mismatch() {
  const payload = Number($("twin-payload").value);
  const friction = Number($("twin-friction").value);
  if (!Number.isFinite(payload) || payload < 0) throw new Error("payload must be ≥ 0 kg");
  if (!Number.isFinite(friction) || friction < 0) throw new Error("friction factor must be ≥ 0");
  return { payload_kg: payload, friction_scale: friction };
}

// ---------------------------------------------------------------- one twin run
async function tryOnTwin() {
  const fb = $("fb-twin");
  let body;
  try {
    const p = proposed();
    body = { controller: p.controller, gains: p.gains, trajectory: ctx.trajectoryRequest(), mismatch: mismatch() };
  } catch (err) { ctx.feedback(fb, false, err.message); return; }
  $("twin-apply").disabled = true;
  $("twin-send").disabled = true;
  $("twin-result").textContent = "";
  $("twin-status").textContent = "starting the twin…";
  const r = await ctx.api("POST", "/api/twin", body);
  if (!r.ok) {
    $("twin-status").textContent = "";
    ctx.feedback(fb, false, `twin ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`);
    return;
  }
  T.tried = body;
  const id = r.data.job;
  for (;;) {
    const g = await ctx.api("GET", `/api/twin/${encodeURIComponent(id)}`);
    T.polls++;
    if (!g.ok) { ctx.feedback(fb, false, `twin ${id}: ${g.error}`); return; }
    T.job = g.data;
    const st = g.data.state;
    if (st === "done" || st === "failed") break;
    $("twin-status").textContent = st === "starting" ? "starting the twin's workers (the first time takes a few seconds)…"
      : `running on the twin (${st})…`;
    await sleep(POLL_MS);
  }
  renderTwin();
}

function figures(result) {
  // TwinResult.to_dict: errors (ErrorFigures), peak_volts, saturated_s, violations, speed
  return result && (result.errors || result.figures) ? (result.errors || result.figures) : null;
}

function renderTwin() {
  const job = T.job;
  const out = $("twin-result");
  out.textContent = "";
  if (!job) return;
  if (job.state === "failed") {
    $("twin-status").textContent = "";
    ctx.feedback($("fb-twin"), false, `the twin run failed: ${job.error}`);
    return;
  }
  const res = job.result || {};
  const f = figures(res);
  const real = job.last_real;
  const rf = real && real.errors;
  const speed = res.speed != null ? ` · ${fixed(res.speed, 0)}× real time` : "";
  $("twin-status").textContent = `twin: ${esc(job.controller)}${speed}` +
    (real ? ` · beside ${real.id} (${real.controller}, ${real.outcome})` : " · no real run of this trajectory yet");
  const cell = (v, ref, d) => {
    if (v == null || !Number.isFinite(v)) return "<td>—</td>";
    const cls = ref == null || !Number.isFinite(ref) ? "" : v < ref * 0.98 ? "better" : v > ref * 1.02 ? "worse" : "";
    return `<td class="${cls}">${v.toFixed(d)}</td>`;
  };
  let rows = "";
  for (let j = 0; j < 3; j++) {
    const a = f ? mm(f.rms[j]) : null, b = rf ? mm(rf.rms[j]) : null;
    rows += `<tr><td>RMS s${j + 1} [mm]</td>${cell(a, b, 3)}<td>${fixed(b, 3)}</td></tr>`;
  }
  for (let j = 0; j < 3; j++) {
    const a = f ? mm(f.max_abs[j]) : null, b = rf ? mm(rf.max_abs[j]) : null;
    rows += `<tr><td>max|e| s${j + 1} [mm]</td>${cell(a, b, 3)}<td>${fixed(b, 3)}</td></tr>`;
  }
  const pv = res.peak_volts != null ? res.peak_volts : f ? f.peak_volts : null;
  const sat = res.saturated_s != null ? res.saturated_s : f ? f.saturated_s : null;
  rows += `<tr><td>peak |V|</td>${cell(pv, rf ? rf.peak_volts : null, 2)}<td>${fixed(rf ? rf.peak_volts : null, 2)}</td></tr>`;
  rows += `<tr><td>saturated [s]</td>${cell(sat, rf ? rf.saturated_s : null, 3)}<td>${fixed(rf ? rf.saturated_s : null, 3)}</td></tr>`;
  const table = document.createElement("div");
  table.innerHTML = `<table class="figures"><thead><tr><th></th><th>twin</th><th>last real</th></tr></thead><tbody>${rows}</tbody></table>`;
  out.appendChild(table);
  const limits = res.violations || [];
  if (limits.length) {
    const ul = document.createElement("ul");
    ul.className = "limits";
    for (const v of limits) {
      const li = document.createElement("li");
      li.textContent = `t = ${fixed(v.t_s, 2)} s: ${v.message || v.limit}`;
      ul.appendChild(li);
    }
    out.appendChild(ul);
  } else {
    const p = document.createElement("p");
    p.className = "small-text better";
    p.textContent = "no limit hit on the twin";
    out.appendChild(p);
  }
  $("twin-apply").disabled = false;
  $("twin-send").disabled = false;
}

async function applyGains(controller, gains, fb) {
  const loop = ctx.state.status && ctx.state.status.loop;
  if (!loop || loop.controller !== controller) {
    const r = await ctx.command(fb, "/api/controller", { name: controller }, `switch to ${controller}`);
    if (!r.ok) return r;
  }
  const r = await ctx.command(fb, "/api/gains", { gains }, `gains of ${controller}`);
  ctx.pollStatus();
  return r;
}

// ---------------------------------------------------------------- sweep
function lawByName(name) { return (ctx.state.laws || []).find((l) => l.name === name); }

function fillSweepLaws() {
  const sel = $("sweep-law");
  if (sel.options.length || !(ctx.state.laws || []).length) return;
  for (const law of ctx.state.laws) {
    const o = document.createElement("option");
    o.value = law.name; o.textContent = law.name;
    sel.appendChild(o);
  }
  sel.value = $("ctl-select").value || ctx.state.laws[0].name;
  buildSweepGains();
}

function buildSweepGains() {
  const law = lawByName($("sweep-law").value);
  const random = $("sweep-mode").value === "random";
  $("sweep-col").textContent = random ? "low : high (empty: fixed)" : "values, comma separated (empty: fixed)";
  $("sweep-samples").disabled = !random;
  const body = $("sweep-gains");
  body.textContent = "";
  if (!law) return;
  law.gains.forEach((g, k) => {
    const tr = document.createElement("tr");
    const d = g.default;
    const value = k > 1 ? "" : random ? `${fmtGain(d / 4)}:${fmtGain(d * 4)}` : [0.5, 1, 2].map((m) => fmtGain(d * m)).join(", ");
    tr.innerHTML = `<td title="${esc(g.description || "")}">${esc(g.name)} <span class="unit">${esc(g.unit)}</span></td>` +
      `<td><input type="text" data-free-text data-sweep-gain="${esc(g.name)}" value="${esc(value)}"></td>`;
    body.appendChild(tr);
  });
}

function sweepBody() {
  const law = $("sweep-law").value;
  const random = $("sweep-mode").value === "random";
  const space = {};
  for (const input of document.querySelectorAll("#sweep-gains input[data-sweep-gain]")) {
    const raw = input.value.trim();
    if (!raw) continue;
    const name = input.dataset.sweepGain;
    if (random) {
      const parts = raw.split(":").map((x) => Number(x.trim()));
      if (parts.length !== 2 || !parts.every(Number.isFinite) || !(parts[0] > 0 && parts[1] > parts[0])) {
        throw new Error(`${name}: give low:high with 0 < low < high`);
      }
      space[name] = parts;
    } else {
      const vals = raw.split(",").map((x) => Number(x.trim()));
      if (!vals.length || !vals.every(Number.isFinite)) throw new Error(`${name}: give numbers separated by commas`);
      space[name] = vals;
    }
  }
  if (!Object.keys(space).length) throw new Error("give at least one gain to sweep");
  const body = { controller: law, trajectory: ctx.trajectoryRequest(), objective: $("sweep-objective").value,
                 seed: Math.max(0, Math.floor(Number($("sweep-seed").value) || 0)), mismatch: mismatch() };
  if (random) { body.random = space; body.samples = Math.max(1, Math.floor(Number($("sweep-samples").value) || 1)); }
  else body.grid = space;
  return body;
}

async function runSweep() {
  const fb = $("fb-twin");
  let body;
  try { body = sweepBody(); } catch (err) { ctx.feedback(fb, false, err.message); return; }
  $("sweep-apply").disabled = true;
  $("sweep-table").textContent = "";
  $("sweep-progress").hidden = false;
  $("sweep-bar").style.width = "0%";
  $("sweep-status").textContent = "starting the sweep…";
  const r = await ctx.api("POST", "/api/sweeps", body);
  if (!r.ok) {
    $("sweep-progress").hidden = true;
    $("sweep-status").textContent = "";
    ctx.feedback(fb, false, `sweep ${ctx.REASONS[r.status] || ""} (${r.status}): ${r.error}`);
    return;
  }
  T.sweepLaw = body.controller;
  const id = r.data.sweep;
  for (;;) {
    const g = await ctx.api("GET", `/api/sweeps/${encodeURIComponent(id)}`);
    if (!g.ok) { ctx.feedback(fb, false, `sweep ${id}: ${g.error}`); return; }
    T.sweep = g.data;
    const { state, done, total } = g.data;
    $("sweep-bar").style.width = total ? `${(100 * done) / total}%` : "0%";
    $("sweep-status").textContent = `${state}: ${done} / ${total || "?"} runs`;
    if (state === "done" || state === "failed") break;
    await sleep(POLL_MS);
  }
  renderSweep();
}

function rowGains(row) { return row.gains || {}; }
function rowValue(row) { return row.objective_value ?? row.value ?? row.objective; }

function renderSweep() {
  const sw = T.sweep;
  if (!sw) return;
  if (sw.state === "failed") { ctx.feedback($("fb-twin"), false, `the sweep failed: ${sw.error}`); return; }
  const res = sw.result || {};
  const rows = res.rows || res.ranked || [];
  const names = rows.length ? Object.keys(rowGains(rows[0])) : [];
  const objective = res.objective || "objective";
  // the objective in the page's units: an error in mm, volts in V, saturation in s
  const scale = res.objective_unit === "m" ? 1e3 : 1;
  const unit = res.objective_unit === "m" ? "mm" : res.objective_unit || "";
  const shown = (row) => { const v = rowValue(row); return v == null ? null : v * scale; };
  const head = `<tr><th>#</th>${names.map((n) => `<th>${esc(n)}</th>`).join("")}` +
    `<th>${esc(objective)}${unit ? ` [${esc(unit)}]` : ""}</th><th>RMS max [mm]</th></tr>`;
  const defaults = res.defaults || res.default || null;
  const sameGains = (a, b) => JSON.stringify(rowGains(a)) === JSON.stringify(rowGains(b));
  const body = rows.map((row, i) => {
    const g = rowGains(row);
    const f = row.errors || row.figures;
    const rms = f && f.rms ? Math.max(...f.rms) * 1e3 : null;
    const cls = i === 0 ? "best" : defaults && sameGains(row, defaults) ? "defaults" : "";
    return `<tr class="${cls}"><td>${i + 1}</td>${names.map((n) => `<td>${fmtGain(Array.isArray(g[n]) ? g[n][0] : g[n])}</td>`).join("")}` +
      `<td>${fixed(shown(row), 4)}</td><td>${fixed(rms, 3)}</td></tr>`;
  }).join("");
  $("sweep-table").innerHTML = `<thead>${head}</thead><tbody>${body}</tbody>`;
  const best = res.best || rows[0];
  $("sweep-apply").disabled = !best;
  const dv = defaults ? shown(defaults) : null;
  $("sweep-status").textContent = `done: ${rows.length} runs ranked by ${objective}` +
    (best ? ` · best ${fixed(shown(best), 4)} ${unit}` : "") + (dv != null ? ` · defaults ${fixed(dv, 4)} ${unit}` : "") +
    (sw.saved ? ` · saved as ${sw.saved}` : "");
}

async function applyBest() {
  const sw = T.sweep;
  const res = sw && sw.result;
  const best = res && (res.best || (res.rows || res.ranked || [])[0]);
  if (!best) return;
  const gains = {};
  for (const [k, v] of Object.entries(rowGains(best))) gains[k] = v;
  await applyGains(T.sweepLaw || sw.controller, gains, $("fb-twin"));
}

// ---------------------------------------------------------------- start
export function initTwin(context) {
  ctx = context;
  $("twin-try").addEventListener("click", tryOnTwin);
  $("twin-apply").addEventListener("click", () => {
    if (T.tried) applyGains(T.tried.controller, T.tried.gains, $("fb-twin"));
  });
  $("twin-send").addEventListener("click", () => {
    if (T.tried) ctx.command($("fb-twin"), "/api/trajectory", T.tried.trajectory, "trajectory (for real)");
  });
  $("sweep-law").addEventListener("change", buildSweepGains);
  $("sweep-mode").addEventListener("change", buildSweepGains);
  $("sweep-run").addEventListener("click", runSweep);
  $("sweep-apply").addEventListener("click", applyBest);
  $("sweep").addEventListener("toggle", fillSweepLaws);
  const wait = setInterval(() => { fillSweepLaws(); if ($("sweep-law").options.length) clearInterval(wait); }, 1000);
  if (window.prs3) window.prs3.twin = { state: T };
}
