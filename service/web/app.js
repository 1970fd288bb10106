// Persona dashboard: plain JavaScript against the public API (no build step).
"use strict";
const $ = (sel) => document.querySelector(sel);
const state = { key: localStorage.getItem("persona.key") || "", driver: null, session: null,
  ws: null, keys: new Set(), lane: 0, last: null, lanes: {} };

async function api(method, path, body) {
  const headers = { Authorization: `Bearer ${state.key}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (res.status === 204) return null;
  const data = await res.json().catch(() => ({}));
  if (!res.ok) throw new Error(`${res.status} ${data.error || ""}: ${JSON.stringify(data.detail ?? data)}`);
  return data;
}

function status(text) { $("#status").textContent = text; }
function cell(row, text) { const td = document.createElement("td"); td.textContent = text; row.appendChild(td); return td; }

async function refresh() {
  if (!state.key) { $("#whoami").textContent = "no key"; return; }
  try {
    const me = await api("GET", "/v1/me");
    $("#whoami").textContent = `account ${me.account.name}`;
  } catch (e) { $("#whoami").textContent = "key refused"; return; }
  const [drivers, demos, scenarios] = await Promise.all([
    api("GET", "/v1/drivers?limit=1000"), api("GET", "/v1/demonstrations?limit=1000"), api("GET", "/v1/scenarios")]);
  const perDriver = {};
  demos.data.forEach((d) => { perDriver[d.driver_id] = (perDriver[d.driver_id] || 0) + 1; });
  const tbody = $("#drivers tbody"); tbody.replaceChildren();
  const select = $("#session-driver"); select.replaceChildren(new Option("(no driver)", ""));
  drivers.data.forEach((d) => {
    const tr = document.createElement("tr"); tr.dataset.id = d.id;
    if (d.id === state.driver) tr.classList.add("selected");
    cell(tr, d.name); cell(tr, d.id); cell(tr, String(perDriver[d.id] || 0));
    tr.addEventListener("click", () => { state.driver = d.id; refresh(); });
    tbody.appendChild(tr);
    select.appendChild(new Option(d.name, d.id, false, d.id === state.driver));
  });
  const dbody = $("#demos tbody"); dbody.replaceChildren();
  demos.data.filter((d) => !state.driver || d.driver_id === state.driver).forEach((d) => {
    const tr = document.createElement("tr");
    cell(tr, d.name || d.id); cell(tr, d.source); cell(tr, String(d.rows)); cell(tr, d.duration_s.toFixed(1));
    const link = document.createElement("a"); link.textContent = "csv"; link.href = "#";
    link.addEventListener("click", (ev) => { ev.preventDefault(); download(d); });
    cell(tr, "").appendChild(link);
    dbody.appendChild(tr);
  });
  const scen = $("#scenario");
  if (!scen.options.length) scenarios.data.forEach((s) => { state.lanes[s.name] = s.lanes || 1; scen.appendChild(new Option(s.name, s.name)); });
  try {
    const jobs = await api("GET", "/v1/jobs?limit=20");
    const jbody = $("#jobs tbody"); jbody.replaceChildren();
    jobs.data.forEach((j) => {
      const tr = document.createElement("tr");
      cell(tr, `${j.kind}${j.algorithm ? " " + j.algorithm : ""}`); cell(tr, j.status);
      cell(tr, `${Math.round((j.progress || 0) * 100)} %`); cell(tr, j.loss == null ? "" : Number(j.loss).toPrecision(3));
      jbody.appendChild(tr);
    });
  } catch (e) { /* jobs need an executor; the rest of the page works without */ }
}

async function download(demo) {
  const res = await fetch(`/v1/demonstrations/${demo.id}/download?format=csv`, { headers: { Authorization: `Bearer ${state.key}` } });
  const url = URL.createObjectURL(await res.blob());
  const a = document.createElement("a"); a.href = url; a.download = `${demo.id}.csv`; a.click();
  URL.revokeObjectURL(url);
}

function command() {
  const up = state.keys.has("ArrowUp"), down = state.keys.has("ArrowDown");
  const cmd = { throttle: up ? 0.6 : 0, brake: down ? 0.6 : 0 };
  if (state.lane) { cmd.lane_change = state.lane; state.lane = 0; }
  return cmd;
}

function draw(obs) {
  const canvas = $("#road"), ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, scale = 4; // px per metre
  ctx.fillStyle = "#2b2f36"; ctx.fillRect(0, 0, w, h);
  ctx.strokeStyle = "#c8ccd4"; ctx.setLineDash([12, 12]);
  const lanes = (state.session && state.lanes[state.session.scenario]) || 1;
  for (let lane = 0; lane <= lanes; lane++) { const y = h - 30 - lane * 50; ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(w, y); ctx.stroke(); }
  ctx.setLineDash([]);
  const egoX = 150, laneY = (i) => h - 55 - i * 50;
  const car = (x, y, color) => { ctx.fillStyle = color; ctx.fillRect(x - 9, y - 8, 18, 16); };
  (obs.nearby || []).forEach((n) => {
    const dx = (n.x - obs.x) * Math.cos((90 - obs.angle) * Math.PI / 180) + (n.y - obs.y) * Math.sin((90 - obs.angle) * Math.PI / 180);
    car(egoX + dx * scale, laneY(n.lane_index), "#9aa3b2");
  });
  if (obs.gap != null) car(egoX + (obs.gap + 4.5) * scale, laneY(obs.lane_index), "#f0b429");
  car(egoX, laneY(obs.lane_index || 0), obs.collision ? "#e5484d" : "#3ddc97");
}

function show(obs) {
  state.last = obs;
  $("#r-t").textContent = `${obs.t.toFixed(1)} s`;
  $("#r-speed").textContent = `${obs.speed.toFixed(2)} m/s`;
  $("#r-accel").textContent = `${obs.accel.toFixed(2)} m/s²`;
  $("#r-gap").textContent = obs.gap == null ? "free road" : `${obs.gap.toFixed(1)} m`;
  $("#r-leader").textContent = obs.leader_speed == null ? "–" : `${obs.leader_speed.toFixed(2)} m/s`;
  $("#r-lane").textContent = String(obs.lane_index);
  draw(obs);
  if (obs.done) status(obs.collision ? "collision: the session has ended" : "the session has ended");
}

async function startSession(ev) {
  ev.preventDefault();
  const body = { scenario: $("#scenario").value };
  const driver = $("#session-driver").value; if (driver) body.driver_id = driver;
  status("starting SUMO…");
  try { state.session = await api("POST", "/v1/sessions", body); } catch (e) { status(e.message); return; }
  show(state.session.observation);
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/v1/sessions/${state.session.id}/stream?key=${encodeURIComponent(state.key)}`);
  state.ws = ws;
  ws.onopen = () => { ws.send(JSON.stringify({ realtime: { rate_hz: 1 / state.session.step_length } })); status(`driving ${body.scenario}`); };
  ws.onmessage = (msg) => { const data = JSON.parse(msg.data); if (data.error) status(`${data.error}: ${JSON.stringify(data.detail)}`); else show(data); };
  ws.onclose = () => { state.ws = null; };
  $("#stop").disabled = false; $("#save").disabled = !driver; $("#start").disabled = true;
}

