// The knitrig dashboard: live feed over /api/live, commands over the JSON API with the bearer token.
"use strict";

const $ = id => document.getElementById(id);
const MAX_SAMPLES = 6000;
const ui = {
  samples: [],          // live samples: {t, f, dx, dy, ...}
  lattice: [],          // camera-measured (lx, ly), mm
  status: null,
  model: null,
  run: 0,               // counts the runs this page has seen start; each sample carries the one it belongs to
  history: null,        // what loadHistory() took from GET /api/history: {run_id, samples, running}
  f0: null,
  dirty: true,
  ws: null,
  // what tests and the latency benchmark read
  stats: { samples: 0, frames: 0, events: 0, latencies_ms: [], messages: 0 },
};
window.knitrig = ui;

// ---- token ---------------------------------------------------------------------------------------
(function initToken() {
  const m = /token=([^&]+)/.exec(location.hash);
  if (m) { localStorage.setItem("knitrig-token", decodeURIComponent(m[1])); history.replaceState(null, "", "/"); }
  $("token").value = localStorage.getItem("knitrig-token") || "";
  $("token").addEventListener("change", () => localStorage.setItem("knitrig-token", $("token").value.trim()));
})();

function banner(text) {
  const b = $("banner");
  b.hidden = !text; b.textContent = text || "";
}

function reply(text, ok) {
  const r = $("reply");
  r.textContent = text; r.className = "small " + (ok ? "ok" : "error");
}

async function post(path, body) {
  const token = $("token").value.trim();
  const res = await fetch(path, {
    method: "POST",
    headers: { "Content-Type": "application/json", "Authorization": "Bearer " + token },
    body: JSON.stringify(body || {}),
  });
  let data = {};
  try { data = await res.json(); } catch (e) { data = { detail: res.statusText }; }
  if (res.status === 401) banner("The server refused the command: " + data.detail + " — paste the token above.");
  if (!res.ok) { reply(path + ": " + res.status + " " + (data.detail || ""), false); throw new Error(data.detail); }
  banner("");
  reply(path + ": ok " + (data.run_id ? "(run " + data.run_id + ")" : ""), true);
  return data;
}

function confirmMove(text) {
  return new Promise(resolve => {
    const d = $("confirm");
    $("confirm-text").textContent = text;
    d.returnValue = "";
    d.addEventListener("close", () => resolve(d.returnValue === "ok"), { once: true });
    d.showModal();
  });
}

// ---- formatting ----------------------------------------------------------------------------------
const fmt = (v, digits) => (v === null || v === undefined || !isFinite(v)) ? "–" : v.toFixed(digits);
function setText(id, v) { const el = $(id); if (el.textContent !== v) el.textContent = v; }

// ---- status and samples --------------------------------------------------------------------------
// The states in which no protocol is armed or running (rig/server/commands.py SETUP_STATES).
const SETUP_STATES = new Set(["idle", "done", "aborted", "fault"]);

// One server numbers its snapshots (status_seq); the wall clock (t_unix) can step, so it orders only snapshots
// of different servers (after a restart the count starts again).
function olderThan(s, current) {
  if (s.server_id !== undefined && s.server_id === current.server_id) return s.status_seq < current.status_seq;
  return s.t_unix < current.t_unix;
}

function applyStatus(s) {
  // Responses can arrive out of order (the 2 s poll and a command's refresh in flight together, a loaded
  // host): an older snapshot must not undo a newer one, or the buttons would lag the state for a poll.
  if (ui.status && olderThan(s, ui.status)) return;
  ui.status = s;
  const rig = s.rig, c = s.controller;
  setText("profile", "profile " + rig.profile + (rig.connected ? "" : " (not connected)"));
  if (rig.error) banner("Rig: " + rig.error); else if (!$("banner").textContent.startsWith("The server")) banner("");
  setState(c.state, c.step);
  setText("setup-mode", rig.setup_mode ? "(set-up mode: jog and tare allowed)" : "(not in set-up mode)");
  setText("stage-state", "stage: " + (rig.stage_state || "–") + (rig.estopped ? " — E-STOPPED" : "")
    + " · limits Δx " + rig.limits_mm.dx.join("–") + " mm, Δy " + rig.limits_mm.dy.join("–") + " mm");
  applyControls(c.state, c.busy, rig.connected, rig.setup_mode);
  if (!$("start-dx").value) {
    $("start-dx").value = rig.start_mm[0]; $("start-dy").value = rig.start_mm[1];
    $("fmin-in").value = s.force.f_min_mN;
    $("start-dx").min = rig.limits_mm.dx[0]; $("start-dx").max = rig.limits_mm.dx[1];
    $("start-dy").min = rig.limits_mm.dy[0]; $("start-dy").max = rig.limits_mm.dy[1];
  }
  applyReadout(Object.assign({}, s.position, s.force));
}

