// Persona's web page: plain JavaScript against the public API (no build step, no libraries).
"use strict";

const $ = (sel) => document.querySelector(sel);
const PAGE_SIZE = 10;
const REFRESH_MS = 5000;
const TERMINAL = ["succeeded", "failed", "cancelled"];

const state = {
  key: sessionStorage.getItem("persona.key") || "",
  // Bumped on every sign-in and sign-out: answers that arrive for an earlier key are dropped,
  // so a slow response can never paint the previous account's data onto the screen.
  generation: 0,
  account: null,
  driver: "", // the driver chosen in the drivers table (filters the demonstrations)
  drivers: [], // every driver (up to 1000), for names and drop-downs
  pages: { drivers: 0, demos: 0, jobs: 0, controllers: 0, evaluations: 0, runs: 0 },
  scenarios: {},
  geometry: {},
  session: null,
  ws: null,
  keys: new Set(),
  lane: 0,
  lastCommand: "",
  pad: { index: null, lane: 0 },
  previous: {}, // nearby vehicles' last positions, to draw them heading the right way
  live: null, // the training job followed over its event stream
  result: null, // the evaluation or run shown on the results tab
  blobUrls: [],
  refreshes: 0, // periodic refreshes done: what a test waits for instead of sleeping 5 s
};

class Stale extends Error {}
class ApiError extends Error {
  constructor(status, code, detail) {
    super(detail ? `${code}: ${detail}` : code);
    this.status = status;
    this.code = code;
  }
}

function detailText(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail.map((e) => (e && e.msg ? `${(e.loc || []).join(".")}: ${e.msg}` : JSON.stringify(e))).join("; ");
  }
  return JSON.stringify(detail);
}

async function fetchAuthed(method, path, { json, body, headers, signal } = {}) {
  const generation = state.generation;
  const all = { Authorization: `Bearer ${state.key}`, ...(headers || {}) };
  if (json !== undefined) { all["Content-Type"] = "application/json"; body = JSON.stringify(json); }
  let res;
  try { res = await fetch(path, { method, headers: all, body, signal }); }
  catch (e) {
    if (e.name === "AbortError") throw new Stale();
    throw new ApiError(0, "unreachable", "the service did not answer; is `persona serve` running?");
  }
  if (generation !== state.generation) throw new Stale();
  if (!res.ok) {
    const data = await res.json().catch(() => ({}));
    const error = new ApiError(res.status, data.error || `HTTP ${res.status}`, detailText(data.detail));
    if (res.status === 401) refused(error);
    throw error;
  }
  return res;
}

async function api(method, path, options) {
  const res = await fetchAuthed(method, path, options);
  if (res.status === 204) return null;
  const data = await res.json().catch(() => ({}));
  return data;
}

// Messages ------------------------------------------------------------------------------------

function say(target, text, kind = "") {
  const el = typeof target === "string" ? $(target) : target;
  el.textContent = text;
  el.classList.toggle("error", kind === "error");
}

function fail(target, error) {
  if (error instanceof Stale) return;
  say(target, error.message || String(error), "error");
}

// Tables, pagers and drop-downs --------------------------------------------------------------

function cell(row, text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  row.appendChild(td);
  return td;
}

function actionButton(td, label, aria, onClick) {
  const button = document.createElement("button");
  button.type = "button"; button.className = "link"; button.textContent = label;
  button.setAttribute("aria-label", aria);
  button.addEventListener("click", onClick);
  td.appendChild(button);
  return button;
}

function renderPager(name, count, reload) {
  const el = document.querySelector(`.pager[data-list="${name}"]`);
  if (!changed(el, [count, state.pages[name]])) return;
  el.replaceChildren();
  const offset = state.pages[name] * PAGE_SIZE;
  if (offset > 0 && offset >= count) { state.pages[name] = Math.max(0, Math.ceil(count / PAGE_SIZE) - 1); reload(); return; }
  if (count <= PAGE_SIZE && offset === 0) { if (count === 0) el.textContent = "none yet"; return; }
  const text = document.createElement("span");
  text.textContent = `${offset + 1}–${Math.min(count, offset + PAGE_SIZE)} of ${count}`;
  const prev = document.createElement("button"); prev.type = "button"; prev.textContent = "‹ Previous";
  prev.setAttribute("aria-label", `previous page of ${name}`); prev.disabled = offset === 0;
  prev.addEventListener("click", () => { state.pages[name] -= 1; reload(); });
  const next = document.createElement("button"); next.type = "button"; next.textContent = "Next ›";
  next.setAttribute("aria-label", `next page of ${name}`); next.disabled = offset + PAGE_SIZE >= count;
  next.addEventListener("click", () => { state.pages[name] += 1; reload(); });
  el.append(prev, text, next);
}

// Rebuilds an element only when what it shows changed: the periodic refresh would otherwise
// take the keyboard focus away from a button in a table every five seconds.
function changed(el, data) {
  const signature = JSON.stringify(data);
  if (el.dataset.signature === signature) return false;
  el.dataset.signature = signature;
  return true;
}

// When a table is rebuilt under the keyboard focus, the focus returns to the same button of
// the same row (by its id), instead of falling back to the page's start.
function focusMemo(tbody) {
  const active = document.activeElement;
  const row = active && tbody.contains(active) ? active.closest("tr") : null;
  if (!row) return () => {};
  const index = [...row.querySelectorAll("button")].indexOf(active), id = row.dataset.id;
  return () => {
    const again = [...tbody.querySelectorAll("tr")].find((tr) => tr.dataset.id === id);
    const button = again && again.querySelectorAll("button")[index];
    if (button) button.focus();
  };
}

function page(name) { return `offset=${state.pages[name] * PAGE_SIZE}&limit=${PAGE_SIZE}`; }

// Rebuilds a drop-down only when its options changed, and keeps what was chosen: the page's
// periodic refresh used to reset the driver to "(no driver)" and lose the recording.
function fillSelect(select, items, placeholder) {
  const signature = JSON.stringify([placeholder, items]);
  if (select.dataset.signature === signature) return;
  const chosen = new Set([...select.selectedOptions].map((o) => o.value).filter(Boolean));
  const remembered = select.dataset.remember ? sessionStorage.getItem(select.dataset.remember) : null;
  if (remembered && !select.dataset.signature) chosen.add(remembered);
  select.replaceChildren();
  if (placeholder !== undefined) select.appendChild(new Option(placeholder, ""));
  items.forEach(({ value, label }) => {
    const option = new Option(label, value);
    option.selected = chosen.has(value);
    select.appendChild(option);
  });
  select.dataset.signature = signature;
}