async function stopSession() {
  if (state.ws) state.ws.close();
  if (state.session) { await api("DELETE", `/v1/sessions/${state.session.id}`).catch(() => {}); }
  state.session = null; $("#stop").disabled = true; $("#save").disabled = true; $("#start").disabled = false;
  status("stopped");
}

async function saveDemo() {
  const driver = $("#session-driver").value;
  if (!state.session || !driver) return;
  try {
    const demo = await api("POST", `/v1/sessions/${state.session.id}/demonstration`, { driver_id: driver, name: "driven in the browser" });
    status(`saved demonstration ${demo.id} (${demo.rows} rows)`);
    refresh();
  } catch (e) { status(e.message); }
}

function sendCommand() { if (state.ws && state.ws.readyState === WebSocket.OPEN) state.ws.send(JSON.stringify(command())); }

document.addEventListener("keydown", (ev) => {
  if (!["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"].includes(ev.key) || ev.target.tagName === "INPUT") return;
  ev.preventDefault();
  if (ev.key === "ArrowLeft" && !ev.repeat) state.lane = 1;
  else if (ev.key === "ArrowRight" && !ev.repeat) state.lane = -1;
  else state.keys.add(ev.key);
  sendCommand();
});
document.addEventListener("keyup", (ev) => { state.keys.delete(ev.key); sendCommand(); });
$("#login").addEventListener("submit", (ev) => { ev.preventDefault(); state.key = $("#api-key").value.trim(); localStorage.setItem("persona.key", state.key); refresh(); });
$("#new-driver").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  try { const d = await api("POST", "/v1/drivers", { name: $("#driver-name").value }); state.driver = d.id; $("#driver-name").value = ""; refresh(); }
  catch (e) { status(e.message); }
});
$("#new-session").addEventListener("submit", startSession);
$("#stop").addEventListener("click", stopSession);
$("#save").addEventListener("click", saveDemo);
window.addEventListener("beforeunload", () => { if (state.session) navigator.sendBeacon && stopSession(); });
if (state.key) $("#api-key").value = state.key;
refresh();
setInterval(() => { if (state.key && !state.ws) refresh(); }, 5000);
