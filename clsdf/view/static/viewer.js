// clsdf view: the page. Frames arrive over the WebSocket as [4-byte header length][JSON header][JPEG]; each is
// acknowledged once drawn, which lets the server render the next one (backpressure). The camera is computed
// here (orbit, pan, dolly, fly) and sent as position/target/up/fov with a timestamp that the frame reflecting
// it echoes, so input-to-frame latency is measured where the user sees it. No dependencies, no build step.
"use strict";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token") || "";
const wsUrl = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws?token=" +
  encodeURIComponent(token);

// State the tests and the benchmark read (window.clsdfView).
const view = {
  connected: false, hello: null, frames: 0, lastHeader: null, camera: null, settings: {}, preset: null,
  errors: [], sceneError: null, pick: null, measure: null, latencies: [], records: [], closed: false,
  aov: "color",
};
window.clsdfView = view;
view.sendRaw = (text) => ws.send(text);  // for the tests' fuzz: bytes the page itself would never send

const canvas = $("frame");
const ctx2d = canvas.getContext("2d");
let ws = null;

function send(obj) {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
}

function showMessage(text) {
  const m = $("message");
  m.textContent = text;
  m.hidden = !text;
  if (text) view.errors.push(text);
  clearTimeout(showMessage.t);
  if (text) showMessage.t = setTimeout(() => { m.hidden = true; }, 8000);
}

function showSceneError(text) {
  view.sceneError = text || null;
  const e = $("scene-error");
  e.textContent = text ? "scene not reloaded (the last good scene keeps running): " + text : "";
  e.hidden = !text;
}

// ---- vectors ------------------------------------------------------------------------------------------------
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const mul = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const len = (a) => Math.sqrt(dot(a, a));
const norm = (a) => mul(a, 1 / (len(a) || 1));
function rotate(v, axis, ang) {  // Rodrigues
  const k = norm(axis), c = Math.cos(ang), s = Math.sin(ang);
  return add(add(mul(v, c), mul(cross(k, v), s)), mul(k, dot(k, v) * (1 - c)));
}

// ---- camera -------------------------------------------------------------------------------------------------
let moving = false, stopTimer = null, pending = false;

function cameraChanged() {
  moving = true;
  clearTimeout(stopTimer);
  stopTimer = setTimeout(() => { moving = false; sendCamera(); }, 150);
  if (!pending) { pending = true; requestAnimationFrame(() => { pending = false; sendCamera(); }); }
  updateToml();
}

function sendCamera() {
  const c = view.camera;
  send({ type: "camera", position: c.position, target: c.target, up: c.up, fov: c.fov,
    stamp: performance.now(), moving });
}

function basis() {
  const c = view.camera;
  const f = norm(sub(c.target, c.position));
  const r = norm(cross(f, c.up));
  const u = cross(r, f);
  return { f, r, u, dist: len(sub(c.target, c.position)) };
}

function orbit(dx, dy) {
  const c = view.camera, b = basis();
  let off = sub(c.position, c.target);
  off = rotate(off, c.up, -dx * 0.006);
  const off2 = rotate(off, b.r, -dy * 0.006);
  // Keep away from the poles, where the view direction meets the up vector.
  if (Math.abs(dot(norm(off2), norm(c.up))) < 0.995) off = off2;
  c.position = add(c.target, off);
}

function pan(dx, dy) {
  const c = view.camera, b = basis();
  const s = 2 * b.dist * Math.tan((c.fov * Math.PI) / 360) / canvas.height;
  const d = add(mul(b.r, -dx * s), mul(b.u, dy * s));
  c.position = add(c.position, d);
  c.target = add(c.target, d);
}

function dolly(amount) {
  const c = view.camera;
  const off = mul(sub(c.position, c.target), Math.exp(amount));
  if (len(off) > 1e-4) c.position = add(c.target, off);
}

function look(dx, dy) {  // fly mode: turn the view about the camera's position
  const c = view.camera, b = basis();
  let f = rotate(b.f, c.up, -dx * 0.004);
  const f2 = rotate(f, cross(f, c.up), -dy * 0.004);
  if (Math.abs(dot(norm(f2), norm(c.up))) < 0.995) f = f2;
  c.target = add(c.position, mul(f, b.dist));
}

