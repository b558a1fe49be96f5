// phenorig console page: one WebSocket to the console (/ws), which relays the rig.
// No libraries: the page must work offline in the field.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { health: null, link: null, history: {}, windowS: 600, pending: new Map(), nextId: 1,
                ws: null, retryMs: 500, dirty: false };

// ---------- formatting ----------
const fmt = {
  us: (s) => (s == null ? "–" : `${(s * 1e6).toFixed(0)} µs`),
  pct: (x) => (x == null ? "–" : `${(x * 100).toFixed(2)} %`),
  bytes: (b) => {
    if (b == null) return "–";
    const u = ["B", "kB", "MB", "GB", "TB"]; let i = 0;
    while (b >= 1000 && i < u.length - 1) { b /= 1000; i++; }
    return `${b.toFixed(i ? 1 : 0)} ${u[i]}`;
  },
  dur: (s) => {
    if (s == null || !isFinite(s)) return "–";
    s = Math.round(s); const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), r = s % 60;
    return h ? `${h} h ${String(m).padStart(2, "0")} min` : m ? `${m} min ${String(r).padStart(2, "0")} s` : `${r} s`;
  },
  time: (t) => new Date(t * 1000).toLocaleTimeString(),
};

// ---------- the console link ----------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { state.retryMs = 500; };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => {
    for (const [, p] of state.pending) p.resolve({ ok: false, error: "the console closed the connection" });
    state.pending.clear();
    setBadge($("link"), "down", "console unreachable: retrying…");
    setTimeout(connect, state.retryMs);
    state.retryMs = Math.min(state.retryMs * 2, 8000);
  };
}

function send(cmd, args = {}) {
  return new Promise((resolve) => {
    if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
      resolve({ ok: false, error: `${cmd}: not sent: the console is not connected` });
      return;
    }
    const id = state.nextId++;
    state.pending.set(id, { resolve, cmd });
    state.ws.send(JSON.stringify({ id, cmd, args }));
  });
}

async function run(cmd, args = {}, button = null) {
  if (button) button.disabled = true;
  feedback("", `${cmd}: sent…`);
  const reply = await send(cmd, args);
  if (button) button.disabled = false;
  if (reply.ok) feedback("ok", `${cmd}: done${summary(cmd, reply.result)}`);
  else feedback("refused", `refused: ${reply.error}`);
  return reply;
}

function summary(cmd, r) {
  if (!r) return "";
  if (cmd === "start_session") return ` (${r.log})`;
  if (cmd === "stop_session") return ` (${r.state}, ${r.pairs ?? 0} pairs, ${r.drops ?? 0} drops)`;
  if (cmd === "shoot_once") return ` (trigger ${r.trigger_id}${r.dropped ? ", dropped" : ""})`;
  if (cmd === "set_exposure") return ` (${fmt.us(r.exposure_s)})`;
  if (cmd === "set_gain") return ` (gain ${r.gain})`;
  if (cmd.startsWith("turntable")) return ` (${Number(r.angle_deg).toFixed(2)} deg)`;
  return "";
}

function feedback(kind, text) {
  const el = $("feedback");
  el.className = kind; el.textContent = text;
}

// ---------- messages ----------
function onMessage(m) {
  switch (m.type) {
    case "snapshot":
      state.history = m.history || {}; state.windowS = m.window_s || 600;
      $("window-min").textContent = Math.round(state.windowS / 60);
      showLink(m.link); if (m.hello) showHello(m.hello);
      if (m.health) showHealth(m.health);
      for (const p of Object.values(m.previews || {})) showPreview(p);
      $("command-log").innerHTML = "";
      const items = [...(m.commands || []).map((c) => ["command", c.time, c]),
                     ...(m.events || []).map((e) => ["event", e.time, e])].sort((a, b) => a[1] - b[1]);
      for (const [kind, , x] of items) (kind === "command" ? logCommand : logEvent)(x);
      if (m.viewer_url) {  // rerun's web viewer runs beside the console: reach it by the page's own host name
        const a = $("viewer-link"); a.href = m.viewer_url.replaceAll("127.0.0.1", location.hostname); a.hidden = false;
      }
      state.dirty = true;
      break;
    case "link": showLink(m.link); break;
    case "hello": showHello(m.hello); break;
    case "health": showHealth(m.health); addPoints(m.points); break;
    case "points": addPoints(m.points); break;
    case "preview": showPreview(m); break;
    case "event": logEvent(m); break;
    case "command": logCommand(m.entry); break;
    case "reply": {
      const p = state.pending.get(m.id);
      if (p) { state.pending.delete(m.id); p.resolve(m); }
      break;
    }
  }
}

