// The operator console page (services/console/service.py describes the messages).
"use strict";

const INPUT_HZ = 50;
const KEY_SPEED = 0.5;           // held keys: half deflection, Shift: full
const GAMEPAD_DEAD_ZONE = 0.12;
const MAX_FORCE_N = 3.3;         // the master's peak force (DeviceParams.max_force)
const ACTION_LABELS = { arm: "Arm", takeoff: "Take off", engage: "Engage", hold: "Hold",
                        land: "Land", disarm: "Disarm" };
// A reading older than this (s) is shown greyed with its age: the vehicle's status comes at
// 2 Hz, its state at 200 Hz (uav-sim), the map at 1-2 Hz.
const FRESH_S = { vehicle: 2.0, state: 1.0, gps: 2.5, command: 1.0, force: 1.0, master: 1.0,
                  map: 3.0 };
const $ = (id) => document.getElementById(id);

let ws = null;
let role = "viewer";
let client = null;
let lastStatus = null;
let statusAt = null;             // performance.now() when lastStatus arrived
let lastImage = null;
let imageAt = null;              // performance.now() when lastImage arrived
let pendingToken = null;
let confirmDeadline = null;      // performance.now() when the pending confirmation expires
let handoverFrom = null;
const pointer = { active: false, x: 0, y: 0, id: null };
const keys = new Set();

// ---- input ---------------------------------------------------------------------------------

function clampDisc(x, y) {
  const n = Math.hypot(x, y);
  return n > 1 ? [x / n, y / n] : [x, y];
}

function keyboardInput() {
  let x = 0, y = 0;
  if (keys.has("ArrowRight") || keys.has("KeyD")) x += 1;
  if (keys.has("ArrowLeft") || keys.has("KeyA")) x -= 1;
  if (keys.has("ArrowUp") || keys.has("KeyW")) y += 1;
  if (keys.has("ArrowDown") || keys.has("KeyS")) y -= 1;
  if (x === 0 && y === 0) return null;
  const scale = (keys.has("ShiftLeft") || keys.has("ShiftRight")) ? 1 : KEY_SPEED;
  const n = Math.hypot(x, y);
  return [scale * x / n, scale * y / n];
}

function gamepadInput() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const pad of pads) {
    if (!pad || pad.axes.length < 2) continue;
    const x = pad.axes[0], y = -pad.axes[1];
    if (Math.hypot(x, y) > GAMEPAD_DEAD_ZONE) return clampDisc(x, y);
  }
  return null;
}

function currentInput() {
  if (pointer.active) return { x: pointer.x, y: pointer.y, deadman: true, device: "pointer" };
  const k = keyboardInput();
  if (k) return { x: k[0], y: k[1], deadman: true, device: "keyboard" };
  const g = gamepadInput();
  if (g) return { x: g[0], y: g[1], deadman: true, device: "gamepad" };
  return { x: 0, y: 0, deadman: false, device: "none" };
}

function send(message) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(message));
}

function releaseAll() {
  pointer.active = false;
  pointer.x = pointer.y = 0;
  keys.clear();
  drawStick();
}

setInterval(() => {
  if (role !== "pilot") return;
  if (document.hidden || !document.hasFocus()) { send({ type: "hidden" }); return; }
  send({ type: "input", ...currentInput() });
  drawStick();
}, 1000 / INPUT_HZ);

document.addEventListener("visibilitychange", () => {
  if (document.hidden) { releaseAll(); send({ type: "hidden" }); }
});
window.addEventListener("blur", () => { releaseAll(); send({ type: "hidden" }); });

const DRIVE_KEYS = new Set(["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "KeyW", "KeyA",
                            "KeyS", "KeyD", "ShiftLeft", "ShiftRight"]);
window.addEventListener("keydown", (e) => {
  if ($("confirm").open || !DRIVE_KEYS.has(e.code)) return;
  keys.add(e.code);
  e.preventDefault();
});
window.addEventListener("keyup", (e) => { keys.delete(e.code); });

// ---- the virtual joystick ------------------------------------------------------------------

const stick = $("stick");