function driverName(id) { const d = state.drivers.find((x) => x.id === id); return d ? d.name : id; }
function fmt(value, digits = 3) {
  if (value == null) return "–";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : value.toPrecision(digits);
  if (typeof value === "boolean") return value ? "yes" : "no";
  return String(value);
}
function percent(job) { return `${Math.round((job.progress || 0) * 100)} %`; }
function when(iso) { return iso ? new Date(iso).toLocaleTimeString() : ""; }

// Signing in and out ------------------------------------------------------------------------

function clearScreen(forget = true) {
  state.generation += 1;
  stopSession(true);
  if (state.live) state.live.abort.abort();
  if (state.result) clearInterval(state.result.timer);
  state.live = null; state.result = null; state.account = null; state.driver = ""; state.drivers = [];
  state.geometry = {}; state.scenarios = {};
  Object.keys(state.pages).forEach((k) => { state.pages[k] = 0; });
  document.querySelectorAll("tbody").forEach((t) => { t.replaceChildren(); delete t.dataset.signature; });
  document.querySelectorAll(".pager").forEach((p) => { p.replaceChildren(); delete p.dataset.signature; });
  document.querySelectorAll("select").forEach((s) => {
    delete s.dataset.signature;
    if (["session-rate", "train-algorithm", "eval-loop"].includes(s.id)) return;
    s.replaceChildren();
    if (s.id === "session-driver") s.appendChild(new Option("(no driver)", ""));
  });
  document.querySelectorAll("canvas").forEach((c) => c.getContext("2d").clearRect(0, 0, c.width, c.height));
  document.querySelectorAll("#readout dd").forEach((d) => { d.textContent = "–"; });
  document.querySelectorAll(".message").forEach((m) => say(m, ""));
  ["#job-live", "#controller-detail", "#result-progress", "#result-warning", "#result-more"].forEach((s) => { $(s).hidden = true; });
  $("#result-plots").replaceChildren(); $("#result-files").replaceChildren();
  say("#result-status", "Open an evaluation or a run."); $("#result-title").textContent = "Result";
  $("#demos-filter").textContent = ""; say("#demo-plot-note", "Choose “plot” on a demonstration.");
  state.blobUrls.forEach((u) => URL.revokeObjectURL(u)); state.blobUrls = [];
  if (forget) ["persona.driver", "persona.session-driver", "persona.train-driver"].forEach((k) => sessionStorage.removeItem(k));
}

function refused(error) {
  if (!state.key) return;
  clearScreen();
  state.key = ""; sessionStorage.removeItem("persona.key");
  $("#sign-out").hidden = true;
  say("#whoami", "not signed in");
  $("#api-key").value = "";
  say("#status", `That key was refused (${error.message}); nothing is shown until a valid key signs in.`, "error");
}

// ``forget`` is false when a reload signs in again with the stored key: the choices made
// before the reload (driver, scenario) are kept.
async function signIn(key, forget = true) {
  clearScreen(forget);
  state.key = key;
  say("#status", "signing in…");
  let me;
  try { me = await api("GET", "/v1/me"); }
  catch (e) { if (!(e instanceof Stale) && e.status !== 401) { fail("#status", e); } return; }
  sessionStorage.setItem("persona.key", key);
  state.account = me.account;
  say("#whoami", `signed in as ${me.account.name}${me.account.is_admin ? " (admin)" : ""}`);
  $("#sign-out").hidden = false; $("#api-key").value = "";
  say("#status", "");
  await refreshAll();
}

function signOut() {
  clearScreen();
  state.key = ""; sessionStorage.removeItem("persona.key");
  $("#sign-out").hidden = true; say("#whoami", "not signed in"); say("#status", "signed out");
}

// Loading the lists ---------------------------------------------------------------------------

async function refreshAll() {
  if (!state.key || !state.account) return;
  try {
    await Promise.all([loadDrivers(), loadDemos(), loadPickers(), loadJobs(), loadControllers(),
      loadEvaluations(), loadRuns(), loadScenarios()]);
  } catch (e) { fail("#status", e); }
}

async function loadDrivers() {
  const [all, shown] = await Promise.all([
    api("GET", "/v1/drivers?limit=1000"), api("GET", `/v1/drivers?${page("drivers")}`)]);
  state.drivers = all.data;
  const items = all.data.map((d) => ({ value: d.id, label: d.name }));
  fillSelect($("#session-driver"), items, "(no driver)");
  fillSelect($("#train-driver"), items, "(choose a driver)");
  if (state.driver && !$("#train-driver").value) { $("#train-driver").value = state.driver; }
  renderPager("drivers", shown.count, () => loadDrivers().catch((e) => fail("#status", e)));
  const tbody = $("#drivers tbody");
  if (!changed(tbody, [shown.data, state.driver])) { paintDriverCounts(); return; }
  const refocus = focusMemo(tbody);
  tbody.replaceChildren();
  shown.data.forEach((d) => {
    const tr = document.createElement("tr"); tr.dataset.id = d.id;
    if (d.id === state.driver) tr.classList.add("selected");
    cell(tr, d.name); cell(tr, d.id, "id"); tr.appendChild(document.createElement("td")).className = "count";
    const actions = cell(tr, "", "actions");
    const chosen = d.id === state.driver;
    actionButton(actions, chosen ? "show all drivers" : "choose", chosen
      ? "show the demonstrations of every driver" : `choose ${d.name}: show its demonstrations, upload for it`,
    () => chooseDriver(chosen ? "" : d.id));
    tbody.appendChild(tr);
  });
  refocus();
  paintDriverCounts();
}

function chooseDriver(id) {
  state.driver = id; state.pages.demos = 0;
  if (id) {
    sessionStorage.setItem("persona.driver", id);
    $("#train-driver").value = id; onTrainDriver();
  } else sessionStorage.removeItem("persona.driver");
  loadDrivers().catch((e) => fail("#status", e));
  loadDemos().catch((e) => fail("#status", e));
}

async function loadDemos() {
  const filter = state.driver ? `&driver_id=${encodeURIComponent(state.driver)}` : "";
  const demos = await api("GET", `/v1/demonstrations?${page("demos")}${filter}`);
  $("#demos-filter").textContent = state.driver ? `of ${driverName(state.driver)}` : "of every driver";
  $("#upload-driver").textContent = state.driver ? driverName(state.driver) : "the chosen driver (none chosen yet)";
  renderPager("demos", demos.count, () => loadDemos().catch((e) => fail("#status", e)));
  const tbody = $("#demos tbody");
  if (!changed(tbody, demos.data)) return;
  const refocus = focusMemo(tbody);
  tbody.replaceChildren();
  demos.data.forEach((d) => {
    const tr = document.createElement("tr"); tr.dataset.id = d.id;
    cell(tr, d.name || "(unnamed)"); cell(tr, d.id, "id"); cell(tr, d.source); cell(tr, String(d.rows));
    cell(tr, d.duration_s.toFixed(1));
    const actions = cell(tr, "", "actions");
    actionButton(actions, "plot", `plot ${d.name || d.id}`, () => plotDemo(d));
    actionButton(actions, "csv", `download ${d.name || d.id} as CSV`, () => downloadDemo(d));
    tbody.appendChild(tr);
  });
  refocus();
}

