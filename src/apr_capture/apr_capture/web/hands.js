// APR Pianist WebXR hand streamer: XRHand joint poses + radii -> bridge WebSocket (wire format v1).
// Test hook: ?fake_xr=1 replaces navigator.xr by a scripted stand-in (deterministic hand poses).
"use strict";
(() => {
  const params = new URLSearchParams(location.search);
  const token = params.get("token") || "";
  const fake = params.get("fake_xr") === "1";
  const JOINTS = ["wrist"];
  for (const f of ["thumb", "index-finger", "middle-finger", "ring-finger", "pinky-finger"]) {
    const parts = f === "thumb" ? ["metacarpal", "phalanx-proximal", "phalanx-distal", "tip"]
      : ["metacarpal", "phalanx-proximal", "phalanx-intermediate", "phalanx-distal", "tip"];
    for (const p of parts) JOINTS.push(`${f}-${p}`);
  }
  const stats = (window.aprStats = { sent: 0, skipped: 0, syncs: 0, state: "init", features: [] });
  const statusEl = document.getElementById("status");
  const show = (s) => { stats.state = s; statusEl.textContent = s; };

  // --- WebSocket with clock sync (offset = bridge clock - page clock, from the min-RTT sample) ---
  const wsUrl = (location.protocol === "https:" ? "wss://" : "ws://") + location.host +
    "/ws?token=" + encodeURIComponent(token);
  let ws = null, offset = 0, bestRtt = Infinity, minInterval = 1 / 90, lastSent = 0;
  function connect() {
    ws = new WebSocket(wsUrl);
    ws.onopen = () => { for (let i = 0; i < 5; i++) setTimeout(sync, 50 * i); };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === "hello") minInterval = 1 / m.max_rate;
      if (m.type === "sync") {
        const t3 = Date.now() / 1000, rtt = t3 - m.t0;
        if (rtt < bestRtt) { bestRtt = rtt; offset = m.t1 - (m.t0 + t3) / 2; }
        stats.syncs++; stats.offset = offset;
        if (stats.state === "connecting…" || stats.state === "init") show("connected: press Start");
      }
    };
    ws.onclose = () => { show("bridge disconnected, retrying…"); setTimeout(connect, 1000); };
  }
  const sync = () => ws.readyState === 1 && ws.send(JSON.stringify({ type: "sync", t0: Date.now() / 1000 }));

  // --- XR loop -------------------------------------------------------------------------------
  let session = null, refSpace = null, frameId = "quest_local";
  function onFrame(time, frame) {
    session.requestAnimationFrame(onFrame);
    if (!ws || ws.readyState !== 1 || stats.syncs === 0) return;
    const t = (performance.timeOrigin + time) / 1000 + offset;
    if (t - lastSent < minInterval * 0.98 || ws.bufferedAmount > 16384) { stats.skipped++; return; }
    const seen = {};
    for (const src of frame.session.inputSources) {
      if (!src.hand || (src.handedness !== "left" && src.handedness !== "right")) continue;
      const joints = JOINTS.map((name) => {
        const pose = frame.getJointPose(src.hand.get(name), refSpace);
        if (!pose) return null;
        const p = pose.transform.position, o = pose.transform.orientation;
        return [p.x, p.y, p.z, o.x, o.y, o.z, o.w, pose.radius ?? 0];
      });
      const tracked = joints.some((j) => j !== null);
      seen[src.handedness] = tracked ? { hand: src.handedness, tracked, joints } : null;
    }
    // A hand that vanished is sent as untracked at once, so the bridge never holds stale poses.
    const hands = ["left", "right"].map((h) => seen[h] || { hand: h, tracked: false });
    ws.send(JSON.stringify({ v: 1, t, source: "webxr", frame: frameId, hands }));
    lastSent = t; stats.sent++;
    if (stats.sent % 30 === 0) show(`streaming: ${stats.sent} frames`);
  }

  async function start() {
    if (!navigator.xr) { show("WebXR unavailable: use the Quest browser over https or localhost"); return; }
    const mode = (await navigator.xr.isSessionSupported("immersive-ar")) ? "immersive-ar" : "immersive-vr";
    const opts = { requiredFeatures: ["hand-tracking"], optionalFeatures: ["local-floor"] };
    stats.features = opts.requiredFeatures;
    session = await navigator.xr.requestSession(mode, opts);
    try { refSpace = await session.requestReferenceSpace("local-floor"); frameId = "quest_local_floor"; }
    catch (e) { refSpace = await session.requestReferenceSpace("local"); frameId = "quest_local"; }
    session.addEventListener("end", () => { session = null; show("session ended"); });
    document.getElementById("stop").disabled = false;
    show("streaming…");
    session.requestAnimationFrame(onFrame);
  }
  document.getElementById("start").onclick = () => start().catch((e) => show("XR error: " + e));
  document.getElementById("stop").onclick = () => session && session.end();

  // --- scripted stand-in for navigator.xr (tests only): frame k, joint j of hand s (-1 left, +1 right)
  //     at x = 0.15 s + 0.002 j, y = 0.9 + 0.001 k, z = -0.35 - 0.006 j; rotation 0.05 j about +X.
  if (fake) {
    const nFrames = parseInt(params.get("frames") || "60", 10);
    const rate = parseFloat(params.get("rate") || "60");
    const makeHand = (s) => new Map(JOINTS.map((n, j) => [n, { s, j }]));
    const sources = [{ handedness: "left", hand: makeHand(-1) }, { handedness: "right", hand: makeHand(1) }];
    class FakeSession extends EventTarget {
      constructor() { super(); this.inputSources = sources; this.k = 0; }
      async requestReferenceSpace() { return {}; }
      requestAnimationFrame(cb) {
        if (this.k >= nFrames) { stats.done = true; return 0; }
        const k = this.k++;
        const frame = {
          session: this,
          getJointPose: ({ s, j }) => ({
            transform: {
              position: { x: 0.15 * s + 0.002 * j, y: 0.9 + 0.001 * k, z: -0.35 - 0.006 * j },
              orientation: { x: Math.sin(0.025 * j), y: 0, z: 0, w: Math.cos(0.025 * j) },
            },
            radius: 0.008,
          }),
        };
        return setTimeout(() => cb(performance.now(), frame), 1000 / rate);
      }
      end() { this.dispatchEvent(new Event("end")); }
    }
    Object.defineProperty(navigator, "xr", {
      configurable: true,
      value: {
        isSessionSupported: async () => true,
        requestSession: async (mode, opts) => {
          stats.mode = mode; stats.requested = opts.requiredFeatures;
          if (!opts.requiredFeatures.includes("hand-tracking")) throw new Error("hand-tracking not requested");
          return new FakeSession();
        },
      },
    });
    const waitSync = () => (stats.syncs > 0 ? start() : setTimeout(waitSync, 50));
    waitSync();
  }
  show("connecting…");
  connect();
})();