function stickPoint(e) {
  const r = stick.getBoundingClientRect();
  const radius = r.width / 2 - 10;
  const dx = (e.clientX - (r.left + r.width / 2)) / radius;
  const dy = -(e.clientY - (r.top + r.height / 2)) / radius;
  [pointer.x, pointer.y] = clampDisc(dx, dy);
}

stick.addEventListener("pointerdown", (e) => {
  if (role !== "pilot") return;
  stick.setPointerCapture(e.pointerId);
  pointer.active = true;
  pointer.id = e.pointerId;
  stickPoint(e);
  drawStick();
});
stick.addEventListener("pointermove", (e) => {
  if (pointer.active && e.pointerId === pointer.id) { stickPoint(e); drawStick(); }
});
for (const ev of ["pointerup", "pointercancel", "lostpointercapture"]) {
  stick.addEventListener(ev, () => { pointer.active = false; pointer.x = pointer.y = 0; drawStick(); });
}

function drawStick() {
  const c = stick.getContext("2d");
  const w = stick.width, h = stick.height, cx = w / 2, cy = h / 2, radius = w / 2 - 10;
  c.clearRect(0, 0, w, h);
  c.strokeStyle = "#444c56";
  c.beginPath(); c.arc(cx, cy, radius, 0, 2 * Math.PI); c.stroke();
  c.beginPath(); c.moveTo(cx - radius, cy); c.lineTo(cx + radius, cy);
  c.moveTo(cx, cy - radius); c.lineTo(cx, cy + radius); c.stroke();
  const inp = role === "pilot" ? currentInput() : { x: 0, y: 0, deadman: false };
  c.fillStyle = inp.deadman ? "#58a6ff" : "#30363d";
  c.beginPath(); c.arc(cx + inp.x * radius, cy - inp.y * radius, 18, 0, 2 * Math.PI); c.fill();
  // the command the master sends, scaled to its full 3 m/s
  if (lastStatus && lastStatus.command.v_s) {
    const [vx, vy] = lastStatus.command.v_s;
    arrow(c, cx, cy, cx + vx / 3 * radius, cy - vy / 3 * radius, "#3fb950", 3);
  }
  c.fillStyle = "#8a96a3"; c.font = "11px sans-serif";
  c.fillText("N", cx - 4, 12); c.fillText("E", w - 12, cy + 4);
}

function arrow(c, x0, y0, x1, y1, colour, width) {
  const len = Math.hypot(x1 - x0, y1 - y0);
  if (len < 2) return;
  const a = Math.atan2(y1 - y0, x1 - x0);
  c.strokeStyle = c.fillStyle = colour;
  c.lineWidth = width;
  c.beginPath(); c.moveTo(x0, y0); c.lineTo(x1, y1); c.stroke();
  c.beginPath(); c.moveTo(x1, y1);
  c.lineTo(x1 - 10 * Math.cos(a - 0.4), y1 - 10 * Math.sin(a - 0.4));
  c.lineTo(x1 - 10 * Math.cos(a + 0.4), y1 - 10 * Math.sin(a + 0.4));
  c.closePath(); c.fill();
  c.lineWidth = 1;
}

// ---- the camera view -----------------------------------------------------------------------

const camera = $("camera");

function drawCamera() {
  const c = camera.getContext("2d");
  if (lastImage) {
    if (camera.width !== lastImage.width * 2) {
      camera.width = lastImage.width * 2;
      camera.height = lastImage.height * 2;
    }
    c.drawImage(lastImage, 0, 0, camera.width, camera.height);
  }
  if (!lastStatus || !lastImage) return;
  const scale = camera.width / lastImage.width;
  c.font = "12px sans-serif";
  for (const f of lastStatus.features) {
    const x = f.u * scale, y = f.v * scale;
    c.strokeStyle = c.fillStyle = f.tracked ? "#3fb950" : "#f85149";
    c.lineWidth = 2;
    c.beginPath();
    if (f.tracked) c.arc(x, y, 7, 0, 2 * Math.PI); else c.rect(x - 6, y - 6, 12, 12);
    c.stroke();
    c.fillText(String(f.id), x + 9, y - 6);
  }
  c.lineWidth = 1;
  // image axes: +x east (right), +y south (down), so north is up on the screen
  const cx = camera.width / 2, cy = camera.height / 2;
  const fa = lastStatus.force;
  const size = fa.f_a ? Math.hypot(fa.f_a[0], fa.f_a[1]) : 0;
  if (size > 0.005) {
    // length ~ sqrt(|F_a| / F_max), so that a weak cue still shows its direction
    const length = Math.max(14, 160 * Math.sqrt(Math.min(size / MAX_FORCE_N, 1)));
    arrow(c, cx, cy, cx + fa.f_a[0] / size * length, cy - fa.f_a[1] / size * length,
          fa.applied ? "#d29922" : "#8a96a3", 4);
  }
  const v = lastStatus.command.v_s;
  if (v) arrow(c, cx, cy, cx + v[0] * 60, cy - v[1] * 60, "#58a6ff", 3);
}