// Every demonstration (up to the API's page bound of 1000) feeds the pickers and the counts.
async function loadPickers() {
  const demos = await api("GET", "/v1/demonstrations?limit=1000");
  state.allDemos = demos.data;
  paintDriverCounts();
  onTrainDriver();
  fillSelect($("#eval-demos"), demos.data.map((d) => ({
    value: d.id, label: `${driverName(d.driver_id)} · ${d.name || d.id} (${d.duration_s.toFixed(0)} s)` })));
}

function paintDriverCounts() {
  const counts = {};
  (state.allDemos || []).forEach((d) => { counts[d.driver_id] = (counts[d.driver_id] || 0) + 1; });
  document.querySelectorAll("#drivers tbody tr").forEach((tr) => { tr.querySelector(".count").textContent = String(counts[tr.dataset.id] || 0); });
}

function onTrainDriver() {
  const driver = $("#train-driver").value;
  if (driver) sessionStorage.setItem("persona.train-driver", driver);
  const own = (state.allDemos || []).filter((d) => d.driver_id === driver);
  fillSelect($("#train-demos"), own.map((d) => ({ value: d.id, label: `${d.name || d.id} · ${d.rows} rows, ${d.duration_s.toFixed(0)} s` })));
}

async function loadScenarios() {
  if (Object.keys(state.scenarios).length) return;
  const scenarios = await api("GET", "/v1/scenarios");
  scenarios.data.forEach((s) => { state.scenarios[s.name] = s; });
  const items = scenarios.data.map((s) => ({ value: s.name, label: s.name }));
  fillSelect($("#scenario"), items); fillSelect($("#run-scenario"), items);
  if (state.scenarios.ring_road && !sessionStorage.getItem("persona.scenario")) $("#run-scenario").value = "ring_road";
  const remembered = sessionStorage.getItem("persona.scenario");
  if (remembered && state.scenarios[remembered]) $("#scenario").value = remembered;
  previewScenario();
}

async function loadJobs() {
  const jobs = await api("GET", `/v1/jobs?${page("jobs")}`);
  const tbody = $("#jobs tbody");
  renderPager("jobs", jobs.count, () => loadJobs().catch((e) => fail("#status", e)));
  if (!changed(tbody, [jobs.data.map((j) => [j.id, j.status, j.progress, j.loss]), state.live && state.live.id])) return;
  const refocus = focusMemo(tbody);
  tbody.replaceChildren();
  jobs.data.forEach((j) => {
    const tr = document.createElement("tr"); tr.dataset.id = j.id;
    if (state.live && state.live.id === j.id) tr.classList.add("selected");
    cell(tr, `${j.kind}${j.request && j.request.algorithm ? " " + j.request.algorithm : ""}`);
    cell(tr, j.status); cell(tr, percent(j)); cell(tr, j.loss == null ? "" : Number(j.loss).toPrecision(3));
    const actions = cell(tr, "", "actions");
    actionButton(actions, "open", `open ${j.kind} job ${j.id}`, () => openJob(j));
    tbody.appendChild(tr);
  });
  refocus();
}

function openJob(job) {
  if (job.kind === "evaluate" || job.kind === "run") { selectTab("tab-results"); openResult(job.id); }
  else followJob(job.id);
}

async function loadControllers() {
  const [shown, all] = await Promise.all([
    api("GET", `/v1/controllers?${page("controllers")}`), api("GET", "/v1/controllers?limit=1000")]);
  renderPager("controllers", shown.count, () => loadControllers().catch((e) => fail("#status", e)));
  const items = all.data.map((c) => ({ value: c.id, label: `${c.algorithm} · ${driverName(c.driver_id)} · ${c.id}` }));
  fillSelect($("#eval-controllers"), items);
  fillSelect($("#run-controller"), items, "(choose a controller)");
  const tbody = $("#controllers tbody");
  if (!changed(tbody, [shown.data, state.controller])) return;
  const refocus = focusMemo(tbody);
  tbody.replaceChildren();
  shown.data.forEach((c) => {
    const tr = document.createElement("tr"); tr.dataset.id = c.id;
    if (state.controller === c.id) tr.classList.add("selected");
    cell(tr, c.algorithm); cell(tr, driverName(c.driver_id)); cell(tr, c.id, "id"); cell(tr, c.current ? "✓ drives" : "");
    const actions = cell(tr, "", "actions");
    actionButton(actions, "details", `details of controller ${c.id}`, () => openController(c.id));
    tbody.appendChild(tr);
  });
  refocus();
}

async function loadEvaluations() {
  const jobs = await api("GET", `/v1/jobs?kind=evaluate&${page("evaluations")}`);
  fillResults("evaluations", jobs, (j) => `${(j.request.controller_ids || []).length} on ${(j.request.demonstration_ids || []).length} demo(s)`, loadEvaluations);
}

async function loadRuns() {
  const jobs = await api("GET", `/v1/runs?${page("runs")}`);
  fillResults("runs", jobs, (j) => `${j.request.scenario} · ${j.request.duration_s} s`, loadRuns);
}

function fillResults(name, jobs, describe, reload) {
  const tbody = $(`#${name} tbody`);
  renderPager(name, jobs.count, () => reload().catch((e) => fail("#status", e)));
  if (!changed(tbody, [jobs.data.map((j) => [j.id, j.status, j.progress]), state.result && state.result.id])) return;
  const refocus = focusMemo(tbody);
  tbody.replaceChildren();
  jobs.data.forEach((j) => {
    const tr = document.createElement("tr"); tr.dataset.id = j.id;
    if (state.result && state.result.id === j.id) tr.classList.add("selected");
    cell(tr, describe(j)); cell(tr, j.status); cell(tr, percent(j)); cell(tr, when(j.created_at));
    const actions = cell(tr, "", "actions");
    actionButton(actions, "open", `open ${j.kind} ${j.id}`, () => openResult(j.id));
    tbody.appendChild(tr);
  });
  refocus();
}

// Demonstrations: plot, download, upload ----------------------------------------------------

async function downloadDemo(demo) {
  try {
    const res = await fetchAuthed("GET", `/v1/demonstrations/${demo.id}/download?format=csv`);
    saveBlob(await res.blob(), `${demo.id}.csv`);
  } catch (e) { fail("#status", e); }
}

function saveBlob(blob, filename) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a"); a.href = url; a.download = filename; a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

