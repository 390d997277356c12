// fdls QC viewer: the solved puppet next to the captured markers, per frame.
// Written for fdls (no library): WebGL 1 with 16-bit indices, so it runs in
// any browser of the last decade and under SwiftShader in headless Chromium.
"use strict";
(function () {
  const scene = JSON.parse(document.getElementById("fdls-scene").textContent);
  const nf = scene.frameCount, np = scene.mesh.points, nm = scene.markers.names.length;
  const nc = scene.channels.length;
  const MISSING = -32768;

  function bytes(b64) {
    const s = atob(b64), out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  const i16 = (b64) => new Int16Array(bytes(b64).buffer);
  const u16 = (b64) => new Uint16Array(bytes(b64).buffer);
  const f32 = (b64) => new Float32Array(bytes(b64).buffer);

  const step = scene.step;
  const rest = Float32Array.from(i16(scene.mesh.rest), (q) => q * step);
  const tris = u16(scene.mesh.triangles);
  const basis = scene.mesh.basis
    ? scene.mesh.basis.map((c) => Float32Array.from(i16(c.data), (q) => q * c.step))
    : null;
  const captured = i16(scene.markers.captured);
  const panels = scene.panels.map((p) => ({
    label: p.label,
    weights: f32(p.weights),
    markers: i16(p.markers),
    positions: p.positions ? i16(p.positions) : null,
  }));

  // --- geometry per frame -------------------------------------------------
  function posed(panel, f, out) {
    if (panel.positions) {
      const o = f * np * 3;
      if (panel.positions[o] === MISSING) return false;
      for (let i = 0; i < np * 3; i++) out[i] = panel.positions[o + i] * step;
      return true;
    }
    const w = panel.weights.subarray(f * nc, (f + 1) * nc);
    if (Number.isNaN(w[0])) return false;
    out.set(rest);
    for (let k = 0; k < nc; k++) {
      const wk = w[k];
      if (wk === 0) continue;
      const b = basis[k];
      for (let i = 0; i < np * 3; i++) out[i] += wk * b[i];
    }
    return true;
  }
  function normals(pos, out) {
    out.fill(0);
    for (let t = 0; t < tris.length; t += 3) {
      const a = tris[t] * 3, b = tris[t + 1] * 3, c = tris[t + 2] * 3;
      const ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
      const vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      for (const i of [a, b, c]) { out[i] += nx; out[i + 1] += ny; out[i + 2] += nz; }
    }
  }
  function residualColour(mm) {
    // green under 1 mm, yellow at 2, red from 4
    const t = Math.max(0, Math.min(1, (mm - 1) / 3));
    if (t < 1 / 3) { const u = t * 3; return [0.17 + u * 0.73, 0.63 + u * 0.15, 0.17 - u * 0.07]; }
    const u = (t - 1 / 3) * 1.5;
    return [0.9 - u * 0.06, 0.78 - u * 0.62, 0.1 + u * 0.06];
  }
  // Captured dots, puppet dots and the residual lines, as (position, colour) lists.
  function markerGeometry(panel, f) {
    const pts = [], cols = [], cap = [], ccols = [], lines = [], lcols = [];
    const residuals = [];
    for (let m = 0; m < nm; m++) {
      const o = (f * nm + m) * 3;
      const hasC = captured[o] !== MISSING, hasP = panel.markers[o] !== MISSING;
      const c = [captured[o] * step, captured[o + 1] * step, captured[o + 2] * step];
      const p = [panel.markers[o] * step, panel.markers[o + 1] * step, panel.markers[o + 2] * step];
      if (hasP) { pts.push(...p); cols.push(0.1, 0.1, 0.1); }
      if (hasC && hasP) {
        // the captured marker coloured by its residual, so the error reads at a glance
        const mm = Math.hypot(c[0] - p[0], c[1] - p[1], c[2] - p[2]) * scene.mmPerUnit;
        residuals.push([mm, scene.markers.names[m]]);
        const col = residualColour(mm);
        cap.push(...c); ccols.push(...col);
        lines.push(...c, ...p);
        lcols.push(...col, ...col);
      } else if (hasC) { cap.push(...c); ccols.push(0.05, 0.35, 0.95); }
    }
    return { pts, cols, cap, ccols, lines, lcols, residuals };
  }

  // --- WebGL ----------------------------------------------------------------
  const VS_MESH = `attribute vec3 p; attribute vec3 n;
uniform vec3 r, u, d; uniform float s, aspect; varying float light;
void main() {
  vec3 nn = normalize(n + vec3(1e-9));
  vec3 v = vec3(dot(p, r), dot(p, u), dot(p, d));
  gl_Position = vec4(v.x / s / aspect, v.y / s, -v.z / s * 0.25, 1.0);
  vec3 e = vec3(dot(nn, r), dot(nn, u), dot(nn, d));
  light = 0.25 + 0.65 * abs(dot(e, normalize(vec3(0.3, 0.5, 1.0)))) + 0.1 * abs(e.z);
}`;
  const FS_MESH = `precision mediump float; varying float light;
void main() { gl_FragColor = vec4(vec3(0.86, 0.74, 0.66) * light, 1.0); }`;
  const VS_LINE = `attribute vec3 p; attribute vec3 c;
uniform vec3 r, u, d; uniform float s, aspect, size; varying vec3 col;
void main() {
  vec3 v = vec3(dot(p, r), dot(p, u), dot(p, d));
  // drawn just in front of the skin, so markers on it are never hidden by it
  gl_Position = vec4(v.x / s / aspect, v.y / s, -v.z / s * 0.25 - 0.02, 1.0);
  gl_PointSize = size; col = c;
}`;
  const FS_LINE = `precision mediump float; varying vec3 col; uniform float round;
void main() {
  if (round > 0.5 && length(gl_PointCoord - vec2(0.5)) > 0.5) discard;
  gl_FragColor = vec4(col, 1.0);
}`;

  function program(gl, vs, fs) {
    const prog = gl.createProgram();
    for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
      const sh = gl.createShader(type);
      gl.shaderSource(sh, src);
      gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      gl.attachShader(prog, sh);
    }
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
    return prog;
  }

  const cam = scene.camera;
  function axes(yaw, pitch) {
    const cs = Math.cos(yaw), sn = Math.sin(yaw);
    let d = [0, 1, 2].map((k) => cam.front[k] * cs + cam.right[k] * sn);
    let u = cam.up.slice();
    const cp = Math.cos(pitch), sp = Math.sin(pitch);
    const d2 = [0, 1, 2].map((k) => d[k] * cp + u[k] * sp);
    const u2 = [0, 1, 2].map((k) => u[k] * cp - d[k] * sp);
    const r = [u2[1] * d2[2] - u2[2] * d2[1], u2[2] * d2[0] - u2[0] * d2[2], u2[0] * d2[1] - u2[1] * d2[0]];
    return { r, u: u2, d: d2 };
  }

  const view = { yaw: 0, pitch: 0, zoom: 1 };
  const views = [];
  let glKind = "none";
  for (const canvas of document.querySelectorAll("canvas.view")) {
    const panel = panels[+canvas.dataset.panel];
    const gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
    if (!gl) continue;
    glKind = "webgl";
    const mesh = program(gl, VS_MESH, FS_MESH), line = program(gl, VS_LINE, FS_LINE);
    const buf = () => gl.createBuffer();
    const v = { canvas, panel, gl, mesh, line, pos: buf(), nrm: buf(), idx: buf(), mp: buf(), mc: buf(), lp: buf(), lc: buf(),
      positions: new Float32Array(np * 3), normals: new Float32Array(np * 3), lastResiduals: [] };
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, v.idx);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, tris, gl.STATIC_DRAW);
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LEQUAL);
    views.push(v);
  }
  if (glKind === "none") {
    for (const p of document.querySelectorAll("#panels figure")) {
      p.insertAdjacentHTML("beforeend", '<p class="note">This browser has no WebGL, so the face cannot be drawn here; the numbers and curves below still apply.</p>');
    }
  }

  function attrib(gl, prog, name, buffer, data) {
    const loc = gl.getAttribLocation(prog, name);
    gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
    if (data) gl.bufferData(gl.ARRAY_BUFFER, data, gl.DYNAMIC_DRAW);
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
  }
  function uniforms(gl, prog, a, aspect) {
    gl.uniform3fv(gl.getUniformLocation(prog, "r"), a.r);
    gl.uniform3fv(gl.getUniformLocation(prog, "u"), a.u);
    gl.uniform3fv(gl.getUniformLocation(prog, "d"), a.d);
    gl.uniform1f(gl.getUniformLocation(prog, "s"), cam.halfHeight / view.zoom);
    gl.uniform1f(gl.getUniformLocation(prog, "aspect"), aspect);
  }

  function draw(v, f) {
    const gl = v.gl, w = v.canvas.width, h = v.canvas.height;
    gl.viewport(0, 0, w, h);
    gl.clearColor(0.96, 0.96, 0.96, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    const ok = posed(v.panel, f, v.positions);
    const mg = markerGeometry(v.panel, f);
    v.lastResiduals = mg.residuals;
    if (ok) {
      normals(v.positions, v.normals);
      gl.bindBuffer(gl.ARRAY_BUFFER, v.pos);
      gl.bufferData(gl.ARRAY_BUFFER, v.positions, gl.DYNAMIC_DRAW);
      gl.bindBuffer(gl.ARRAY_BUFFER, v.nrm);
      gl.bufferData(gl.ARRAY_BUFFER, v.normals, gl.DYNAMIC_DRAW);
    }
    const half = w / 2;
    [[0, 0], [half, Math.PI / 2]].forEach(([x0, yaw]) => {
      gl.viewport(x0, 0, half, h);
      const a = axes(yaw + view.yaw, view.pitch), aspect = half / h;
      if (ok) {
        gl.useProgram(v.mesh);
        uniforms(gl, v.mesh, a, aspect);
        attrib(gl, v.mesh, "p", v.pos, null);
        attrib(gl, v.mesh, "n", v.nrm, null);
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, v.idx);
        gl.drawElements(gl.TRIANGLES, tris.length, gl.UNSIGNED_SHORT, 0);
      }
      gl.useProgram(v.line);
      uniforms(gl, v.line, a, aspect);
      if (mg.lines.length) {
        attrib(gl, v.line, "p", v.lp, new Float32Array(mg.lines));
        attrib(gl, v.line, "c", v.lc, new Float32Array(mg.lcols));
        gl.uniform1f(gl.getUniformLocation(v.line, "size"), 1);
        gl.drawArrays(gl.LINES, 0, mg.lines.length / 3);
      }
      // The shot's markers as larger dots, the puppet's as small dark ones
      // on top (drawn last, depth test LEQUAL): both show where they coincide.
      gl.uniform1f(gl.getUniformLocation(v.line, "round"), 1);
      for (const [p, c, size] of [[mg.cap, mg.ccols, 6], [mg.pts, mg.cols, 3]]) {
        if (!p.length) continue;
        attrib(gl, v.line, "p", v.mp, new Float32Array(p));
        attrib(gl, v.line, "c", v.mc, new Float32Array(c));
        gl.uniform1f(gl.getUniformLocation(v.line, "size"), size);
        gl.drawArrays(gl.POINTS, 0, p.length / 3);
      }
      gl.uniform1f(gl.getUniformLocation(v.line, "round"), 0);
    });
  }

  // --- transport --------------------------------------------------------------
  const scrub = document.getElementById("scrub");
  const label = document.getElementById("frame-label");
  const info = document.getElementById("frame-info");
  const play = document.getElementById("play");
  const cursors = Array.from(document.querySelectorAll("svg[data-x0]"));
  const state = { frame: 0, playing: false, started: 0, startFrame: 0 };

  function setFrame(i) {
    i = Math.max(0, Math.min(nf - 1, Math.round(i)));
    state.frame = i;
    scrub.value = String(i);
    const frame = scene.frames[i];
    label.textContent = "frame " + frame;
    for (const v of views) draw(v, i);
    if (views.length) {
      const r = views[0].lastResiduals.slice().sort((a, b) => b[0] - a[0]);
      const rms = Math.sqrt(r.reduce((s, x) => s + x[0] * x[0], 0) / Math.max(1, r.length));
      info.textContent = `${views[0].panel.label}: marker RMSE ${rms.toFixed(2)} mm` +
        (r.length ? `; largest ${r[0][1]} ${r[0][0].toFixed(2)} mm` : "");
    }
    for (const svg of cursors) {
      const x0 = +svg.dataset.x0, x1 = +svg.dataset.x1, l = +svg.dataset.l, rr = +svg.dataset.r;
      const x = l + (frame - x0) / (x1 - x0) * (rr - l);
      const c = svg.querySelector("line.cursor");
      if (c) { c.setAttribute("x1", x); c.setAttribute("x2", x); }
    }
  }
  function frameIndex(frame) {
    let best = 0;
    for (let i = 0; i < nf; i++) if (Math.abs(scene.frames[i] - frame) < Math.abs(scene.frames[best] - frame)) best = i;
    return best;
  }
  function tick(t) {
    if (!state.playing) return;
    const i = state.startFrame + Math.floor((t - state.started) / 1000 * scene.fps);
    if (i !== state.frame) setFrame(i % nf);
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    state.playing = on;
    play.innerHTML = on ? "&#10074;&#10074; pause" : "&#9654; play";
    play.setAttribute("aria-pressed", on ? "true" : "false");
    if (on) {
      state.started = performance.now();
      state.startFrame = state.frame;
      requestAnimationFrame(tick);
    }
  }
  scrub.addEventListener("input", () => { setPlaying(false); setFrame(+scrub.value); });
  play.addEventListener("click", () => setPlaying(!state.playing));
  document.getElementById("prev").addEventListener("click", () => { setPlaying(false); setFrame(state.frame - 1); });
  document.getElementById("next").addEventListener("click", () => { setPlaying(false); setFrame(state.frame + 1); });
  document.addEventListener("keydown", (e) => {
    if (e.target && e.target.tagName === "INPUT" && e.key !== " ") return;
    if (e.key === "ArrowLeft") { setPlaying(false); setFrame(state.frame - 1); e.preventDefault(); }
    else if (e.key === "ArrowRight") { setPlaying(false); setFrame(state.frame + 1); e.preventDefault(); }
    else if (e.key === " ") { setPlaying(!state.playing); e.preventDefault(); }
  });

  // Marks on the scrubber: suggested anchors by rank, worst frames, anchors in use.
  const marks = document.getElementById("marks");
  function mark(cls, text, frame, title) {
    const b = document.createElement("button");
    b.className = "mark " + cls;
    b.textContent = text;
    b.title = title;
    b.dataset.frame = String(frame);
    const i = frameIndex(frame);
    b.style.left = (nf > 1 ? (i / (nf - 1)) * 100 : 0) + "%";
    b.addEventListener("click", () => { setPlaying(false); setFrame(i); });
    marks.appendChild(b);
  }
  scene.marks.anchors.forEach((f) => mark("anchor", "\u25C6", f, `anchor frame ${f}`));
  scene.marks.worst.forEach((w) => mark("worst", "W", w.frame, `worst frame ${w.frame}: ${w.rmse_mm.toFixed(2)} mm`));
  scene.marks.suggested.forEach((s, k) => mark("suggested", "A" + (k + 1), s.frame,
    `suggested anchor ${k + 1}: frame ${s.frame}, ${s.rmse_mm.toFixed(2)} mm, uncertainty ${s.uncertainty.toFixed(2)} over ±2 frames`));
  // Frame numbers elsewhere on the page jump too.
  for (const el of document.querySelectorAll("[data-goto]")) {
    el.addEventListener("click", (e) => {
      e.preventDefault();
      setPlaying(false);
      setFrame(frameIndex(+el.dataset.goto));
      document.getElementById("viewer").scrollIntoView();
    });
  }

  // Drag turns every view; double-click resets; the wheel zooms.
  let drag = null;
  for (const v of views) {
    const c = v.canvas;
    c.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY, view.yaw, view.pitch]; c.setPointerCapture(e.pointerId); });
    c.addEventListener("pointermove", (e) => {
      if (!drag) return;
      view.yaw = drag[2] + (e.clientX - drag[0]) * 0.01;
      view.pitch = Math.max(-1.4, Math.min(1.4, drag[3] + (e.clientY - drag[1]) * 0.01));
      setFrame(state.frame);
    });
    c.addEventListener("pointerup", () => { drag = null; });
    c.addEventListener("dblclick", () => { view.yaw = 0; view.pitch = 0; view.zoom = 1; setFrame(state.frame); });
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      view.zoom = Math.max(0.5, Math.min(8, view.zoom * Math.exp(-e.deltaY * 0.001)));
      setFrame(state.frame);
    }, { passive: false });
  }

  // The front view's screen position (canvas pixels) of every mesh point
  // of a panel at a frame index: what moved, for tests and tools.
  function projectFront(panelIndex, i) {
    const v = views[panelIndex];
    const pos = new Float32Array(np * 3);
    if (!v || !posed(v.panel, i, pos)) return [];
    const a = axes(view.yaw, view.pitch), half = v.canvas.width / 2, h = v.canvas.height;
    const s = cam.halfHeight / view.zoom, aspect = half / h, out = [];
    for (let k = 0; k < np; k++) {
      const p = [pos[3 * k], pos[3 * k + 1], pos[3 * k + 2]];
      const x = (p[0] * a.r[0] + p[1] * a.r[1] + p[2] * a.r[2]) / s / aspect;
      const y = (p[0] * a.u[0] + p[1] * a.u[1] + p[2] * a.u[2]) / s;
      out.push([(x + 1) / 2 * half, (1 - y) / 2 * h]);
    }
    return out;
  }

  setFrame(0);
  window.fdlsViewer = {
    projectFront,
    ready: true, gl: glKind, frames: scene.frames, panels: panels.map((p) => p.label),
    setFrame, frame: () => state.frame, playing: () => state.playing,
  };
  document.body.dataset.viewer = "ready";
})();
