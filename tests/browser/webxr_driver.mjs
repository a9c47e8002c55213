// Remote control of an emulated Meta Quest 3 running the operator page in headless Chromium.
//
//   node webxr_driver.mjs <page url> [--mode vr|ar] [--viewport WxH (800x450)]
//        (the operator URL the gateway prints: .../#token=...; ar presses "Enter AR")
//
// Launches Debian's /usr/bin/chromium through playwright-core (never `playwright install`),
// injects Meta's WebXR emulator (iwer) before the page's own scripts and forces it over
// Chromium's native navigator.xr, opens the page, presses "Enter VR" (a real click) and waits
// until the page is in the immersive session and welcomed by the gateway. The page itself
// contains no emulator code.
//
// Then it reads commands, one JSON object per stdin line, and answers each with one JSON line
// on stdout ({"ok": true, ...} or {"ok": false, "error": ...}):
//   {"cmd": "pose", "device": "head"|"left"|"right", "p": [x,y,z], "q": [x,y,z,w]}  (WebXR frame)
//   {"cmd": "button", "side": "left"|"right", "id": "trigger"|"squeeze"|"a-button"|..., "value": 0..1}
//   {"cmd": "axes", "side": ..., "id": "thumbstick", "x": -1..1, "y": -1..1}
//   {"cmd": "wait_status", "key": "message", "equals": <value>, "timeout_ms": 5000}
//   {"cmd": "grip_offsets"}   -> the emulated controllers' grip-from-target-ray matrices
//   {"cmd": "report", "page": 0}  -> frame counts, fps, last status, HUD lines of page 0 or 1
//   {"cmd": "open_page", "url": ...}  -> opens another page (same browser) of "url" (default:
//                                the operator URL) and returns its index and state once it is
//                                connected or refused
//   {"cmd": "click", "page": 1, "selector": "#takeover"}
//   {"cmd": "reconnect", "page": 1, "takeover": true}  -> the page's Link.connect(takeover), as
//                                the takeover button calls it (for a page that hides the button)
//   {"cmd": "wait_link", "page": 0, "key": "takenOverBy", "truthy": true}
//   {"cmd": "scene"}          -> the robot scene's state (view, frames received, camera...)
//   {"cmd": "scene_debug", "ghost": bool, "solid": bool, "hud": bool}  -> show/hide layers
//   {"cmd": "wait_scene", "key": "poseFrames", "gte": 3 | "equals": v, "timeout_ms": 5000}
//   {"cmd": "readback", "step": 2}  -> the XR framebuffer after the next frame, RGBA rows top
//                                first, every step-th pixel, base64 ({width, height, rgba})
//   {"cmd": "frame_cost"}     -> per-frame JS cost of the scene + render [ms], and fps
//   {"cmd": "input_mode", "mode": "hand"|"controller"}  -> iwer's primaryInputMode (hand tracking)
//   {"cmd": "hand", "side": ..., "p": [x,y,z], "q": [..], "pose": "default"|"point"|"pinch",
//                 "pinch": 0..1}  -> an emulated hand: pose, iwer hand pose, pinch value
//   {"cmd": "quit"}
import { createInterface } from "node:readline";
import { fileURLToPath } from "node:url";
import path from "node:path";
import { chromium } from "playwright-core";

const here = path.dirname(fileURLToPath(import.meta.url));
const IWER = path.join(here, "node_modules", "iwer", "build", "iwer.min.js");
const url = process.argv[2];
if (!url) {
  console.error("usage: node webxr_driver.mjs <page url> [--mode vr|ar] [--viewport WxH]");
  process.exit(2);
}
const argOf = (name, dflt) => {
  const i = process.argv.indexOf(name);
  return i > 0 && i + 1 < process.argv.length ? process.argv[i + 1] : dflt;
};
const mode = argOf("--mode", "vr");
// The emulated display (the XR framebuffer is the window): small, as software WebGL
// (SwiftShader) renders every pixel on the CPU.
const [vw, vh] = argOf("--viewport", "800x450").split("x").map(Number);