function setBadge(el, cls, text) { el.className = `badge ${cls}`; el.textContent = text; }

function showLink(link) {
  state.link = link;
  if (!link) return;
  if (link.connected) setBadge($("link"), "up", "rig connected");
  else {
    const retry = link.retry_at ? Math.max(0, Math.round(link.retry_at - Date.now() / 1000)) : null;
    setBadge($("link"), "down", `rig unreachable: ${link.error || "connecting"}` +
      (link.attempts ? ` · retrying${retry != null ? ` in ${retry} s` : ""} (attempt ${link.attempts})` : ""));
  }
  $("link").dataset.connected = link.connected ? "true" : "false";
}

function showHello(h) { $("rig-name").textContent = h.rig || "rig"; document.title = `phenorig · ${h.rig}`; }

function showPreview(p) {
  const img = $(`preview-${p.camera}`);
  if (!img) return;
  img.src = `data:image/jpeg;base64,${p.jpeg}`;
  img.dataset.sequence = p.sequence;
  img.hidden = false; $(`no-preview-${p.camera}`).hidden = true;
  $(`seq-${p.camera}`).textContent = `#${p.sequence}`;
}

function showPreviewNotes(h) {
  // previews come from a session's pairs: until one has come, say why there is none (no broken images)
  const why = !h.rig_open ? `the rig is not open${h.rig_error ? ` (${h.rig_error})` : ""}`
    : !h.session ? "no session is running: previews come with a session's pairs" : "waiting for the first pair";
  for (const cam of ["left", "right"]) {
    const img = $(`preview-${cam}`), note = $(`no-preview-${cam}`);
    if (img.dataset.sequence) continue;
    img.hidden = true; note.hidden = false; note.textContent = `no preview: ${why}`;
  }
}

