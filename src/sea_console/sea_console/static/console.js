// sea_console page: log in with the token, follow /ws, draw, and send the control requests.
"use strict";

const COOKIE = "sea_console_token";
const LEARNING_BOUNDARY_RAD = 0.25;  // sea_safety boundary_rad (paper)
const ESTOP_RAD = 0.35;              // sea_safety estop_q_rad (paper)
const LIMIT_NAMES = ["", "saturation", "boundary", "e-stop", "shutoff", "stale", "invalid", "clamp", "disarmed"];
const $ = (id) => document.getElementById(id);

let token = null;
let socket = null;
let windowS = 30;
let rows = [];            // [t_s, force_n, desired_n, q_rad, requested_a, applied_a, limit]
let status = null;
let statusWallS = 0;
const episodes = new Map();
let training = {};
let services = {};
let cameraSeq = 0;
let dirty = false;

// ---- the token: from the URL's fragment (never sent to the server), kept in a same-site cookie ----
function readCookie() {
  const hit = document.cookie.split("; ").find((c) => c.startsWith(COOKIE + "="));
  return hit ? decodeURIComponent(hit.slice(COOKIE.length + 1)) : null;
}
function storeToken(value) {
  const secure = location.protocol === "https:" ? "; Secure" : "";
  document.cookie = `${COOKIE}=${encodeURIComponent(value)}; Path=/; SameSite=Strict; Max-Age=2592000${secure}`;
}
function forgetToken() { document.cookie = `${COOKIE}=; Path=/; SameSite=Strict; Max-Age=0`; token = null; }

function authHeaders(json) {
  const h = { Authorization: "Bearer " + token };
  if (json) h["Content-Type"] = "application/json";
  return h;
}

async function login(candidate) {
  token = candidate;
  let response;
  try {
    response = await fetch("/api/status", { headers: authHeaders(false), cache: "no-store" });
  } catch (err) {
    showLogin("console not reachable: " + err);
    return;
  }
  if (response.status === 401) { forgetToken(); showLogin("wrong token"); return; }
  if (response.status === 429) { forgetToken(); showLogin((await response.json()).detail); return; }
  storeToken(candidate);
  $("login").hidden = true;
  $("app").hidden = false;
  if (response.ok) applyStatus(await response.json());
  setupPlots();
  connect();
}

function showLogin(message) {
  $("app").hidden = true;
  $("login").hidden = false;
  $("login-error").textContent = message || "";
  if (socket) { socket.onclose = null; socket.close(); socket = null; }
}

// ---- live data ------------------------------------------------------------------------------------
function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  socket = new WebSocket(`${scheme}://${location.host}/ws`);
  socket.onopen = () => { socket.send(JSON.stringify({ token })); $("conn").textContent = "live"; };
  socket.onmessage = (event) => onFrame(JSON.parse(event.data));
  socket.onclose = (event) => {
    $("conn").textContent = "disconnected";
    if (event.code === 4401 || event.code === 4429) { forgetToken(); showLogin(event.reason); return; }
    setTimeout(connect, 1000);
  };
}

function onFrame(frame) {
  if (frame.type === "snapshot") {
    rows = frame.rows || [];
    windowS = frame.window_s || 30;
    episodes.clear();
    services = frame.services || {};
  } else if (frame.rows) {
    rows.push(...frame.rows);
  }
  if (rows.length) {
    const newest = rows[rows.length - 1][0];
    let drop = 0;
    while (drop < rows.length && rows[drop][0] < newest - windowS) drop++;
    if (drop) rows = rows.slice(drop);
  }
  if (frame.status) applyStatus(frame.status);
  if (frame.diagnostics) showDiagnostics(frame.diagnostics);
  for (const e of frame.episodes || []) episodes.set(e.episode, Object.assign(episodes.get(e.episode) || {}, e));
  if (frame.training) training = frame.training;
  if (frame.services) services = frame.services;
  if (frame.episodes || frame.training) showTraining();
  $("estop-box").hidden = !services.estop_switch;
  if (frame.camera_seq && frame.camera_seq !== cameraSeq) { cameraSeq = frame.camera_seq; refreshCamera(); }
  dirty = true;
}

function fmt(value, digits) { return value === null || value === undefined ? "–" : value.toFixed(digits); }

function applyStatus(s) {
  status = s;
  statusWallS = Date.now() / 1000;
  const card = $("safety");
  card.className = "card state-" + s.state_name;
  $("state-name").textContent = s.state_name;
  $("state-reason").textContent = s.reason;
  $("motor").textContent = s.motor_enabled ? "enabled" : "DISABLED";
  const c = s.counters || {};
  $("counters").innerHTML = Object.entries(c).map(([k, v]) => `<span>${k} ${v}</span>`).join("");
}

// The e-stop switch as the LLC reports it (sea_driver's "LLC status": power_switch_off), not as this
// page last asked. A press also latches the supervisor in SHUTOFF; a release leaves it there until a re-arm.
function showPowerSwitch(list) {
  const llc = list.find((d) => d.values && d.values.power_switch_off !== undefined);
  if (!llc) return;
  const pressed = llc.values.power_switch_off === "True";
  $("power-off").hidden = !pressed;
  $("estop-state").textContent = pressed ? "PRESSED (no motor power)" : "released";
}

