// The robot inside the headset, drawn with three.js from what the gateway relays (binary
// frames, see webxr_protocol.py): the measured robot solid, the IK solution as a translucent
// ghost (near-contact links highlighted), the IK targets, and the robot's camera image. The
// page does no kinematics: every shape's pose arrives computed by the gateway (Pinocchio).
//
// Views: third person (the robot stands in front of the operator, at a configured distance,
// scale and heading; squeeze one grip while the robot is disabled to grab it and place it),
// first person (the operator's eyes at the robot's eye frame, the camera image as the
// background). `cycle_view` (a gateway event, bound in layouts.toml) steps through them.
//
// Frames: the gateway's poses are in the robot base frame (x forward, y left, z up); the
// page's world is the WebXR reference space (x right, y up, -z ahead). `robotRoot` maps the
// first onto the second: base x -> -z, base y -> -x, base z -> +y.

import * as THREE from "three";

const KINDS = ["sphere", "cylinder", "box"];
const BACKGROUND_DISTANCE_M = 3.0; // first person: the camera image this far along the eye's x
const PANEL_WIDTH_M = 0.64; // third person: camera panel width
const PANEL_OFFSET_M = [0.95, 1.45, 0.0]; // third person: panel beside the robot (stage frame)
const TARGET_RADIUS_M = 0.02;
const NEAR_INFLATE = 1.04; // near-contact links: drawn opaque and this much larger over the ghost
const TARGET_AXES_M = 0.06;

const f32 = (u8) => new Float32Array(u8.slice().buffer); // copy: bin fields are unaligned
const u32 = (u8) => new Uint32Array(u8.slice().buffer);
const u16 = (u8) => new Uint16Array(u8.slice().buffer);
const srgb = (rgb) => new THREE.Color().setRGB(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255,
  THREE.SRGBColorSpace);

function unitGeometry(kind, unit) {
  let g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(f32(unit.vertices), 3));
  g.setIndex(new THREE.BufferAttribute(u32(unit.faces), 1));
  if (kind !== "sphere") g = g.toNonIndexed(); // flat facets for boxes and cylinders
  g.computeVertexNormals();
  return g;
}

function meshGeometry(m) {
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(f32(m.vertices), 3));
  g.setIndex(new THREE.BufferAttribute(u32(m.faces), 1));
  g.computeVertexNormals();
  return g;
}

// Yaw (about +y) of a rotation: the heading of its -z axis on the floor [rad].
function yawOf(q) {
  const f = new THREE.Vector3(0, 0, -1).applyQuaternion(q);
  return Math.atan2(-f.x, -f.z);
}

const ZERO = new THREE.Matrix4().makeScale(0, 0, 0);

// One copy of the robot (solid or ghost): an InstancedMesh per unit shape, a Mesh per mesh.
class RobotLayer {
  constructor(geo, material, colors) {
    this.group = new THREE.Group();
    this.kinds = {};
    this.meshes = [];
    this.count = 0;
    const geomOf = [];
    for (const k of KINDS) {
      const spec = geo.kinds[k];
      if (!spec || spec.count === 0) continue;
      const mesh = new THREE.InstancedMesh(unitGeometry(k, geo.units[k]), material, spec.count);
      mesh.frustumCulled = false; // instances move every frame; no stale bounding sphere
      mesh.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
      const scale = f32(spec.scale);
      const geom = u16(spec.geom);
      for (let i = 0; i < spec.count; i++) {
        mesh.setMatrixAt(i, ZERO);
        mesh.setColorAt(i, colors(k, i, geom[i]));
      }
      this.kinds[k] = { mesh, scale, geom, first: this.count, n: spec.count };
      this.count += spec.count;
      geomOf.push(...geom);
      this.group.add(mesh);
    }
    geo.meshes.forEach((m, j) => {
      const mat = material.clone();
      mat.color = colors("mesh", j, m.geom, m.rgb);
      const mesh = new THREE.Mesh(meshGeometry(m), mat);
      mesh.frustumCulled = false;
      mesh.visible = false;
      this.meshes.push({ mesh, geom: m.geom, index: this.count });
      this.count += 1;
      geomOf.push(m.geom);
      this.group.add(mesh);
    });
    this.geomOf = Uint16Array.from(geomOf); // shape index -> geometry index (`names`)
    this.p = null;
    this.q = null;
  }