// ---- status --------------------------------------------------------------------------------

function fmt(v, digits = 2, unit = "") {
  return v === null || v === undefined ? "-" : `${Number(v).toFixed(digits)}${unit}`;
}

function ms(seconds) {
  return seconds === null || seconds === undefined ? "-" : fmt(seconds * 1000, 0, " ms");
}

function socketOpen() { return ws !== null && ws.readyState === WebSocket.OPEN; }

// The age (s) now of a reading that was `ageAtStatus` old when the last status was made: it
// keeps counting when the status or the socket stops.
function ageNow(ageAtStatus) {
  if (ageAtStatus === null || ageAtStatus === undefined) return null;
  return ageAtStatus + (performance.now() - statusAt) / 1000;
}

function isFresh(ageAtStatus, kind) {
  const age = ageNow(ageAtStatus);
  return socketOpen() && (performance.now() - statusAt) / 1000 < 1.5 && age !== null &&
    age <= FRESH_S[kind];
}

function oldText(age) { return age === null ? "never seen" : `${Math.round(age)} s old`; }

// Show a reading: as is while fresh; else greyed, with its age ("unknown" for a state that may
// have changed since: armed, mode, link).
function reading(id, text, ageAtStatus, kind, unknownWhenOld = false) {
  const el = $(id);
  if (isFresh(ageAtStatus, kind) || text === "-") {
    el.textContent = text;
    el.classList.remove("aged");
    return;
  }
  const age = oldText(ageNow(ageAtStatus));
  el.textContent = unknownWhenOld ? `unknown (${age})` : `${text} (${age})`;
  el.classList.add("aged");
}

function showStatus(s) {
  lastStatus = s;
  statusAt = performance.now();
  render();
  send({ type: "ack", what: "status" });
}

