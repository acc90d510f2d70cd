// Have a Look: the phone's page. Plain JS, no build step.
// Camera preview, Snap, "Have a look at what I see", incoming looks, guidance overlay.
"use strict";
const token = new URLSearchParams(location.search).get("t") || "";
const FRAME_WIDTH = 640;          // guidance frames are downscaled to this width
const FRAME_QUALITY = 0.7;        // JPEG quality of guidance frames
const SNAP_WIDTH = 1280;          // snaps (photos for the session) at most this wide
const video = document.getElementById("video");
const canvas = document.getElementById("overlay");
const hint = document.getElementById("hint");
const grab = document.createElement("canvas");
let ws = null, guiding = null, inFlight = false, lastOverlay = null, me = "";
let orientation = null, orientationAsked = false;  // the phone's latest [alpha, beta, gamma] (deviceorientation)

function url(path) { return path + (path.includes("?") ? "&" : "?") + "t=" + encodeURIComponent(token); }

async function startCamera() {
  // window.haveALookStream: a test (or an embedding page) may give its own MediaStream
  let stream = window.haveALookStream;
  if (!stream) {
    if (!window.isSecureContext || !navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
      throw new Error("this page is not a secure context (https), so the browser gives it no camera: "
                      + "open the https link and accept the gateway's certificate");
    }
    try {
      stream = await navigator.mediaDevices.getUserMedia({ video: { facingMode: { ideal: "environment" },
                                                                    width: { ideal: 1280 }, height: { ideal: 720 } }, audio: false });
    } catch (e) {
      const why = e && e.name === "NotAllowedError" ? "the camera was refused: allow it for this site in the browser's settings and reload"
                : e && e.name === "NotFoundError" ? "no camera found" : (e && e.message) || String(e);
      document.body.dataset.camera = "refused";
      throw new Error(why);
    }
  }
  video.srcObject = stream;
  document.body.dataset.camera = "yes";
  await video.play().catch(() => {});
}

// The phone's rotation, sent with each guidance frame: the gateway predicts the frame-to-frame
// homography from it (K R K^-1) to seed its tracker and carry the overlay. iOS asks the user's
// permission (DeviceOrientationEvent.requestPermission, only from a tap): asked on "Guide me".
function onOrientation(e) {
  if (e.alpha == null || e.beta == null || e.gamma == null) return;   // no sensor (desktop)
  orientation = [e.alpha, e.beta, e.gamma];
  document.body.dataset.orientation = "yes";
}

async function askOrientation() {
  if (orientationAsked) return;
  orientationAsked = true;
  const D = window.DeviceOrientationEvent;
  if (!D) { document.body.dataset.orientation = "unsupported"; return; }
  if (typeof D.requestPermission === "function") {                    // iOS 13+
    try {
      if (await D.requestPermission() !== "granted") throw new Error("denied");
    } catch (e) {
      document.body.dataset.orientation = "refused";
      hint.textContent = "motion sensors refused: guidance goes on from the camera alone";
      return;
    }
  }
  window.addEventListener("deviceorientation", onOrientation);
}

function screenAngle() {
  const a = (screen.orientation && screen.orientation.angle) || window.orientation || 0;
  return ((a % 360) + 360) % 360;
}

function frameJpeg(width, quality) {
  const vw = video.videoWidth, vh = video.videoHeight;
  if (!vw || !vh) return Promise.resolve(null);
  const w = Math.min(width, vw), h = Math.round(vh * w / vw);
  grab.width = w; grab.height = h;
  grab.getContext("2d").drawImage(video, 0, 0, w, h);
  return new Promise(res => grab.toBlob(b => res(b), "image/jpeg", quality));
}

async function sendTagged(tag, blob) {
  const body = new Uint8Array(await blob.arrayBuffer());
  const msg = new Uint8Array(body.length + 1);
  msg[0] = tag.charCodeAt(0); msg.set(body, 1);
  ws.send(msg);
}