function parseCsv(text) {
  const lines = text.trim().split(/\r?\n/);
  const header = lines.shift().split(",");
  const columns = Object.fromEntries(header.map((h) => [h, []]));
  lines.forEach((line) => {
    const values = line.split(",");
    header.forEach((h, i) => { const v = values[i]; columns[h].push(v === "" || v === undefined ? NaN : Number(v)); });
  });
  return columns;
}

async function plotDemo(demo) {
  say("#demo-plot-note", "loading…");
  try {
    const res = await fetchAuthed("GET", `/v1/demonstrations/${demo.id}/download?format=csv`);
    const columns = parseCsv(await res.text());
    const t = columns.t || columns.speed.map((_, i) => i * 0.1);
    const canvas = $("#demo-plot"), ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    const panels = [["speed", "m/s", "#2f6fde"], ["gap", "m", "#d9822b"], ["accel", "m/s²", "#2a9d5c"]];
    const h = canvas.height / panels.length;
    panels.forEach(([name, unit, color], i) => {
      linePlot(ctx, { x: 0, y: i * h, w: canvas.width, h }, t, columns[name] || [], {
        label: `${name} [${unit}]`, color, xLabel: i === panels.length - 1 ? "t [s]" : "" });
    });
    $("#demo-plot-title").textContent = `Speed, gap and acceleration: ${demo.name || demo.id}`;
    const free = (columns.gap || []).filter((g) => Number.isNaN(g)).length;
    say("#demo-plot-note", `${demo.rows} rows, ${demo.duration_s.toFixed(1)} s${free ? `; no leader in ${free} rows (gap not drawn)` : ""}`);
  } catch (e) { fail("#demo-plot-note", e); }
}

// One panel of a line plot: axes, a few round ticks, the line (gaps where a value is missing).
function linePlot(ctx, box, xs, ys, { label, color, xLabel, empty = "no data" }) {
  const left = box.x + 58, right = box.x + box.w - 12, top = box.y + 18, bottom = box.y + box.h - (xLabel ? 30 : 14);
  const finite = ys.filter((v) => Number.isFinite(v));
  ctx.save();
  ctx.font = "12px system-ui, sans-serif"; ctx.fillStyle = "#1d2330";
  ctx.fillText(label, left, box.y + 13);
  if (!finite.length || xs.length < 2) { ctx.fillStyle = "#6b7385"; ctx.fillText(empty, left + 4, (top + bottom) / 2); ctx.restore(); return; }
  let [lo, hi] = range(finite);
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const x0 = xs[0], x1 = xs[xs.length - 1] === x0 ? x0 + 1 : xs[xs.length - 1];
  const px = (x) => left + (x - x0) / (x1 - x0) * (right - left);
  const py = (y) => bottom - (y - lo) / (hi - lo) * (bottom - top);
  ctx.strokeStyle = "#d5d9e2"; ctx.fillStyle = "#5f6779"; ctx.lineWidth = 1; ctx.textAlign = "right";
  niceTicks(lo, hi, 4).forEach((v) => {
    ctx.beginPath(); ctx.moveTo(left, py(v)); ctx.lineTo(right, py(v)); ctx.stroke();
    ctx.fillText(fmtTick(v), left - 6, py(v) + 4);
  });
  ctx.textAlign = "center";
  if (xLabel) {
    niceTicks(x0, x1, 8).forEach((v) => ctx.fillText(fmtTick(v), px(v), bottom + 14));
    ctx.fillText(xLabel, (left + right) / 2, bottom + 27);
  }
  ctx.strokeStyle = "#8a93a6"; ctx.strokeRect(left, top, right - left, bottom - top);
  ctx.strokeStyle = color; ctx.lineWidth = 1.6; ctx.beginPath();
  let pen = false;
  xs.forEach((x, i) => {
    const y = ys[i];
    if (!Number.isFinite(y)) { pen = false; return; }
    if (pen) ctx.lineTo(px(x), py(y)); else { ctx.moveTo(px(x), py(y)); pen = true; }
  });
  ctx.stroke();
  ctx.restore();
}

// Math.min(...values) overflows the call stack on a long demonstration; a loop does not.
function range(values) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) { if (v < lo) lo = v; if (v > hi) hi = v; }
  return [lo, hi];
}

function niceTicks(lo, hi, count) {
  const raw = (hi - lo) / count, mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || 10 * mag;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) ticks.push(Math.abs(v) < 1e-12 ? 0 : v);
  return ticks;
}
function fmtTick(v) { return Math.abs(v) >= 1000 || Number.isInteger(v) ? String(Math.round(v)) : v.toPrecision(2); }

async function upload(ev) {
  ev.preventDefault();
  const file = $("#upload-file").files[0];
  const driver = state.driver;
  if (!driver) { say("#upload-message", "Choose a driver first (“choose” in the drivers table): the file is stored for that driver.", "error"); return; }
  if (!file) { say("#upload-message", "Choose a CSV or Parquet file.", "error"); return; }
  const parquet = /\.parquet$/i.test(file.name);
  const name = $("#upload-name").value.trim() || file.name;
  say("#upload-message", `uploading ${file.name}…`);
  try {
    const demo = await api("POST", `/v1/drivers/${driver}/demonstrations?format=${parquet ? "parquet" : "csv"}&name=${encodeURIComponent(name)}`,
      { body: file, headers: { "Content-Type": parquet ? "application/vnd.apache.parquet" : "text/csv" } });
    say("#upload-message", `stored ${demo.id}: ${demo.rows} rows, ${demo.duration_s.toFixed(1)} s for ${driverName(driver)}`);
    $("#upload").reset();
    await Promise.all([loadDemos(), loadPickers()]);
  } catch (e) { fail("#upload-message", e.code === "unreachable" ? e : new Error(`The file was refused: ${e.message}`)); }
}

// Scenarios: the road from the net's lane shapes -------------------------------------------

async function geometryOf(name) {
  if (!state.geometry[name]) {
    const info = await api("GET", `/v1/scenarios/${encodeURIComponent(name)}`);
    const lanes = (info.geometry && info.geometry.lanes) || [];
    const [x0, x1] = range(lanes.flatMap((l) => l.shape.map((p) => p[0])));
    const [y0, y1] = range(lanes.flatMap((l) => l.shape.map((p) => p[1])));
    state.geometry[name] = { lanes, box: lanes.length ? [x0, y0, x1, y1] : [0, 0, 1, 1] };
  }
  return state.geometry[name];
}

async function previewScenario() {
  const name = $("#scenario").value;
  if (!name || state.session) return;
  sessionStorage.setItem("persona.scenario", name);
  try { await geometryOf(name); drawRoad(null, name); } catch (e) { fail("#drive-status", e); }
}