function showHealth(h) {
  state.health = h;
  const acq = h.acquisition || {}, light = acq.light || {}, s = h.session;
  // session; with none running, how the last one ended when it did not finish as planned
  const st = s ? s.state || "running" : null, last = h.last_session;
  const ended = !s && last && last.reason && last.state !== "finished" ? last : null;
  setBadge($("session-state"), st || (ended ? "down" : "idle"), st ? `session ${st}`
    : ended ? `last session ${ended.state}: ${ended.reason}` : (h.rig_open ? "no session" : "rig not open"));
  $("session-state").dataset.state = st || (ended ? ended.state : "none");
  showPreviewNotes(h);
  if (s) {
    const p = s.plan || {};
    const proj = p.projection && p.projection !== "off" && ["turntable", "single"].includes(p.mode)
      ? `, projection ${p.projection}` : "";
    const plan = p.mode === "turntable" ? `turntable, ${p.views} views of ${p.step_deg} deg from ${p.start_deg ?? 0} deg${proj}`
      : p.mode === "free_run" ? `free run at ${p.rate_hz} Hz` : p.mode === "distance" ? `every ${p.spacing_m} m`
      : `single shots${proj}`;
    const limits = [p.pairs ? `${p.pairs} pairs` : null, p.duration_s ? `${fmt.dur(p.duration_s)}` : null]
      .filter(Boolean).join(", ");
    $("session-plan").textContent = plan + (limits && p.mode !== "turntable" ? ` (${limits})` : "");
    const done = s.pairs_done ?? 0, planned = s.pairs_planned;
    const prog = $("session-progress");
    if (planned) { prog.max = planned; prog.value = Math.min(done, planned); }
    else if (s.duration_s) { prog.max = s.duration_s; prog.value = Math.min(s.elapsed_s - (s.paused_s || 0), s.duration_s); }
    else prog.removeAttribute("value");
    $("session-pairs").textContent = `${done}${planned ? ` / ${planned}` : ""} pairs, ${s.drops ?? 0} drops`;
    $("session-elapsed").textContent = fmt.dur(s.elapsed_s) + (s.paused_s ? ` (${fmt.dur(s.paused_s)} paused)` : "");
    $("session-log").textContent = s.log_file || s.log || "–";
    $("session-size").textContent = fmt.bytes(s.log_bytes);
  } else {
    for (const id of ["session-plan", "session-elapsed", "session-log", "session-size", "session-pairs"])
      $(id).textContent = "–";
    $("session-progress").value = 0;
    if (ended) {  // what its log holds
      $("session-pairs").textContent = `${ended.pairs ?? 0} pairs, ${ended.drops ?? 0} drops in the log`;
      $("session-log").textContent = ended.log || "–";
    }
  }
  const running = !!s, paused = st === "paused" || st === "pausing";
  $("start").disabled = running; $("stop").disabled = !running; $("shoot").disabled = !running;
  $("pause").hidden = paused; $("resume").hidden = !paused; $("pause").disabled = !running;
  for (const id of ["set-exposure", "set-gain", "set-strobe", "set-dimming", "mark"]) $(id).disabled = !running;
  $("auto-exposure").disabled = !running; $("projectors").disabled = !running;
  // cameras
  for (const cam of ["left", "right"]) {
    const c = (h.cameras || {})[cam] || {};
    $(`exposure-${cam}`).textContent = fmt.us(c.exposure_s);
    $(`gain-${cam}`).textContent = c.gain != null ? Number(c.gain).toFixed(2) : "–";
    $(`sat-${cam}`).textContent = fmt.pct(c.saturated_share);
  }
  const ae = !!light.auto_exposure;
  if (document.activeElement !== $("auto-exposure")) $("auto-exposure").checked = ae;
  $("exposure-us").disabled = ae || !running; $("set-exposure").disabled = ae || !running;
  $("gain").disabled = ae || !running; $("set-gain").disabled = ae || !running;
  if (light.projectors_on != null && document.activeElement !== $("projectors")) $("projectors").checked = light.projectors_on;
  // rig figures
  $("pair-rate").textContent = acq.pair_rate_hz != null ? `${acq.pair_rate_hz.toFixed(1)} pairs/s` : "–";
  $("drops").textContent = acq.drops != null ? `${acq.drops}` : "–";
  const rec = h.recorder || {};
  $("queue-depth").textContent = rec.queue_depth != null ? `${rec.queue_depth} (pairing ${acq.queue_depth ?? 0})` : "–";
  $("disk-free").textContent = `${fmt.bytes(h.disk_free_bytes)} of ${fmt.bytes(h.disk_total_bytes)}`;
  $("disk-left").textContent = h.disk_time_left_s != null ? `${fmt.dur(h.disk_time_left_s)} at ${fmt.bytes(h.bytes_per_s)}/s` : "–";
  const temps = Object.entries(h.temperatures_c || {});
  $("temperatures").textContent = temps.length ? temps.map(([k, v]) => `${k} ${v.toFixed(1)} °C`).join(", ") : "none reported";
  $("light-lux").textContent = h.light_lux != null ? `${h.light_lux} lx` : "–";
  $("uptime").textContent = fmt.dur(h.uptime_s);
  showDevices(h);
}