function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(scheme + "//" + location.host + url("/ws"));
  ws.binaryType = "arraybuffer";
  ws.onmessage = ev => onMessage(JSON.parse(ev.data));
  ws.onclose = () => { hint.textContent = "disconnected - reload the page"; document.body.dataset.connected = "no"; };
}

function onMessage(m) {
  if (m.type === "welcome") { me = m.phone_id; document.getElementById("me").textContent = "you are " + me + " in " + m.session;
                              document.body.dataset.phone = me; document.body.dataset.connected = "yes"; }
  else if (m.type === "snapped") {
    hint.textContent = "shared " + m.gid + (m.exif_focal ? " (focal length from its EXIF)" : "");
    document.body.dataset.snapped = m.gid; document.body.dataset.exifFocal = m.exif_focal ? "yes" : "no";
  }
  else if (m.type === "look") addLook(m);
  else if (m.type === "look-expired") document.querySelectorAll('#look-list li[data-request="' + m.request_id + '"]').forEach((li) => li.remove());
  else if (m.type === "guiding") { guiding = m.request_id; document.getElementById("stop").hidden = false; sendFrame(); }
  else if (m.type === "overlay") { inFlight = false; lastOverlay = m; draw(); if (m.outcome) endGuiding(m.outcome); else sendFrame(); }
  else if (m.type === "stopped") endGuiding("stopped");
  else if (m.type === "asked") addProgress(m.request_id, null, "asked");
  else if (m.type === "progress") addProgress(m.request_id, m.responder, m.state === "done" ? m.outcome : m.state, m);
  else if (m.type === "error") { hint.textContent = "gateway: " + m.message; inFlight = false; }
}

async function sendFrame() {
  if (!guiding || inFlight || !ws || ws.readyState !== 1) return;
  const blob = await frameJpeg(FRAME_WIDTH, FRAME_QUALITY);
  if (!blob) { setTimeout(sendFrame, 50); return; }
  inFlight = true;                 // one frame in flight: the next goes after its overlay
  if (orientation) await sendRotated(blob, orientation); else await sendTagged("F", blob);
}

async function sendRotated(blob, o) {  // "R", alpha beta gamma screen-angle as float32 LE, the JPEG
  const body = new Uint8Array(await blob.arrayBuffer());
  const msg = new Uint8Array(1 + 16 + body.length);
  msg[0] = "R".charCodeAt(0);
  const dv = new DataView(msg.buffer);
  [o[0], o[1], o[2], screenAngle()].forEach((v, i) => dv.setFloat32(1 + 4 * i, v, true));
  msg.set(body, 17);
  ws.send(msg);
}

function endGuiding(outcome) {
  guiding = null; document.getElementById("stop").hidden = true;
  hint.textContent = outcome === "success" ? "success: you see it" : "guidance ended: " + outcome;
}

function addLook(m) {
  const li = document.createElement("li");
  li.dataset.request = m.request_id;
  li.innerHTML = '<img alt="what they see"><span></span><button class="accept" type="button">Guide me</button>';
  li.querySelector("img").src = m.thumb;
  li.querySelector("span").textContent = m.requester;
  li.querySelector("button").onclick = () => {        // a tap: iOS may ask for the motion sensors here
    askOrientation().finally(() => ws.send(JSON.stringify({ type: "accept", request_id: m.request_id })));
  };
  document.getElementById("look-list").prepend(li);
}

function addProgress(rid, responder, state, m) {
  const list = document.getElementById("progress-list");
  const id = rid + "/" + (responder || "");
  let li = list.querySelector('[data-key="' + CSS.escape(id) + '"]');
  if (!li) { li = document.createElement("li"); li.dataset.key = id; li.dataset.request = rid;
             if (responder) li.dataset.responder = responder; list.prepend(li); }
  li.dataset.state = state;
  let text = (responder || "look " + rid) + ": " + state;
  if (m && m.rotation_deg != null) text += " (" + m.rotation_deg.toFixed(0) + " deg to go)";
  if (m && m.steps != null) text += " after " + m.steps + " steps";
  li.textContent = text;
}