function render() {
  const s = lastStatus;
  if (!s) return;
  const veh = s.vehicle;
  const sim = veh.autopilot === null;
  const vAge = sim ? veh.state_age_s : veh.status_age_s;
  reading("autopilot", sim ? "simulated (uav-sim)" : veh.autopilot, vAge, sim ? "state" : "vehicle");
  reading("armed", sim ? "-" : (veh.armed ? "armed" : "disarmed"), vAge, "vehicle", true);
  reading("mode", sim ? (veh.flight || "-") : (veh.mode || "-"), vAge, sim ? "state" : "vehicle",
          true);
  reading("altitude", fmt(veh.altitude_m, 1, " m"), veh.state_age_s, "state");
  const gps = veh.gps;
  reading("gps", gps ? `${fmt(gps.sigma_m, 1)} m` : "-", gps ? gps.age_s : null, "gps");
  reading("vehicle-link", sim ? "bus" : (veh.connected ? "connected" : "LOST"), vAge,
          sim ? "state" : "vehicle", true);
  const hb = sim ? null : ageNow(veh.heartbeat_age_s === undefined ? null :
    veh.heartbeat_age_s + (veh.status_age_s || 0));
  reading("heartbeat", sim || hb === null ? "-" : fmt(hb, 1, " s"), vAge, "vehicle");
  const vehicleFresh = isFresh(vAge, sim ? "state" : "vehicle");
  if (!vehicleFresh && !sim && hb !== null) {
    $("heartbeat").textContent = `${fmt(hb, 1, " s")} (no status for ${Math.round(ageNow(vAge))} s)`;
  }
  $("event").textContent = veh.event || "";
  $("event").classList.toggle("aged", !vehicleFresh);
  const imageOld = lastImage !== null && (!socketOpen() || performance.now() - imageAt > 2000);
  camera.classList.toggle("aged", imageOld);
  if (imageOld) {
    $("no-image").hidden = false;
    $("no-image").textContent = `camera image ${Math.round((performance.now() - imageAt) / 1000)} s old`;
  } else if (lastImage !== null) {
    $("no-image").hidden = true;
  }
  const cmd = s.command;
  reading("vs", cmd.v_s ? `(${fmt(cmd.v_s[0])}, ${fmt(cmd.v_s[1])}) m/s` : "-", cmd.age_s,
          "command");
  const f = s.force;
  reading("fa", f.f_a ? `(${fmt(f.f_a[0])}, ${fmt(f.f_a[1])}) N` : "-", f.age_s, "force");
  const cue = $("cue");
  cue.textContent = !f.f_a ? "-" : (f.applied ? "applied" : (f.stale ? "stale (not applied)" :
    (f.feedback_enabled ? "not applied" : "feedback off")));
  cue.className = f.applied && isFresh(f.age_s, "force") ? "good" : "stale";
  reading("latency", ms(f.latency_s), f.age_s, "force");
  const m = s.master;
  reading("tank", !m.seen ? "-" : (m.tank ? `${fmt(m.tank_level * 1000, 2)} mJ` : "off"),
          m.age_s, "master");
  reading("input", `${s.input.device} (${fmt(s.input.deflection[0])}, ${fmt(s.input.deflection[1])})`,
          0, "command");
  const e = s.estimation;
  reading("in-view", String(f.features_in_view ?? "-"), f.age_s, "force");
  reading("map", e.map_features === undefined ? "-" :
    `${e.map_features} (${e.tracked} tracked, ${e.lost} lost)`, e.map_age_s, "map");
  const sig = e.sigma_trend.length ? e.sigma_trend[e.sigma_trend.length - 1][1] : null;
  const chi = e.chi_trend.length ? e.chi_trend[e.chi_trend.length - 1][1] : null;
  reading("sigma", fmt(sig, 4, " 1/m"), e.map_age_s, "map");
  reading("chi", fmt(chi, 4, " 1/m"), e.map_age_s, "map");
  const link = $("link");
  if (!socketOpen()) {
    link.textContent = `disconnected (status ${oldText((performance.now() - statusAt) / 1000)})`;
  }
  drawTrend(e.chi_trend.length ? e.chi_trend : e.sigma_trend);
  const drops = $("drops");
  drops.replaceChildren(...Object.entries(s.drops).map(([k, n]) => {
    const li = document.createElement("li");
    li.textContent = `${k}: ${n}`;
    return li;
  }));
  if (socketOpen()) setRole(s.role, s.seat.pilot);
  updateButtons();
  drawCamera();
}

// Ages keep counting between statuses and after the socket is gone.
setInterval(render, 500);

function drawTrend(points) {
  const cv = $("trend"), c = cv.getContext("2d");
  c.clearRect(0, 0, cv.width, cv.height);
  if (points.length < 2) return;
  const t0 = points[0][0], t1 = points[points.length - 1][0];
  const vmax = Math.max(...points.map((p) => p[1])) || 1;
  c.strokeStyle = "#58a6ff";
  c.beginPath();
  points.forEach(([t, v], i) => {
    const x = (t - t0) / Math.max(t1 - t0, 1e-6) * (cv.width - 4) + 2;
    const y = cv.height - 2 - v / vmax * (cv.height - 4);
    if (i === 0) c.moveTo(x, y); else c.lineTo(x, y);
  });
  c.stroke();
}

// ---- the seat and the actions --------------------------------------------------------------

function setRole(r, pilot) {
  role = r;
  const el = $("role");
  el.textContent = r === "pilot" ? "PILOT" : (pilot ? "view only" : "view only (seat free)");
  el.className = r === "pilot" ? "pill pilot" : "pill";
  $("request-control").hidden = r === "pilot";
  $("give-up").hidden = r !== "pilot";
  if (r !== "pilot") { $("handover").hidden = true; releaseAll(); }
}