// A net that fits the canvas at a readable scale is drawn whole (the ring); a long one (the
// highways) is followed around the ego at a fixed scale.
function view(geometry, obs, canvas) {
  const [x0, y0, x1, y1] = geometry.box, pad = 12;
  const fit = Math.min(canvas.width / (x1 - x0 + 2 * pad), canvas.height / (y1 - y0 + 2 * pad));
  if (fit >= 2.5 || !obs) return { scale: fit, cx: (x0 + x1) / 2, cy: (y0 + y1) / 2, whole: true };
  return { scale: 5, cx: obs.x, cy: obs.y, whole: false };
}

function drawRoad(obs, scenario) {
  const canvas = $("#road"), ctx = canvas.getContext("2d");
  const geometry = state.geometry[scenario];
  ctx.fillStyle = "#dfe6d8"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!geometry) return;
  const v = view(geometry, obs, canvas);
  const X = (x) => canvas.width / 2 + (x - v.cx) * v.scale;
  const Y = (y) => canvas.height / 2 - (y - v.cy) * v.scale;
  ctx.lineJoin = "round";
  const stroke = (lane, color, shrink) => {
    ctx.strokeStyle = color; ctx.lineWidth = Math.max(1, lane.width * v.scale - shrink);
    ctx.beginPath(); lane.shape.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y)))); ctx.stroke();
  };
  geometry.lanes.forEach((lane) => stroke(lane, "#f4f4f4", -2)); // markings show between lanes
  geometry.lanes.forEach((lane) => stroke(lane, "#5d636e", v.scale > 2 ? 1.5 : 0));
  ctx.fillStyle = "#1d2330"; ctx.font = "12px system-ui, sans-serif";
  ctx.fillText(`${scenario} · ${v.whole ? "whole network" : "following the ego"} · 10 m = ${Math.round(10 * v.scale)} px`, 8, 16);
  if (!obs) return;
  const seen = {};
  (obs.nearby || []).forEach((n) => {
    const before = state.previous[n.id];
    const heading = before && Math.hypot(n.x - before[0], n.y - before[1]) > 0.05
      ? Math.atan2(n.x - before[0], n.y - before[1]) * 180 / Math.PI : (before ? before[2] : obs.angle);
    seen[n.id] = [n.x, n.y, heading];
    vehicle(ctx, X(n.x), Y(n.y), heading, v.scale, n.id === obs.leader_id ? "#f0b429" : "#8f98a8");
  });
  state.previous = seen;
  vehicle(ctx, X(obs.x), Y(obs.y), obs.angle, v.scale, obs.collision ? "#e5484d" : "#20b26b");
}

// SUMO's position is the front bumper and its angle is clockwise from north, in degrees.
function vehicle(ctx, x, y, angle, scale, color) {
  const length = Math.max(6, 4.5 * scale), width = Math.max(4, 1.8 * scale);
  ctx.save(); ctx.translate(x, y); ctx.rotate(angle * Math.PI / 180);
  ctx.fillStyle = color; ctx.strokeStyle = "#1d2330"; ctx.lineWidth = 1;
  ctx.fillRect(-width / 2, 0, width, length); ctx.strokeRect(-width / 2, 0, width, length);
  ctx.restore();
}

// Driving -------------------------------------------------------------------------------------

function command() {
  const pad = readGamepad();
  const up = state.keys.has("ArrowUp"), down = state.keys.has("ArrowDown");
  const cmd = { throttle: Math.max(up ? 0.6 : 0, pad.throttle), brake: Math.max(down ? 0.6 : 0, pad.brake) };
  cmd.throttle = Math.round(cmd.throttle * 100) / 100; cmd.brake = Math.round(cmd.brake * 100) / 100;
  const lane = state.lane || pad.lane;
  if (lane) { cmd.lane_change = lane; state.lane = 0; }
  return cmd;
}

function readGamepad() {
  const none = { throttle: 0, brake: 0, lane: 0 };
  if (!navigator.getGamepads) return none;
  const pad = [...navigator.getGamepads()].find((p) => p && p.connected);
  if (!pad) return none;
  const stick = pad.axes[1] || 0, button = (i) => (pad.buttons[i] ? pad.buttons[i].value : 0);
  const pressed = (i) => Boolean(pad.buttons[i] && pad.buttons[i].pressed);
  const dead = (v) => (Math.abs(v) < 0.12 ? 0 : v);
  let lane = 0;
  const want = pressed(14) ? 1 : pressed(15) ? -1 : 0;
  if (want !== state.pad.lane) { lane = want; state.pad.lane = want; } // one change per press
  return { throttle: Math.max(button(7), Math.max(0, -dead(stick))), brake: Math.max(button(6), Math.max(0, dead(stick))), lane };
}

// The server holds the latest command and repeats it every step, so only changes are sent. A
// lane change must not be repeated (each repeat would change lanes again): it is replaced by
// the same command without it as soon as the first observation after it arrives.
function sendCommand() {
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) return;
  const cmd = command(), text = JSON.stringify(cmd);
  if (text === state.lastCommand) return;
  state.ws.send(text); state.lastCommand = text;
  state.laneSent = Boolean(cmd.lane_change);
}

function pollGamepad() {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter((p) => p && p.connected) : [];
  $("#gamepad").textContent = pads.length ? `Gamepad: ${pads[0].id}` : "";
  if (state.ws) sendCommand();
  requestAnimationFrame(pollGamepad);
}

function showObservation(obs) {
  if (state.laneSent) sendCommand();
  $("#r-t").textContent = `${obs.t.toFixed(1)} s`;
  $("#r-speed").textContent = `${obs.speed.toFixed(2)} m/s`;
  $("#r-accel").textContent = `${obs.accel.toFixed(2)} m/s²`;
  $("#r-gap").textContent = obs.gap == null ? "free road" : `${obs.gap.toFixed(1)} m`;
  $("#r-leader").textContent = obs.leader_speed == null ? "–" : `${obs.leader_speed.toFixed(2)} m/s`;
  $("#r-lane").textContent = String(obs.lane_index);
  if (state.session) { state.session.driven = obs.t - state.session.t0; drawRoad(obs, state.session.scenario); }
  if (obs.done) say("#drive-status", obs.collision ? "Collision: the session has ended. Save it or stop." : "The session has reached its end. Save it or stop.");
}

const CLOSE_REASONS = { 4401: "the key was refused", 4404: "the session is gone (it timed out or was closed)", 4429: "too many streams are open for this account" };