// Which buttons act: from the server's status, and again whenever a sample or a transition changes the
// state, so that the buttons never disagree with the state shown beside them until the next poll.
function applyControls(state, busy, connected, setupMode) {
  for (const b of document.querySelectorAll("[data-jog], #tare, #home")) b.disabled = !setupMode;
  $("relax").disabled = busy || !connected;
  $("abort").disabled = !busy;
  $("hold").disabled = state !== "running";
  $("resume").disabled = state !== "holding";
}

function setState(state, step) {
  const el = $("state");
  el.textContent = state; el.className = "pill state-" + state;
  if (ui.status) {
    const connected = ui.status.rig.connected, busy = !SETUP_STATES.has(state);
    applyControls(state, busy, connected, connected && !busy);
  }
  setText("step", String(step));
  const max = ui.status ? ui.status.controller.max_steps : 0;
  let frac = 0;
  const last = ui.samples[ui.samples.length - 1];
  if (state === "done") frac = 1;
  else if (ui.f0 && last && last.f_mN > 0 && last.f_min_mN > 0 && ui.f0 > last.f_min_mN) {
    frac = Math.log(ui.f0 / last.f_mN) / Math.log(ui.f0 / last.f_min_mN);
  }
  $("progress").value = Math.max(0, Math.min(1, frac));
  setText("progress-text", max ? "step " + step + " / " + max : "");
}

function applyReadout(r) {
  setText("dx_set", fmt(r.dx_set_mm, 3) + " mm"); setText("dy_set", fmt(r.dy_set_mm, 3) + " mm");
  setText("dx", fmt(r.dx_mm, 3) + " mm"); setText("dy", fmt(r.dy_mm, 3) + " mm");
  setText("Fx", fmt(r.Fx_N, 4) + " N"); setText("Fy", fmt(r.Fy_N, 4) + " N");
  setText("fx", fmt(r.fx_mN, 2) + " mN"); setText("fy", fmt(r.fy_mN, 2) + " mN");
  setText("f", fmt(r.f_mN, 2) + " mN"); setText("fmin", fmt(r.f_min_mN, 1) + " mN");
  $("f").style.color = (isFinite(r.f_mN) && r.f_mN < r.f_min_mN) ? "#1f7a4d" : "";
}

function onSample(m) {
  ui.stats.samples += 1;
  if (m.t_unix) ui.stats.latencies_ms.push(Date.now() - m.t_unix * 1000);
  if (ui.stats.latencies_ms.length > 20000) ui.stats.latencies_ms.splice(0, 10000);
  m.run = ui.run;
  ui.samples.push(m);
  if (ui.samples.length > MAX_SAMPLES) {
    // a long history, thinned: the older half keeps every other sample, the newer half every sample
    const half = Math.floor(ui.samples.length / 2);
    ui.samples = ui.samples.slice(0, half).filter((_, i) => i % 2 === 0).concat(ui.samples.slice(half));
  }
  if (ui.f0 === null && m.state === "running" && isFinite(m.f_mN)) ui.f0 = m.f_mN;
  applyReadout(m);
  if (m.state !== $("state").textContent || String(m.step) !== $("step").textContent) setState(m.state, m.step);
  ui.dirty = true;
}

