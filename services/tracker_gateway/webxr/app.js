// astro-teleop operator page: enters an immersive WebXR session (VR, or AR with passthrough
// where the headset offers it), streams the headset and controller poses with every button
// and axis once per XR frame, and shows in the headset the robot (measured, solid), the IK
// solution (ghost), the robot's camera and the gateway's status. Everything is served by the
// gateway itself: three.js and msgpack from its verified vendor folder (see index.html's
// import map), no CDN, no build step.

import * as THREE from "three";
import { handJointsOf, isTrackedHand } from "./hands.js";
import { Hud } from "./hud.js";
import { Link } from "./link.js";
import { RobotScene } from "./scene3d.js";

const $ = (id) => document.getElementById(id);
const PERF_WINDOW = 240; // frames kept for the per-frame cost statistics
const MIN_DISPLAY_RATE_HZ = 30;
const page = {
  link: null, session: null, refSpace: null, refSpaceType: "", mode: "", hud: null,
  renderer: null, camera: null, robot: null, xrFrames: 0, fps: 0, fpsT0: 0, fpsN: 0,
  viewCycle: null, squeeze: { left: false, right: false }, frameMs: [], readbacks: [],
};
window.astroTeleop = page; // for the operator's devtools and the browser test

function poseOf(transform) {
  const p = transform.position, q = transform.orientation;
  return { p: [p.x, p.y, p.z], q: [q.x, q.y, q.z, q.w] };
}

function gamepadOf(src) {
  const gp = src.gamepad;
  if (!gp) return null;
  return {
    profiles: src.profiles.slice(0, 8),
    mapping: gp.mapping || "",
    buttons: Array.from(gp.buttons).slice(0, 16).map(
      (b) => [!!b.pressed, !!b.touched, Math.min(1, Math.max(0, b.value || 0))]),
    axes: Array.from(gp.axes).slice(0, 8).map((a) => Math.min(1, Math.max(-1, a))),
  };
}

function gatewayStatus() {
  const s = page.link.state;
  return (s.status && s.status.gateway) || {};
}

function statusLines() {
  const s = page.link.state;
  const lines = [];
  if (s.connected) lines.push(`● connected  session ${s.session}`);
  else if (s.refused) lines.push(`○ REFUSED: ${s.refused}`);
  else if (s.takenOverBy) lines.push(`○ TAKEN OVER by ${s.takenOverBy}`);
  else lines.push("○ disconnected, reconnecting…");
  const g = gatewayStatus();
  if ("enabled" in g) lines.push(g.enabled ? "ENABLED" : "disabled (robot holds)");
  if ("calibrated" in g) lines.push(g.calibrated ? "calibrated" : "NOT calibrated");
  if ("engaged_sets" in g) {
    lines.push(`clutch: ${g.engaged_sets.length ? g.engaged_sets.join(", ") : "none engaged"}`);
  }
  if (Array.isArray(g.grasps)) {
    lines.push("grasp: " + g.grasps.map(
      (x) => `${x.side[0].toUpperCase()} ${x.grasp_type} ${Number(x.closure).toFixed(2)}`).join("  "));
  } else if ("grasp_type" in g) lines.push(`grasp: ${g.grasp_type}`);
  const lat = "latency_ms" in g ? `latency ${Number(g.latency_ms).toFixed(1)} ms  ` : "";
  const rtt = s.rttMs === null ? "" : `rtt ${s.rttMs.toFixed(1)} ms  `;
  lines.push(`${lat}${rtt}${page.fps.toFixed(0)} fps`);
  if (page.robot && page.robot.hasRobot) lines.push(`view: ${page.robot.view.replace("_", " ")}`);
  if (g.message) lines.push(String(g.message));
  if (s.lastError) lines.push(`last error: ${s.lastError}`);
  return lines;
}

function onStatus() {
  const g = gatewayStatus();
  if (page.robot) {
    if (typeof g.heading_rad === "number") page.robot.heading = g.heading_rad;
    // cycle_view is the gateway's event (layouts.toml): step once per count it adds.
    if (typeof g.view_cycle === "number") {
      if (page.viewCycle !== null && g.view_cycle !== page.viewCycle) page.robot.cycleView();
      page.viewCycle = g.view_cycle;
    }
  }
  render();
}

function render() {
  const lines = statusLines();
  $("status").textContent = lines.join("\n");
  const s = page.link.state;
  // A takeover helps only against another page; not without the token or when disabled.
  $("takeover").hidden = !((s.refused && s.refusedCode === "owned") || s.takenOverBy);
  const g = gatewayStatus();
  const accent = !s.connected ? "#c0392b" : g.enabled ? "#27ae60" : "#f39c12";
  if (page.hud) page.hud.setLines(lines, accent);
}