  // Place every shape: p (N*3) [m], q (N*4, xyzw) in the base frame; hide(i) -> not drawn;
  // inflate: scale factor of every shape about its own origin.
  place(p, q, hide, inflate = 1) {
    this.p = p;
    this.q = q;
    const m = new THREE.Matrix4(), pos = new THREE.Vector3(), quat = new THREE.Quaternion();
    const s = new THREE.Vector3();
    for (const k of Object.keys(this.kinds)) {
      const { mesh, scale, first, n } = this.kinds[k];
      for (let i = 0; i < n; i++) {
        const j = first + i;
        if (hide && hide(j)) { mesh.setMatrixAt(i, ZERO); continue; }
        pos.fromArray(p, 3 * j);
        quat.fromArray(q, 4 * j);
        s.fromArray(scale, 3 * i).multiplyScalar(inflate);
        mesh.setMatrixAt(i, m.compose(pos, quat, s));
      }
      mesh.instanceMatrix.needsUpdate = true;
    }
    for (const { mesh, index } of this.meshes) {
      mesh.position.fromArray(p, 3 * index);
      mesh.quaternion.fromArray(q, 4 * index);
      mesh.scale.setScalar(inflate);
      mesh.visible = !(hide && hide(index));
    }
  }
}

export class RobotScene {
  constructor() {
    this.scene = new THREE.Scene();
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x3a3a3a, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(0.5, 3.0, 1.0);
    this.scene.add(sun);
    this.grid = new THREE.GridHelper(6, 24, 0x3c6e3c, 0x2b4a2b);
    this.scene.add(this.grid);
    this.stage = new THREE.Group(); // robot placement on the floor (position, yaw)
    this.robotRoot = new THREE.Group(); // robot base frame (z up) in the stage (y up)
    this.robotRoot.quaternion.setFromRotationMatrix(new THREE.Matrix4().makeBasis(
      new THREE.Vector3(0, 0, -1), new THREE.Vector3(-1, 0, 0), new THREE.Vector3(0, 1, 0)));
    this.stage.add(this.robotRoot);
    this.scene.add(this.stage);
    this.eyeAnchor = new THREE.Object3D(); // the robot's eye frame, in the base frame
    this.robotRoot.add(this.eyeAnchor);
    this.targets = new THREE.Group();
    this.robotRoot.add(this.targets);
    this.targetPool = new Map();
    this.geo = null;
    this.solid = null;
    this.ghost = null;
    this.near = new Set(); // geometries of pairs near contact (the ghost's), highlighted
    this.nearPairs = [];
    this.view = "third_person";
    this.views = ["third_person", "first_person"];
    this.placed = false;
    this.third = { position: new THREE.Vector3(), quaternion: new THREE.Quaternion() };
    this.heading = null; // calibration heading [rad] (the gateway's status), first person
    this.grab = null;
    this.debug = { ghost: true, solid: true };
    this.stats = { poseFrames: 0, cameraFrames: 0, cameraDecoded: 0, lastPoseSeq: -1,
      solidSeq: -1, ghostSeq: -1 };
    this.camera = { name: "", texture: null, width: 0, height: 0, pending: null, busy: false };
    this.panel = this._quad(0, true);
    this.background = this._quad(-1, false); // drawn first, behind everything
    this.scene.add(this.panel);
    this.eyeAnchor.add(this.background);
    this.eyeP = new THREE.Vector3();
    this.eyeQ = new THREE.Quaternion();
  }

  _quad(renderOrder, depth) {
    const mat = new THREE.MeshBasicMaterial({ color: 0xffffff, side: THREE.DoubleSide,
      toneMapped: false, depthWrite: depth, depthTest: depth });
    const mesh = new THREE.Mesh(new THREE.PlaneGeometry(1, 1), mat);
    mesh.renderOrder = renderOrder;
    mesh.visible = false;
    mesh.frustumCulled = false;
    return mesh;
  }

  get hasRobot() { return this.geo !== null; }

  // Show or hide the copies (the operator's devtools, the browser tests).
  setDebug({ ghost, solid }) {
    if (ghost !== undefined) this.debug.ghost = ghost;
    if (solid !== undefined) this.debug.solid = solid;
    if (!this.geo) return;
    this.solid.group.visible = this.debug.solid && !!this.solidMsg;
    this.ghost.group.visible = this.debug.ghost && !!this.ghostMsg;
    this.nearLayer.group.visible = this.debug.ghost && this.near.size > 0;
  }

  // --------------------------------------------------------------- gateway frames

