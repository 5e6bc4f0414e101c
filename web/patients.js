// prs3 operator console: the Patients panel (ankle rehabilitation, issue 12). The list
// (GET /api/patients) shows each patient's foot, range of motion, speed limit, force threshold
// and number of visits; picking one shows its visits (GET /api/patients/{id}: the therapy logs)
// and the range-of-motion chart across them (GET /api/patients/{id}/chart.png). "Add a patient"
// stores a profile (POST /api/patients, the token; the console checks every field and the range
// against the robot's workspace, and says which field, unit and bound, or the largest reachable
// angle). Teach mode records a range while the operator jogs the foot slowly to each end with
// the Jog panel: Start (POST .../teach/start, token and lease), the ranges reached so far
// (GET .../teach), Stop and save (POST .../teach/stop {"save": true}: the ranges into the profile,
// after the workspace check) or Discard ({"save": false}). Angles in deg, as on the wire.

const $ = (id) => document.getElementById(id);
const TEACH_POLL_MS = 250;
const DIRECTIONS = ["dorsiflexion", "plantarflexion", "inversion", "eversion"];
const RANGE_KEYS = { dorsiflexion: "dorsi_deg", plantarflexion: "plantar_deg", inversion: "inversion_deg", eversion: "eversion_deg" };
const SHORT = { dorsiflexion: "dorsi", plantarflexion: "plantar", inversion: "inv.", eversion: "ev." };

const PT = {
  list: [],          // GET /api/patients .patients
  reachable: null,   // .reachable_deg {left|right: {direction: deg}}
  selected: "",      // the patient shown
  detail: null,      // GET /api/patients/{id}
  teach: null,       // newest GET .../teach
  charts: 0,         // cache-buster of the chart image
};

let ctx = null;
let teachTimer = null;

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const fixed = (v, d) => (v == null || !Number.isFinite(v) ? "—" : Number(v).toFixed(d));
const rangeText = (r) => DIRECTIONS.map((d) => `${SHORT[d]} ${fixed(r[RANGE_KEYS[d]], 1)}`).join(" · ");
const path = (id, rest = "") => `/api/patients/${encodeURIComponent(id)}${rest}`;

// ---------------------------------------------------------------- list and selection
async function loadPatients() {
  const r = await ctx.api("GET", "/api/patients");
  if (!r.ok) { ctx.feedback($("fb-patients"), false, `patients: ${r.error}`); return; }
  PT.list = r.data.patients || [];
  PT.reachable = r.data.reachable_deg || null;
  renderList();
  renderBounds();
  if (PT.selected && !PT.list.some((p) => p.id === PT.selected)) PT.selected = "";
  if (!PT.selected && PT.list.length) PT.selected = PT.list[0].id;
  $("pt-select").value = PT.selected;
  await showPatient();
}

function renderList() {
  const sel = $("pt-select");
  sel.textContent = "";
  for (const p of PT.list) {
    const o = document.createElement("option");
    o.value = p.id;
    o.textContent = `${p.name} (${p.id}, ${p.foot})`;
    sel.appendChild(o);
  }
  if (!PT.list.length) {
    const o = document.createElement("option");
    o.value = "";
    o.textContent = "no patients stored";
    sel.appendChild(o);
  }
  $("pt-count").textContent = `${PT.list.length} patient${PT.list.length === 1 ? "" : "s"}`;
}

async function showPatient() {
  const id = $("pt-select").value;
  PT.selected = id;
  const info = $("pt-info"), visits = $("pt-visits"), img = $("pt-chart");
  if (!id) {
    PT.detail = null; info.textContent = ""; visits.textContent = ""; img.hidden = true;
    $("pt-chart-note").textContent = "";
    renderTeach(null);
    return;
  }
  const r = await ctx.api("GET", path(id));
  if (!r.ok) { ctx.feedback($("fb-patients"), false, `patient ${id}: ${r.error}`); return; }
  PT.detail = r.data;
  const p = r.data.profile;
  const row = PT.list.find((x) => x.id === id);
  info.innerHTML = `<b>${esc(p.name)}</b> <span class="muted">${esc(p.foot)} foot · ${r.data.visits.length} visit${r.data.visits.length === 1 ? "" : "s"}</span><br>` +
    `<span class="muted">range [deg]</span> <span class="mono">${esc(rangeText(p.rom))}</span><br>` +
    `<span class="muted">max speed</span> <span class="mono">${fixed(p.max_speed_dps, 1)} deg/s</span> · ` +
    `<span class="muted">force threshold</span> <span class="mono">${fixed(p.force_threshold_n, 0)} N</span>` +
    (p.heave_m != null ? ` · <span class="muted">heave</span> <span class="mono">${fixed(p.heave_m * 1e3, 0)} mm</span>` : "") +
    (p.notes ? `<br><span class="muted">${esc(p.notes)}</span>` : "");
  if (row) row.visits = r.data.visits.length;
  renderVisits(r.data.visits);
  showChart(id, r.data.visits.length);
  await pollTeach();
}

