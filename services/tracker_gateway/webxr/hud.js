// In-headset status panel: text drawn on a 2D canvas, uploaded as a texture and shown on a
// head-locked quad 1 m in front of the eyes, slightly low. Plain WebGL, no library.

const VERT = `
attribute vec2 a_pos;
uniform mat4 u_mvp;
varying vec2 v_uv;
void main() {
  v_uv = vec2(a_pos.x * 0.5 + 0.5, 0.5 - a_pos.y * 0.5);
  gl_Position = u_mvp * vec4(a_pos, 0.0, 1.0);
}`;
const FRAG = `
precision mediump float;
uniform sampler2D u_tex;
varying vec2 v_uv;
void main() { gl_FragColor = texture2D(u_tex, v_uv); }`;

const PANEL_W_M = 0.8;
const PANEL_H_M = 0.4;
const PANEL_OFFSET_M = [0.0, -0.15, -1.0]; // in the viewer's frame (x right, y up, -z ahead)

function mul(a, b) {
  // column-major 4x4 product a * b
  const o = new Float32Array(16);
  for (let c = 0; c < 4; c++)
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = s;
    }
  return o;
}

function panelModel() {
  const m = new Float32Array(16);
  m[0] = PANEL_W_M / 2; m[5] = PANEL_H_M / 2; m[10] = 1; m[15] = 1;
  m[12] = PANEL_OFFSET_M[0]; m[13] = PANEL_OFFSET_M[1]; m[14] = PANEL_OFFSET_M[2];
  return m;
}

export class Hud {
  constructor(gl) {
    this.gl = gl;
    this.canvas = document.createElement("canvas");
    this.canvas.width = 1024;
    this.canvas.height = 512;
    this.ctx = this.canvas.getContext("2d");
    this.lines = [];
    this.dirty = true;
    const prog = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, VERT], [gl.FRAGMENT_SHADER, FRAG]]) {
      const sh = gl.createShader(type);
      gl.shaderSource(sh, src);
      gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      gl.attachShader(prog, sh);
    }
    gl.linkProgram(prog);
    this.prog = prog;
    this.uMvp = gl.getUniformLocation(prog, "u_mvp");
    this.aPos = gl.getAttribLocation(prog, "a_pos");
    this.buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
    this.tex = gl.createTexture();
    this.model = panelModel();
  }

  setLines(lines, accent) {
    const text = lines.join("\n") + accent;
    if (text === this.text) return;
    this.text = text;
    this.lines = lines;
    this.accent = accent;
    this.dirty = true;
  }

  upload() {
    const { ctx, canvas, gl } = this;
    ctx.fillStyle = "rgba(10, 10, 10, 0.85)";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    ctx.fillStyle = this.accent;
    ctx.fillRect(0, 0, 24, canvas.height);
    ctx.fillStyle = "#eeeeee";
    ctx.font = "44px monospace";
    this.lines.forEach((line, i) => ctx.fillText(line, 48, 70 + i * 62));
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, canvas);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    this.dirty = false;
  }

  // Draw for one eye: projection * eye-from-world * world-from-viewer * viewer-from-panel.
  draw(view, viewerTransform) {
    const gl = this.gl;
    if (this.dirty) this.upload();
    const mvp = mul(view.projectionMatrix,
      mul(view.transform.inverse.matrix, mul(viewerTransform.matrix, this.model)));
    gl.useProgram(this.prog);
    gl.uniformMatrix4fv(this.uMvp, false, mvp);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buf);
    gl.enableVertexAttribArray(this.aPos);
    gl.vertexAttribPointer(this.aPos, 2, gl.FLOAT, false, 0, 0);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.tex);
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  }
}