const keys = new Set();
let flyLast = 0;
function flyStep(t) {
  if (!keys.size) { flyLast = 0; return; }
  const dt = flyLast ? Math.min((t - flyLast) / 1000, 0.1) : 0;
  flyLast = t;
  const c = view.camera, b = basis();
  const speed = Math.max(b.dist, 1) * 0.8 * dt * (keys.has("shift") ? 4 : 1);
  let d = [0, 0, 0];
  if (keys.has("w")) d = add(d, b.f);
  if (keys.has("s")) d = sub(d, b.f);
  if (keys.has("d")) d = add(d, b.r);
  if (keys.has("a")) d = sub(d, b.r);
  if (keys.has("e")) d = add(d, norm(c.up));
  if (keys.has("q")) d = sub(d, norm(c.up));
  if (len(d) > 0) {
    d = mul(norm(d), speed);
    c.position = add(c.position, d);
    c.target = add(c.target, d);
    cameraChanged();
  }
  requestAnimationFrame(flyStep);
}

let drag = null;
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("mousedown", (e) => {
  canvas.focus();
  drag = { x: e.clientX, y: e.clientY, x0: e.clientX, y0: e.clientY, button: e.button, shift: e.shiftKey,
    t: performance.now() };
  e.preventDefault();
});
window.addEventListener("mousemove", (e) => {
  if (!drag || !view.camera) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  if (!dx && !dy) return;
  if ($("mode").value === "fly") look(dx, dy);
  else if (drag.button === 2 || drag.shift) pan(dx, dy);
  else orbit(dx, dy);
  cameraChanged();
});
window.addEventListener("mouseup", (e) => {
  if (!drag) return;
  const still = Math.abs(e.clientX - drag.x0) + Math.abs(e.clientY - drag.y0) < 3;
  if (still && drag.button === 0) {
    const r = canvas.getBoundingClientRect();
    const x = (e.clientX - r.left) / r.width, y = (e.clientY - r.top) / r.height;
    if (x >= 0 && x < 1 && y >= 0 && y < 1) send({ type: "pick", x, y });
  }
  drag = null;
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  if (!view.camera) return;
  dolly(Math.max(-0.5, Math.min(0.5, e.deltaY * 0.001)));
  cameraChanged();
}, { passive: false });
canvas.addEventListener("keydown", (e) => {
  const k = e.key.toLowerCase();
  if ("wasdqe".includes(k) && k.length === 1) {
    if (!keys.size) requestAnimationFrame(flyStep);
    keys.add(k);
    e.preventDefault();
  }
  if (k === "shift") keys.add("shift");
  if (k === "f" && !e.ctrlKey) send({ type: "frame" });
  if (k === "r" && !e.ctrlKey) send({ type: "reset" });
});
canvas.addEventListener("keyup", (e) => keys.delete(e.key.toLowerCase()));
canvas.addEventListener("blur", () => keys.clear());

const fmt = (v) => "[" + v.map((x) => Number(x.toFixed(4))).join(", ") + "]";
function cameraToml() {
  const c = view.camera;
  const res = view.lastHeader && !view.lastHeader.low ? [view.lastHeader.width, view.lastHeader.height] :
    [canvas.width, canvas.height];
  return "[camera]\nposition = " + fmt(c.position) + "\ntarget = " + fmt(c.target) + "\nup = " + fmt(c.up) +
    "\nfov = " + Number(c.fov.toFixed(4)) + "\nresolution = [" + res.join(", ") + "]\n";
}
function updateToml() { if (view.camera) $("camera-toml").value = cameraToml(); }

$("btn-frame").onclick = () => send({ type: "frame" });
$("btn-reset").onclick = () => send({ type: "reset" });
$("btn-copy").onclick = async () => {
  updateToml();
  const text = $("camera-toml").value;
  try { await navigator.clipboard.writeText(text); showMessage("camera copied as TOML"); }
  catch (err) { $("camera-toml").select(); showMessage("select the text and copy it (the clipboard refused)"); }
};
$("aov").onchange = (e) => { view.aov = e.target.value; send({ type: "aov", name: e.target.value }); };
$("preset").onchange = (e) => send({ type: "preset", name: e.target.value || null });
$("btn-measure").onclick = () => { $("measure").textContent = "measuring (seconds)..."; send({ type: "measure" }); };
let playing = false;
$("btn-play").onclick = () => {
  playing = !playing;
  $("btn-play").textContent = playing ? "pause" : "play";
  send({ type: "play", playing });
};
$("scrub").oninput = (e) => send({ type: "scrub", frame: Number(e.target.value) });