function showDiagnostics(list) {
  showPowerSwitch(list);
  $("diagnostics").innerHTML = list.map((d) => {
    const values = Object.entries(d.values).map(([k, v]) => `${k}=${v}`).join(", ");
    return `<div class="diag lvl-${d.level}"><b>${escapeHtml(d.name)}</b>: ${escapeHtml(d.message)}` +
      `<div class="diag-values">${escapeHtml(values)}</div></div>`;
  }).join("");
}

function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[ch]));
}

// The trainer's own count, budget and ETA (its "progress" on /diagnostics, sea_common/eta.py) come first;
// without them (another agent, an older trainer) the count from the episode events and config.yaml.
function showTraining() {
  const t = training;
  if (!t.run_id) return;
  const p = t.progress || {};
  const done = p.done ?? t.done ?? 0;
  const budget = p.total ?? t.budget;
  const parts = [`run <b>${escapeHtml(t.run_id)}</b>`, `episode <b>${t.episode ?? "–"}</b>`];
  if (budget) {
    const pct = (100 * done / budget).toFixed(1);
    parts.push(`progress ${done}/${budget} (${pct} %)`);
  } else {
    parts.push(`${done} learning episodes done`);
  }
  if (p.eta) {
    const clock = p.eta_s !== null && p.clock ? ` (${escapeHtml(p.clock)})` : "";
    parts.push(`<span id="training-eta">ETA ${escapeHtml(p.eta)}${clock}</span>`);
  }
  if (t.trajectory) parts.push(escapeHtml(t.trajectory));
  if (t.paused) parts.push("<b>paused (safety)</b>");
  $("training-info").innerHTML = parts.join(" · ");
  dirty = true;
}

function refreshCamera() {
  fetch("/api/camera", { headers: authHeaders(false), cache: "no-store" }).then(async (r) => {
    if (!r.ok) return;
    const url = URL.createObjectURL(await r.blob());
    const img = $("camera");
    const old = img.src;
    img.src = url;
    if (old.startsWith("blob:")) URL.revokeObjectURL(old);
    $("camera-box").hidden = false;
  });
}

// ---- plots (uPlot) and the pendulum ---------------------------------------------------------------
const plots = {};

function plotWidth(el) { return Math.max(200, el.clientWidth || 360); }

function makePlot(id, series, extra) {
  const el = $(id);
  const opts = Object.assign({
    width: plotWidth(el), height: 170, legend: { show: true, live: false },
    scales: { x: { time: false } },
    axes: [{ label: "s" }, {}],
    series: [{ label: "t" }, ...series],
  }, extra || {});
  const data = [[], ...series.map(() => [])];
  plots[id] = new uPlot(opts, data, el);
}

function setupPlots() {
  if (plots["plot-force"]) return;
  makePlot("plot-force", [
    { label: "F", stroke: "#1f5fbf", width: 1.5 },
    { label: "F_d", stroke: "#e07b00", width: 1.5, dash: [6, 4] },
  ]);
  const band = (label, color) => ({ label, stroke: color, width: 1, dash: [4, 4], points: { show: false } });
  makePlot("plot-q", [
    { label: "q", stroke: "#1f5fbf", width: 1.5 },
    band("+0.25", "#d99a00"), band("-0.25", "#d99a00"), band("+0.35", "#c8102e"), band("-0.35", "#c8102e"),
  ], { scales: { x: { time: false }, y: { range: [-0.4, 0.4] } } });
  makePlot("plot-current", [
    { label: "requested", stroke: "#888", width: 1.5 },
    { label: "applied", stroke: "#1a9b3c", width: 1.5 },
    { label: "limited", stroke: "#c8102e", width: 0, points: { show: true, size: 6, fill: "#c8102e" } },
  ]);
  makePlot("plot-reward", [
    { label: "reward", stroke: "#1f5fbf", scale: "r" },
    { label: "MAE [N]", stroke: "#e07b00", scale: "mae" },
  ], { scales: { x: { time: false } }, axes: [{ label: "episode" }, { scale: "r" }, { scale: "mae", side: 1 }] });
  makePlot("plot-learner", [
    { label: "KL", stroke: "#7b3fbf", scale: "kl" },
    { label: "entropy", stroke: "#1a9b3c", scale: "ent" },
  ], { scales: { x: { time: false } }, axes: [{ label: "episode" }, { scale: "kl" }, { scale: "ent", side: 1 }] });
  window.addEventListener("resize", () => {
    for (const [id, p] of Object.entries(plots)) p.setSize({ width: plotWidth($(id)), height: 170 });
  });
  requestAnimationFrame(draw);
}

function draw() {
  if (dirty) {
    dirty = false;
    drawLive();
  }
  requestAnimationFrame(draw);
}

