// astro-teleop operator page: enters an immersive WebXR session, streams the headset and
// controller poses with every button and axis once per XR frame, and shows the gateway's
// status in the headset. Everything is served by the gateway itself (no CDN, no build step).

import { Hud } from "./hud.js";
import { Link } from "./link.js";

const $ = (id) => document.getElementById(id);
const page = {
  link: null, session: null, refSpace: null, refSpaceType: "", hud: null, gl: null,
  xrFrames: 0, fps: 0, fpsT0: 0, fpsN: 0,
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

function statusLines() {
  const s = page.link.state;
  const lines = [];
  if (s.connected) lines.push(`● connected  session ${s.session}`);
  else if (s.refused) lines.push(`○ REFUSED: ${s.refused}`);
  else if (s.takenOverBy) lines.push(`○ TAKEN OVER by ${s.takenOverBy}`);
  else lines.push("○ disconnected, reconnecting…");
  const g = (s.status && s.status.gateway) || {};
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
  if (g.message) lines.push(String(g.message));
  if (s.lastError) lines.push(`last error: ${s.lastError}`);
  return lines;
}

function render() {
  const lines = statusLines();
  $("status").textContent = lines.join("\n");
  const s = page.link.state;
  // A takeover helps only against another page; not without the token or when disabled.
  $("takeover").hidden = !((s.refused && s.refusedCode === "owned") || s.takenOverBy);
  const g = (s.status && s.status.gateway) || {};
  const accent = !s.connected ? "#c0392b" : g.enabled ? "#27ae60" : "#f39c12";
  if (page.hud) page.hud.setLines(lines, accent);
}

function onXRFrame(timeMs, frame) {
  const session = frame.session;
  session.requestAnimationFrame(onXRFrame);
  page.xrFrames++;
  page.fpsN++;
  if (timeMs - page.fpsT0 >= 1000) {
    page.fps = (page.fpsN * 1000) / (timeMs - page.fpsT0);
    page.fpsT0 = timeMs;
    page.fpsN = 0;
    render();
  }
  const viewer = frame.getViewerPose(page.refSpace);
  const poses = {};
  const inputs = {};
  if (viewer) poses.head = poseOf(viewer.transform);
  for (const src of session.inputSources) {
    if (src.handedness !== "left" && src.handedness !== "right") continue;
    const space = src.gripSpace || src.targetRaySpace;
    const pose = space && frame.getPose(space, page.refSpace);
    if (pose) poses[src.handedness] = poseOf(pose.transform);
    const pad = gamepadOf(src);
    if (pad) inputs[src.handedness] = pad;
  }
  page.link.sendPoses(timeMs, poses, inputs);

  const gl = page.gl;
  const layer = session.renderState.baseLayer;
  gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
  const g = (page.link.state.status && page.link.state.status.gateway) || {};
  if (g.enabled) gl.clearColor(0.03, 0.12, 0.05, 1);
  else gl.clearColor(0.08, 0.08, 0.08, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  if (!viewer) return;
  for (const view of viewer.views) {
    const vp = layer.getViewport(view);
    gl.viewport(vp.x, vp.y, vp.width, vp.height);
    page.hud.draw(view, viewer.transform);
  }
}

async function enterVR() {
  const session = await navigator.xr.requestSession("immersive-vr", {
    optionalFeatures: ["local-floor"],
  });
  const gl = $("gl").getContext("webgl", { xrCompatible: true, alpha: false });
  await gl.makeXRCompatible();
  session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
  try {
    page.refSpace = await session.requestReferenceSpace("local-floor");
    page.refSpaceType = "local-floor";
  } catch (e) {
    page.refSpace = await session.requestReferenceSpace("local");
    page.refSpaceType = "local";
    $("support").textContent = "local-floor unavailable: heights are relative to the start pose";
  }
  page.gl = gl;
  page.hud = new Hud(gl);
  page.session = session;
  render();
  session.addEventListener("end", () => {
    page.session = null;
    $("enter").disabled = false;
  });
  $("enter").disabled = true;
  session.requestAnimationFrame(onXRFrame);
}

async function main() {
  page.link = new Link(render);
  page.link.connect(false);
  $("takeover").addEventListener("click", () => page.link.connect(true));
  $("enter").addEventListener("click", () => enterVR().catch((e) => {
    $("support").textContent = `cannot enter VR: ${e}`;
  }));
  if (!window.isSecureContext) {
    $("support").textContent =
      "Not a secure context: open this page over https (trusted CA) or http://localhost.";
  }
  if (!navigator.xr) {
    $("support").textContent = "This browser has no WebXR (navigator.xr).";
    return;
  }
  const ok = await navigator.xr.isSessionSupported("immersive-vr");
  $("enter").disabled = !ok;
  if (!ok) $("support").textContent = "immersive-vr is not supported by this browser/headset.";
}

main();