function updateButtons() {
  const veh = lastStatus ? lastStatus.vehicle : null;
  const noAutopilot = !veh || veh.autopilot === null;
  for (const b of document.querySelectorAll("#actions button")) {
    b.disabled = role !== "pilot" || noAutopilot;
    b.title = noAutopilot ? "no autopilot on the bus (the simulator flies at once)" : "";
  }
}

for (const [action, label] of Object.entries(ACTION_LABELS)) {
  const b = document.createElement("button");
  b.id = `action-${action}`;
  b.textContent = label;
  if (action === "disarm" || action === "land") b.className = "danger";
  b.addEventListener("click", () => send({ type: "action", action }));
  $("actions").appendChild(b);
}

function showAlert(text) {
  $("alert-text").textContent = text;
  $("alert").hidden = false;
}
$("alert-dismiss").addEventListener("click", () => { $("alert").hidden = true; });

function closeConfirm(value) {
  if ($("confirm").open) $("confirm").close(value);
}

$("confirm").addEventListener("close", () => {
  if ($("confirm").returnValue === "ok" && pendingToken !== null) {
    send({ type: "confirm", token: pendingToken });
  }
  pendingToken = null;
  confirmDeadline = null;
});

// The confirmation's remaining time; at its end the dialog closes itself and says so.
setInterval(() => {
  if (confirmDeadline === null || !$("confirm").open) return;
  const left = (confirmDeadline - performance.now()) / 1000;
  if (left <= 0) {
    const what = $("confirm-text").textContent;
    closeConfirm("expired");
    showAlert(`Not confirmed in time: "${what}" was not sent. Ask again.`);
    return;
  }
  $("confirm-deadline").textContent = `${Math.ceil(left)} s left to confirm`;
}, 200);
$("request-control").addEventListener("click", () => send({ type: "request_control" }));
$("give-up").addEventListener("click", () => send({ type: "give_up" }));
$("hand-over").addEventListener("click", () => {
  if (handoverFrom) send({ type: "hand_over", to: handoverFrom });
  $("handover").hidden = true;
});

// ---- the socket ----------------------------------------------------------------------------

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "blob";
  ws.onopen = () => { $("link").textContent = "connected"; $("link").className = "pill ok"; };
  ws.onclose = () => {
    $("link").textContent = "disconnected"; $("link").className = "pill bad";
    if ($("confirm").open) {
      closeConfirm("lost");
      showAlert("The console's connection was lost: the confirmation was not sent.");
    }
    releaseAll();
    setRole("viewer", null);
    render();
    setTimeout(connect, 1000);
  };
  ws.onmessage = async (ev) => {
    if (typeof ev.data !== "string") {
      lastImage = await createImageBitmap(ev.data);
      imageAt = performance.now();
      $("no-image").hidden = true;
      camera.classList.remove("aged");
      drawCamera();
      send({ type: "ack", what: "image" });
      return;
    }
    const msg = JSON.parse(ev.data);
    if (msg.type === "status") showStatus(msg);
    else if (msg.type === "hello") { client = msg.client; setRole(msg.role, null); }
    else if (msg.type === "role") setRole(msg.role, msg.pilot);
    else if (msg.type === "confirm") {
      releaseAll();
      pendingToken = msg.token;
      confirmDeadline = performance.now() + 1000 * (msg.expires_in_s ?? 10);
      $("confirm-text").textContent = msg.text;
      $("confirm-deadline").textContent = `${Math.ceil(msg.expires_in_s ?? 10)} s left to confirm`;
      if (!$("confirm").open) $("confirm").showModal();
    } else if (msg.type === "handover_request") {
      handoverFrom = msg.from;
      $("handover-from").textContent = msg.from;
      $("handover").hidden = false;
    } else if (msg.type === "sent") $("event").textContent = `sent ${msg.action}`;
    else if (msg.type === "refused") showAlert(`Refused: ${msg.text}`);
  };
}

drawStick();
connect();