  setGeometry(geo) {
    for (const layer of [this.solid, this.ghost, this.nearLayer]) {
      if (layer) this.robotRoot.remove(layer.group);
    }
    this.geo = geo;
    this.views = geo.view.views || this.views;
    this.view = geo.view.initial || this.view;
    this.placed = false;
    const ghostRgb = srgb(geo.style.ghost_rgb), hiRgb = srgb(geo.style.highlight_rgb);
    const solidRgb = {};
    for (const k of KINDS) {
      const spec = geo.kinds[k];
      if (spec && spec.count) solidRgb[k] = spec.rgb;
    }
    this.solidColors = (k, i, g, rgb) => k === "mesh"
      ? srgb(rgb || geo.meshes[i].rgb) : srgb(solidRgb[k].slice(3 * i, 3 * i + 3));
    this.ghostColors = () => ghostRgb;
    this.solid = new RobotLayer(geo, new THREE.MeshLambertMaterial({ color: 0xffffff }),
      this.solidColors);
    this.ghost = new RobotLayer(geo, new THREE.MeshLambertMaterial({
      color: 0xffffff, transparent: true, opacity: geo.style.ghost_opacity, depthWrite: false,
      // Drawn where it coincides with the solid robot, never behind it: a depth bias towards
      // the eye, so the same surface never alternates between the two (no z-fighting).
      polygonOffset: true, polygonOffsetFactor: -1, polygonOffsetUnits: -4,
    }), this.ghostColors);
    // After the solid robot, before the HUD (a Group's own renderOrder would re-sort its
    // children as a block: set it on the meshes).
    this.ghost.group.traverse((o) => { if (o.isMesh) o.renderOrder = 1; });
    // Near contact: the ghost's links of the pairs in range, opaque and slightly larger, as
    // the desktop preview draws them.
    this.nearLayer = new RobotLayer(geo, new THREE.MeshLambertMaterial({ color: 0xffffff }),
      () => hiRgb);
    this.ghost.group.visible = false; // until the first IK preview
    this.solid.group.visible = false; // until the first joint state
    this.nearLayer.group.visible = false;
    this.robotRoot.add(this.solid.group, this.ghost.group, this.nearLayer.group);
  }

  applyPose(msg) {
    if (!this.geo) return;
    this.stats.poseFrames++;
    this.stats.lastPoseSeq = msg.seq;
    if (msg.solid) {
      this.eyeP.fromArray(msg.solid.eye_p);
      this.eyeQ.fromArray(msg.solid.eye_q);
      this.eyeAnchor.position.copy(this.eyeP);
      this.eyeAnchor.quaternion.copy(this.eyeQ);
      this.solidMsg = { p: f32(msg.solid.p), q: f32(msg.solid.q), mode: msg.solid.mode };
      this.stats.solidSeq = msg.solid.msg_seq;
      this.solid.group.visible = this.debug.solid;
    }
    if (msg.ghost) {
      this.near = new Set(u16(msg.ghost.near));
      this.nearPairs = msg.ghost.near_pairs;
      this.nearLayer.group.visible = this.debug.ghost && this.near.size > 0;
      this.ghostMsg = { p: f32(msg.ghost.p), q: f32(msg.ghost.q) };
      this.stats.ghostSeq = msg.ghost.msg_seq;
      this.ghost.group.visible = this.debug.ghost;
      this._placeTargets(msg.ghost.targets);
    }
    this.dirty = true;
  }

  _placeTargets(targets) {
    const seen = new Set();
    for (const t of targets) {
      let obj = this.targetPool.get(t.task);
      if (!obj) {
        obj = new THREE.Group();
        obj.add(new THREE.Mesh(new THREE.SphereGeometry(TARGET_RADIUS_M, 12, 8),
          new THREE.MeshBasicMaterial({ color: 0xffd400 })));
        obj.add(new THREE.AxesHelper(TARGET_AXES_M));
        this.targets.add(obj);
        this.targetPool.set(t.task, obj);
      }
      obj.position.fromArray(t.p);
      obj.quaternion.fromArray(t.q);
      obj.visible = true;
      seen.add(t.task);
    }
    for (const [task, obj] of this.targetPool) if (!seen.has(task)) obj.visible = false;
  }

  // The newest image of a camera: decoded off the render loop; a frame that arrives while
  // one is decoding replaces the waiting one (newest wins).
  applyCamera(msg) {
    if (!this.geo || msg.name !== this.geo.cameras[0]) return;
    this.stats.cameraFrames++;
    this.camera.pending = msg;
    if (!this.camera.busy) this._decodeCamera();
  }