function showDevices(h) {
  const body = $("devices").querySelector("tbody");
  const rows = [];
  const devices = h.devices || {};
  if (!h.rig_open) rows.push(["rig", false, h.rig_error ? { reason: h.rig_error } : null]);
  for (const [name, d] of Object.entries(devices)) rows.push([name, d.connected, d.last_fault]);
  body.innerHTML = "";
  for (const [name, up, fault] of rows) {
    const tr = document.createElement("tr");
    tr.dataset.device = name; tr.className = up ? "up" : "down";
    const f = fault ? `${fault.recovered ? "recovered: " : ""}${fault.reason}` +
      (fault.time ? ` (${fmt.time(fault.time)})` : "") : "";
    for (const [cls, text] of [["name", name.replace("_", " ")], ["state", up ? "ok" : "DOWN"], ["fault", f]]) {
      const td = document.createElement("td"); td.className = cls; td.textContent = text; tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

function logItem(cls, t, text) {
  const li = document.createElement("li");
  li.className = cls;
  const tm = document.createElement("time"); tm.textContent = fmt.time(t); li.appendChild(tm);
  li.appendChild(document.createTextNode(text));
  const log = $("command-log");
  log.prepend(li);
  while (log.children.length > 200) log.lastChild.remove();
}

function logCommand(c) {
  const args = Object.entries(c.args || {}).map(([k, v]) => `${k}=${JSON.stringify(v)}`).join(" ");
  logItem(c.ok ? "ok" : "refused", c.time, `${c.cmd}${args ? " " + args : ""}` + (c.ok ? "" : ` — ${c.error}`));
}

function logEvent(e) {
  if (e.event === "fault") logItem("fault", e.time, `fault: ${e.device}: ${e.reason}${e.recovered ? " (recovered)" : ""}`);
  else if (e.event === "mark") logItem("event", e.time, `mark: ${e.note}`);
  else if (e.event === "session") logItem("event", e.time, `session ${e.state}${e.log ? `: ${e.log}` : ""}` +
    (e.pairs != null ? ` (${e.pairs} pairs, ${e.drops} drops)` : "") + (e.reason ? ` — ${e.reason}` : ""));
  else logItem("event", e.time, `${e.event}${e.state ? " " + e.state : ""}`);
}

// ---------- plots ----------
function addPoints(points) {
  if (!points) return;
  for (const [name, p] of Object.entries(points)) {
    const s = state.history[name] || (state.history[name] = []);
    s.push(p);
    const cutoff = p[0] - state.windowS;
    while (s.length && s[0][0] < cutoff) s.shift();
  }
  state.dirty = true;
}

const CHARTS = [
  ["chart-saturation", [["saturated_pct_left", "#58a6ff"], ["saturated_pct_right", "#f0883e"]]],
  ["chart-exposure", [["exposure_us_left", "#58a6ff"], ["exposure_us_right", "#f0883e"]]],
  ["chart-gain", [["gain_left", "#58a6ff"], ["gain_right", "#f0883e"]]],
  ["chart-strobe", [["strobe_delay_us", "#a371f7"], ["strobe_width_us", "#3fb950"]]],
  ["chart-rate", [["pair_rate_hz", "#3fb950"]]],
  ["chart-queue", [["queue_depth", "#d29922"], ["drops", "#f85149"]]],
  ["chart-disk", [["disk_free_gb", "#58a6ff"]]],
  ["chart-light", [["light_lux", "#e3b341"]]],
  ["chart-temperature", [["temperature_max_c", "#f85149"]],
   () => (state.health && !Object.keys(state.health.temperatures_c || {}).length ? "none reported by the rig" : null)],
];

function drawChart(canvas, series, emptyText = null) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (!w || !h) return;
  if (canvas.width !== Math.round(w * dpr)) { canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr); }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  // the x axis spans the data there is (at least a minute), up to the whole window
  const now = Date.now() / 1000;
  let first = now;
  for (const [name] of series) { const s = state.history[name]; if (s && s.length) first = Math.min(first, s[0][0]); }
  const span = Math.min(state.windowS, Math.max(60, now - first)), t0 = now - span;
  let lo = Infinity, hi = -Infinity;
  for (const [name] of series) for (const [t, v] of state.history[name] || []) if (v != null && t >= t0) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  g.font = "11px system-ui, sans-serif"; g.fillStyle = "#9aa5b1";
  if (!isFinite(lo)) { g.fillText((emptyText && emptyText()) || "no data yet", 8, h / 2); return; }
  if (hi - lo < 1e-9) { hi += Math.max(1, Math.abs(hi) * 0.1); lo -= Math.max(1, Math.abs(lo) * 0.1); if (lo < 0 && hi > 0) lo = 0; }
  const pad = 4, left = 50, x = (t) => left + (t - t0) / span * (w - left - pad),
    y = (v) => h - pad - (v - lo) / (hi - lo) * (h - 2 * pad - 12);
  const digits = Math.min(7, Math.max(3, Math.ceil(Math.log10(Math.max(Math.abs(hi), Math.abs(lo)) / (hi - lo))) + 2));
  g.fillText(`${+hi.toPrecision(digits)}`, 2, 12); g.fillText(`${+lo.toPrecision(digits)}`, 2, h - 4);
  g.fillText(`-${fmt.dur(span)}`, left + 2, h - 4);
  g.strokeStyle = "#2c353f"; g.beginPath(); g.moveTo(left, pad); g.lineTo(left, h - pad); g.stroke();
  let lx = left + 4;
  for (const [name, colour] of series) {
    const pts = state.history[name] || [];
    g.strokeStyle = colour; g.lineWidth = 1.5; g.beginPath();
    let pen = false;
    for (const [t, v] of pts) {
      if (t < t0) continue;
      if (v == null) { pen = false; continue; }
      if (pen) g.lineTo(x(t), y(v)); else { g.moveTo(x(t), y(v)); pen = true; }
    }
    g.stroke();
    const last = [...pts].reverse().find((p) => p[1] != null);
    g.fillStyle = colour;
    const label = `${name.replace(/_/g, " ")}${last ? ": " + (+last[1].toPrecision(4)) : ""}`;
    g.fillText(label, lx, 12); lx += g.measureText(label).width + 12;
  }
}

function redraw() {
  if (state.dirty) { for (const [id, series, empty] of CHARTS) drawChart($(id), series, empty); state.dirty = false; }
  requestAnimationFrame(redraw);
}
setInterval(() => { state.dirty = true; if (state.link && !state.link.connected) showLink(state.link); }, 1000);
window.addEventListener("resize", () => { state.dirty = true; });

// ---------- controls ----------
function num(id) { return Number($(id).value); }

function showModeFields() {
  const mode = $("mode").value;
  for (const el of document.querySelectorAll("[data-modes]")) el.hidden = !el.dataset.modes.split(" ").includes(mode);
}
$("mode").addEventListener("change", showModeFields);
showModeFields();

$("start").addEventListener("click", () => {
  const mode = $("mode").value, args = { mode };
  const fields = { free_run: ["rate_hz", "pairs", "duration_s"], turntable: ["views", "step_deg", "start_deg", "projection"],
                   single: ["pairs", "duration_s", "projection"], distance: ["spacing_m", "pairs", "duration_s"] }[mode];
  for (const f of fields) {
    if (f === "projection") { args[f] = $(f).value; continue; }
    const v = num(f);
    if (["pairs", "views"].includes(f)) args[f] = Math.round(v); else args[f] = v;
  }
  const name = $("session-name").value.trim();
  if (name) args.name = name;
  run("start_session", args, $("start"));
});
$("pause").addEventListener("click", () => run("pause_session", {}, $("pause")));
$("resume").addEventListener("click", () => run("resume_session", {}, $("resume")));
$("stop").addEventListener("click", () => run("stop_session", {}, $("stop")));
$("shoot").addEventListener("click", () => run("shoot_once", {}, $("shoot")));
$("mark").addEventListener("click", async () => {
  const note = $("mark-note").value.trim();
  if (!note) { feedback("refused", "mark_event: write a note first"); return; }
  const r = await run("mark_event", { note }, $("mark"));
  if (r.ok) $("mark-note").value = "";
});
$("mark-note").addEventListener("keydown", (e) => { if (e.key === "Enter") $("mark").click(); });
$("set-exposure").addEventListener("click", () => run("set_exposure", { seconds: num("exposure-us") / 1e6 }, $("set-exposure")));
$("set-gain").addEventListener("click", () => run("set_gain", { gain: num("gain") }, $("set-gain")));
$("auto-exposure").addEventListener("change", async (e) => {
  const r = await run("set_auto_exposure", { on: e.target.checked });
  if (!r.ok) e.target.checked = !e.target.checked;
});
$("set-strobe").addEventListener("click", () => run("set_strobe",
  { delay_us: Math.round(num("strobe-delay")), width_us: Math.round(num("strobe-width")) }, $("set-strobe")));
$("dimming").addEventListener("input", () => { $("dimming-out").textContent = `${$("dimming").value} %`; });
$("set-dimming").addEventListener("click", () => {
  const level = num("dimming") / 100;
  const n = Math.max(1, ((state.health?.acquisition?.light?.dimming) || [1]).length);
  run("set_dimming", { levels: Array(n).fill(level) }, $("set-dimming"));
});
$("projectors").addEventListener("change", async (e) => {
  const r = await run("set_projectors", { on: e.target.checked });
  if (!r.ok) e.target.checked = !e.target.checked;
});
$("turntable-move").addEventListener("click", async () => {
  const r = await run("turntable_move", { angle_deg: num("turntable-angle") }, $("turntable-move"));
  if (r.ok) $("turntable-pos").textContent = `at ${Number(r.result.angle_deg).toFixed(2)} deg`;
});
for (const [id, sign] of [["turntable-back", -1], ["turntable-forward", 1]]) {
  $(id).addEventListener("click", async () => {
    const r = await run("turntable_step", { delta_deg: sign * num("turntable-step") }, $(id));
    if (r.ok) $("turntable-pos").textContent = `at ${Number(r.result.angle_deg).toFixed(2)} deg`;
  });
}
$("turntable-home").addEventListener("click", async () => {
  const r = await run("turntable_home", {}, $("turntable-home"));
  if (r.ok) $("turntable-pos").textContent = `at ${Number(r.result.angle_deg).toFixed(2)} deg`;
});

connect();
requestAnimationFrame(redraw);