async function startSession(ev) {
  ev.preventDefault();
  const scenario = $("#scenario").value;
  if (!scenario) return;
  const body = { scenario };
  const driver = $("#session-driver").value; if (driver) body.driver_id = driver;
  say("#drive-status", "starting SUMO…");
  $("#start").disabled = true;
  let session;
  try { await geometryOf(scenario); session = await api("POST", "/v1/sessions", { json: body }); }
  catch (e) { $("#start").disabled = false; fail("#drive-status", e); return; }
  state.session = { ...session, t0: session.observation.t, driven: 0 };
  state.previous = {};
  showObservation(session.observation);
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/v1/sessions/${session.id}/stream?key=${encodeURIComponent(state.key)}`);
  state.ws = ws; state.lastCommand = "";
  const rate = Number($("#session-rate").value) / session.step_length;
  ws.onopen = () => {
    ws.send(JSON.stringify({ realtime: { rate_hz: rate } }));
    say("#drive-status", `driving ${scenario}${rate * session.step_length > 1 ? ` at ${rate * session.step_length}× real time` : ""}: hold ↑ to accelerate`);
    $("#road").focus();
  };
  ws.onmessage = (msg) => {
    const data = JSON.parse(msg.data);
    if (data.error) say("#drive-status", `${data.error}: ${detailText(data.detail)}`, "error"); else showObservation(data);
  };
  ws.onclose = (e) => {
    if (state.ws === ws) state.ws = null;
    if (CLOSE_REASONS[e.code]) say("#drive-status", `The stream closed: ${CLOSE_REASONS[e.code]}${e.reason ? ` (${e.reason})` : ""}.`, "error");
  };
  $("#stop").disabled = false; $("#save").disabled = false;
}

function stopSession(quiet = false) {
  const session = state.session, ws = state.ws;
  state.session = null; state.ws = null;
  if (ws) ws.close();
  if (session) {
    const headers = { Authorization: `Bearer ${state.key}` };
    fetch(`/v1/sessions/${session.id}`, { method: "DELETE", headers, keepalive: true }).catch(() => {});
  }
  $("#stop").disabled = true; $("#save").disabled = true; $("#start").disabled = false;
  if (!quiet) say("#drive-status", "stopped");
}

async function saveDemo() {
  const driver = $("#session-driver").value;
  if (!state.session) { say("#drive-status", "Start a session first.", "error"); return; }
  if (!driver) {
    say("#drive-status", "Choose the driver to record for (“Record for”) before saving: a demonstration belongs to a driver.", "error");
    $("#session-driver").focus(); return;
  }
  try {
    const demo = await api("POST", `/v1/sessions/${state.session.id}/demonstration`,
      { json: { driver_id: driver, name: `driven in ${state.session.scenario}` } });
    say("#drive-status", `saved demonstration ${demo.id} (${demo.rows} rows, ${demo.duration_s.toFixed(1)} s) for ${driverName(driver)}`);
    await Promise.all([loadDemos(), loadPickers()]);
  } catch (e) { fail("#drive-status", e); }
}

// Training: a job followed over its event stream ------------------------------------------

async function train(ev) {
  ev.preventDefault();
  const driver = $("#train-driver").value;
  const demos = [...$("#train-demos").selectedOptions].map((o) => o.value);
  if (!driver || !demos.length) { say("#train-message", "Choose a driver and at least one of its demonstrations.", "error"); return; }
  try {
    const job = await api("POST", "/v1/jobs", { json: { kind: "train", driver_id: driver, demonstration_ids: demos, algorithm: $("#train-algorithm").value } });
    say("#train-message", `queued ${job.id}`);
    followJob(job.id);
    loadJobs().catch(() => {});
  } catch (e) { fail("#train-message", e); }
}

async function followJob(jobId) {
  if (state.live) state.live.abort.abort();
  const live = { id: jobId, abort: new AbortController(), losses: [], status: "" };
  state.live = live;
  $("#job-live").hidden = false; $("#job-title").textContent = `Job ${jobId}`; say("#job-result", "");
  $("#job-live").scrollIntoView({ block: "nearest" });
  $("#cancel-job").disabled = false;
  setProgress(0, "waiting for a worker");
  drawLoss(live);
  try {
    const res = await fetchAuthed("GET", `/v1/jobs/${jobId}/events`, { signal: live.abort.signal });
    const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done || state.live !== live) break;
      buffer += value;
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) { onEvent(live, buffer.slice(0, end)); buffer = buffer.slice(end + 2); }
    }
  } catch (e) { if (!(e instanceof Stale) && e.name !== "AbortError") fail("#train-message", e); }
  if (state.live !== live) return;
  try { finishJob(live, await api("GET", `/v1/jobs/${jobId}`)); } catch (e) { fail("#train-message", e); }
}

function onEvent(live, chunk) {
  let kind = "message", data = "";
  chunk.split("\n").forEach((line) => {
    if (line.startsWith("event:")) kind = line.slice(6).trim();
    else if (line.startsWith("data:")) data += line.slice(5).trim();
  });
  if (!data) return; // a keep-alive comment
  const event = JSON.parse(data), body = event.data || {};
  if (kind === "progress") {
    if (body.loss != null) { live.losses.push([body.iteration, body.loss]); drawLoss(live); }
    setProgress(body.progress, `${body.phase || "running"}${body.message ? `: ${body.message}` : ""}`);
  } else if (kind === "status") {
    live.status = body.status; setProgress(null, body.status);
  } else if (kind === "log" && body.message) {
    say("#job-result", body.message);
  }
}

function setProgress(fraction, text) {
  if (fraction != null) {
    const pct = Math.round(fraction * 100);
    $("#job-progress").value = pct; $("#job-percent").textContent = `${pct} %`;
  }
  if (text) $("#job-phase").textContent = text;
}

function drawLoss(live) {
  const canvas = $("#loss-plot"), ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const points = live.losses;
  linePlot(ctx, { x: 0, y: 0, w: canvas.width, h: canvas.height }, points.map((p, i) => (p[0] || i)), points.map((p) => p[1]),
    { label: "loss", color: "#7b4bd6", xLabel: "iteration", empty: "no loss reported yet" });
}

function finishJob(live, job) {
  $("#cancel-job").disabled = true;
  if (job.status === "succeeded") {
    setProgress(1, "succeeded");
    const metrics = (job.result && job.result.metrics) || {};
    const figures = Object.entries(flatten(metrics)).filter(([, v]) => typeof v === "number").slice(0, 6)
      .map(([k, v]) => `${k} ${fmt(v)}`).join(", ");
    say("#job-result", job.result.controller_id ? `controller ${job.result.controller_id}${figures ? `: ${figures}` : ""}` : "done");
    if (!live.losses.length) say("#job-phase", "succeeded (this algorithm reports no loss)");
    if (job.result.controller_id) openController(job.result.controller_id);
  } else {
    setProgress(null, job.status);
    say("#job-result", job.error || job.status, job.status === "failed" ? "error" : "");
  }
  loadJobs().catch(() => {}); loadControllers().catch(() => {});
}

async function cancelJob() {
  if (!state.live) return;
  try { await api("POST", `/v1/jobs/${state.live.id}/cancel`); say("#train-message", `cancel requested for ${state.live.id}`); }
  catch (e) { fail("#train-message", e); }
}

// Controllers ---------------------------------------------------------------------------------

function flatten(obj, prefix = "", out = {}) {
  Object.entries(obj || {}).forEach(([k, v]) => {
    const key = prefix ? `${prefix}.${k}` : k;
    if (v && typeof v === "object" && !Array.isArray(v)) flatten(v, key, out); else out[key] = v;
  });
  return out;
}

function fillKv(table, entries) {
  const tbody = table.querySelector("tbody"); tbody.replaceChildren();
  entries.forEach(([k, v]) => {
    const tr = document.createElement("tr"); cell(tr, k);
    cell(tr, Array.isArray(v) ? v.map((x) => (typeof x === "object" ? JSON.stringify(x) : fmt(x))).join(", ") : fmt(v), "id");
    tbody.appendChild(tr);
  });
  if (!entries.length) { const tr = document.createElement("tr"); cell(tr, "none"); tbody.appendChild(tr); }
}

async function openController(id) {
  try {
    const c = await api("GET", `/v1/controllers/${id}`);
    state.controller = c.id;
    $("#controller-detail").hidden = false;
    $("#controller-title").textContent = `${c.algorithm} for ${driverName(c.driver_id)} · ${c.id}${c.current ? " (drives for its driver)" : ""}`;
    $("#activate").disabled = c.current;
    fillKv($("#controller-metrics"), Object.entries(flatten(c.metrics)).slice(0, 30));
    fillKv($("#controller-params"), Object.entries(c.parameters || {}).map(([k, p]) => [k, p && typeof p === "object" ? `${fmt(p.value)} ${p.unit || ""}` : p]));
    const lineage = c.lineage || {};
    fillKv($("#controller-lineage"), [
      ["trained by job", lineage.job_id], ["algorithm", lineage.algorithm],
      ["controller kind", lineage.controller_kind],
      ["demonstrations", lineage.demonstration_ids || []], ["train fraction", lineage.train_fraction],
      ["scenarios", lineage.scenarios || []], ["SUMO", lineage.sumo_version],
      ["config", lineage.config ? JSON.stringify(lineage.config) : null], ["created", c.created_at],
    ]);
    document.querySelectorAll("#controllers tbody tr").forEach((tr) => tr.classList.toggle("selected", tr.dataset.id === id));
  } catch (e) { fail("#status", e); }
}

async function activate() {
  try { await api("POST", `/v1/controllers/${state.controller}/activate`); await openController(state.controller); await loadControllers(); }
  catch (e) { fail("#status", e); }
}

// Evaluations and runs ------------------------------------------------------------------------

async function evaluate(ev) {
  ev.preventDefault();
  const controllers = [...$("#eval-controllers").selectedOptions].map((o) => o.value);
  const demos = [...$("#eval-demos").selectedOptions].map((o) => o.value);
  if (!controllers.length || !demos.length) { say("#eval-message", "Choose at least one controller and one demonstration.", "error"); return; }
  try {
    const job = await api("POST", "/v1/evaluations", { json: { controller_ids: controllers, demonstration_ids: demos, closed_loop: $("#eval-loop").value } });
    say("#eval-message", `queued evaluation ${job.id}`);
    openResult(job.id);
  } catch (e) { fail("#eval-message", e); }
}

async function startRun(ev) {
  ev.preventDefault();
  const controller = $("#run-controller").value;
  if (!controller) { say("#run-message", "Choose a controller.", "error"); return; }
  try {
    const job = await api("POST", "/v1/runs", { json: { scenario: $("#run-scenario").value, controller_ids: [controller],
      count: Number($("#run-count").value), duration_s: Number($("#run-duration").value) } });
    say("#run-message", `queued run ${job.id}`);
    openResult(job.id);
  } catch (e) { fail("#run-message", e); }
}

async function openResult(jobId) {
  if (state.result) clearInterval(state.result.timer);
  const shown = { id: jobId, timer: null, done: false };
  state.result = shown;
  state.blobUrls.forEach((u) => URL.revokeObjectURL(u)); state.blobUrls = [];
  $("#result-plots").replaceChildren(); $("#result-files").replaceChildren(); $("#result-warning").hidden = true;
  $("#result-metrics tbody").replaceChildren(); $("#result-all-metrics tbody").replaceChildren(); $("#result-more").hidden = true;
  const poll = async () => {
    try {
      const job = await api("GET", `/v1/jobs/${jobId}`);
      if (state.result !== shown || shown.done) return;
      renderResultStatus(job);
      if (TERMINAL.includes(job.status)) { shown.done = true; clearInterval(shown.timer); await renderResult(shown, job); loadEvaluations().catch(() => {}); loadRuns().catch(() => {}); }
    } catch (e) { clearInterval(shown.timer); fail("#result-status", e); }
  };
  shown.timer = setInterval(poll, 1000);
  await poll();
}

function renderResultStatus(job) {
  const what = job.kind === "run" ? `Run in ${job.request.scenario}` : "Evaluation";
  $("#result-title").textContent = `${what} · ${job.id}`;
  say("#result-status", `${job.status}${job.phase ? ` · ${job.phase}` : ""} · ${percent(job)}`);
  $("#result-progress").hidden = TERMINAL.includes(job.status); $("#result-progress").value = Math.round((job.progress || 0) * 100);
  document.querySelectorAll("#evaluations tbody tr, #runs tbody tr").forEach((tr) => tr.classList.toggle("selected", tr.dataset.id === job.id));
}

function warningsOf(result) {
  const found = [];
  const add = (w) => { if (typeof w === "string" && w) found.push(w); else if (Array.isArray(w)) w.forEach(add); };
  add(result.warning); add(result.warnings);
  Object.values(result.summary || {}).forEach((s) => { add(s.warning); add(s.warnings); });
  return [...new Set(found)];
}

// The figures a run is judged by; every other metric is one click away.
const RUN_HEADLINES = [
  ["vehicles_controlled", "vehicles controlled"], ["vehicles_seen", "vehicles seen"],
  ["mean_speed.all", "mean speed, all [m/s]"], ["mean_speed.controlled", "mean speed, controlled [m/s]"],
  ["throughput.veh_per_h", "throughput [veh/h]"], ["time_headway_s.all.p50", "median time headway [s]"],
  ["ttc_s.all.share_below_3s", "share of TTC below 3 s"], ["collisions.total", "collisions"],
  ["collisions.involving_controlled", "collisions involving controlled"],
  ["interventions.total", "safety interventions"], ["wave.speed_std_mean", "stop-and-go: speed std [m/s]"],
  ["wave.speed_std_controlled", "stop-and-go: speed std, controlled [m/s]"],
];

async function renderResult(shown, job) {
  if (job.status !== "succeeded") { say("#result-status", `${job.status}: ${job.error || ""}`, job.status === "failed" ? "error" : ""); return; }
  const result = job.result || {};
  const warnings = warningsOf(result);
  if (warnings.length) { $("#result-warning").hidden = false; $("#result-warning").textContent = warnings.join(" "); }
  if (job.kind === "evaluate") {
    const rows = [];
    Object.entries(result.summary || {}).forEach(([, s]) => {
      rows.push([`${s.label}: spacing RMSPE (${s.scored_on})`, s.median_spacing_rmspe], [`${s.label}: speed RMSE [m/s]`, s.median_speed_rmse],
        [`${s.label}: min TTC [s]`, s.min_ttc_s], [`${s.label}: collisions`, s.collisions]);
    });
    rows.push(["closed loop", result.closed_loop], ["split", result.split]);
    fillKv($("#result-metrics"), rows);
  } else {
    const all = flatten(result.metrics);
    fillKv($("#result-metrics"), RUN_HEADLINES.filter(([key]) => key in all).map(([key, label]) => [label, all[key]]));
    fillKv($("#result-all-metrics"), Object.entries(all).filter(([, v]) => typeof v !== "object" || v === null));
    $("#result-more").hidden = false;
  }
  let artifacts;
  try { artifacts = await api("GET", `/v1/jobs/${job.id}/artifacts`); } catch (e) { fail("#result-status", e); return; }
  const images = artifacts.data.filter((a) => a.media_type === "image/png");
  // The space-time diagram first: it is what a run is for.
  images.sort((a, b) => (b.name.startsWith("space_time") - a.name.startsWith("space_time")));
  for (const artifact of images) {
    const res = await fetchAuthed("GET", artifact.download).catch((e) => { fail("#result-status", e); return null; });
    if (!res || state.result !== shown) return;
    const url = URL.createObjectURL(await res.blob()); state.blobUrls.push(url);
    const figure = document.createElement("figure");
    const img = document.createElement("img"); img.src = url; img.alt = `${artifact.name.replace(/\.png$/, "").replace(/_/g, " ")} plot`;
    img.dataset.name = artifact.name;
    const caption = document.createElement("figcaption"); caption.textContent = artifact.name;
    figure.append(img, caption); $("#result-plots").appendChild(figure);
  }
  const files = artifacts.data.filter((a) => a.media_type !== "image/png");
  const holder = $("#result-files"); holder.replaceChildren();
  if (files.length) holder.append("Files: ");
  files.forEach((a) => {
    actionButton(holder, `${a.name} (${(a.size / 1024).toFixed(0)} kB)`, `download ${a.name}`, async () => {
      try { const res = await fetchAuthed("GET", a.download); saveBlob(await res.blob(), a.name); } catch (e) { fail("#result-status", e); }
    });
  });
  say("#result-status", `succeeded · ${images.length} plot(s)`);
}

// Tabs and wiring -----------------------------------------------------------------------------

function selectTab(id) {
  document.querySelectorAll('[role="tab"]').forEach((tab) => {
    const on = tab.id === id;
    tab.setAttribute("aria-selected", String(on)); tab.tabIndex = on ? 0 : -1;
    $(`#${tab.getAttribute("aria-controls")}`).hidden = !on;
  });
  sessionStorage.setItem("persona.tab", id);
  if (id === "tab-drive" && !state.session) previewScenario();
}

