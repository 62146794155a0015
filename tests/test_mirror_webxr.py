"""From a browser to a note: the bridge's WebXR page in headless Chromium under IWER (an emulated Quest 3
with hand tracking) → quest_bridge → hand_retargeter → hand_mirror, all real processes. The emulated
hands rest still, arched over the keys (the mirror calibrates on them), then both sink 4 cm: the sim
hands follow onto the keys and the mirror sounds notes under both hands, written to MIDI and (no audio
device) a WAV."""

from __future__ import annotations

import json
import signal
import sys
import time

import mido
import numpy as np
from apr_sim.media.audio import read_wav
from capture_helpers import output_lines, start_bridge, wait_for_line
from mirror_helpers import read_records, subscriber_cmd
from test_webxr_page import driver_spec, left_skeleton
from webxr_support import Chromium, iwer_init_script

DROP_STEPS = 80  # animation frames (about 1.3 s) over which both hands sink
DROP = np.array([0.0, -0.0005, 0.0])  # per frame, WebXR axes: 0.5 mm down, 4 cm in all
CURL = 0.3  # rad per finger joint: the sim fingertips rest ~3 mm over the keys, 4 cm lower they press
MIDDLE_KEY = 43  # the keyboard's centre lies between keys 43 and 44: left hand below, right above
REACH = set(range(24, 64))  # A2..C6: around the sim hands' rest pose (E3-A3, C5-F5)


def test_iwer_page_to_bridge_to_retargeter_to_mirror_plays_notes(spawn, tmp_path):
    init_script = iwer_init_script()
    bridge, port, _, token = start_bridge(spawn, "max_rate:=1000.0", "tracking_timeout_s:=60.0")
    prefix = bridge.topics[0].rsplit("/", 2)[0]  # /t.../hands
    ns = prefix.rsplit("/", 1)[0]
    retargeter = [sys.executable, "-m", "apr_retarget.hand_retargeter", "--ros-args"]
    for side in ("left", "right"):
        retargeter += ["-p", f"{side}_skeleton_topic:={prefix}/{side}/skeleton"]
        retargeter += ["-p", f"{side}_joint_state_topic:={prefix}/{side}/joint_states"]
    spawn(retargeter)
    mirror = spawn([
        sys.executable, "-m", "apr_sim.serve.hand_mirror", "--namespace", ns, "--input-prefix", prefix,
        "--out", str(tmp_path), "--name", "iwer", "--audio", "wav",
        "--stale-s", "1.0",  # headless Chromium on 2 busy cores pauses its XR frames now and then
    ])  # fmt: skip
    dump = tmp_path / "got.jsonl"
    sub = spawn(subscriber_cmd(dump, ns, 120))
    wait_for_line(sub, "READY", timeout=60)
    for side in ("left", "right"):
        wait_for_line(mirror, f"found a publisher on {prefix}/{side}/joint_states", timeout=60)

    spec = driver_spec(*left_skeleton(CURL), DROP)  # arched over the keys, sinking
    browser = Chromium(tmp_path / "chromium")
    try:
        browser.call("Runtime.enable")
        browser.call("Page.enable")
        browser.call("Page.addScriptToEvaluateOnNewDocument", source=init_script)
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}/?token={token}")
        browser.wait_for(
            "window.aprDriver && window.aprStats && aprStats.syncs > 0 && "
            "!document.getElementById('start').disabled",
            30,
            "page connected to the bridge",
        )
        browser.evaluate(f"aprDriver.load({json.dumps(spec)})")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        browser.wait_for("aprStats.sent >= 10", 30, "XR frames streamed")
        # The hands rest still: the mirror calibrates on them and plays nothing yet.
        wait_for_line(mirror, "calibrated: heading", timeout=60)
        for side in ("left", "right"):
            wait_for_line(mirror, f"{side} hand tracked: following it", timeout=30)
        time.sleep(0.5)
        t_drop = time.time()
        browser.evaluate(f"aprDriver.run({DROP_STEPS})")
        browser.wait_for("aprDriver.done", 60, "driver lowered the hands")
        deadline = time.monotonic() + 120  # a hang bound: the loop ends once both hands sounded
        while time.monotonic() < deadline:  # until both hands sounded
            ons = [(r["stamp"], int(n[4:])) for r in read_records(dump) if r["kind"] == "notes"
                   for n, v in zip(r["name"], r["velocity"], strict=True) if v > 0]  # fmt: skip
            if any(k <= MIDDLE_KEY for _, k in ons) and any(k > MIDDLE_KEY for _, k in ons):
                break
            time.sleep(0.2)
        # The same page drew the mirror's sim (bridge's relay): calibrated, keys held down shown
        browser.wait_for("aprStats.sim.drawnKeys.some(([, a]) => a.length > 0)", 30, "a held key drawn")
        sim = browser.evaluate("aprStats.sim")
        browser.evaluate("document.getElementById('stop').click()")
    finally:
        browser.close()
    lines = output_lines(mirror)
    mirror.send_signal(signal.SIGINT)
    assert mirror.wait(timeout=60) == 0, "\n".join(lines)
    time.sleep(0.3)
    log = "\n".join(lines)
    sub.send_signal(signal.SIGINT)
    sub.wait(timeout=20)

    ons = [(r["stamp"], int(n[4:])) for r in read_records(dump) if r["kind"] == "notes"
           for n, v in zip(r["name"], r["velocity"], strict=True) if v > 0]  # fmt: skip
    assert ons, f"no key events from the browser's hands\n{log}"
    assert all(stamp > t_drop - 0.1 for stamp, _ in ons), (ons, t_drop)  # nothing while resting
    keys = {k for _, k in ons}
    assert keys <= REACH, keys  # keys under the sim hands' rest pose, none thrown elsewhere
    assert min(keys) <= MIDDLE_KEY < max(keys), keys  # both hands played, each on its own side
    midi = mido.MidiFile(str(tmp_path / "iwer.mid"))
    assert sorted({m.note - 21 for m in midi if m.type == "note_on" and m.velocity > 0}) == sorted(keys)
    # The keys the page drew down are piano/keys' active ones of a message with that stamp (the
    # mirror stamps its outputs with the newest capture stamp applied: ticks between two inputs
    # share one, so a stamp can name a few messages).
    assert sim["views"] >= 1 and sim["calibrated"] and sim["frames"] > 0, sim
    published: dict[float, list[list[int]]] = {}
    for r in read_records(dump):
        if r["kind"] == "keys":
            published.setdefault(r["stamp"], []).append([i for i, e in enumerate(r["effort"]) if e > 0.5])
    drawn = [(stamp, active) for stamp, active in sim["drawnKeys"] if stamp in published]
    assert len(drawn) >= 0.5 * len(sim["drawnKeys"]), (len(drawn), len(sim["drawnKeys"]))
    wrong = [(stamp, active, published[stamp]) for stamp, active in drawn if active not in published[stamp]]
    assert not wrong, wrong[:5]
    assert any(active for _, active in drawn)
    samples, _ = read_wav(tmp_path / "iwer.wav")  # no audio device: the WAV rendered at the end
    # tol[any-x86]: signal bound: a sounding WAV's RMS is ~1e-2, silence ~0
    assert float(np.sqrt(np.mean(samples**2))) > 1e-4, log
