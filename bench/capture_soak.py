"""Capture soak: quest_bridge -> reference_recorder at 90 Hz with both hands for --duration s (600):
messages sent vs recorded, and the RSS of recorder and bridge at start and end (goal: 0 lost, < 10 %).

    python bench/capture_soak.py [--duration 600] [--rate 90] [--storage mcap|sqlite3]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
from apr_capture.bag_types import typestore
from apr_capture.wire import encode_frame, hand_to_wire
from capture_procs import bridge_status, rss_mib, start_bridge, start_recorder, unique_prefix, wait_matched
from rosbags.highlevel import AnyReader

WARMUP_S = 5.0  # RSS "start" is sampled this long after the stream began (imports and pools settled)


def _hand(side: str, k: int) -> dict:
    """A plausible hand (OpenXR axes) that moves a little every frame."""
    sign = -1.0 if side == "left" else 1.0
    j = np.arange(26)
    pos = np.stack([0.15 * sign + 0.002 * j + 0.01 * np.sin(k / 30), 0.9 + 0 * j, -0.35 - 0.006 * j], 1)
    return hand_to_wire(side, pos, None, np.full(26, 0.008))


def _sender(port: int, token: str, rate: float, duration: float, counter) -> None:
    """Both-hand frames at ``rate`` Hz for ``duration`` s over UDP (own process: no GIL sharing)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n, t0 = 0, time.monotonic()
    while (now := time.monotonic()) - t0 < duration:
        due = t0 + n / rate
        if due > now:
            time.sleep(due - now)
        frame = encode_frame(time.time(), [_hand("left", n), _hand("right", n)])
        sock.sendto((frame[:-1] + f',"token":"{token}"}}').encode(), ("127.0.0.1", port))
        n += 1
        counter.value = n


def _count_tracked(bag: Path, topics: list[str]) -> dict[str, int]:
    store, out = typestore(), {t: 0 for t in topics}
    with AnyReader([bag], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, _, raw in reader.messages(connections=conns):
            out[conn.topic] += bool(reader.deserialize(raw, conn.msgtype).tracked)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds of streaming [600]")
    ap.add_argument("--rate", type=float, default=90.0, help="frames/s, both hands in each [90]")
    ap.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    ap.add_argument("--out", type=Path, default=None, help="bag to write (default: a temporary folder)")
    args = ap.parse_args()
    prefix = unique_prefix()
    topics = [f"{prefix}/left/skeleton", f"{prefix}/right/skeleton"]
    tmp = tempfile.TemporaryDirectory(prefix="apr-soak-")
    bag = args.out or Path(tmp.name) / "soak"
    bridge, port, udp, token = start_bridge(prefix, "--max-rate", str(4 * args.rate))
    recorder = start_recorder(bag, topics, "--storage", args.storage)
    try:
        for t in topics:
            recorder.wait_for(f"recording {t}")
        wait_matched(port, token)
        ctx = mp.get_context("spawn")
        counter = ctx.Value("l", 0)
        sender = ctx.Process(target=_sender, args=(udp, token, args.rate, args.duration, counter))
        t0 = time.monotonic()
        sender.start()
        samples: list[tuple[float, float, float]] = []  # (t, recorder RSS, bridge RSS) in MiB
        while sender.is_alive():
            elapsed = time.monotonic() - t0
            sender.join(timeout=10.0 if elapsed >= WARMUP_S else WARMUP_S - elapsed)
            if time.monotonic() - t0 >= WARMUP_S and sender.is_alive():
                samples.append((time.monotonic() - t0, rss_mib(recorder.pid), rss_mib(bridge.pid)))
        time.sleep(1.0)  # what is in flight arrives
        samples.append((time.monotonic() - t0, rss_mib(recorder.pid), rss_mib(bridge.pid)))
        status = bridge_status(port, token)
        rc = recorder.stop()
        if rc != 0:
            raise RuntimeError("reference_recorder failed:\n" + "\n".join(recorder.lines[-20:]))
    finally:
        recorder.stop()
        bridge.stop()
    frames = counter.value
    written = int(re.search(r"wrote (\d+) messages", "\n".join(recorder.lines)).group(1))
    tracked = _count_tracked(bag, topics)
    sent = 2 * frames
    got = sum(tracked.values())
    (_, rec0, br0), (_, rec1, br1) = samples[0], samples[-1]
    result = {
        "duration_s": args.duration,
        "rate_hz": args.rate,
        "storage": args.storage,
        "frames_sent": frames,
        "messages_sent": sent,
        "bridge_accepted_frames": status["accepted"],
        "bridge_dropped": status["dropped"],
        "messages_recorded": written,
        "tracked_messages_in_bag": got,
        "lost": sent - got,
        "bag_mib": round(sum(p.stat().st_size for p in bag.iterdir()) / 2**20, 1),
        "recorder_rss_mib": [round(rec0, 1), round(rec1, 1)],
        "recorder_rss_growth_pct": round(100 * (rec1 - rec0) / rec0, 1),
        "recorder_rss_max_mib": round(max(s[1] for s in samples), 1),
        "bridge_rss_mib": [round(br0, 1), round(br1, 1)],
        "bridge_rss_growth_pct": round(100 * (br1 - br0) / br0, 1),
        "bridge_rss_max_mib": round(max(s[2] for s in samples), 1),
        "rss_samples": len(samples),
    }
    print(
        f"soak {args.duration:.0f} s @ {args.rate:.0f} Hz x2 hands ({args.storage}): sent {sent} messages, "
        f"recorded {got} tracked ({sent - got} lost; bridge dropped {status['dropped']})"
    )
    print(
        f"recorder RSS {rec0:.1f} -> {rec1:.1f} MiB ({result['recorder_rss_growth_pct']:+.1f} %), "
        f"bridge RSS {br0:.1f} -> {br1:.1f} MiB ({result['bridge_rss_growth_pct']:+.1f} %)"
    )
    print(json.dumps(result))
    tmp.cleanup()


if __name__ == "__main__":
    main()