document.querySelectorAll('[role="tab"]').forEach((tab, i, tabs) => {
  tab.addEventListener("click", () => selectTab(tab.id));
  tab.addEventListener("keydown", (ev) => {
    const step = ev.key === "ArrowRight" ? 1 : ev.key === "ArrowLeft" ? -1 : 0;
    if (!step) return;
    const next = tabs[(i + step + tabs.length) % tabs.length];
    selectTab(next.id); next.focus(); ev.preventDefault();
  });
});

const DRIVING_KEYS = ["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"];
document.addEventListener("keydown", (ev) => {
  if (!state.ws || !DRIVING_KEYS.includes(ev.key)) return;
  const tag = ev.target.tagName;
  if (["INPUT", "SELECT", "TEXTAREA"].includes(tag) || ev.target.getAttribute("role") === "tab") return;
  ev.preventDefault();
  if (ev.key === "ArrowLeft" && !ev.repeat) state.lane = 1;
  else if (ev.key === "ArrowRight" && !ev.repeat) state.lane = -1;
  else state.keys.add(ev.key);
  sendCommand();
});
document.addEventListener("keyup", (ev) => { if (state.keys.delete(ev.key)) sendCommand(); });
window.addEventListener("blur", () => { state.keys.clear(); sendCommand(); });