  async _decodeCamera() {
    const cam = this.camera;
    while (cam.pending) {
      const msg = cam.pending;
      cam.pending = null;
      cam.busy = true;
      try {
        const bitmap = await createImageBitmap(new Blob([msg.data], { type: "image/jpeg" }),
          { imageOrientation: "flipY" });
        if (!cam.texture || bitmap.width !== cam.width || bitmap.height !== cam.height) {
          if (cam.texture) cam.texture.dispose();
          cam.texture = new THREE.Texture(bitmap);
          cam.texture.colorSpace = THREE.SRGBColorSpace;
          cam.texture.flipY = false; // flipped at decoding (ImageBitmaps ignore flipY)
          cam.texture.generateMipmaps = false; // a new image up to 30 times a second
          cam.texture.minFilter = THREE.LinearFilter;
          cam.width = bitmap.width;
          cam.height = bitmap.height;
          for (const quad of [this.panel, this.background]) quad.material.map = cam.texture;
          for (const quad of [this.panel, this.background]) quad.material.needsUpdate = true;
        } else {
          if (cam.texture.image && cam.texture.image.close) cam.texture.image.close();
          cam.texture.image = bitmap;
        }
        cam.texture.needsUpdate = true;
        cam.name = msg.name;
        cam.seq = msg.seq;
        this.stats.cameraDecoded++;
      } catch (e) {
        this.stats.cameraErrors = (this.stats.cameraErrors || 0) + 1;
        this.stats.cameraError = String(e);
      } finally {
        cam.busy = false;
      }
    }
  }

  // --------------------------------------------------------------- views

  setView(view) {
    if (!this.views.includes(view)) return;
    this.view = view;
    this.grab = null;
  }

  cycleView() {
    const i = this.views.indexOf(this.view);
    this.setView(this.views[(i + 1) % this.views.length]);
  }

  // Third person: the robot stands `third_person_distance_m` ahead of where the operator
  // looks, on the floor, turned `third_person_yaw_deg` from the operator's heading.
  _placeThirdPerson(head) {
    const v = this.geo.view;
    const yaw = yawOf(head.quaternion);
    const ahead = new THREE.Vector3(-Math.sin(yaw), 0, -Math.cos(yaw));
    this.third.position.set(head.position.x, 0, head.position.z)
      .addScaledVector(ahead, v.third_person_distance_m);
    this.third.quaternion.setFromAxisAngle(new THREE.Vector3(0, 1, 0),
      yaw + (v.third_person_yaw_deg * Math.PI) / 180);
    this.placed = true;
  }

  // First person: the robot's base heading is the operator's calibration heading (the same
  // yaw in the z-up VR world and about WebXR's +y) and its eye frame sits at the headset.
  _placeFirstPerson(head) {
    const heading = this.heading === null ? yawOf(head.quaternion) : this.heading;
    this.stage.quaternion.setFromAxisAngle(new THREE.Vector3(0, 1, 0), heading);
    this.stage.position.set(0, 0, 0);
    this.stage.updateMatrixWorld(true);
    const eyeWorld = this.robotRoot.localToWorld(this.eyeP.clone());
    this.stage.position.copy(head.position).sub(eyeWorld);
  }