function onEvent(m) {
  ui.stats.events += 1;
  const li = document.createElement("li");
  li.textContent = new Date(m.t_unix * 1000).toLocaleTimeString() + "  " + m.kind + ": " + m.message;
  const list = $("events"); list.prepend(li);
  while (list.children.length > 200) list.lastChild.remove();
  if (m.kind === "transition") {
    if (m.to === "armed") { ui.f0 = null; ui.run += 1; }
    setState(m.to, ui.status ? ui.status.controller.step : 0);
  }
  if (m.kind === "run_end" || m.kind === "transition") refreshStatus();
  if (m.kind === "run_end" || (m.kind === "transition" && m.to === "armed")) refreshRuns();
}

function onFrame(m) {
  ui.stats.frames += 1;
  const img = $("frame");
  img.onload = () => drawLattice(m);
  img.src = "data:image/jpeg;base64," + m.jpeg_b64;
  img.dataset.index = m.index;
  const L = m.lattice;
  if (L && L.found && isFinite(L.lx_mm) && isFinite(L.ly_mm)) {
    ui.lattice.push([L.lx_mm, L.ly_mm]);
    if (ui.lattice.length > 2000) ui.lattice.shift();
    ui.dirty = true;
  }
  setText("lattice-note", !L ? "no lattice detection in this server"
    : L.found ? "lattice ℓx " + fmt(L.lx_mm, 3) + " mm, ℓy " + fmt(L.ly_mm, 3) + " mm (camera)"
      : "no lattice: " + (L.reason || L.error || ""));
}

function drawLattice(m) {
  const img = $("frame"), c = $("lattice");
  const w = img.clientWidth, h = img.clientHeight, dpr = window.devicePixelRatio || 1;
  c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0); ctx.clearRect(0, 0, w, h);
  const L = m.lattice;
  if (!L || !L.found || !L.a1_px || !L.a2_px) { c.dataset.nodes = "0"; return; }
  const k = w / m.source_width;  // source pixels -> shown pixels
  const [ox, oy] = L.origin_px, a1 = L.a1_px, a2 = L.a2_px;
  // a patch of 6 x 6 cells of the detected lattice around the anchor, as grid lines, and the two vectors
  const R = 3;
  ctx.strokeStyle = "rgba(250, 204, 21, .95)"; ctx.lineWidth = 1.2;
  const P = (i, j) => [(ox + i * a1[0] + j * a2[0]) * k, (oy + i * a1[1] + j * a2[1]) * k];
  ctx.beginPath();
  for (let i = -R; i <= R; i++) {
    let p = P(i, -R); ctx.moveTo(p[0], p[1]); p = P(i, R); ctx.lineTo(p[0], p[1]);
    p = P(-R, i); ctx.moveTo(p[0], p[1]); p = P(R, i); ctx.lineTo(p[0], p[1]);
  }
  ctx.stroke();
  const nodes = (2 * R + 1) * (2 * R + 1);
  ctx.lineWidth = 2.5; ctx.strokeStyle = "#ef4444";
  ctx.beginPath(); ctx.moveTo(ox * k, oy * k); ctx.lineTo((ox + a1[0]) * k, (oy + a1[1]) * k); ctx.stroke();
  ctx.strokeStyle = "#22c55e";
  ctx.beginPath(); ctx.moveTo(ox * k, oy * k); ctx.lineTo((ox + a2[0]) * k, (oy + a2[1]) * k); ctx.stroke();
  c.dataset.nodes = String(nodes);
}

// ---- plots ---------------------------------------------------------------------------------------
const fplot = new KnitPlot.Plot($("fplot"), { logY: true, xLabel: "time (s)", yLabel: "f (mN)" });
const traj = new KnitPlot.Plot($("traj"), { xLabel: "ℓx (mm)", yLabel: "ℓy (mm)", equal: true });

