// APR Pianist: the live mirror's sim drawn in the headset (issue 31), used by hands.js.
//
// The bridge relays hand_mirror's view model once ({"type": "sim_view"}: bodies, joints, collision
// boxes, and the placement that inverts the mirror's calibration) and then frames ({"type": "sim"}:
// both hands' 27 arm joints, the 88 key angles and the active keys) and note events. fk() is
// MuJoCo's mj_kinematics for slides and hinges, the same as apr_sim.serve.sim_view.forward_kinematics
// (tests/test_sim_page.py compares the two); every collision geom is drawn as its oriented
// bounding box (MuJoCo's geom_aabb: a box geom exactly, capsules, cylinders, spheres and meshes by
// their boxes).
"use strict";
window.AprSimView = (() => {
  const qmul = (a, b) => [
    a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3], a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
    a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1], a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
  ];
  function qrot(q, v) { // v rotated by the unit quaternion q (w, x, y, z)
    const [w, x, y, z] = q;
    const c1 = [y * v[2] - z * v[1] + w * v[0], z * v[0] - x * v[2] + w * v[1], x * v[1] - y * v[0] + w * v[2]];
    return [v[0] + 2 * (y * c1[2] - z * c1[1]), v[1] + 2 * (z * c1[0] - x * c1[2]), v[2] + 2 * (x * c1[1] - y * c1[0])];
  }
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];

  // --- what the page accepts from the bridge: a bad or hostile message is refused whole, counted --
  const isNum = (v) => typeof v === "number" && Number.isFinite(v);
  const vec = (v, n) => Array.isArray(v) && v.length === n && v.every(isNum);
  const rows4 = (m) => Array.isArray(m) && m.length === 4 && m.every((r) => vec(r, 4));
  const SOURCES = new Map([["left", 27], ["right", 27], ["key", 88]]); // values a joint may read
  const MAX_BODIES = 2000, MAX_BOXES = 4000, MAX_JOINTS = 8;
  // a view model's structure, every index in range and every number finite; null or why not
  function checkModel(model) {
    if (!model || !Array.isArray(model.bodies) || !Array.isArray(model.boxes)) return "no bodies or boxes";
    if (model.bodies.length > MAX_BODIES || model.boxes.length > MAX_BOXES) return "too many bodies or boxes";
    for (let i = 0; i < model.bodies.length; i++) {
      const b = model.bodies[i];
      if (!b || typeof b.name !== "string" || !Number.isInteger(b.parent) || b.parent < -1 || b.parent >= i) return `body ${i}: name or parent`;
      if (!vec(b.pos, 3) || !vec(b.quat, 4) || !Array.isArray(b.joints) || b.joints.length > MAX_JOINTS) return `body ${i}: pose or joints`;
      for (const j of b.joints) {
        if (!j || (j.type !== "slide" && j.type !== "hinge") || !vec(j.axis, 3) || !vec(j.anchor, 3) || !isNum(j.ref)) return `body ${i}: a joint`;
        if (!SOURCES.has(j.source) || !Number.isInteger(j.index) || j.index < 0 || j.index >= SOURCES.get(j.source)) return `body ${i}: a joint's value`;
      }
    }
    for (let i = 0; i < model.boxes.length; i++) {
      const x = model.boxes[i];
      if (!x || !Number.isInteger(x.body) || x.body < 0 || x.body >= model.bodies.length || typeof x.kind !== "string") return `box ${i}: body or kind`;
      if (!vec(x.centre, 3) || !vec(x.quat, 4) || !vec(x.half, 3) || !vec(x.rgba, 4)) return `box ${i}: geometry`;
    }
    return null;
  }
  // a message's fields by kind; null or why not (notes are checked event by event where they are played)
  function checkMessage(m) {
    switch (m.type) {
      case "sim_view":
        if (m.version !== 1) return `view version ${m.version}`;
        if (m.placement !== null && !rows4(m.placement)) return "placement";
        return checkModel(m.model);
      case "sim":
        if (!isNum(m.stamp) || !vec(m.left, 27) || !vec(m.right, 27)) return "sim frame: stamp or hands";
        if (m.keys != null && !vec(m.keys, 88)) return "sim frame: keys";
        if (m.active != null && !(Array.isArray(m.active) && m.active.length <= 88 && m.active.every(Number.isInteger))) return "sim frame: active keys";
        return null;
      case "notes":
        return Array.isArray(m.notes) && m.notes.length <= 512 ? null : "notes";
      case "hand_view": {
        if (m.version !== 1 || !m.palm || !m.align || !rows4(m.align.left) || !rows4(m.align.right)) return "hand view: version or alignment";
        const why = checkModel(m.model);
        if (why) return why;
        const ok = (i) => Number.isInteger(i) && i >= 0 && i < m.model.bodies.length;
        return ok(m.palm.left) && ok(m.palm.right) ? null : "hand view: palm";
      }
      case "retarget": {
        const hand = (h) => h === null || h === undefined
          || (h && vec(h.q, 24) && Array.isArray(h.limits) && h.limits.length === 24 && h.limits.every((v) => v === -1 || v === 0 || v === 1));
        return isNum(m.stamp) && hand(m.left) && hand(m.right) ? null : "retargeted hands";
      }
      default:
        return `type ${String(m.type).slice(0, 20)}`;
    }
  }
  // one note event [note, velocity] as played: both integers in 0..127
  const noteEvent = (e) => Array.isArray(e) && e.length === 2 && e.every((v) => Number.isInteger(v) && v >= 0 && v <= 127);

  // Centres and orientations of the boxes: Float64Array(7 per box: x, y, z, qw, qx, qy, qz), sim world.
  // With ``bodies`` (an array) each body's [position, quaternion] is pushed into it too.
  function fk(model, values, bodies) {
    const pos = [], quat = [];
    for (const b of model.bodies) {
      const p0 = b.parent < 0 ? [0, 0, 0] : pos[b.parent], q0 = b.parent < 0 ? [1, 0, 0, 0] : quat[b.parent];
      let p = add(p0, qrot(q0, b.pos)), q = qmul(q0, b.quat);
      for (const j of b.joints) {
        const v = values[j.source];
        const angle = (v ? v[j.index] : 0) - j.ref;
        if (j.type === "slide") {
          const a = qrot(q, j.axis);
          p = [p[0] + a[0] * angle, p[1] + a[1] * angle, p[2] + a[2] * angle];
        } else { // a hinge about its anchor
          const anchor = add(p, qrot(q, j.anchor));
          const n = Math.hypot(j.axis[0], j.axis[1], j.axis[2]), s = Math.sin(angle / 2) / n;
          q = qmul(q, [Math.cos(angle / 2), j.axis[0] * s, j.axis[1] * s, j.axis[2] * s]);
          const qn = Math.hypot(q[0], q[1], q[2], q[3]);
          q = q.map((c) => c / qn);
          const r = qrot(q, j.anchor);
          p = [anchor[0] - r[0], anchor[1] - r[1], anchor[2] - r[2]];
        }
      }
      pos.push(p); quat.push(q);
    }
    if (bodies) pos.forEach((p, i) => bodies.push([p, quat[i]]));
    const out = new Float64Array(7 * model.boxes.length);
    model.boxes.forEach((box, i) => {
      const c = add(pos[box.body], qrot(quat[box.body], box.centre)), q = qmul(quat[box.body], box.quat);
      out.set([c[0], c[1], c[2], q[0], q[1], q[2], q[3]], 7 * i);
    });
    return out;
  }

  // Sim world -> the page's reference space (WebXR axes): the placement maps the sim into REP-103
  // (x forward, y left, z up); WebXR has x right, y up, z back (apr_capture.axes, transposed).
  function placementMatrix(rows) { // 4x4 rows (sim -> REP-103) -> column-major 4x4 (sim -> WebXR)
    const A = [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]; // REP-103 -> WebXR
    const m = new Float64Array(16);
    for (let r = 0; r < 3; r++) for (let c = 0; c < 4; c++) {
      let s = 0;
      for (let k = 0; k < 3; k++) s += A[r][k] * rows[k][c];
      m[c * 4 + r] = s;
    }
    m[15] = 1;
    return m;
  }
  // column-major 4x4 of a rigid pose: position p, quaternion q (w, x, y, z); with ``inverse`` its inverse
  function poseMatrix(p, q, inverse) {
    const [w, x, y, z] = q, m = new Float64Array(16);
    const R = [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
      2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x),
      2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]; // columns
    for (let c = 0; c < 3; c++) for (let r = 0; r < 3; r++) m[c * 4 + r] = inverse ? R[r * 3 + c] : R[c * 3 + r];
    for (let r = 0; r < 3; r++) {
      m[12 + r] = inverse ? -(m[r] * p[0] + m[4 + r] * p[1] + m[8 + r] * p[2]) : p[r];
    }
    m[15] = 1;
    return m;
  }
  const rowsToColumns = (rows) => { // 4x4 rows (Python) -> column-major
    const m = new Float64Array(16);
    for (let r = 0; r < 4; r++) for (let c = 0; c < 4; c++) m[c * 4 + r] = rows[r][c];
    return m;
  };
  function mul4(a, b) { // column-major 4x4 product a·b
    const out = new Float32Array(16);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      out[c * 4 + r] = s;
    }
    return out;
  }
  function boxMatrix(poses, i, half) { // column-major model matrix of box i: T(c)·R(q)·S(2·half)
    const o = 7 * i, [w, x, y, z] = [poses[o + 3], poses[o + 4], poses[o + 5], poses[o + 6]];
    const R = [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
      2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x),
      2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]; // columns
    const m = new Float32Array(16);
    for (let c = 0; c < 3; c++) for (let r = 0; r < 3; r++) m[c * 4 + r] = R[c * 3 + r] * 2 * half[c];
    m[12] = poses[o]; m[13] = poses[o + 1]; m[14] = poses[o + 2]; m[15] = 1;
    return m;
  }

  // A linked WebGL program from two shader sources; errors name ``what``.
  function program(gl, what, vertex, fragment) {
    const compile = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(`${what} shader: ${gl.getShaderInfoLog(s)}`);
      return s;
    };
    const prog = gl.createProgram();
    gl.attachShader(prog, compile(gl.VERTEX_SHADER, vertex));
    gl.attachShader(prog, compile(gl.FRAGMENT_SHADER, fragment));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(`${what} program: ${gl.getProgramInfoLog(prog)}`);
    return prog;
  }

  // A unit cube per box, lit from above: enough to see a finger on a key. All boxes go into one
  // vertex buffer, transformed here when they change (a sim frame), so a view is one draw call:
  // ~170 draw calls a view cost software GL (and a headset's driver) far more than 6 k vertices.
  const CUBE = (() => { // 36 vertices of the unit cube: [x, y, z, nx, ny, nz]
    const out = [];
    for (const [ax, sg] of [[0, 1], [0, -1], [1, 1], [1, -1], [2, 1], [2, -1]]) { // axis, sign
      const u = (ax + 1) % 3, v = (ax + 2) % 3;
      for (const [a, b] of [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) {
        const p = [0, 0, 0], n = [0, 0, 0];
        p[ax] = 0.5 * sg; p[u] = a; p[v] = b; n[ax] = sg;
        out.push([...p, ...n]);
      }
    }
    return out;
  })();
  const STRIDE = 7; // x, y, z (reference space), premultiplied r, g, b, a
  // boxes [{matrix, color}] -> Float32Array of their triangles (STRIDE floats a vertex)
  function boxVertices(boxes, out) {
    const need = boxes.length * CUBE.length * STRIDE;
    if (!out || out.length !== need) out = new Float32Array(need);
    let o = 0;
    for (const { matrix: m, color: c } of boxes) {
      // the normal matrix (inverse transpose) of T·R·S is R·S⁻¹: m's columns over their squared length
      const inv = (j) => 1 / Math.max(m[j] * m[j] + m[j + 1] * m[j + 1] + m[j + 2] * m[j + 2], 1e-30); // a flat box
      const k0 = inv(0), k1 = inv(4), k2 = inv(8);
      for (const [x, y, z, nx, ny, nz] of CUBE) {
        out[o] = m[0] * x + m[4] * y + m[8] * z + m[12];
        out[o + 1] = m[1] * x + m[5] * y + m[9] * z + m[13];
        out[o + 2] = m[2] * x + m[6] * y + m[10] * z + m[14];
        const wx = k0 * nx * m[0] + k1 * ny * m[4] + k2 * nz * m[8];
        const wy = k0 * nx * m[1] + k1 * ny * m[5] + k2 * nz * m[9];
        const wz = k0 * nx * m[2] + k1 * ny * m[6] + k2 * nz * m[10];
        const l = (0.6 + 0.4 * Math.abs(wy) / Math.hypot(wx, wy, wz)) * c[3]; // lit from above (y up)
        out[o + 3] = c[0] * l; out[o + 4] = c[1] * l; out[o + 5] = c[2] * l; out[o + 6] = c[3];
        o += STRIDE;
      }
    }
    return out;
  }
  function createRenderer(gl) {
    const prog = program(gl, "sim",
      "attribute vec3 a; attribute vec4 c; uniform mat4 vp; varying vec4 v;" +
      "void main() { v = c; gl_Position = vp * vec4(a, 1.0); }",
      "precision mediump float; varying vec4 v; void main() { gl_FragColor = v; }"); // premultiplied
    const buf = gl.createBuffer();
    const loc = { a: gl.getAttribLocation(prog, "a"), c: gl.getAttribLocation(prog, "c"), vp: gl.getUniformLocation(prog, "vp") };
    let uploaded = null, vertices = null, count = 0;
    return {
      // boxes: [{matrix (column-major, reference space), color [r, g, b, a]}]; the same array
      // object as the last call is not uploaded again
      draw(boxes, view, viewport) {
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        if (boxes !== uploaded) {
          vertices = boxVertices(boxes, vertices);
          gl.bufferData(gl.ARRAY_BUFFER, vertices, gl.DYNAMIC_DRAW);
          uploaded = boxes; count = vertices.length / STRIDE;
        }
        gl.viewport(viewport.x, viewport.y, viewport.width, viewport.height);
        gl.useProgram(prog);
        gl.enable(gl.DEPTH_TEST);
        gl.enable(gl.BLEND);
        gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA);
        gl.enableVertexAttribArray(loc.a); gl.vertexAttribPointer(loc.a, 3, gl.FLOAT, false, 4 * STRIDE, 0);
        gl.enableVertexAttribArray(loc.c); gl.vertexAttribPointer(loc.c, 4, gl.FLOAT, false, 4 * STRIDE, 12);
        gl.uniformMatrix4fv(loc.vp, false, mul4(view.projectionMatrix, view.transform.inverse.matrix));
        gl.drawArrays(gl.TRIANGLES, 0, count);
        gl.disable(gl.DEPTH_TEST);
        gl.disableVertexAttribArray(loc.c);
      },
      project(point, view, viewport) { // reference-space point -> layer pixel [x, y], or null behind
        const vp = mul4(view.projectionMatrix, view.transform.inverse.matrix);
        const c = [0, 1, 2, 3].map((r) => vp[r] * point[0] + vp[4 + r] * point[1] + vp[8 + r] * point[2] + vp[12 + r]);
        if (c[3] <= 0) return null;
        return [viewport.x + (c[0] / c[3] + 1) / 2 * viewport.width, viewport.y + (c[1] / c[3] + 1) / 2 * viewport.height];
      },
    };
  }

  // Note events -> WebAudio: a plucked, piano-like voice (two detuned partials, fast decay).
  function createSynth(stats) {
    let ctx = null;
    const voices = new Map();
    function play(note, velocity) {
      if (!ctx) ctx = new (window.AudioContext || window.webkitAudioContext)();
      if (ctx.state === "suspended") ctx.resume().catch(() => {});
      stop(note);
      const t = ctx.currentTime, f = 440 * Math.pow(2, (note - 69) / 12), g = ctx.createGain();
      const peak = 0.25 * velocity / 127;
      g.gain.setValueAtTime(0, t);
      g.gain.linearRampToValueAtTime(peak, t + 0.005);
      g.gain.exponentialRampToValueAtTime(Math.max(peak * 0.05, 1e-4), t + 1.5);
      g.connect(ctx.destination);
      const oscs = [[1, "triangle"], [2.003, "sine"]].map(([k, type]) => {
        const o = ctx.createOscillator();
        o.type = type; o.frequency.value = f * k; o.connect(g); o.start(t);
        return o;
      });
      voices.set(note, { g, oscs });
      stats.notesPlayed++;
    }
    function stop(note) {
      const v = voices.get(note);
      if (!v || !ctx) return;
      const t = ctx.currentTime;
      v.g.gain.cancelScheduledValues(t);
      v.g.gain.setTargetAtTime(0, t, 0.05);
      v.oscs.forEach((o) => o.stop(t + 0.3));
      voices.delete(note);
      stats.notesStopped++;
    }
    return { event(note, velocity) { if (velocity > 0) play(note, velocity); else stop(note); } };
  }

  return { checkModel, checkMessage, noteEvent, fk, placementMatrix, poseMatrix, rowsToColumns, boxMatrix, mul4, program, createRenderer, createSynth };
})();