function drawLive() {
  if (status) $("state-since").textContent = (status.since_change_s + 0).toFixed(1) + " s (stand time)";
  if (rows.length) {
    const newest = rows[rows.length - 1];
    const t0 = newest[0];
    const x = rows.map((r) => r[0] - t0);
    const col = (i) => rows.map((r) => r[i]);
    plots["plot-force"].setData([x, col(1), col(2)]);
    const n = rows.length;
    plots["plot-q"].setData([x, col(3), Array(n).fill(LEARNING_BOUNDARY_RAD), Array(n).fill(-LEARNING_BOUNDARY_RAD),
      Array(n).fill(ESTOP_RAD), Array(n).fill(-ESTOP_RAD)]);
    plots["plot-current"].setData([x, col(4), col(5), rows.map((r) => (r[6] ? r[5] : null))]);
    $("v-force").textContent = fmt(newest[1], 1);
    $("v-desired").textContent = fmt(newest[2], 1);
    $("v-q").textContent = fmt(newest[3], 3);
    $("v-req").textContent = fmt(newest[4], 3);
    $("v-applied").textContent = fmt(newest[5], 3) + (newest[6] ? ` (${LIMIT_NAMES[newest[6]] || newest[6]})` : "");
    $("v-time").textContent = fmt(newest[0], 2);
    drawPendulum(newest[3]);
  }
  const eps = [...episodes.values()].sort((a, b) => a.episode - b.episode);
  if (eps.length) {
    const x = eps.map((e) => e.episode);
    const v = (k) => eps.map((e) => (e[k] === undefined ? null : e[k]));
    if ($("training-plots").hidden) {
      $("training-plots").hidden = false;  // sized now: a hidden element has no width
      for (const id of ["plot-reward", "plot-learner"]) plots[id].setSize({ width: plotWidth($(id)), height: 170 });
    }
    plots["plot-reward"].setData([x, v("episode_reward"), v("mae_n")]);
    plots["plot-learner"].setData([x, v("approx_kl"), v("entropy")]);
  }
}

function drawPendulum(q) {
  const canvas = $("pendulum");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, cx = w / 2, cy = 12, len = h - 40;
  ctx.clearRect(0, 0, w, h);
  const ray = (angle, color, dash) => {
    ctx.strokeStyle = color; ctx.setLineDash(dash); ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + Math.sin(angle) * len, cy + Math.cos(angle) * len); ctx.stroke();
  };
  for (const s of [1, -1]) { ray(s * LEARNING_BOUNDARY_RAD, "#d99a00", [4, 4]); ray(s * ESTOP_RAD, "#c8102e", [2, 3]); }
  ctx.setLineDash([]);
  if (q === null || q === undefined) return;
  const bx = cx + Math.sin(q) * len, by = cy + Math.cos(q) * len;
  ctx.strokeStyle = "#16181d"; ctx.lineWidth = 4;
  ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(bx, by); ctx.stroke();
  ctx.fillStyle = Math.abs(q) > ESTOP_RAD ? "#c8102e" : Math.abs(q) > LEARNING_BOUNDARY_RAD ? "#d99a00" : "#1f5fbf";
  ctx.beginPath(); ctx.arc(bx, by, 14, 0, 2 * Math.PI); ctx.fill();
  ctx.fillStyle = "#16181d"; ctx.fillRect(cx - 20, cy - 6, 40, 6);
}

// ---- controls -------------------------------------------------------------------------------------
async function post(path, body, resultId) {
  const el = $(resultId);
  el.className = "result";
  el.textContent = "…";
  let response, data;
  try {
    response = await fetch(path, { method: "POST", headers: authHeaders(true), body: JSON.stringify(body) });
    data = await response.json();
  } catch (err) {
    el.className = "result refused";
    el.textContent = "request failed: " + err;
    return null;
  }
  if (response.status === 401) { forgetToken(); showLogin("wrong token"); return null; }
  const text = data.message || data.detail || response.statusText;
  el.className = "result " + (response.ok ? "ok" : "refused");
  el.textContent = (response.ok ? "" : "refused: ") + text;
  return response.ok ? data : null;
}

function setupControls() {
  // One tap, no dialog: it is the safety action.
  $("shutoff").addEventListener("click", () => post("/api/shutoff", {}, "shutoff-result"));
  $("rearm").addEventListener("click", () => post("/api/rearm", {
    area_clear: $("area-clear").checked, encoder_recalibrated: $("encoder-recalibrated").checked,
  }, "rearm-result"));
  // Two buttons, no toggle: each says what it does whatever another client did meanwhile.
  $("estop-press").addEventListener("click", () => post("/api/estop_switch", { pressed: true }, "estop-result"));
  $("estop-release").addEventListener("click", () => post("/api/estop_switch", { pressed: false }, "estop-result"));
  $("login-form").addEventListener("submit", (event) => {
    event.preventDefault();
    login($("token-input").value.trim());
  });
}

function start() {
  setupControls();
  const match = location.hash.match(/token=([^&]+)/);
  if (match) {
    history.replaceState(null, "", location.pathname);  // the token leaves the address bar and history
    login(decodeURIComponent(match[1]));
    return;
  }
  const saved = readCookie();
  if (saved) login(saved); else showLogin("");
}

start();