function onBinary(msg) {
  if (!page.robot) return;
  if (msg.type === "robot_geometry") page.robot.setGeometry(msg);
  else if (msg.type === "robot_pose") page.robot.applyPose(msg);
  else if (msg.type === "camera_frame") page.robot.applyCamera(msg);
}

function percentile(sorted, p) {
  return sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))] : 0;
}

// Per-frame JS cost of the robot scene and the render call [ms] over the last frames.
page.frameCost = () => {
  const ms = [...page.frameMs].sort((a, b) => a - b);
  const mean = ms.reduce((a, b) => a + b, 0) / Math.max(1, ms.length);
  return { n: ms.length, mean_ms: mean, p50_ms: percentile(ms, 0.5), p99_ms: percentile(ms, 0.99),
    max_ms: ms.length ? ms[ms.length - 1] : 0 };
};

// Read the XR framebuffer right after the next frame is drawn: RGBA every `step` pixels.
page.readPixels = (step = 2) => new Promise((resolve) => page.readbacks.push({ step, resolve }));

function readback(gl, layer, t0) {
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const all = new Uint8Array(w * h * 4);
  gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, all);
  page.renderer.resetState();
  for (const { step, resolve } of page.readbacks.splice(0)) {
    const sw = Math.floor(w / step), sh = Math.floor(h / step);
    const out = new Uint8Array(sw * sh * 4);
    for (let y = 0, o = 0; y < sh; y++) {
      const row = (h - 1 - y * step) * w; // top row first (GL rows start at the bottom)
      for (let x = 0; x < sw; x++, o += 4) {
        const i = (row + x * step) * 4;
        out[o] = all[i]; out[o + 1] = all[i + 1]; out[o + 2] = all[i + 2]; out[o + 3] = all[i + 3];
      }
    }
    let bin = "";
    for (let i = 0; i < out.length; i += 0x8000) bin += String.fromCharCode(...out.subarray(i, i + 0x8000));
    resolve({ width: sw, height: sh, rgba: btoa(bin), view: page.robot.view, frame: page.xrFrames,
      t_ms: performance.timeOrigin + t0 }); // when this frame was drawn [ms epoch, page clock]
  }
}

function controllersOf(frame) {
  const out = {};
  for (const src of frame.session.inputSources) {
    if (src.handedness !== "left" && src.handedness !== "right") continue;
    const space = src.gripSpace || src.targetRaySpace;
    const pose = space && frame.getPose(space, page.refSpace);
    const squeeze = !!(src.gamepad && src.gamepad.buttons[1] && src.gamepad.buttons[1].pressed);
    const was = page.squeeze[src.handedness];
    page.squeeze[src.handedness] = squeeze;
    if (!pose) continue;
    const p = pose.transform.position, q = pose.transform.orientation;
    out[src.handedness] = {
      position: new THREE.Vector3(p.x, p.y, p.z), quaternion: new THREE.Quaternion(q.x, q.y, q.z, q.w),
      squeeze, squeezeStart: squeeze && !was,
    };
  }
  return out;
}

function onXRFrame(timeMs, frame) {
  if (!frame) return;
  const session = frame.session;
  page.xrFrames++;
  page.fpsN++;
  if (timeMs - page.fpsT0 >= 1000) {
    page.fps = (page.fpsN * 1000) / (timeMs - page.fpsT0);
    page.fpsT0 = timeMs;
    page.fpsN = 0;
    // The headset's nominal rate; a browser that does not say gets the measured one (a
    // transient stall must not throttle the robot: at least MIN_DISPLAY_RATE_HZ).
    if (!session.frameRate) page.link.sendDisplay(Math.max(MIN_DISPLAY_RATE_HZ, page.fps));
    render();
  }
  const viewer = frame.getViewerPose(page.refSpace);
  const poses = {};
  const inputs = {};
  const hands = {};
  if (viewer) poses.head = poseOf(viewer.transform);
  for (const src of session.inputSources) {
    if (src.handedness !== "left" && src.handedness !== "right") continue;
    if (isTrackedHand(src)) { // hand tracking: its joints instead of a controller's pose/input
      const joints = handJointsOf(frame, src, page.refSpace);
      if (joints) hands[src.handedness] = joints;
      continue;
    }
    const space = src.gripSpace || src.targetRaySpace;
    const pose = space && frame.getPose(space, page.refSpace);
    if (pose) poses[src.handedness] = poseOf(pose.transform);
    const pad = gamepadOf(src);
    if (pad) inputs[src.handedness] = pad;
  }
  page.link.sendPoses(timeMs, poses, inputs, hands);

  const t0 = performance.now();
  const ar = page.mode === "immersive-ar";
  const g = gatewayStatus();
  if (!ar) page.renderer.setClearColor(g.enabled ? 0x081f0d : 0x141414, 1);
  let head = null;
  if (viewer) {
    const p = viewer.transform.position, q = viewer.transform.orientation;
    head = { position: new THREE.Vector3(p.x, p.y, p.z), quaternion: new THREE.Quaternion(q.x, q.y, q.z, q.w) };
    page.hud.follow(new THREE.Matrix4().fromArray(viewer.transform.matrix));
  }
  page.robot.update(head, controllersOf(frame), !!g.enabled, ar);
  page.renderer.render(page.robot.scene, page.camera);
  page.frameMs.push(performance.now() - t0);
  if (page.frameMs.length > PERF_WINDOW) page.frameMs.shift();
  if (page.readbacks.length) readback(page.renderer.getContext(), session.renderState.baseLayer, t0);
}

