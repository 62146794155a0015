"""Live mirror bench: a synthetic capture replayed over UDP through quest_bridge → hand_retargeter →
hand_mirror (real processes); skeleton-in → key-event-out latency (p50/p95) and the real-time factor.

    python bench/mirror_latency.py [--duration 20] [--seed 0] [--audio wav|off] [--inline] [--events] [--page]

Latency of a key event = the time this bench receives it on ``piano/notes`` minus the capture stamp it
carries: the capture time of the newest hand frame the mirror had applied when the key moved, which
``capture_replay`` sets to the moment it sends that frame to the bridge. So it covers UDP → bridge
parse → skeleton topic → retargeting → joint-state topic → the wait for the mirror's next 10 ms
control tick → physics → the notes topic. (How long the simulated finger takes to travel down to the
key is physics, not pipeline, and is not in it.) The mirror also reports the age of each hand frame
when a tick first applies it (input age), and its real-time factor: sim time / wall time of its paced
loop (1.00 = it kept up; ``late resyncs`` counts ticks it fell > 0.1 s behind), and its capacity, sim
time / time spent computing (how much faster than real time it could run).

``--page`` also opens the bridge's page in headless Chromium under IWER (``?stream=0``: it views,
the replay is the only hand source) and reports the *drawn* latency: from a hand frame's capture
stamp to the page's first draw of a sim frame stamped with it (the mirror → the bridge's sim relay →
WebSocket → the page's XR frame callback, on the bridge's clock through the page's clock sync).
Goals (issue 31, the 2-core machine): drawn p95 ≤ 50 ms and key event p95 ≤ 30 ms, real-time
factor ≥ 1.0, three runs in a row.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from apr_capture.child_process import ChildProcess
from apr_capture.synthetic_capture import write_capture
from apr_hand.qos import RELIABLE_QOS
from capture_procs import free_port
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

NOTES = "/apr/piano/notes"
GOAL_P95_MS = 30.0
GOAL_DRAWN_P95_MS = 50.0
TESTS = Path(__file__).resolve().parents[1] / "tests"


class NoteReceiver:
    """Subscribers in this process: (receive − capture stamp) of every note-on on piano/notes, and of
    the hops before it (skeletons out of the bridge, joint states out of the retargeter)."""

    def __init__(self, hops: bool, still: bool) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from apr_msgs.msg import HandSkeleton

        self.node = rclpy.create_node("bench_mirror_notes")
        self.latency: list[float] = []
        self.hops: dict[str, list[float]] = {"skeleton": [], "joint_states": []}
        self.node.create_subscription(JointState, NOTES, self._cb, RELIABLE_QOS)
        # For --still: the sim's keys and hands at the moment the most keys are down.
        self.hands: dict[str, list[float]] = {}
        self.still: tuple[int, list[float], list[float], dict] | None = None
        if still:
            self.node.create_subscription(JointState, "/apr/piano/keys", self._keys, RELIABLE_QOS)
            for side in ("left", "right"):
                self.node.create_subscription(
                    JointState, f"/apr/sim/hands/{side}/joint_states",
                    lambda m, s=side: self.hands.__setitem__(s, list(m.position)), RELIABLE_QOS,
                )  # fmt: skip
        # --hops: every skeleton and joint state too (~0.2 of a core in this process, which the
        # machine then lacks for the chain it measures)
        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT)
        for side in ("left", "right") if hops else ():
            self.node.create_subscription(
                HandSkeleton, f"/apr/hands/{side}/skeleton", lambda m: self._hop("skeleton", m), deep
            )
            self.node.create_subscription(
                JointState, f"/apr/hands/{side}/joint_states", lambda m: self._hop("joint_states", m), deep
            )
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # the shutdown at the end of the run
            pass

    def _keys(self, msg: JointState) -> None:
        down = int(sum(e > 0.5 for e in msg.effort))
        if len(self.hands) == 2 and (self.still is None or down > self.still[0]):
            self.still = (down, list(msg.position), list(msg.effort), dict(self.hands))

    def _hop(self, kind: str, msg) -> None:
        if getattr(msg, "tracked", True):
            self.hops[kind].append(time.time() - (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9))

    def _cb(self, msg: JointState) -> None:
        now = time.time()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.latency += [now - stamp for v in msg.velocity if v > 0]


def render_still(still: tuple, path: Path) -> Path:
    """A PNG of the sim's hands and keys as the mirror published them (pressed keys tinted green)."""
    import mujoco
    from apr_sim.media.render import FrameRenderer, RenderConfig, key_geom_groups
    from apr_sim.world.env_model import env_model
    from apr_sim.world.scene import scene_index
    from PIL import Image

    _, key_q, active, hands = still
    model = env_model()
    data = mujoco.MjData(model)
    idx = scene_index(model)
    data.qpos[idx.key_qpos] = key_q
    for side, q in hands.items():
        data.qpos[idx.arm_qpos[side]] = q
    mujoco.mj_forward(model, data)
    config = RenderConfig(camera=None, width=640, height=360, lookat=(0.0, 0.0, 0.04), distance=0.7,
                          azimuth=140.0, elevation=-28.0)  # fmt: skip
    renderer = FrameRenderer(model, config, key_geom_groups(model, idx.key_joint_ids))
    down = np.asarray(active) > 0.5
    frame = renderer.render(data, goal_keys=down, pressed_keys=down)
    renderer.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).quantize(colors=128).save(path, optimize=True)
    return path


