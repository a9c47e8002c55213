// In-headset status panel: text drawn on a 2D canvas, shown as a texture on a head-locked
// quad below the line of sight (so it does not cover the robot), drawn over everything.

import * as THREE from "three";

const PANEL_W_M = 0.56;
const PANEL_H_M = 0.28;
const PANEL_OFFSET_M = [0.0, -0.42, -0.9]; // in the viewer's frame (x right, y up, -z ahead)

export class Hud {
  constructor() {
    this.canvas = document.createElement("canvas");
    this.canvas.width = 1024;
    this.canvas.height = 512;
    this.ctx = this.canvas.getContext("2d");
    this.lines = [];
    this.text = "";
    this.texture = new THREE.CanvasTexture(this.canvas);
    this.texture.colorSpace = THREE.SRGBColorSpace;
    this.texture.generateMipmaps = false; // redrawn a few times a second: no mipmap chain
    this.texture.minFilter = THREE.LinearFilter;
    this.mesh = new THREE.Mesh(
      new THREE.PlaneGeometry(PANEL_W_M, PANEL_H_M),
      new THREE.MeshBasicMaterial({
        map: this.texture, transparent: true, depthTest: false, depthWrite: false,
        toneMapped: false,
      }),
    );
    this.mesh.renderOrder = 1000;
    this.mesh.frustumCulled = false;
    this.mesh.matrixAutoUpdate = false;
    this.offset = new THREE.Matrix4().makeTranslation(...PANEL_OFFSET_M);
  }

  setLines(lines, accent) {
    const text = lines.join("\n") + accent;
    if (text === this.text) return;
    this.text = text;
    this.lines = lines;
    this.accent = accent;
    this.upload();
  }

  upload() {
    const { ctx, canvas } = this;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = "rgba(10, 10, 10, 0.85)";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = this.accent;
    ctx.fillRect(0, 0, 24, canvas.height);
    ctx.fillStyle = "#eeeeee";
    ctx.font = "44px monospace";
    this.lines.forEach((line, i) => ctx.fillText(line, 48, 70 + i * 62));
    this.texture.needsUpdate = true;
  }

  // Head-locked: placed from the viewer's pose of this XR frame (a three.js Matrix4).
  follow(viewerMatrix) {
    this.mesh.matrix.multiplyMatrices(viewerMatrix, this.offset);
    this.mesh.matrixWorldNeedsUpdate = true;
  }
}
