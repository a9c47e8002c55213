// Tracked hands (no controllers: Quest hand tracking, Vision Pro): the few joints the gateway's
// gesture recogniser reads (services/tracker_gateway/hand_gestures.py), in the pose frame's
// "hands" entry (webxr_protocol.py). Positions rounded to 0.1 mm to keep the frame small.

export const HAND_TIPS = ["thumb-tip", "index-finger-tip", "middle-finger-tip", "ring-finger-tip"];

// A hand, not a controller: it has a hand and no xr-standard gamepad (a Quest's and the
// emulator's hands report a gamepad with a pinch/select button only; a Vision Pro's none).
export function isTrackedHand(src) {
  return !!src.hand && !(src.gamepad && src.gamepad.mapping === "xr-standard");
}

const r4 = (v) => Math.round(v * 1e4) / 1e4;

// {wrist: {p, q}, "thumb-tip": [x, y, z], ...} in refSpace, or null when the wrist is not
// tracked this frame (a fingertip that is not is left out).
export function handJointsOf(frame, src, refSpace) {
  const wristSpace = src.hand.get("wrist");
  const wrist = wristSpace && frame.getJointPose(wristSpace, refSpace);
  if (!wrist) return null;
  const p = wrist.transform.position, q = wrist.transform.orientation;
  const out = { wrist: { p: [r4(p.x), r4(p.y), r4(p.z)], q: [q.x, q.y, q.z, q.w] } };
  for (const name of HAND_TIPS) {
    const space = src.hand.get(name);
    const pose = space && frame.getJointPose(space, refSpace);
    if (pose) {
      const t = pose.transform.position;
      out[name] = [r4(t.x), r4(t.y), r4(t.z)];
    }
  }
  return out;
}
