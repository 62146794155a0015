"""Crash-loss bound: replay the bundled capture at 1x through quest_bridge into reference_recorder,
kill -9 the recorder after --kill-after s, repair the bag, and compare messages sent vs recovered.

    python bench/capture_crash.py [--kill-after 12] [--trials 5] [--storage mcap|sqlite3]

Trial i kills at kill_after + i * 0.1 s, so the kills land at different phases of the recorder's
0.5 s flush period. "Sent" counts the hand messages of every frame sent before the kill.
"""

from __future__ import annotations

import argparse
import json
import socket
import tempfile
import threading
import time
from pathlib import Path

from apr_capture.bag_repair import repair_bag
from apr_capture.bag_sink import METADATA_TOPIC
from apr_capture.capture_replay import load_capture, retimed, schedule
from apr_capture.demo_capture import REFERENCE_BAG
from capture_procs import start_bridge, start_recorder, unique_prefix, wait_matched


def _replay(frames, udp: int, token: str, log: list[tuple[float, int]], stop: list[bool]) -> None:
    """Send the capture at its own rate; log (send time, hands in the frame) for each frame."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for due, frame in schedule(frames, 1.0, time.time() + 0.05):
        if stop[0]:
            break
        time.sleep(max(0.0, due - time.time()))
        wire = retimed(frame, due)
        wire["token"] = token
        sock.sendto(json.dumps(wire, separators=(",", ":")).encode(), ("127.0.0.1", udp))
        log.append((time.time(), len(wire["hands"])))
    sock.close()


def trial(frames, kill_after: float, storage: str, folder: Path) -> dict:
    prefix = unique_prefix()
    topics = [f"{prefix}/left/skeleton", f"{prefix}/right/skeleton"]
    bag = folder / "bag"
    bridge, port, udp, token = start_bridge(prefix, "--max-rate", "1000")
    recorder = start_recorder(bag, topics, "--storage", storage)
    log: list[tuple[float, int]] = []
    stop = [False]
    try:
        for t in topics:
            recorder.wait_for(f"recording {t}")
        wait_matched(port, token)
        sender = threading.Thread(target=_replay, args=(frames, udp, token, log, stop), daemon=True)
        sender.start()
        while not log:
            time.sleep(0.001)
        time.sleep(max(0.0, log[0][0] + kill_after - time.time()))
        recorder.proc.kill()  # SIGKILL: no signal handler, no flush, no close
        killed_at = time.time()
        recorder.proc.wait(timeout=10)
        stop[0] = True
        sender.join(timeout=5)
    finally:
        recorder.stop()
        bridge.stop()
    sent = sum(n for t, n in log if t < killed_at)
    rep = repair_bag(bag)
    recovered = sum(n for t, n in rep.per_topic.items() if t != METADATA_TOPIC)
    rate = sent / max(1e-9, killed_at - log[0][0])  # hand messages per second actually sent
    return {
        "kill_after_s": round(killed_at - log[0][0], 3),
        "sent": sent,
        "recovered": recovered,
        "lost": sent - recovered,
        "lost_s": round((sent - recovered) / rate, 3),
        "storage": storage,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kill-after", type=float, default=12.0, help="seconds of replay before kill -9 [12]")
    ap.add_argument("--trials", type=int, default=5, help="kills at kill_after + i * 0.1 s [5]")
    ap.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    ap.add_argument("--capture", type=Path, default=REFERENCE_BAG, help="capture to replay [bundled]")
    args = ap.parse_args()
    frames = load_capture(args.capture)
    results = []
    for i in range(args.trials):
        with tempfile.TemporaryDirectory(prefix="apr-crash-") as tmp:
            r = trial(frames, args.kill_after + 0.1 * i, args.storage, Path(tmp))
        results.append(r)
        print(
            f"kill -9 after {r['kill_after_s']:.2f} s ({r['storage']}): sent {r['sent']}, recovered "
            f"{r['recovered']}, lost {r['lost']} ({r['lost_s']:.2f} s)",
            flush=True,
        )
    worst = max(results, key=lambda r: r["lost_s"])
    print(f"worst of {len(results)}: lost {worst['lost']} messages = {worst['lost_s']:.2f} s of capture")
    print(json.dumps({"trials": results, "worst_lost_s": worst["lost_s"]}))


if __name__ == "__main__":
    main()