function renderVisits(list) {
  const el = $("pt-visits");
  if (!list.length) { el.innerHTML = `<p class="muted small-text">no visits yet (an ankle script that names the patient adds one per run)</p>`; return; }
  const head = `<thead><tr><th>visit</th><th>reps</th>${DIRECTIONS.map((d) => `<th>${SHORT[d]}</th>`).join("")}` +
    `<th>peak <span class="unit">N</span></th></tr></thead>`;
  const rows = list.map((v, i) => ({ v, i })).reverse().map(({ v, i }) =>
    `<tr title="${esc(`${v.exercise} · ${v.when} · ${fixed(v.duration_s, 0)} s${v.stopped ? ` · stopped: ${v.stopped}` : ""}`)}">` +
    `<td>${i + 1} · ${esc(String(v.when || "").slice(5, 10))}</td>` +
    `<td>${v.repetitions_done}/${v.repetitions_planned}</td>` +
    DIRECTIONS.map((d) => `<td>${fixed((v.range_reached_deg || {})[d], 1)}</td>`).join("") +
    `<td>${fixed(v.peak_force_n, 0)}</td></tr>`).join("");
  el.innerHTML = `<p class="muted small-text">range reached per direction [deg], newest first</p>` +
    `<table class="figures">${head}<tbody>${rows}</tbody></table>`;
}

function showChart(id, visits) {
  const img = $("pt-chart");
  const note = $("pt-chart-note");
  if (!visits) { img.hidden = true; img.removeAttribute("src"); note.textContent = "no visits to chart yet"; return; }
  note.textContent = "";
  img.hidden = false;
  img.alt = `range of motion of ${id} across ${visits} visits`;
  // patient data needs the token (an <img src> cannot send it): fetch the PNG, show it as a blob
  const n = ++PT.charts;
  fetch(path(id, "/chart.png"), { headers: { Authorization: "Bearer " + (ctx.state.token || "") }, cache: "no-store" })
    .then((r) => (r.ok ? r.blob() : Promise.reject(new Error(`HTTP ${r.status}`))))
    .then((blob) => {
      if (n !== PT.charts) return;  // a newer chart was asked for meanwhile
      if (img.src.startsWith("blob:")) URL.revokeObjectURL(img.src);
      img.src = URL.createObjectURL(blob);
    })
    .catch((err) => { img.hidden = true; note.textContent = `no chart (${err.message})`; });
}

// ---------------------------------------------------------------- add a patient
function renderBounds() {
  const foot = $("pt-foot").value;
  const reach = PT.reachable && PT.reachable[foot];
  for (const d of DIRECTIONS) {
    const input = $(`pt-${RANGE_KEYS[d]}`);
    input.title = reach ? `largest reachable ${d} of a ${foot} foot at the home heave: ${fixed(reach[d], 1)} deg` : "";
    input.max = reach ? String(reach[d]) : "60";
  }
}

function formBody() {
  const body = { id: $("pt-id").value.trim(), name: $("pt-name").value.trim(), foot: $("pt-foot").value,
                 replace: $("pt-replace").checked };
  const number = (id) => { const raw = $(id).value.trim(); return raw === "" ? null : Number(raw); };
  for (const key of Object.values(RANGE_KEYS)) body[key] = number(`pt-${key}`);
  for (const [key, id] of [["max_speed_dps", "pt-speed"], ["force_threshold_n", "pt-threshold"]]) {
    const v = number(id);
    if (v != null) body[key] = v;
  }
  const notes = $("pt-notes").value.trim();
  if (notes) body.notes = notes;
  if (!body.name) delete body.name;
  return body;
}

async function addPatient() {
  const fb = $("fb-patients");
  const body = formBody();
  if (!body.id) { ctx.feedback(fb, false, "id: give the patient an id (A-Z a-z 0-9 _ -)"); return; }
  const r = await ctx.api("POST", "/api/patients", body);
  if (!r.ok) {
    const why = ctx.REASONS[r.status] ? `${ctx.REASONS[r.status]} (${r.status})` : `HTTP ${r.status}`;
    ctx.feedback(fb, false, `add ${why}: ${r.error}`);
    return;
  }
  ctx.feedback(fb, true, `${r.data.replaced ? "replaced" : "added"} patient ${body.id}`);
  PT.selected = body.id;
  await loadPatients();
}