function redraw() {
  if (!ui.dirty) return;
  ui.dirty = false;
  const S = ui.samples, N = ui.status ? ui.status.rig.stitches : 50;
  const now = S.length ? S[S.length - 1].t_unix : Date.now() / 1000;
  const fpts = S.filter(s => s.t_unix).map(s => [s.t_unix - now, s.f_mN]);
  const fmin = S.length ? S[S.length - 1].f_min_mN : (ui.status ? ui.status.force.f_min_mN : 8);
  const fs = fpts.map(p => p[1]).filter(v => v > 0);
  const fr = [Math.min(fmin / 2, ...fs), Math.max(fmin * 4, ...fs) * 1.3];
  const t0 = fpts.length ? fpts[0][0] : -60;
  fplot.draw([
    { points: [[t0, fmin], [0, fmin]], color: "#c81e1e", dash: [6, 4], width: 1.2, label: "f_min" },
    { points: fpts, color: "#2563eb" },
  ], [Math.min(t0, -1), 0], fr);
  $("fplot").dataset.points = String(fpts.length);

  const run = S.filter(s => s.run === ui.run && isFinite(s.dx_mm) && isFinite(s.dy_mm));
  const tpts = run.map(s => [s.dx_mm / N, s.dy_mm / N]);
  const m = ui.model && ui.model.available ? ui.model : null;
  const curve = m ? m.curve_mm : [];
  const all = tpts.concat(curve, ui.lattice, m && m.terminal_mm ? [m.terminal_mm] : []);
  const xr = KnitPlot.extent(all.map(p => p[0]), 0.08) || [2, 5];
  const yr = KnitPlot.extent(all.map(p => p[1]), 0.08) || [2, 5];
  const series = [
    { points: curve, color: "#9ca3af", width: 2, label: curve.length ? "elastica" : "" },
    { points: tpts, color: "#2563eb", label: tpts.length ? "Δ/N" : "" },
    { points: ui.lattice, color: "#d97706", mode: "dots" },
  ];
  if (m && m.terminal_mm) series.push({ points: [m.terminal_mm], color: "#111827", mode: "marker", label: "T(μ)" });
  if (tpts.length) series.push({ points: [tpts[tpts.length - 1]], color: "#2563eb", mode: "marker" });
  traj.draw(series, xr, yr);
  $("traj").dataset.points = String(tpts.length);
  $("traj").dataset.curve = String(curve.length);
}
setInterval(redraw, 100);
window.addEventListener("resize", () => { ui.dirty = true; });

// ---- server state --------------------------------------------------------------------------------
async function refreshStatus() {
  try { applyStatus(await (await fetch("/api/status")).json()); } catch (e) { /* the live feed shows offline */ }
}

async function refreshRuns() {
  let runs = [];
  try { runs = (await (await fetch("/api/runs")).json()).runs; } catch (e) { return; }
  const body = $("runs").querySelector("tbody");
  body.replaceChildren(...runs.map(r => {
    const tr = document.createElement("tr");
    tr.dataset.run = r.id;
    const cells = [r.id, (r.start_time || "").replace("T", " ").slice(0, 19), r.exit_status, r.steps ?? "", r.samples ?? ""];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = String(c); tr.append(td); }
    const td = document.createElement("td");
    for (const [label, href] of [["HDF5", r.hdf5_url], ["CSV", r.csv_url]]) {
      const a = document.createElement("a"); a.href = href; a.textContent = label; a.download = ""; td.append(a, " ");
    }
    tr.append(td);
    return tr;
  }));
}

// A page opened (or reloaded) mid-run first draws the run so far: GET /api/history has its samples in the
// live feed's form; the live samples that came meanwhile stay after them.  A run that ended is drawn too when
// it ended less than HISTORY_RECENT_S ago (an older one would squeeze the live f plot into its right edge).
const HISTORY_RECENT_S = 600;
async function loadHistory() {
  let h = null;
  try { h = await (await fetch("/api/history")).json(); } catch (e) { return; }
  if (!h || !h.run_id || !h.samples.length) return;
  if (!h.running && Date.now() / 1000 - h.samples[h.samples.length - 1].t_unix > HISTORY_RECENT_S) return;
  const firstLive = ui.samples.length ? ui.samples[0].t_unix : Infinity;
  const earlier = h.samples.filter(s => s.t_unix < firstLive).map(s => Object.assign(s, { run: ui.run, history: true }));
  ui.samples = earlier.concat(ui.samples);
  if (ui.samples.length > MAX_SAMPLES) ui.samples = ui.samples.slice(ui.samples.length - MAX_SAMPLES);
  ui.lattice = h.lattice.concat(ui.lattice).slice(-2000);
  const first = earlier.find(s => s.state === "running" && isFinite(s.f_mN));
  if (first) ui.f0 = first.f_mN;
  ui.history = { run_id: h.run_id, samples: earlier.length, running: h.running };
  ui.dirty = true;
}