  _grabUpdate(controllers, enabled) {
    if (this.view !== "third_person") { this.grab = null; return; }
    const squeezed = (side) => controllers[side] && controllers[side].squeeze;
    if (this.grab) {
      const c = controllers[this.grab.side];
      const other = this.grab.side === "left" ? "right" : "left";
      if (!c || !c.squeeze || squeezed(other) || enabled) { this.grab = null; return; }
      const ctrl = new THREE.Matrix4().compose(c.position,
        new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 1, 0), yawOf(c.quaternion)),
        new THREE.Vector3(1, 1, 1));
      ctrl.multiply(this.grab.offset).decompose(this.third.position, this.third.quaternion,
        new THREE.Vector3());
      this.third.position.y = 0;
      return;
    }
    if (enabled) return;
    for (const side of ["left", "right"]) {
      const other = side === "left" ? "right" : "left";
      const c = controllers[side];
      if (!c || !c.squeezeStart || squeezed(other)) continue;
      const ctrl = new THREE.Matrix4().compose(c.position,
        new THREE.Quaternion().setFromAxisAngle(new THREE.Vector3(0, 1, 0), yawOf(c.quaternion)),
        new THREE.Vector3(1, 1, 1));
      const placed = new THREE.Matrix4().compose(this.third.position, this.third.quaternion,
        new THREE.Vector3(1, 1, 1));
      this.grab = { side, offset: ctrl.invert().multiply(placed) };
      return;
    }
  }

  // Once per XR frame, before rendering: place the robot for the current view.
  // head: {position, quaternion} of the viewer; controllers: side -> {position, quaternion,
  // squeeze, squeezeStart}; enabled: the gateway's deadman state; ar: passthrough session.
  update(head, controllers, enabled, ar) {
    const firstPerson = this.view === "first_person";
    // The floor grid only in VR, and not over the robot's camera image in first person.
    this.grid.visible = !ar && !(firstPerson && this.camera.texture !== null);
    if (!this.geo || !head) return;
    const scale = firstPerson ? 1 : this.geo.view.third_person_scale;
    this.robotRoot.scale.setScalar(scale);
    this.robotRoot.position.set(0, this.geo.base_height_m * scale, 0);
    if (firstPerson) this._placeFirstPerson(head);
    else {
      if (!this.placed) this._placeThirdPerson(head);
      this._grabUpdate(controllers, enabled);
      this.stage.position.copy(this.third.position); // kept while in first person
      this.stage.quaternion.copy(this.third.quaternion);
    }
    const r = this.geo.view.hide_near_eye_m, e = this.eyeP;
    const nearEye = (p) => firstPerson && r > 0 ? (j) => {
      const dx = p[3 * j] - e.x, dy = p[3 * j + 1] - e.y, dz = p[3 * j + 2] - e.z;
      return dx * dx + dy * dy + dz * dz < r * r;
    } : null;
    if (this.solidMsg) this.solid.place(this.solidMsg.p, this.solidMsg.q, nearEye(this.solidMsg.p));
    if (this.ghostMsg) {
      const { p, q } = this.ghostMsg;
      const hide = nearEye(p);
      this.ghost.place(p, q, hide);
      if (this.near.size) {
        const geomOf = this.nearLayer.geomOf;
        this.nearLayer.place(p, q, (j) => !this.near.has(geomOf[j]) || (hide && hide(j)),
          NEAR_INFLATE);
      }
    }
    this.targets.visible = !firstPerson;
    this._placeCamera(head, firstPerson);
  }

  _placeCamera(head, firstPerson) {
    const cam = this.camera;
    const has = cam.texture !== null;
    const aspect = has ? cam.height / cam.width : 0.75;
    this.background.visible = has && firstPerson;
    this.panel.visible = has && !firstPerson;
    if (firstPerson) {
      const w = 2 * BACKGROUND_DISTANCE_M * Math.tan((this.geo.camera_hfov_deg * Math.PI) / 360);
      // In the eye frame (x forward, y left, z up), facing the eye: image right = -y, up = +z.
      this.background.quaternion.setFromRotationMatrix(new THREE.Matrix4().makeBasis(
        new THREE.Vector3(0, -1, 0), new THREE.Vector3(0, 0, 1), new THREE.Vector3(-1, 0, 0)));
      this.background.position.set(BACKGROUND_DISTANCE_M, 0, 0);
      this.background.scale.set(w / this.robotRoot.scale.x, (w * aspect) / this.robotRoot.scale.x, 1);
    } else {
      this.stage.updateMatrixWorld(true);
      this.panel.position.copy(this.stage.localToWorld(new THREE.Vector3(...PANEL_OFFSET_M)));
      const toHead = new THREE.Vector3().subVectors(head.position, this.panel.position);
      this.panel.quaternion.setFromAxisAngle(new THREE.Vector3(0, 1, 0),
        Math.atan2(toHead.x, toHead.z));
      this.panel.scale.set(PANEL_WIDTH_M, PANEL_WIDTH_M * aspect, 1);
    }
  }

  info() {
    return {
      view: this.view, hasRobot: this.hasRobot, robot: this.geo ? this.geo.robot : "",
      geometry: this.geo ? this.geo.geometry : "", shapes: this.solid ? this.solid.count : 0,
      solidVisible: !!(this.solid && this.solid.group.visible),
      ghostVisible: !!(this.ghost && this.ghost.group.visible),
      near: [...this.near], nearPairs: this.nearPairs, grabbing: this.grab ? this.grab.side : "",
      stage: this.stage.position.toArray(), camera: { name: this.camera.name, seq: this.camera.seq,
        width: this.camera.width, height: this.camera.height }, ...this.stats,
    };
  }
}
