// APR Pianist WebXR hand streamer: XRHand joint poses + radii -> bridge WebSocket (wire format v1).
//
// WebXR runs an XRSession's frame callbacks only once the session has a base layer, so the page
// gives it an XRWebGLLayer on an xrCompatible WebGL context, clears that layer every frame
// (transparent over passthrough in immersive-ar) and draws a head-locked status panel into it:
// during an immersive session the 2D page is not visible, so the panel is what the player reads.
"use strict";
(() => {
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || "";
  // WebXR XRHand joint names in XRHand order (= apr_hand.openxr.WEBXR_JOINTS; no palm).
  const JOINTS = ["wrist"];
  for (const f of ["thumb", "index-finger", "middle-finger", "ring-finger", "pinky-finger"]) {
    const parts = f === "thumb" ? ["metacarpal", "phalanx-proximal", "phalanx-distal", "tip"]
      : ["metacarpal", "phalanx-proximal", "phalanx-intermediate", "phalanx-distal", "tip"];
    for (const p of parts) JOINTS.push(`${f}-${p}`);
  }
  const SIDES = ["left", "right"];
  // Read by tests and handy in the browser console; nothing in it steers the page.
  const stats = (window.aprStats = {
    state: "init", sent: 0, skipped: 0, syncs: 0, frames: 0, lostSent: 0, panelUpdates: 0,
    mode: null, blend: null, visibility: null, clearAlpha: null, hands: { left: false, right: false },
    // the live mirror drawn and heard here (issue 31; ?sim=0 turns it off, ?audio=0 the WebAudio)
    sim: { views: 0, frames: 0, drawn: 0, boxes: 0, noteEvents: 0, notesPlayed: 0, notesStopped: 0,
      missed: 0, calibrated: false, active: [], probe: null, badMessages: 0, lastBad: "", badNotes: 0, drawErrors: 0,
      drawnKeys: [], // [piano/keys stamp, active keys] of the last 2000 sim frames drawn
      drawnLatency: [] }, // s from a capture stamp to the first draw of a frame with it (bridge clock), last 2000
    // the retargeted hands over the player's own while recording (?overlay=auto|1|0)
    overlay: { subscribed: false, views: 0, frames: 0, drawn: 0, limited: { left: [], right: [] }, probe: null },
  });
  const simOn = params.get("sim") !== "0", audioOn = params.get("audio") !== "0";
  const probeOn = params.get("probe") === "1"; // tests: read back pixels (a GPU sync: never in play)
  const streamOn = params.get("stream") !== "0"; // ?stream=0: view the sim only, send no hands
  // ?overlay=auto (default): the retargeted hands drawn over the player's own when no mirror sends a
  // sim (recording a reference); 1: always; 0: never (the bridge then never relays them)
  const overlayMode = ["0", "1"].includes(params.get("overlay")) ? params.get("overlay") : "auto";
  // ?layer_scale=0.25: a smaller XR layer (WebXR's framebufferScaleFactor) for software GL (benches)
  const layerScale = Math.min(Math.max(parseFloat(params.get("layer_scale")) || 1, 0.1), 1);
  const $ = (id) => document.getElementById(id);
  let panelDirty = true;
  function show(s, level = "ok") {
    stats.state = s;
    $("status").textContent = s;
    $("status").className = level;
    panelDirty = true;
  }
  function showHands() {
    for (const h of SIDES) {
      const el = $(`hand-${h}`);
      el.textContent = `${h.toUpperCase()} hand: ${stats.hands[h] ? "tracked" : "not tracked"}`;
      el.className = stats.hands[h] ? "ok" : "bad";
    }
  }

  // --- WebSocket with clock sync (offset = bridge clock - page clock, from the min-RTT sample) ---
  const wsUrl = (location.protocol === "https:" ? "wss://" : "ws://") + location.host +
    "/ws?token=" + encodeURIComponent(token);
  let ws = null, offset = 0, bestRtt = Infinity, minInterval = 1 / 90, lastSent = 0;
  const linkUp = () => ws && ws.readyState === 1 && stats.syncs > 0;
  function connect() {
    ws = new WebSocket(wsUrl);
    ws.onopen = () => {
      for (let i = 0; i < 5; i++) setTimeout(sync, 50 * i);
      if (simOn) ws.send(JSON.stringify({ type: "sim_subscribe" }));
      // auto: a running mirror's latched view arrives at once; without one within 1.5 s, the overlay
      if (overlayMode === "1") subscribeOverlay();
      else if (overlayMode === "auto" && simOn) setTimeout(() => { if (!stats.sim.views) subscribeOverlay(); }, 1500);
    };
    ws.onmessage = (ev) => {
      let m;
      try { m = JSON.parse(ev.data); } catch (e) { stats.sim.badMessages++; return; }
      if (m && ["sim_view", "sim", "notes", "hand_view", "retarget"].includes(m.type)) {
        const why = AprSimView.checkMessage(m); // a bad message is dropped whole: the last good one stays
        if (why) { stats.sim.badMessages++; stats.sim.lastBad = why; return; }
        if (m.type === "hand_view" || m.type === "retarget") onOverlay(m); else onSim(m);
        return;
      }
      if (!m || typeof m !== "object" || Array.isArray(m)) { stats.sim.badMessages++; return; }
      if (m.type === "hello") minInterval = 1 / m.max_rate;
      if (m.type === "sync") {
        const t3 = Date.now() / 1000, rtt = t3 - m.t0;
        if (rtt < bestRtt) { bestRtt = rtt; offset = m.t1 - (m.t0 + t3) / 2; }
        stats.syncs++; stats.offset = offset;
        if (!session && ready && stats.syncs === 1) show("connected: press Start");
      }
    };
    ws.onclose = () => {
      stats.syncs = 0; bestRtt = Infinity;
      show("bridge disconnected, retrying…", "bad");
      setTimeout(connect, 1000);
    };
  }
  function subscribeOverlay() {
    if (!ws || ws.readyState !== 1) return;
    ws.send(JSON.stringify({ type: "overlay_subscribe" }));
    stats.overlay.subscribed = true;
  }
  const sync = () => ws.readyState === 1 && ws.send(JSON.stringify({ type: "sync", t0: Date.now() / 1000 }));

  function sendFrame(t, hands) {
    t = Math.max(t, lastSent + 1e-6); // the bridge drops a frame whose t is not after the last one
    ws.send(JSON.stringify({ v: 1, t, source: "webxr", frame: frameId, hands }));
    lastSent = t;
  }
  // Both hands untracked, at once: the bridge then publishes "lost" instead of a stale pose.
  function sendLost() {
    stats.hands = { left: false, right: false };
    showHands();
    if (!linkUp()) return;
    // The frames' clock (timeOrigin + page time), so the next frame's t stays after this one.
    sendFrame((performance.timeOrigin + performance.now()) / 1000 + offset, SIDES.map((hand) => ({ hand, tracked: false })));
    stats.lostSent++;
  }

  // --- joints: one fillPoses + one fillJointRadii call per hand ---------------------------------
  const r6 = (v) => Math.round(v * 1e6) / 1e6; // 1 µm / 1e-6: far below tracking noise, short JSON
  function matToQuat(m, o) { // column-major rotation part of a 4x4 at offset o -> [x, y, z, w]
    const a = m[o], b = m[o + 4], c = m[o + 8], d = m[o + 1], e = m[o + 5], f = m[o + 9];
    const g = m[o + 2], h = m[o + 6], i = m[o + 10];
    let q;
    if (a + e + i > 0) { const s = 2 * Math.sqrt(1 + a + e + i); q = [(h - f) / s, (c - g) / s, (d - b) / s, s / 4]; }
    else if (a > e && a > i) { const s = 2 * Math.sqrt(1 + a - e - i); q = [s / 4, (b + d) / s, (c + g) / s, (h - f) / s]; }
    else if (e > i) { const s = 2 * Math.sqrt(1 + e - a - i); q = [(b + d) / s, s / 4, (f + h) / s, (c - g) / s]; }
    else { const s = 2 * Math.sqrt(1 + i - a - e); q = [(c + g) / s, (f + h) / s, s / 4, (d - b) / s]; }
    const n = Math.hypot(q[0], q[1], q[2], q[3]);
    return q.map((v) => v / n);
  }
  const buffers = new WeakMap(); // XRHand -> its joint spaces in our order and reusable arrays
  function readHand(frame, hand) {
    let b = buffers.get(hand);
    if (!b) {
      b = { spaces: JOINTS.map((n) => hand.get(n)), poses: new Float32Array(16 * 25), radii: new Float32Array(25) };
      buffers.set(hand, b);
    }
    // A joint the runtime cannot locate comes back as NaN and the call returns false; the spec has
    // a hand located whole or not at all, so in practice a lost hand is all NaN.
    frame.fillPoses(b.spaces, refSpace, b.poses);
    frame.fillJointRadii(b.spaces, b.radii);
    const p = b.poses;
    const joints = b.spaces.map((_, j) => {
      const o = 16 * j, r = b.radii[j];
      for (let k = 0; k < 16; k++) if (!Number.isFinite(p[o + k])) return null;
      if (!(r >= 0)) return null;
      const q = matToQuat(p, o);
      return [r6(p[o + 12]), r6(p[o + 13]), r6(p[o + 14]), r6(q[0]), r6(q[1]), r6(q[2]), r6(q[3]), r6(r)];
    });
    return joints.some((j) => j !== null) ? joints : null;
  }

  // --- status panel drawn into the XR layer (head-locked, above the line of sight) ------------------
  // The player looks down at the keys: a panel 1.2 m ahead and ~10° up stays out of the way but is
  // one glance away; 0.9 m x 0.34 m with 6 lines of text is ~2.4° per line, easy to read.
  const PANEL = { w: 0.9, h: 0.34, y: 0.2, z: -1.2, px: [1024, 388] }; // 6 lines
  const mul = (a, b) => AprSimView.mul4(a, b); // column-major 4x4 product a·b (sim_view.js)
  function createPanel(gl) {
    const prog = AprSimView.program(gl, "panel",
      "attribute vec2 a; uniform mat4 m; varying vec2 v;" +
      "void main() { v = vec2(a.x + 0.5, 0.5 - a.y); gl_Position = m * vec4(a, 0.0, 1.0); }",
      "precision mediump float; uniform sampler2D t; varying vec2 v;" +
      "void main() { gl_FragColor = texture2D(t, v); }");
    const buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-0.5, -0.5, 0.5, -0.5, -0.5, 0.5, 0.5, 0.5]), gl.STATIC_DRAW);
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
    const canvas = document.createElement("canvas");
    [canvas.width, canvas.height] = PANEL.px;
    const ctx = canvas.getContext("2d");
    const model = new Float32Array([PANEL.w, 0, 0, 0, 0, PANEL.h, 0, 0, 0, 0, 1, 0, 0, PANEL.y, PANEL.z, 1]);
    const loc = { a: gl.getAttribLocation(prog, "a"), m: gl.getUniformLocation(prog, "m"), t: gl.getUniformLocation(prog, "t") };
    return {
      update(lines) { // [[text, ok?], ...] -> texture
        ctx.clearRect(0, 0, canvas.width, canvas.height);
        ctx.fillStyle = "rgba(10, 10, 10, 0.8)";
        ctx.fillRect(0, 0, canvas.width, canvas.height);
        ctx.font = "bold 52px sans-serif";
        ctx.textBaseline = "middle";
        lines.forEach(([text, ok], i) => {
          ctx.fillStyle = ok ? "#7CFC7C" : "#FF7070";
          ctx.fillText(text, 28, 36 + 62 * i);
        });
        gl.bindTexture(gl.TEXTURE_2D, tex);
        gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, true);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, canvas);
        stats.panelUpdates++;
      },
      draw(pose, view, viewport) {
        gl.viewport(viewport.x, viewport.y, viewport.width, viewport.height);
        const mvp = mul(view.projectionMatrix, mul(view.transform.inverse.matrix, mul(pose.transform.matrix, model)));
        gl.useProgram(prog);
        gl.enable(gl.BLEND);
        gl.blendFunc(gl.ONE, gl.ONE_MINUS_SRC_ALPHA); // the texture is premultiplied
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        gl.enableVertexAttribArray(loc.a);
        gl.vertexAttribPointer(loc.a, 2, gl.FLOAT, false, 0, 0);
        gl.activeTexture(gl.TEXTURE0);
        gl.bindTexture(gl.TEXTURE_2D, tex);
        gl.uniform1i(loc.t, 0);
        gl.uniformMatrix4fv(loc.m, false, mvp);
        gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      },
    };
  }
  let lastPanel = 0, panelText = "";
  function panelLines() {
    return [
      [stats.state, stats.state.startsWith("streaming")],
      ...SIDES.map((h) => [`${h.toUpperCase()} hand: ${stats.hands[h] ? "tracked" : "NOT tracked"}`, stats.hands[h]]),
      [`sent ${stats.sent} frames, bridge ${linkUp() ? "connected" : "NOT connected"}`, linkUp()],
      ...(simOn ? [[simLine(), stats.sim.calibrated]] : []),
      ...(overlay.frame && overlayOn() ? [[overlayLine(), !stats.overlay.limited.left.length && !stats.overlay.limited.right.length]] : []),
    ];
  }

  // --- the live mirror's sim (hand_mirror via the bridge's sim relay) -----------------------------
  const sim = { model: null, place: null, frame: null, poses: null, posesOf: null, boxes: null, boxesOf: null, keyOf: null, palm: -1, drawnStamp: -Infinity };
  const HAND_RGBA = { left: [0.45, 0.75, 1.0, 0.9], right: [1.0, 0.72, 0.45, 0.9] };
  const ACTIVE_RGBA = [0.3, 0.9, 0.4, 1.0];
  let synth = null, renderer = null;
  function overlayLine() { // how many joints of each retargeted hand sit at a limit (drawn red)
    const n = (h) => (overlay.frame[h] ? `${stats.overlay.limited[h].length}` : "-");
    stats.overlay.line = `retargeted: joints at a limit L ${n("left")} R ${n("right")}`;
    return stats.overlay.line;
  }
  function simLine() {
    if (!stats.sim.views) return "sim: no mirror yet";
    // a hand the headset lost is held by the mirror where it was: the sim still shows it there
    const held = SIDES.map((h) => `${h[0].toUpperCase()} ${stats.hands[h] ? "ok" : "held"}`).join(" ");
    stats.sim.line = stats.sim.calibrated ? `sim: calibrated; ${held}; ${stats.sim.noteEvents} notes`
      : `sim: rest both hands to calibrate; ${held}`;
    return stats.sim.line;
  }
  function onSim(m) {
    if (m.type === "sim_view") {
      sim.model = m.model;
      sim.place = Array.isArray(m.placement) ? AprSimView.placementMatrix(m.placement) : null;
      sim.poses = null; sim.posesOf = null; sim.boxesOf = null; // a new view: new boxes
      sim.keyOf = m.model.boxes.map((b) => {
        const name = m.model.bodies[b.body].name;
        return b.kind === "key" ? parseInt(name.slice(4), 10) : -1;
      });
      sim.palm = m.model.boxes.findIndex((b) => m.model.bodies[b.body].name === "lh_palm");
      stats.sim.views++; stats.sim.calibrated = !!sim.place; stats.sim.boxes = m.model.boxes.length;
    } else if (m.type === "sim") {
      sim.frame = m; stats.sim.frames++; stats.sim.active = m.active || [];
    } else {
      stats.sim.missed += Number.isInteger(m.missed) && m.missed > 0 ? m.missed : 0;
      for (const entry of m.notes) for (const e of (Array.isArray(entry) && Array.isArray(entry[1]) ? entry[1].slice(0, 88) : [])) {
        if (!AprSimView.noteEvent(e)) { stats.sim.badNotes++; continue; }
        const [note, velocity] = e;
        stats.sim.noteEvents++;
        if (audioOn) {
          try { (synth = synth || AprSimView.createSynth(stats.sim)).event(note, velocity); } catch (e) { /* no audio device */ }
        }
      }
    }
    if (m.type !== "sim") panelDirty = true; // a frame changes no line of the panel
  }
  function simBoxes() { // the boxes to draw this frame, in the reference space; null if nothing to draw
    if (!sim.model || !sim.place || !sim.frame) return null;
    if (sim.posesOf !== sim.frame) {
      const keys = sim.frame.keys || new Array(88).fill(0);
      sim.poses = AprSimView.fk(sim.model, { left: sim.frame.left, right: sim.frame.right, key: keys });
      sim.posesOf = sim.frame;
      window.aprSimPoses = sim.poses; // read by tests: the same numbers as sim_view.forward_kinematics
      stats.sim.drawnKeys.push([sim.frame.keys_stamp, sim.frame.active || []]);
      if (stats.sim.drawnKeys.length > 2000) stats.sim.drawnKeys.shift();
      // drawn in this very frame callback: capture stamp -> on the layer (the bridge's clock), once
      // a stamp: frames that repeat it (a held hand, a keys-only update) show no newer skeleton
      if (linkUp() && sim.frame.stamp > sim.drawnStamp) {
        sim.drawnStamp = sim.frame.stamp;
        stats.sim.drawnLatency.push((performance.timeOrigin + performance.now()) / 1000 + offset - sim.frame.stamp);
        if (stats.sim.drawnLatency.length > 2000) stats.sim.drawnLatency.shift();
      }
    }
    if (sim.boxesOf !== sim.frame) { // the boxes change with a frame, not with the view
      const active = new Set(sim.frame.active || []);
      sim.boxes = sim.model.boxes.map((b, i) => ({
        matrix: AprSimView.mul4(sim.place, AprSimView.boxMatrix(sim.poses, i, b.half)),
        color: b.kind === "key" ? (active.has(sim.keyOf[i]) ? ACTIVE_RGBA : b.rgba) : HAND_RGBA[b.kind],
      }));
      sim.boxesOf = sim.frame;
    }
    return sim.boxes;
  }
  function probe(boxes, view, viewport) { // pixels where the hand and two keys must be (for tests)
    // box i's centre (its model matrix's translation) on the layer, or null behind the viewer
    const pixelOf = (i) => renderer.project([boxes[i].matrix[12], boxes[i].matrix[13], boxes[i].matrix[14]], view, viewport);
    const at = (i) => {
      const p = i < 0 ? null : pixelOf(i);
      if (!p) return null;
      const px = new Uint8Array(4);
      gl.readPixels(Math.round(p[0]), Math.round(p[1]), 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      return { pixel: [p[0], p[1]], rgba: Array.from(px) };
    };
    const active = new Set(sim.frame.active || []);
    const centre = [viewport.x + viewport.width / 2, viewport.y + viewport.height / 2];
    let idle = -1, best = Infinity; // the white key drawn nearest the middle of the view
    sim.keyOf.forEach((k, i) => {
      if (k < 0 || active.has(k) || sim.model.boxes[i].rgba[0] < 0.5) return;
      const p = pixelOf(i);
      const d = p ? Math.hypot(p[0] - centre[0], p[1] - centre[1]) : Infinity;
      if (d < best) { best = d; idle = i; }
    });
    const pressed = sim.keyOf.findIndex((k) => k >= 0 && active.has(k));
    const corner = new Uint8Array(4);
    gl.readPixels(viewport.x + 2, viewport.y + 2, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, corner);
    stats.sim.probe = { hand: at(sim.palm), key: at(idle), active: at(pressed), corner: Array.from(corner), key_index: sim.keyOf[idle] };
  }

  // --- the retargeted hands over the player's own (hand_retargeter via the bridge's relay) --------
  // Each Shadow hand's palm is placed on the player's tracked wrist joint (hand_view's "align": the
  // palm frame in the wrist joint's frame); its fingers take the retargeted angles. A box whose body
  // a joint at its limit moves (hand_retargeter's limit flags: limit_audit's test) is drawn red.
  const overlay = { model: null, palm: null, align: null, frame: null, wrist: { left: null, right: null },
    posesOf: null, posed: null };
  stats.overlayWrist = overlay.wrist; // tests: where the overlay's palms go
  const OVERLAY_RGBA = { left: [0.55, 0.85, 1.0, 0.55], right: [1.0, 0.8, 0.55, 0.55] };
  const LIMIT_RGBA = [1.0, 0.15, 0.1, 0.95];
  let overlayRenderer = null;
  function onOverlay(m) {
    if (m.type === "hand_view") {
      overlay.model = m.model; overlay.palm = m.palm; overlay.posesOf = null; // a new model: new poses
      overlay.align = { left: AprSimView.rowsToColumns(m.align.left), right: AprSimView.rowsToColumns(m.align.right) };
      stats.overlay.views++;
    } else {
      overlay.frame = { ...m, left: m.left || null, right: m.right || null }; stats.overlay.frames++;
    }
    panelDirty = true;
  }
  const overlayOn = () => overlayMode === "1" || (overlayMode === "auto" && !sim.place);
  // What a retargeted frame fixes (the fingers' poses in the palm-model frame, the limited bodies)
  // is computed once a frame; only the placement on the moving wrist is redone each XR frame.
  function overlayFramePoses(f) {
    if (overlay.posesOf === f) return overlay.posed;
    const values = {}, bodies = [], limited = {};
    for (const side of SIDES) values[side] = f[side] ? [0, 0, 0, ...f[side].q] : new Array(27).fill(0);
    const poses = AprSimView.fk(overlay.model, values, bodies);
    for (const side of SIDES) {
      limited[side] = new Set();
      if (!f[side]) continue;
      overlay.model.bodies.forEach((b, i) => {
        if (b.joints.some((j) => j.source === side && j.index >= 3 && f[side].limits[j.index - 3] !== 0)) limited[side].add(i);
      });
      stats.overlay.limited[side] = f[side].limits.map((v, k) => (v !== 0 ? k : -1)).filter((k) => k >= 0);
    }
    overlay.posesOf = f;
    overlay.posed = { poses, bodies, limited };
    return overlay.posed;
  }
  function overlayBoxes() { // the retargeted hands' boxes on the tracked wrists; null if none
    if (!overlayOn() || !overlay.model || !overlay.frame) return null;
    const f = overlay.frame, out = [];
    const { poses, bodies, limited } = overlayFramePoses(f);
    for (const side of SIDES) {
      if (!f[side] || !overlay.wrist[side]) continue;
      const palm = bodies[overlay.palm[side]];
      const place = AprSimView.mul4(AprSimView.mul4(overlay.wrist[side], overlay.align[side]), AprSimView.poseMatrix(palm[0], palm[1], true));
      overlay.model.boxes.forEach((b, i) => {
        if (b.kind !== side) return;
        out.push({ matrix: AprSimView.mul4(place, AprSimView.boxMatrix(poses, i, b.half)),
          color: limited[side].has(b.body) ? LIMIT_RGBA : OVERLAY_RGBA[side], side, body: b.body });
      });
    }
    return out.length ? out : null;
  }
  function overlayProbe(boxes, view, viewport) { // tests: the colours drawn around the hands
    const px = boxes.map((b) => overlayRenderer.project([b.matrix[12], b.matrix[13], b.matrix[14]], view, viewport)).filter((p) => p);
    if (!px.length) return;
    const clampX = (x) => Math.min(Math.max(Math.round(x), viewport.x), viewport.x + viewport.width - 1);
    const clampY = (y) => Math.min(Math.max(Math.round(y), viewport.y), viewport.y + viewport.height - 1);
    const x0 = clampX(Math.min(...px.map((p) => p[0])) - 20), x1 = clampX(Math.max(...px.map((p) => p[0])) + 20);
    const y0 = clampY(Math.min(...px.map((p) => p[1])) - 20), y1 = clampY(Math.max(...px.map((p) => p[1])) + 20);
    const w = x1 - x0 + 1, h = y1 - y0 + 1, rgba = new Uint8Array(4 * w * h);
    gl.readPixels(x0, y0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, rgba);
    const count = { limit: 0, left: 0, right: 0, clear: 0 };
    for (let i = 0; i < rgba.length; i += 4) {
      const [r, g, b, a] = [rgba[i], rgba[i + 1], rgba[i + 2], rgba[i + 3]];
      if (a < 20) count.clear++;
      else if (r > 150 && g < 100 && b < 100) count.limit++;
      else if (b > r + 30) count.left++; // OVERLAY_RGBA: blue left, orange right
      else if (r > b + 30) count.right++;
    }
    const palms = {};
    for (const side of SIDES) {
      const b = boxes.find((x) => x.side === side && overlay.model.bodies[x.body].name.endsWith("_palm"));
      if (b) palms[side] = [b.matrix[12], b.matrix[13], b.matrix[14]];
    }
    stats.overlay.probe = { count, pixels: w * h, palms };
  }

  // --- XR session -----------------------------------------------------------------------------
  let session = null, refSpace = null, frameId = "quest_local", gl = null, panel = null, mode = null;
  let ready = false, clearColor = [0, 0, 0, 0];
  function onFrame(time, frame) {
    const s = frame.session;
    if (s !== session) return; // a callback of a session that has ended
    s.requestAnimationFrame(onFrame);
    stats.frames++;
    const visible = s.visibilityState === "visible";
    if (visible) stream(time, frame);
    // The layer is cleared every frame: an uncleared layer shows stale pixels over passthrough.
    const layer = s.renderState.baseLayer;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    gl.clearColor(...clearColor);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    const pose = frame.getViewerPose(refSpace);
    if (!pose) return;
    if (panelDirty || time - lastPanel > 250) {
      // redrawn and uploaded only when its text changed: a 1024x320 texture a frame is a real cost
      const lines = panelLines(), text = JSON.stringify(lines);
      if (text !== panelText) { panel.update(lines); panelText = text; }
      panelDirty = false; lastPanel = time;
    }
    // a model that passed the checks but still cannot be drawn is dropped, never the frame loop
    let boxes = null, handBoxes = null;
    try { boxes = simOn ? simBoxes() : null; } catch (e) { stats.sim.drawErrors++; sim.model = null; }
    try { handBoxes = overlayBoxes(); } catch (e) { stats.sim.drawErrors++; overlay.model = null; }
    pose.views.forEach((view, i) => {
      const viewport = layer.getViewport(view);
      if (boxes) {
        renderer.draw(boxes, view, viewport);
        if (i === 0 && probeOn) probe(boxes, view, viewport);
      }
      if (handBoxes) {
        overlayRenderer.draw(handBoxes, view, viewport);
        if (i === 0 && probeOn && stats.overlay.drawn % 30 === 0) overlayProbe(handBoxes, view, viewport); // a GPU sync
      }
      panel.draw(pose, view, viewport);
    });
    if (boxes) stats.sim.drawn++;
    if (handBoxes) stats.overlay.drawn++;
  }
  function stream(time, frame) {
    const seen = {};
    for (const src of frame.session.inputSources) {
      if (!src.hand || !SIDES.includes(src.handedness)) continue;
      const joints = (seen[src.handedness] = readHand(frame, src.hand));
      // the wrist joint's pose (reference space, column-major) places the overlay's palm
      overlay.wrist[src.handedness] = joints && joints[0] ? Float64Array.from(buffers.get(src.hand).poses.subarray(0, 16)) : null;
    }
    for (const h of SIDES) if (!seen[h]) overlay.wrist[h] = null;
    const tracked = { left: !!seen.left, right: !!seen.right };
    if (tracked.left !== stats.hands.left || tracked.right !== stats.hands.right) { stats.hands = tracked; showHands(); panelDirty = true; }
    if (!linkUp() || !streamOn) { stats.skipped++; return; }
    const t = (performance.timeOrigin + time) / 1000 + offset;
    if (t - lastSent < minInterval * 0.98 || ws.bufferedAmount > 16384) { stats.skipped++; return; }
    // A hand that vanished is sent as untracked at once, so the bridge never holds stale poses.
    sendFrame(t, SIDES.map((hand) => (seen[hand] ? { hand, tracked: true, joints: seen[hand] } : { hand, tracked: false })));
    stats.sent++;
    if (stats.sent % 30 === 1) show(`streaming: ${stats.sent} frames`);
  }
  function onVisibility() {
    stats.visibility = session.visibilityState;
    if (session.visibilityState === "visible") { show("streaming (resumed)"); return; }
    // visible-blurred: a system menu is over the page; hidden: headset off or page in background.
    sendLost();
    show(session.visibilityState === "hidden" ? "paused: page hidden" : "paused: system menu open", "bad");
  }
  function onEnd() {
    session = null;
    sendLost();
    $("start").disabled = !ready; $("stop").disabled = true;
    show("session ended: press Start to stream again", "bad");
  }
  async function start() {
    $("start").disabled = true;
    // Requested first, straight from the click: the browser grants immersive sessions only
    // during the user activation of a click.
    const s = await navigator.xr.requestSession(mode, { requiredFeatures: ["hand-tracking"], optionalFeatures: ["local-floor"] });
    try {
      session = s;
      s.addEventListener("end", onEnd);
      s.addEventListener("visibilitychange", onVisibility);
      if (!gl) {
        const canvas = document.createElement("canvas");
        const attrs = { xrCompatible: true, alpha: true, antialias: false, depth: false };
        gl = canvas.getContext("webgl2", attrs) || canvas.getContext("webgl", attrs);
        if (!gl) throw new Error("no WebGL context: enable WebGL in the browser settings");
        panel = createPanel(gl);
        renderer = AprSimView.createRenderer(gl);
        overlayRenderer = AprSimView.createRenderer(gl);
      }
      if (gl.makeXRCompatible) await gl.makeXRCompatible();
      if (typeof XRFrame === "undefined" || !XRFrame.prototype.fillPoses) throw new Error("this browser lacks XRFrame.fillPoses: update the Quest Browser");
      // a depth buffer for the sim's boxes (the panel is drawn over them without one)
      const layerInit = { alpha: true, antialias: false, depth: true, framebufferScaleFactor: layerScale };
      s.updateRenderState({ baseLayer: new XRWebGLLayer(s, gl, layerInit) });
      try { refSpace = await s.requestReferenceSpace("local-floor"); frameId = "quest_local_floor"; }
      catch (e) { refSpace = await s.requestReferenceSpace("local"); frameId = "quest_local"; }
      stats.mode = mode; stats.blend = s.environmentBlendMode; stats.visibility = s.visibilityState;
      // Transparent wherever the real world shows through; a dark backdrop in an opaque (VR) headset.
      clearColor = stats.blend === "opaque" ? [0.07, 0.07, 0.07, 1] : [0, 0, 0, 0];
      stats.clearAlpha = clearColor[3];
      $("stop").disabled = false;
      show(linkUp() ? "streaming…" : "bridge NOT connected: frames are not sent", linkUp() ? "ok" : "bad");
      s.requestAnimationFrame(onFrame);
    } catch (e) {
      // End it quietly: the click handler shows this error, not "session ended".
      s.removeEventListener("end", onEnd);
      s.removeEventListener("visibilitychange", onVisibility);
      session = null;
      s.end().catch(() => {});
      throw e;
    }
  }
  async function init() {
    if (!navigator.xr) { show("WebXR unavailable: open this page in the Quest browser over https or localhost", "bad"); return; }
    for (const m of ["immersive-ar", "immersive-vr"]) {
      if (await navigator.xr.isSessionSupported(m).catch(() => false)) { mode = m; break; }
    }
    if (!mode) { show("this browser offers no immersive WebXR session", "bad"); return; }
    ready = true;
    $("start").textContent = mode === "immersive-ar" ? "Start (passthrough)" : "Start (VR)";
    $("start").disabled = false;
    show(linkUp() ? "connected: press Start" : "connecting to the bridge…");
  }
  $("start").onclick = () => start().catch((e) => {
    $("start").disabled = !ready || !!session;
    show("XR error: " + (e && e.message ? e.message : e), "bad");
  });
  $("stop").onclick = () => session && session.end();
  showHands();
  show("connecting…");
  connect();
  init();
})();