const out = (obj) => process.stdout.write(JSON.stringify(obj) + "\n");

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
  ],
});
let exitCode = 0;
try {
  const context = await browser.newContext({
    ignoreHTTPSErrors: false, viewport: { width: vw, height: vh },
  });
  await context.addInitScript({ path: IWER });
  await context.addInitScript(() => {
    const device = new IWER.XRDevice(IWER.metaQuest3);
    device.installRuntime({ forceInstall: true });
    window.__iwer = device;
  });
  const pages = [];
  const openPage = async (pageUrl = url) => {
    const p = await context.newPage();
    const n = pages.length;
    p.on("console", (m) => console.error(`[page${n} ${m.type()}] ${m.text()}`));
    p.on("pageerror", (e) => console.error(`[page${n} error] ${e}`));
    pages.push(p);
    await p.goto(pageUrl);
    await p.waitForFunction(() => {
      const s = window.astroTeleop && window.astroTeleop.link.state;
      return s && (s.connected || s.refused);
    }, null, { timeout: 20000 });
    return p;
  };
  const t0 = Date.now();
  const page = await openPage();
  const button = mode === "ar" ? "#enter-ar" : "#enter";
  await page.waitForSelector(`${button}:not([disabled])`, { timeout: 10000 });
  await page.click(button);
  // Ready when streaming in the immersive session, or as soon as the gateway refused the page.
  await page.waitForFunction(() => {
    const a = window.astroTeleop, s = a.link.state;
    return (a.session && s.connected && a.xrFrames > 2) || s.refused || s.takenOverBy;
  }, null, { timeout: 10000 });
  const st = await page.evaluate(() => ({
    ref_space: window.astroTeleop.refSpaceType,
    mode: window.astroTeleop.mode,
    refused: window.astroTeleop.link.state.refused,
    dom_status: document.getElementById("status").textContent,
  }));
  out({ ok: true, ready: !st.refused, startup_ms: Date.now() - t0, ...st });

  const handlers = {
    input_mode: (c) => page.evaluate((mode) => {
      window.__iwer.primaryInputMode = mode;
      return { mode: window.__iwer.primaryInputMode };
    }, c.mode),
    hand: (c) => page.evaluate(({ side, p, q, pose, pinch }) => {
      const h = window.__iwer.hands[side];
      if (p) h.position.set(p[0], p[1], p[2]);
      if (q) h.quaternion.set(q[0], q[1], q[2], q[3]);
      if (pose) h.poseId = pose;
      if (typeof pinch === "number") h.updatePinchValue(pinch);
      return { pose: h.poseId };
    }, c),
    pose: (c) => page.evaluate(({ device, p, q }) => {
      const d = device === "head" ? window.__iwer : window.__iwer.controllers[device];
      d.position.set(p[0], p[1], p[2]);
      d.quaternion.set(q[0], q[1], q[2], q[3]);
      return {};
    }, c),
    button: (c) => page.evaluate(({ side, id, value }) => {
      window.__iwer.controllers[side].updateButtonValue(id, value);
      return {};
    }, c),
    axes: (c) => page.evaluate(({ side, id, x, y }) => {
      window.__iwer.controllers[side].updateAxes(id, x, y);
      return {};
    }, c),
    wait_status: async (c) => {
      const t = Date.now();
      await page.waitForFunction(({ key, equals }) => {
        const s = window.astroTeleop.link.state.status;
        return !!s && JSON.stringify(s.gateway[key]) === JSON.stringify(equals);
      }, c, { timeout: c.timeout_ms || 5000 });
      return { waited_ms: Date.now() - t };
    },
    grip_offsets: () => page.evaluate(() => ({
      left: Array.from(IWER.metaQuestTouchPlus.layout.left.gripOffsetMatrix),
      right: Array.from(IWER.metaQuestTouchPlus.layout.right.gripOffsetMatrix),
    })),
    open_page: async (c) => {
      const p = await openPage(c.url || url);
      const n = pages.indexOf(p);
      return p.evaluate((n) => ({
        page: n,
        refused: window.astroTeleop.link.state.refused,
        refused_code: window.astroTeleop.link.state.refusedCode,
        connected: window.astroTeleop.link.state.connected,
        takeover_visible: !document.getElementById("takeover").hidden,
        dom_status: document.getElementById("status").textContent,
      }), n);
    },
    reconnect: (c) => pages[c.page].evaluate((takeover) => {
      window.astroTeleop.link.connect(takeover);
      return {};
    }, !!c.takeover),
    click: async (c) => { await pages[c.page].click(c.selector); return {}; },
    wait_link: async (c) => {
      await pages[c.page].waitForFunction(({ key, truthy }) =>
        !!window.astroTeleop.link.state[key] === truthy, c, { timeout: c.timeout_ms || 5000 });
      return pages[c.page].evaluate(() => ({
        state: window.astroTeleop.link.state,
        dom_status: document.getElementById("status").textContent,
      }));
    },
    scene: () => page.evaluate(() => window.astroTeleop.robot.info()),
    scene_debug: (c) => page.evaluate(({ ghost, solid, hud }) => {
      window.astroTeleop.robot.setDebug({ ghost, solid });
      if (hud !== undefined) window.astroTeleop.hud.mesh.visible = hud;
      return {};
    }, c),
    wait_scene: async (c) => {
      const t = Date.now();
      await page.waitForFunction(({ key, gte, equals }) => {
        const v = window.astroTeleop.robot.info()[key];
        return gte !== undefined ? v >= gte : JSON.stringify(v) === JSON.stringify(equals);
      }, c, { timeout: c.timeout_ms || 5000 });
      return { waited_ms: Date.now() - t, scene: await page.evaluate(() => window.astroTeleop.robot.info()) };
    },
    readback: (c) => page.evaluate((step) => window.astroTeleop.readPixels(step), c.step || 2),
    frame_cost: () => page.evaluate(() => ({
      ...window.astroTeleop.frameCost(), fps: window.astroTeleop.fps,
      frame_rate: window.astroTeleop.session ? window.astroTeleop.session.frameRate : null,
    })),
    report: (c) => pages[c.page || 0].evaluate(() => {
      const a = window.astroTeleop;
      const s = a.link.state;
      return {
        xr_frames: a.xrFrames, sent: s.sent, skipped: s.skipped, fps: a.fps,
        connected: s.connected, session: s.session, errors: s.errors, last_error: s.lastError,
        rtt_ms: s.rttMs, status: s.status, hud: a.hud ? a.hud.lines : [],
        dom_status: document.getElementById("status").textContent,
      };
    }),
  };

  const rl = createInterface({ input: process.stdin });
  for await (const line of rl) {
    if (!line.trim()) continue;
    let cmd;
    try { cmd = JSON.parse(line); } catch (e) { out({ ok: false, error: `bad json: ${e}` }); continue; }
    if (cmd.cmd === "quit") { out({ ok: true }); break; }
    const h = handlers[cmd.cmd];
    if (!h) { out({ ok: false, error: `unknown cmd ${cmd.cmd}` }); continue; }
    try {
      out({ ok: true, ...(await h(cmd)) });
    } catch (e) {
      out({ ok: false, error: String(e) });
    }
  }
} catch (e) {
  out({ ok: false, error: String(e && e.stack ? e.stack : e) });
  exitCode = 1;
} finally {
  await browser.close();
}
process.exit(exitCode);