// ---- controls from the settings' specification ---------------------------------------------------------------
function buildSettings(spec) {
  const root = $("settings");
  root.textContent = "";
  const groups = {};
  for (const row of spec) {
    const g = row.key.split(".")[0];
    if (!groups[g]) {
      const d = document.createElement("details");
      d.open = g === "accel" || g === "trace";
      const s = document.createElement("summary");
      s.textContent = g;
      d.appendChild(s);
      root.appendChild(d);
      groups[g] = d;
    }
    const label = document.createElement("label");
    label.title = row.doc;
    const name = document.createElement("span");
    name.textContent = row.key.slice(g.length + 1);
    label.appendChild(name);
    let input;
    if (row.kind === "choice") {
      input = document.createElement("select");
      for (const c of row.choices) {
        const o = document.createElement("option");
        o.value = String(c); o.textContent = String(c);
        input.appendChild(o);
      }
    } else {
      input = document.createElement("input");
      input.type = "number";
      if (row.lo !== null) input.min = row.lo;
      if (row.hi !== null) input.max = row.hi;
      input.step = row.kind === "int" ? "1" : "any";
    }
    input.id = "set-" + row.key;
    input.dataset.key = row.key;
    input.dataset.kind = row.kind;
    input.onchange = () => {
      const raw = input.value;
      const numeric = row.kind !== "choice" || typeof row.choices[0] === "number";
      send({ type: "set", key: row.key, value: numeric && raw !== "" && !isNaN(Number(raw)) ? Number(raw) : raw });
    };
    label.appendChild(input);
    groups[g].appendChild(label);
  }
}

function showSettings(msg) {
  view.settings = msg.settings;
  view.preset = msg.preset;
  $("preset").value = msg.preset || "";
  for (const [k, v] of Object.entries(msg.settings)) {
    const el = $("set-" + k);
    if (!el) continue;
    if (document.activeElement !== el) el.value = String(v);
    el.parentElement.classList.toggle("changed", k in msg.changed);
  }
}

function fillSelect(el, values, blank) {
  el.textContent = "";
  if (blank) { const o = document.createElement("option"); o.value = ""; o.textContent = blank; el.appendChild(o); }
  for (const v of values) { const o = document.createElement("option"); o.value = v; o.textContent = v; el.appendChild(o); }
}

function onHello(msg) {
  view.hello = msg;
  $("scene-name").textContent = msg.scene;
  fillSelect($("aov"), msg.aovs);
  $("aov").value = view.aov;
  fillSelect($("preset"), msg.presets, "(none)");
  buildSettings(msg.spec);
  showSettings(msg);
  view.camera = msg.camera;
  updateToml();
  const tl = msg.timeline;
  $("anim").hidden = !tl;
  if (tl) { $("scrub").min = tl.first; $("scrub").max = tl.last; }
}

// ---- the timing chart ---------------------------------------------------------------------------------------
const COLORS = ["#e6194b", "#3cb44b", "#ffe119", "#4363d8", "#f58231", "#911eb4", "#46f0f0", "#f032e6",
  "#bcf60c", "#fabebe", "#008080", "#e6beff", "#9a6324", "#fffac8", "#800000", "#aaffc3"];