function draw() {
  const r = canvas.getBoundingClientRect();
  canvas.width = Math.round(r.width); canvas.height = Math.round(r.height);
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  const m = lastOverlay;
  if (!m) return;
  canvas.dataset.state = m.state;
  canvas.dataset.count = String(Number(canvas.dataset.count || 0) + 1);  // overlays drawn (tests wait on it)
  canvas.dataset.rotation = m.rotation_deg == null ? "" : m.rotation_deg.toFixed(1);
  canvas.dataset.overlay = JSON.stringify({ circle: m.circle, arrow: m.arrow, w: m.w, h: m.h, state: m.state,
                                            rotation_deg: m.rotation_deg, final: m.final,
                                            orientation: m.orientation || null });
  hint.textContent = m.text + (m.rotation_deg != null && m.state !== "done" ? " - " + m.rotation_deg.toFixed(0) + " deg to go" : "");
  const sx = canvas.width / m.w, sy = canvas.height / m.h;
  const line = (l, colour) => {       // a x + b y + c = 0 clipped to the frame
    const [a, b, c] = l, pts = [];
    if (Math.abs(b) > 1e-9) { pts.push([0, -c / b]); pts.push([m.w, -(a * m.w + c) / b]); }
    else if (Math.abs(a) > 1e-9) { pts.push([-c / a, 0]); pts.push([-c / a, m.h]); }
    if (pts.length < 2) return;
    g.strokeStyle = colour; g.lineWidth = 2; g.beginPath();
    g.moveTo(pts[0][0] * sx, pts[0][1] * sy); g.lineTo(pts[1][0] * sx, pts[1][1] * sy); g.stroke();
  };
  m.inliers.forEach(l => line(l, "#0c0")); m.outliers.forEach(l => line(l, "#e22"));
  const centred = m.state === "centred" || m.state === "done";
  g.strokeStyle = centred ? "#0f0" : "#fff"; g.lineWidth = 3;
  const [x0, y0, x1, y1] = m.box; g.strokeRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
  g.strokeStyle = centred ? "#0f0" : "#fd0"; g.lineWidth = 4;
  if (m.circle) { g.beginPath(); g.arc(m.circle[0] * sx, m.circle[1] * sy, 18, 0, 2 * Math.PI); g.stroke(); }
  else if (m.arrow) {
    const cx = canvas.width / 2, cy = canvas.height / 2, L = Math.min(canvas.width, canvas.height) * 0.35;
    const tx = cx + m.arrow[0] * L, ty = cy + m.arrow[1] * L, ang = Math.atan2(m.arrow[1], m.arrow[0]);
    g.beginPath(); g.moveTo(cx, cy); g.lineTo(tx, ty);
    g.lineTo(tx - 20 * Math.cos(ang - 0.5), ty - 20 * Math.sin(ang - 0.5)); g.moveTo(tx, ty);
    g.lineTo(tx - 20 * Math.cos(ang + 0.5), ty - 20 * Math.sin(ang + 0.5)); g.stroke();
  }
  if (m.state === "no-overlap") { g.fillStyle = "#a33c"; g.fillRect(0, canvas.height - 40, canvas.width, 40);
                                  g.fillStyle = "#fff"; g.font = "20px sans-serif"; g.fillText("no overlapping photo", 12, canvas.height - 14); }
}

document.getElementById("snap").onclick = async () => { const b = await frameJpeg(SNAP_WIDTH, 0.9); if (b) sendTagged("S", b); };
document.getElementById("ask").onclick = async () => { const b = await frameJpeg(SNAP_WIDTH, 0.9); if (b) sendTagged("L", b); };
// a photo file (its EXIF focal length gives the gateway its K; the camera's own frames carry none)
document.getElementById("upload").onchange = (ev) => { const f = ev.target.files[0]; if (f) sendTagged("U", f); ev.target.value = ""; };
document.getElementById("stop").onclick = () => ws.send(JSON.stringify({ type: "stop" }));
window.addEventListener("resize", draw);

window.haveALook = { start: async () => { await startCamera(); connect(); } };
if (!window.haveALookManual) window.haveALook.start().catch(e => { hint.textContent = "camera: " + e.message; });
