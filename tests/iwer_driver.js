// Test-only: runs in the page before its own scripts (DevTools Page.addScriptToEvaluateOnNewDocument),
// right after IWER's UMD build has defined the global IWER. Never served by the bridge.
// Installs an emulated Meta Quest 3 with tracked hands and exposes window.aprDriver to steer them.
"use strict";
(() => {
  const device = new IWER.XRDevice(IWER.metaQuest3);
  // Chromium already has a native navigator.xr (with no device): replace it.
  device.installRuntime({ forceInstall: true });
  device.primaryInputMode = "hand";
  const identity = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1];
  const driver = (window.aprDriver = { device, k: -1, steps: 0, base: {} });

  // spec: {joints: [25 WebXR names], offsets: [25 x 16 column-major], radii: [25],
  //        hands: {left: {position, quaternion}, right: {...}}, step: [dx, dy, dz]}
  // Joint offsets are relative to the hand's position/quaternion; IWER mirrors them (x -> -x) for
  // the right hand. The pinch value stays 0, so the custom pose is used as it is.
  driver.load = (spec) => {
    const jointTransforms = {};
    spec.joints.forEach((name, j) => { jointTransforms[name] = { offsetMatrix: spec.offsets[j], radius: spec.radii[j] }; });
    for (const side of ["left", "right"]) {
      const hand = device.hands[side];
      hand[IWER.P_HAND_INPUT].poses.custom = { jointTransforms, gripOffsetMatrix: identity };
      hand.poseId = "custom";
      hand.quaternion.set(...spec.hands[side].quaternion);
      hand.position.set(...spec.hands[side].position);
      driver.base[side] = spec.hands[side].position;
    }
    driver.step = spec.step;
    driver.k = 0;
  };
  // Move both hands by k * step on each of the next `steps` animation frames (k = 0 .. steps-1):
  // the page's published frames then identify k by their position.
  driver.run = (steps) => {
    driver.steps = steps;
    const tick = () => {
      for (const side of ["left", "right"]) {
        const [x, y, z] = driver.base[side], [dx, dy, dz] = driver.step;
        device.hands[side].position.set(x + driver.k * dx, y + driver.k * dy, z + driver.k * dz);
      }
      if (driver.k < steps - 1) { driver.k++; requestAnimationFrame(tick); } else driver.done = true;
    };
    driver.k = 0;
    requestAnimationFrame(tick);
  };
})();