def open_page(port: int, token: str, tmp: Path, window: tuple[int, int], scale: float, nice: int):
    """The bridge's page in headless Chromium under IWER, in an XR session, viewing the sim only."""
    sys.path.insert(0, str(TESTS))
    from webxr_support import Chromium, ensure_iwer

    browser = Chromium(tmp / "chromium", window=window, nice=nice)
    try:
        browser.call("Runtime.enable")
        browser.call("Page.enable")
        script = ensure_iwer().read_text() + "\n" + (TESTS / "iwer_driver.js").read_text()
        browser.call("Page.addScriptToEvaluateOnNewDocument", source=script)
        # a smaller layer (WebXR's framebufferScaleFactor): SwiftShader fills it on these CPU cores
        browser.call(
            "Page.navigate",
            url=f"http://127.0.0.1:{port}/?token={token}&stream=0&overlay=0&layer_scale={scale}",
        )
        ready = "window.aprStats && aprStats.syncs > 0 && !document.getElementById('start').disabled"
        browser.wait_for(ready, 60, "page connected")
        browser.evaluate("document.getElementById('start').click()", user_gesture=True)
        browser.wait_for("aprStats.frames > 10", 60, "XR frames")
    except BaseException:
        browser.close()
        raise
    return browser


def _process_table() -> dict[int, tuple[int, float, str]]:
    """pid -> (parent pid, utime + stime in s, Chromium's --type= or "") of every process (/proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    table: dict[int, tuple[int, float, str]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
                argv = (entry / "cmdline").read_bytes().replace(b"\0", b" ").split()  # Chromium rewrites it
            except OSError:
                continue
            kind = next((a[7:].decode() for a in argv if a.startswith(b"--type=")), "")
            table[int(entry.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick, kind)
    return table


def machine_cpu() -> tuple[float, float, float]:
    """(busy, idle, steal) CPU seconds of the whole machine so far (/proc/stat's first line)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    tick = os.sysconf("SC_CLK_TCK")
    idle, steal = fields[3] + fields[4], fields[7]
    return (sum(fields[:8]) - idle - steal) / tick, idle / tick, steal / tick


def tree_cpu_seconds(root: int, table: dict | None = None) -> dict[str, float]:
    """CPU seconds of process ``root`` and every descendant alive now, by Chromium process type
    ("" for a process that is not Chromium's child; the key "all" is their sum)."""
    table = _process_table() if table is None else table
    out: dict[str, float] = {"all": 0.0}
    todo = [root]
    while todo:
        pid = todo.pop()
        _, cpu, kind = table.get(pid, (0, 0.0, ""))
        out["all"] += cpu
        out[kind] = out.get(kind, 0.0) + cpu
        todo += [child for child, (parent, _, _) in table.items() if parent == pid]
    return out


def _ms(values) -> str:
    v = np.asarray(values) * 1e3
    return f"p50 {np.percentile(v, 50):.1f} ms  p95 {np.percentile(v, 95):.1f} ms  (n={len(v)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of synthetic capture [20]")
    ap.add_argument("--seed", type=int, default=0, help="synthetic capture seed [0]")
    ap.add_argument(
        "--rate",
        type=float,
        default=72.0,
        help="capture frame rate (Hz): 72 = a Quest 3 WebXR session, 30 = the paper's clip [72]",
    )
    ap.add_argument(
        "--audio", default="wav", choices=("wav", "off"), help="mirror sound (no device here) [wav]"
    )
    ap.add_argument(
        "--hops",
        action="store_true",
        help="also time the first two hops (skeleton topic, joint_states topic); subscribing to every "
        "frame costs this bench ~0.2 of a core, taken from the chain it measures",
    )
    ap.add_argument(
        "--inline",
        action="store_true",
        help="retarget in the mirror's process (hand_mirror retarget:=inline), no hand_retargeter",
    )
    ap.add_argument(
        "--events",
        action="store_true",
        help="the mirror's loop on rclpy's EventsExecutor (hand_mirror executor:=events)",
    )
    ap.add_argument(
        "--page", action="store_true", help="also measure the drawn latency in Chromium under IWER"
    )
    ap.add_argument(
        "--window",
        default="64x48",
        help="Chromium's 2D window (WxH) with --page. SwiftShader composites it on these cores every "
        "frame, ~1.2 cores at 800x600 and ~0.1 at 64x48; a headset has none. The XR layer the page "
        "draws into is the same size either way [64x48]",
    )
    ap.add_argument(
        "--layer-scale",
        type=float,
        default=0.25,
        help="the XR layer's framebufferScaleFactor with --page (the page's ?layer_scale=): SwiftShader "
        "fills its pixels on these cores; a Quest 3 draws it at 1.0 on its own GPU [0.25]",
    )
    ap.add_argument(
        "--page-nice",
        type=int,
        default=0,
        help="run Chromium at this nice level with --page (10: the emulated headset yields these cores "
        "to the chain; a real one has its own) [0]",
    )
    ap.add_argument(
        "--still",
        type=Path,
        default=None,
        help="also render the sim at the moment most keys were down into this PNG",
    )
    args = ap.parse_args()
    try:
        window = tuple(int(v) for v in args.window.lower().split("x"))
        if len(window) != 2 or min(window) < 16:
            raise ValueError
    except ValueError:
        ap.error(f"--window {args.window!r}: expected WIDTHxHEIGHT, both >= 16, e.g. 64x48")
    py = [sys.executable, "-m"]
    with tempfile.TemporaryDirectory(prefix="apr_mirror_bench_") as tmp:
        capture = write_capture(Path(tmp) / "capture.jsonl", args.seed, args.duration, args.rate)
        port, udp, token = free_port(), free_port(), os.urandom(8).hex()
        stats_file = Path(tmp) / "stats.json"
        rclpy.init()
        rx = NoteReceiver(args.hops, args.still is not None)
        nodes, page = [], None
        try:
            bridge = ChildProcess(py + ["apr_capture.quest_bridge", "--port", str(port),
                                        "--udp-port", str(udp), "--token", token])  # fmt: skip
            nodes.append(bridge)
            if not args.inline:
                nodes.append(ChildProcess(py + ["apr_retarget.hand_retargeter"]))
            mirror_args = ["--out", tmp, "--name", "bench", "--audio", args.audio]
            mirror_args += ["--retarget", "inline" if args.inline else "node"]
            mirror_args += ["--executor", "events" if args.events else "single"]
            mirror_args += ["--stats-file", str(stats_file)]
            mirror = ChildProcess(py + ["apr_sim.serve.hand_mirror", *mirror_args])
            nodes.append(mirror)
            bridge.wait_for("listening", 60)
            for side in ("left", "right"):
                if not args.inline:
                    mirror.wait_for(f"found a publisher on /apr/hands/{side}/joint_states", 60)
                mirror.wait_for(f"found a publisher on /apr/hands/{side}/skeleton", 60)
            deadline = time.monotonic() + 30
            while rx.node.count_publishers(NOTES) == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            page = (
                open_page(port, token, Path(tmp), window, args.layer_scale, args.page_nice)
                if args.page
                else None
            )
            procs = {"bridge": bridge.pid, "mirror": mirror.pid}
            if not args.inline:
                procs["retargeter"] = nodes[1].pid
            if page is not None:
                procs["chromium"] = page.proc.pid
            table = _process_table()
            cpu0, wall0 = {k: tree_cpu_seconds(v, table) for k, v in procs.items()}, time.monotonic()
            own0 = os.times()  # this bench's receiver, and (children, once reaped) the replay
            machine0 = machine_cpu()
            load0 = os.getloadavg()[0]
            xr_frames0 = page.evaluate("aprStats.frames") if page is not None else 0
            replay = subprocess.run(
                py + ["apr_capture.capture_replay", "--input", str(capture), "--udp", f"127.0.0.1:{udp}",
                      "--token", token],  # fmt: skip
                capture_output=True, text=True, timeout=args.duration + 60,
            )  # fmt: skip
            if replay.returncode != 0:
                raise RuntimeError(f"capture_replay failed: {replay.stdout}{replay.stderr}")
            wall = time.monotonic() - wall0
            table = _process_table()
            cpu1 = {k: tree_cpu_seconds(v, table) for k, v in procs.items()}
            cpu_share = {k: (cpu1[k]["all"] - cpu0[k]["all"]) / wall for k in procs}
            own1 = os.times()
            busy, idle, steal = (b - a for a, b in zip(machine0, machine_cpu(), strict=True))
            cpu_share["bench receiver"] = (own1.user + own1.system - own0.user - own0.system) / wall
            cpu_share["replay"] = (own1.children_user + own1.children_system
                                   - own0.children_user - own0.children_system) / wall  # fmt: skip
            if page is not None:  # where Chromium's share goes: JavaScript (renderer) or SwiftShader (gpu)
                before, after = cpu0["chromium"], cpu1["chromium"]
                used = {kind: t - before.get(kind, 0.0) for kind, t in after.items() if kind != "all"}
                cpu_share |= {f"chromium {kind or 'browser'}": t / wall for kind, t in used.items() if t > 0}
            time.sleep(1.0)
            load1 = os.getloadavg()[0]
            if page is not None:
                drawn = page.evaluate("aprStats.sim.drawnLatency")
                page_sim = page.evaluate("({views: aprStats.sim.views, frames: aprStats.sim.frames})")
                page_fps = (page.evaluate("aprStats.frames") - xr_frames0) / wall
                page.close()
                page = None
            rc = mirror.stop(timeout=30)  # a WAV is rendered at exit with --audio wav
            if rc != 0:
                raise RuntimeError(f"hand_mirror exited with {rc}:\n" + "\n".join(mirror.lines[-30:]))
            stats = json.loads(stats_file.read_text())
        finally:
            if page is not None:
                page.close()
            for n in reversed(nodes):
                n.stop()
            rclpy.try_shutdown()
            rx.thread.join(timeout=2)
            rx.executor.shutdown()
    lat = rx.latency
    if not lat:
        raise SystemExit("no key events arrived: the mirror played no notes")
    p95 = float(np.percentile(np.asarray(lat) * 1e3, 95))
    rtf = stats["real_time_factor"]
    clip = f"synthetic capture, {args.duration:.0f} s, seed {args.seed}, both hands, {args.rate:.0f} Hz"
    print(f"clip: {clip}, replayed over UDP")
    if args.hops:
        print(f"  hop: replay send -> bridge -> skeleton topic      {_ms(rx.hops['skeleton'])}")
        if args.inline:
            print("  hop: retargeting inside hand_mirror (retarget:=inline): no joint_states topic")
        else:
            print(f"  hop: ... -> retargeter -> joint_states topic     {_ms(rx.hops['joint_states'])}")
    print(f"skeleton-in -> key-event-out latency: {_ms(lat)}   goal p95 <= {GOAL_P95_MS:.0f} ms: "
          f"{'OK' if p95 <= GOAL_P95_MS else 'MISSED'}")  # fmt: skip
    print(f"hand frame age when applied: p50 {stats['input_age_ms_p50']:.1f} ms  "
          f"p95 {stats['input_age_ms_p95']:.1f} ms")  # fmt: skip
    print(f"real-time factor {rtf:.3f} (goal >= 1.0: {'OK' if rtf >= 0.999 else 'MISSED'}), "
          f"late resyncs {stats['late_resyncs']}, ticks busy {100 * stats['busy_fraction']:.0f}% of the wall "
          f"clock, capacity {stats['capacity']:.1f}x real time, "
          f"mirror CPU {100 * stats['cpu_fraction']:.0f}% of a core")  # fmt: skip
    late_ms, late_at = stats["latest_start_ms"], stats["latest_start_at_s"]
    print(f"longest tick {stats['longest_tick_ms']:.1f} ms; latest tick start {late_ms:.1f} ms behind, "
          f"at {late_at:.2f} s of sim")  # fmt: skip
    print(f"notes played {stats['notes']}, holds {stats['holds']}, load average {load0:.1f} -> {load1:.1f} "
          f"on {os.cpu_count()} cores")  # fmt: skip
    print("CPU during the replay, cores: " + ", ".join(f"{k} {v:.2f}" for k, v in cpu_share.items()))
    print(f"the whole machine: busy {busy / wall:.2f}, idle {idle / wall:.2f}, stolen by the host "
          f"{steal / wall:.2f} cores of {os.cpu_count()}")  # fmt: skip
    drawn_p95 = None
    if args.page:
        if not drawn:
            raise SystemExit(f"the page drew no sim frame ({page_sim})")
        drawn_p95 = float(np.percentile(np.asarray(drawn) * 1e3, 95))
        verdict = "OK" if drawn_p95 <= GOAL_DRAWN_P95_MS else "MISSED"
        print(f"skeleton-in -> drawn on the page: {_ms(drawn)}   goal p95 <= {GOAL_DRAWN_P95_MS:.0f} ms: "
              f"{verdict} ({page_sim['frames']} sim frames received, XR frames {page_fps:.1f}/s, "
              f"window {args.window}, layer scale {args.layer_scale})")  # fmt: skip
    if args.still is not None and rx.still is not None:
        print(f"still: {render_still(rx.still, args.still)} ({rx.still[0]} keys down)")

    def hop_p95(values):
        return float(np.percentile(np.asarray(values) * 1e3, 95)) if values else None

    print(json.dumps({
        "latency_ms_p50": float(np.percentile(np.asarray(lat) * 1e3, 50)), "latency_ms_p95": p95,
        "n_events": len(lat), "rate_hz": args.rate,
        "skeleton_ms_p95": hop_p95(rx.hops["skeleton"]),
        "joint_states_ms_p95": hop_p95(rx.hops["joint_states"]),
        "inline": args.inline, "events": args.events,
        "real_time_factor": rtf, "capacity": stats["capacity"], "mirror_cpu": stats["cpu_fraction"],
        "late_resyncs": stats["late_resyncs"], "notes": stats["notes"], "loadavg": [load0, load1],
        "cpu_count": os.cpu_count(),
        "machine_cores": {"busy": busy / wall, "idle": idle / wall, "steal": steal / wall},
        "drawn_ms_p95": drawn_p95, "cpu_cores": cpu_share,
        "drawn_ms_p50": float(np.percentile(np.asarray(drawn) * 1e3, 50)) if args.page else None,
        "page_xr_fps": page_fps if args.page else None, "window": args.window if args.page else None,
        "layer_scale": args.layer_scale if args.page else None,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