$("#login").addEventListener("submit", (ev) => { ev.preventDefault(); const key = $("#api-key").value.trim(); if (key) signIn(key); });
$("#sign-out").addEventListener("click", signOut);
$("#new-driver").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  try {
    const d = await api("POST", "/v1/drivers", { json: { name: $("#driver-name").value.trim() } });
    $("#driver-name").value = ""; say("#status", `added driver ${d.name} (${d.id})`);
    await loadDrivers(); chooseDriver(d.id);
  } catch (e) { fail("#status", e); }
});
$("#upload").addEventListener("submit", upload);
$("#session-driver").dataset.remember = "persona.session-driver";
$("#train-driver").dataset.remember = "persona.train-driver";
$("#session-driver").addEventListener("change", (ev) => sessionStorage.setItem("persona.session-driver", ev.target.value));
$("#scenario").addEventListener("change", previewScenario);
$("#new-session").addEventListener("submit", startSession);
$("#stop").addEventListener("click", () => stopSession());
$("#save").addEventListener("click", saveDemo);
$("#train-driver").addEventListener("change", onTrainDriver);
$("#train").addEventListener("submit", train);
$("#cancel-job").addEventListener("click", cancelJob);
$("#activate").addEventListener("click", activate);
$("#evaluate").addEventListener("submit", evaluate);
$("#run").addEventListener("submit", startRun);
window.addEventListener("pagehide", () => stopSession(true));

selectTab(sessionStorage.getItem("persona.tab") || "tab-data");
state.driver = sessionStorage.getItem("persona.driver") || "";
if (state.key) { const driver = state.driver; signIn(state.key, false).then(() => { if (driver && state.account) chooseDriver(driver); }); }
requestAnimationFrame(pollGamepad);
setInterval(() => {
  if (state.account && !document.hidden) refreshAll().then(() => { state.refreshes += 1; });
}, REFRESH_MS);