// A software WebGL (SwiftShader, llvmpipe: the emulator in CI, no GPU) rasterises every
// multisample on the CPU: there, no MSAA. Headset GPUs get it (nearly free on tiled GPUs).
function softwareRenderer() {
  const gl = document.createElement("canvas").getContext("webgl2");
  if (!gl) return false;
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|software/i.test(name);
}

function makeRenderer() {
  page.software = softwareRenderer();
  const renderer = new THREE.WebGLRenderer({
    canvas: $("gl"), antialias: !page.software, alpha: true,
  });
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.xr.enabled = true;
  page.camera = new THREE.PerspectiveCamera(70, 1, 0.05, 50);
  page.robot = new RobotScene();
  page.hud = new Hud();
  page.robot.scene.add(page.hud.mesh);
  page.renderer = renderer;
}

async function enterXR(mode) {
  // hand-tracking: XRInputSource.hand for headsets used without controllers (hands.js).
  const session = await navigator.xr.requestSession(mode, {
    optionalFeatures: ["local-floor", "hand-tracking"],
  });
  page.mode = mode;
  try {
    await session.requestReferenceSpace("local-floor");
    page.refSpaceType = "local-floor";
  } catch (e) {
    page.refSpaceType = "local";
    $("support").textContent = "local-floor unavailable: heights are relative to the start pose";
  }
  const renderer = page.renderer;
  renderer.xr.setReferenceSpaceType(page.refSpaceType);
  if (mode === "immersive-ar") renderer.setClearColor(0x000000, 0); // the room shows through
  await renderer.xr.setSession(session);
  // Shown while immersive (a headset shows the XR layer, not the page; an emulator shows the
  // canvas): a displayed canvas is what paces frames to the compositor, a hidden one lets
  // frames queue up on a slow GPU.
  $("gl").style.display = "block";
  page.refSpace = renderer.xr.getReferenceSpace();
  page.session = session;
  if (session.frameRate) page.link.sendDisplay(session.frameRate);
  session.addEventListener("frameratechange", () => page.link.sendDisplay(session.frameRate));
  render();
  session.addEventListener("end", () => {
    page.session = null;
    $("gl").style.display = "";
    renderer.setAnimationLoop(null);
    $("enter").disabled = false;
    $("enter-ar").disabled = false;
  });
  $("enter").disabled = true;
  $("enter-ar").disabled = true;
  renderer.setAnimationLoop(onXRFrame);
}

async function main() {
  page.link = new Link(onStatus, onBinary);
  makeRenderer();
  page.link.connect(false);
  $("takeover").addEventListener("click", () => page.link.connect(true));
  const enter = (mode) => enterXR(mode).catch((e) => {
    $("support").textContent = `cannot enter ${mode}: ${e}`;
  });
  $("enter").addEventListener("click", () => enter("immersive-vr"));
  $("enter-ar").addEventListener("click", () => enter("immersive-ar"));
  if (!window.isSecureContext) {
    $("support").textContent =
      "Not a secure context: open this page over https (trusted CA) or http://localhost.";
  }
  if (!navigator.xr) {
    $("support").textContent = "This browser has no WebXR (navigator.xr).";
    return;
  }
  const [vr, ar] = await Promise.all(["immersive-vr", "immersive-ar"].map(
    (m) => navigator.xr.isSessionSupported(m).catch(() => false)));
  $("enter").disabled = !vr;
  $("enter-ar").hidden = !ar; // passthrough: offered only where the headset supports it
  $("enter-ar").disabled = !ar;
  if (!vr && !ar) $("support").textContent = "immersive-vr is not supported by this browser/headset.";
}

main();
