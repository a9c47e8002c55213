// The page's side of the WebSocket protocol v1 (see webxr_protocol.py / docs/webxr.md).
// One Link per page: connects to /ws on the page's own origin, says hello with the session
// token from the page's URL (#token=..., the URL the gateway prints at start), answers status,
// measures the round trip with pings, and reconnects unless it was refused or taken over.
// Binary frames (msgpack: robot_geometry, robot_pose, camera_frame) go to onBinary.

import { decode } from "@msgpack/msgpack";
import { RoundTrip } from "./round_trip.js";

export const PROTOCOL_VERSION = 1;
const CLIENT = "astro-teleop-webxr/1";
const PING_PERIOD_MS = 500;
const MAX_BUFFERED_BYTES = 65536; // skip a pose frame rather than queue stale ones

export class Link {
  constructor(onChange, onBinary = () => {}) {
    this.onChange = onChange;
    this.onBinary = onBinary;
    this.ws = null;
    this.displayRateHz = 0;
    this.viewRx = 0;
    this.state = {
      connected: false, session: "", refused: "", refusedCode: "", takenOverBy: "", lastError: "",
      errors: 0, rttMs: null, status: null, sent: 0, skipped: 0, binary: 0, binaryBytes: 0,
    };
    this.seq = 0;
    this.pingId = 0;
    this.pingTimer = null;
    this.roundTrip = new RoundTrip();
    this.takeover = false;
  }

  url() {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    return `${scheme}//${location.host}/ws`;
  }

  // The session token from the page's URL fragment ("" if absent: the gateway then refuses
  // the hello saying so). The fragment is never sent in an HTTP request.
  token() {
    return new URLSearchParams(location.hash.replace(/^#/, "")).get("token") || "";
  }

  connect(takeover = false) {
    this.takeover = takeover;
    this.state.refused = "";
    this.state.refusedCode = "";
    this.state.takenOverBy = "";
    const ws = new WebSocket(this.url());
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      const hello = {
        v: PROTOCOL_VERSION, type: "hello", client: CLIENT, takeover,
        user_agent: navigator.userAgent.slice(0, 512),
      };
      const token = this.token();
      if (token) hello.token = token;
      ws.send(JSON.stringify(hello));
    };
    ws.onmessage = (ev) => (typeof ev.data === "string"
      ? this.onMessage(ev.data) : this.onBinaryMessage(ev.data));
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.state.connected = false;
      clearInterval(this.pingTimer);
      this.onChange();
      const final = this.state.refused || this.state.takenOverBy;
      if (!final) setTimeout(() => this.connect(false), 1000);
      else this.state.lastError = `closed (${ev.code})`;
    };
  }

  onBinaryMessage(buf) {
    this.viewRx++; // received, decodable or not: the gateway's window counts what arrived
    let msg;
    try { msg = decode(new Uint8Array(buf)); } catch (e) {
      this.state.lastError = `bad binary frame: ${e}`;
      return;
    }
    this.state.binary++;
    this.state.binaryBytes += buf.byteLength;
    this.onBinary(msg);
  }

  onMessage(text) {
    let msg;
    try { msg = JSON.parse(text); } catch (e) { this.state.lastError = `bad frame: ${e}`; return; }
    switch (msg.type) {
      case "welcome":
        this.state.connected = true;
        this.state.session = msg.session;
        this.seq = 0;
        this.viewRx = 0; // binary frames received on this connection (acknowledged in poses)
        clearInterval(this.pingTimer);
        this.pingTimer = setInterval(() => this.ping(), PING_PERIOD_MS);
        this.ping();
        if (this.displayRateHz) this.sendDisplay(this.displayRateHz, true);
        break;
      case "status": this.state.status = msg; break;
      case "pong": this.state.rttMs = this.roundTrip.add(performance.now() - msg.t_ms); break;
      case "refused":
        this.state.refused = msg.reason;
        this.state.refusedCode = msg.code || "";
        break;
      case "taken_over": this.state.takenOverBy = msg.by; break;
      case "error":
        this.state.errors += msg.count;
        this.state.lastError = `${msg.code}: ${msg.detail}`;
        break;
      default: this.state.lastError = `unknown frame type ${msg.type}`;
    }
    this.onChange();
  }

  ping() {
    this.sendJson({ v: PROTOCOL_VERSION, type: "ping", id: this.pingId++, t_ms: performance.now() });
  }

  sendJson(obj) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(obj));
    return true;
  }

  // The headset's frame rate [Hz]: the gateway sends the robot's poses at this rate. Sent
  // again only when it changes by more than 5 % (or after a reconnect: force).
  sendDisplay(rateHz, force = false) {
    const r = Math.min(1000, Math.max(1, Math.round(rateHz)));
    if (!force && this.displayRateHz && Math.abs(r - this.displayRateHz) <= 0.05 * r) return;
    this.displayRateHz = r;
    this.sendJson({ v: PROTOCOL_VERSION, type: "display", rate_hz: r });
  }

  // One XR frame: timeMs is the XRFrame's DOMHighResTimeStamp; poses and inputs as in
  // the protocol (WebXR local-floor space, y up).
  sendPoses(timeMs, poses, inputs, hands = {}) {
    if (!this.state.connected) return;
    if (this.ws.bufferedAmount > MAX_BUFFERED_BYTES) { this.state.skipped++; return; }
    const origin = performance.timeOrigin;
    const frame = {
      v: PROTOCOL_VERSION, type: "pose", seq: this.seq++,
      t_ms: origin + timeMs, sent_ms: origin + performance.now(),
      rtt_ms: this.state.rttMs, poses, inputs, view_rx: this.viewRx,
    };
    if (Object.keys(hands).length) frame.hands = hands; // tracked hands (hands.js)
    const ok = this.sendJson(frame);
    if (ok) this.state.sent++;
  }
}