function fillForm() {
  const p = PT.detail && PT.detail.profile;
  if (!p) return;
  $("pt-id").value = p.id; $("pt-name").value = p.name; $("pt-foot").value = p.foot;
  for (const key of Object.values(RANGE_KEYS)) $(`pt-${key}`).value = p.rom[key];
  $("pt-speed").value = p.max_speed_dps; $("pt-threshold").value = p.force_threshold_n;
  $("pt-notes").value = p.notes || ""; $("pt-replace").checked = true;
  $("pt-add").open = true;
  renderBounds();
}

// ---------------------------------------------------------------- teach mode
function renderTeach(t) {
  PT.teach = t;
  const el = $("pt-teach-status");
  const table = $("pt-teach-ranges");
  const recording = !!t && t.state === "recording";
  $("pt-teach-start").disabled = !PT.selected || recording;
  $("pt-teach-save").disabled = !recording && !(t && t.state === "stopped");
  $("pt-teach-discard").disabled = !recording;
  if (!t || t.state === "idle") {
    el.textContent = PT.selected ? "not recording: Start, then jog the foot slowly to each end with the Jog panel" : "";
    table.textContent = "";
    return;
  }
  const profile = PT.detail && PT.detail.profile;
  const words = { recording: "recording", stopped: "stopped (not saved)", saved: "saved into the profile" }[t.state] || t.state;
  const fast = t.fast_samples ? ` · ${t.fast_samples} too fast (> ${fixed(t.slow_dps, 1)} deg/s): jog slower` : "";
  el.textContent = `${words} · ${t.samples} samples · ${fixed(t.elapsed_s, 0)} s · peak ${fixed(t.peak_speed_dps, 1)} deg/s${fast}` +
    (t.reason && t.state !== "saved" ? ` · ${t.reason}` : "");
  el.dataset.fast = t.fast_samples ? "1" : "";
  const rows = DIRECTIONS.map((d) => `<tr><td>${d}</td><td>${fixed(t.reached_deg[d], 2)}</td>` +
    `<td>${profile ? fixed(profile.rom[RANGE_KEYS[d]], 1) : "—"}</td></tr>`).join("");
  table.innerHTML = `<table class="figures"><thead><tr><th>direction</th><th>reached <span class="unit">deg</span></th>` +
    `<th>profile <span class="unit">deg</span></th></tr></thead><tbody>${rows}</tbody></table>`;
}

async function pollTeach() {
  clearTimeout(teachTimer);
  const id = PT.selected;
  if (!id) { renderTeach(null); return; }
  const r = await ctx.api("GET", path(id, "/teach"));
  if (id !== PT.selected) return;
  if (r.ok) renderTeach(r.data);
  if (r.ok && r.data.state === "recording") teachTimer = setTimeout(pollTeach, TEACH_POLL_MS);
}

async function teachStart() {
  if (!PT.selected) return;
  const slow = Number($("pt-slow").value);
  if (!Number.isFinite(slow) || slow <= 0 || slow > 120) {
    ctx.feedback($("fb-teach"), false, "slow jog must be a number in (0, 120] deg/s");
    return;
  }
  const r = await ctx.command($("fb-teach"), path(PT.selected, "/teach/start"), { slow_dps: slow }, "teach");
  if (r.ok) {
    const angle = $("jog-angle-speed");
    if (angle && Number(angle.value) > slow) angle.value = String(slow);  // the Jog panel jogs slowly enough
    renderTeach(r.data);
    await pollTeach();
  }
}

async function teachStop(save) {
  if (!PT.selected) return;
  const r = await ctx.command($("fb-teach"), path(PT.selected, "/teach/stop"), { save }, save ? "save range" : "discard");
  if (r.ok) {
    renderTeach(r.data);
    const saved = save && r.data.saved ? `saved ${(r.data.directions || []).join(", ")} into ${PT.selected}'s profile` : "";
    if (saved || r.data.warning) ctx.feedback($("fb-teach"), true, [saved, r.data.warning].filter(Boolean).join(" · "));
    if (save) await loadPatients();
  } else {
    await pollTeach();
  }
}

// ---------------------------------------------------------------- start
export function initPatients(context) {
  ctx = context;
  $("pt-select").addEventListener("change", showPatient);
  $("pt-refresh").addEventListener("click", loadPatients);
  $("pt-save").addEventListener("click", addPatient);
  $("pt-edit").addEventListener("click", fillForm);
  $("pt-foot").addEventListener("change", renderBounds);
  $("pt-chart").addEventListener("error", () => { $("pt-chart").hidden = true; $("pt-chart-note").textContent = "no chart (no visits)"; });
  $("pt-teach-start").addEventListener("click", teachStart);
  $("pt-teach-save").addEventListener("click", () => teachStop(true));
  $("pt-teach-discard").addEventListener("click", () => teachStop(false));
  loadPatients();
  const hooks = { state: PT, load: loadPatients, show: showPatient, teach: pollTeach };
  if (window.prs3) window.prs3.patients = hooks;
  return hooks;
}