async function loadModel() {
  try {
    ui.model = await (await fetch("/api/model")).json();
  } catch (e) { ui.model = null; }
  const m = ui.model;
  setText("model-note", !m ? "" : m.available
    ? "grey: 2D-elastica rest curve (ℓ = " + m.l_mm + " mm, ℓ/d = " + fmt(m.l_over_d, 1) + "); ● T(μ = " + m.mu + ") = ("
      + fmt(m.terminal_mm[0], 3) + ", " + fmt(m.terminal_mm[1], 3) + ") mm; blue: Δx/N, Δy/N of this run; orange: camera"
    : m.pending ? "computing the elastica curve…" : "no model: " + m.reason);
  ui.dirty = true;
  if (m && m.pending) setTimeout(loadModel, 1000);
}

// ---- live feed -----------------------------------------------------------------------------------
function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/api/live");
  ui.ws = ws;
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "pill on"; };
  ws.onclose = () => {
    $("conn").textContent = "offline"; $("conn").className = "pill off";
    setTimeout(connect, 1000);
  };
  ws.onmessage = ev => {
    ui.stats.messages += 1;
    const m = JSON.parse(ev.data);
    if (m.type === "sample") onSample(m);
    else if (m.type === "event") onEvent(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "status") applyStatus(m);
  };
}

// ---- controls ------------------------------------------------------------------------------------
$("estop").addEventListener("click", () => post("/api/estop").then(refreshStatus, () => {}));
$("abort").addEventListener("click", () => post("/api/abort").then(refreshStatus, () => {}));
$("hold").addEventListener("click", () => post("/api/hold").then(refreshStatus, () => {}));
$("resume").addEventListener("click", async () => {
  if (!await confirmMove("Go on with the relaxation (the motors move again)?")) return;
  post("/api/resume").then(refreshStatus, () => {});
});
$("resume-here").addEventListener("click", async () => {
  const fmin = parseFloat($("fmin-in").value);
  if (!await confirmMove("Continue the relaxation from where the fabric is now (a new linked segment) until f < " + fmin + " mN?")) return;
  post("/api/relax", { resume: true, f_min_mN: fmin }).then(refreshStatus, () => {});
});
$("relax-form").addEventListener("submit", async ev => {
  ev.preventDefault();
  const dx = parseFloat($("start-dx").value), dy = parseFloat($("start-dy").value);
  const fmin = parseFloat($("fmin-in").value);
  if (!await confirmMove("Move the stage to the start (" + dx + ", " + dy + ") mm and relax until f < " + fmin + " mN?")) return;
  post("/api/relax", { start_mm: [dx, dy], f_min_mN: fmin }).then(refreshStatus, () => {});
});
for (const b of document.querySelectorAll("[data-jog]")) {
  b.addEventListener("click", async () => {
    const step = parseFloat($("jog-step").value);
    const [sx, sy] = b.dataset.jog.split(",").map(Number);
    const body = { ddx_mm: sx * step, ddy_mm: sy * step };
    if (!await confirmMove("Jog the stage by Δx " + body.ddx_mm + " mm, Δy " + body.ddy_mm + " mm?")) return;
    post("/api/jog", body).then(refreshStatus, () => {});
  });
}
$("tare").addEventListener("click", () => post("/api/tare", { samples: 16 }).then(refreshStatus, () => {}));
$("home").addEventListener("click", async () => {
  if (!await confirmMove("Run the homing cycle (the axes move to their switches)?")) return;
  post("/api/home").then(refreshStatus, () => {});
});
$("refresh-runs").addEventListener("click", refreshRuns);

refreshStatus();
refreshRuns();
loadModel();
connect();
loadHistory();
setInterval(refreshStatus, 2000);