const stageColor = {};
function drawChart() {
  const c = $("chart"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const recs = view.records.slice(-120);
  if (!recs.length) return;
  const max = Math.max(...recs.map((r) => r.render_ms + r.encode_ms + r.page_ms), 1);
  const w = c.width / 120;
  recs.forEach((r, i) => {
    let y = c.height;
    const parts = Object.entries(r.timings).concat([["encode", r.encode_ms], ["page", r.page_ms]]);
    for (const [stage, ms] of parts) {
      if (!(stage in stageColor)) stageColor[stage] = COLORS[Object.keys(stageColor).length % COLORS.length];
      const h = (ms / max) * (c.height - 12);
      g.fillStyle = stageColor[stage];
      g.fillRect(i * w, y - h, Math.max(w - 1, 1), h);
      y -= h;
    }
  });
  g.fillStyle = "#aaa";
  g.fillText(max.toFixed(1) + " ms", 2, 10);
  $("legend").innerHTML = Object.entries(stageColor).map(([s, col]) =>
    '<span><i style="background:' + col + '"></i>' + s + "</span>").join("");
}

// ---- frames -------------------------------------------------------------------------------------------------
let fpsTimes = [];
let latencyStamp = 0;
async function onFrame(buf, received) {
  const dv = new DataView(buf);
  const n = dv.getUint32(0);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const blob = new Blob([new Uint8Array(buf, 4 + n)], { type: "image/jpeg" });
  if (header.kind === "flip") {
    const img = $("flip");
    img.src = URL.createObjectURL(blob);
    img.hidden = false;
    return;
  }
  const t0 = performance.now();
  const bmp = await createImageBitmap(blob);
  if (!header.low && (canvas.width !== bmp.width || canvas.height !== bmp.height)) {
    canvas.width = bmp.width; canvas.height = bmp.height;
  }
  ctx2d.drawImage(bmp, 0, 0, canvas.width, canvas.height);
  bmp.close();
  const shown = performance.now();
  send({ type: "ack", seq: header.seq });
  view.frames += 1;
  view.lastHeader = header;
  const rec = { seq: header.seq, render_ms: header.render_ms + header.setup_ms, encode_ms: header.encode_ms,
    colorize_ms: header.colorize_ms,
    transfer_ms: Math.max(0, received.wall - header.sent), page_ms: shown - t0 + (t0 - received.perf),
    timings: header.timings, stamp: header.stamp, shown, aov: header.aov };
  if (header.stamp > latencyStamp) {  // the first frame that reflects this camera message
    latencyStamp = header.stamp;
    rec.latency_ms = shown - header.stamp;
    view.latencies.push(rec.latency_ms);
  }
  view.records.push(rec);
  if (view.records.length > 2000) view.records.splice(0, 1000);
  fpsTimes.push(shown);
  fpsTimes = fpsTimes.filter((t) => shown - t < 2000);
  const fps = fpsTimes.length > 1 ? (fpsTimes.length - 1) * 1000 / (shown - fpsTimes[0]) : 0;
  $("fps").textContent = fps.toFixed(1) + " fps";
  $("latency").textContent = rec.latency_ms !== undefined ? "latency " + rec.latency_ms.toFixed(0) + " ms" : "";
  $("res").textContent = header.width + "x" + header.height + (header.low ? " (moving)" : "") +
    (header.still > 1 ? " still " + header.still : "") + " frame " + header.seq;
  if (view.hello && view.hello.timeline) {
    $("anim-frame").textContent = "frame " + header.frame.toFixed(1);
    if (playing) $("scrub").value = header.frame;
  }
  drawChart();
}

function onText(msg) {
  switch (msg.type) {
    case "hello": onHello(msg); break;
    case "settings": showSettings(msg); break;
    case "camera": view.camera = { position: msg.position, target: msg.target, up: msg.up, fov: msg.fov };
      updateToml(); break;
    case "pick":
      view.pick = msg;
      $("pick").textContent = msg.object === null ? "sky (no object) at " + msg.pixel + "\nsteps " + msg.steps :
        "object   " + msg.object + "\nmaterial " + msg.material + "\ndepth    " + msg.depth.toFixed(4) +
        "\nnormal   " + fmt(msg.normal) + "\nsteps    " + msg.steps + "\npixel    " + msg.pixel;
      break;
    case "measure":
      view.measure = msg.metrics;
      $("measure").textContent = Object.entries(msg.metrics).map(([k, v]) =>
        k.padEnd(18) + (v === null ? "-" : v.toPrecision(4))).join("\n");
      break;
    case "scene":
      if (msg.ok) { showSceneError(null); onHello(msg); } else showSceneError(msg.error);
      break;
    case "error": showMessage(msg.message); break;
  }
}

function connect() {
  ws = new WebSocket(wsUrl);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { view.connected = true; };
  ws.onclose = () => { view.connected = false; view.closed = true; showMessage("disconnected from the server"); };
  ws.onmessage = (e) => {
    if (typeof e.data === "string") onText(JSON.parse(e.data));
    else onFrame(e.data, { wall: Date.now(), perf: performance.now() });
  };
}
connect();
