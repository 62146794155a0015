"""Demo: replay a capture through quest_bridge's UDP input and record what it publishes into a bag.

``record_demo_bag(out_dir)`` replays the bundled SYNTHETIC reference (bags/synthetic_reference)
through a real quest_bridge process into a real reference_recorder process and returns the new
bag's path. ``--make-reference DIR`` regenerates the bundled bag from the seeded generator.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

from apr_hand.constants import SIDES

from apr_hand import topics

from .capture_replay import load_capture, send_udp
from .child_process import ChildProcess
from .errors import RecorderError, ReplayError
from .synthetic_capture import write_capture

# Bounds that catch a hang, far above a busy machine's times; what the bag holds does not depend on them.
MATCH_TIMEOUT_S = 60.0
COUNT_TIMEOUT_S = 60.0
LOST_WAIT_S = 1.5  # the bridge's 0.5 s tracking timeout, then its timer's next tick on a loaded machine
REPO_BAGS = Path(__file__).resolve().parents[3] / "bags"
REFERENCE_BAG = REPO_BAGS / "synthetic_reference"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _flags(options: dict) -> list[str]:
    """{"udp-port": 5} -> ["--udp-port", "5"]."""
    return [x for k, v in options.items() for x in (f"--{k}", str(v))]


class BridgeStatus:
    """One WebSocket to a quest_bridge; calling it returns the bridge's status report."""

    def __init__(self, port: int, token: str) -> None:
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}/ws?token={token}", open_timeout=MATCH_TIMEOUT_S)

    def __call__(self) -> dict:
        self.ws.send(json.dumps({"type": "status"}))
        while True:
            reply = json.loads(self.ws.recv(timeout=MATCH_TIMEOUT_S))
            if reply.get("type") == "status":
                return reply

    def counted(self) -> int:
        """Frames the bridge has taken so far: accepted or dropped (with a reason)."""
        status = self()
        return status["accepted"] + sum(status["dropped"].values())

    def __enter__(self) -> BridgeStatus:
        return self

    def __exit__(self, *exc) -> None:
        self.ws.close()


def record_capture_bag(
    capture: Path,
    bag: Path,
    *,
    speed: float = 1.0,
    storage: str = "mcap",
    metadata: dict | None = None,
    topic_prefix: str = topics.absolute(topics.HANDS),
    verbose: bool = False,
) -> Path:
    """Replay ``capture`` (jsonl or bag) into a fresh quest_bridge over UDP while a
    reference_recorder records the skeleton topics into ``bag``. Returns ``bag``."""
    bag = Path(bag)
    if bag.exists():
        raise RecorderError(f"{bag} already exists; refusing to overwrite")
    frames = load_capture(Path(capture))
    meta = {
        "device": "Meta Quest 3",
        "capture_rate_hz": 30.0,
        "notes": "",
        "synthetic": False,
        "source": "capture_replay -> quest_bridge (UDP) -> reference_recorder",
    }
    meta.update(metadata or {})
    port, udp_port, token = _free_port(), _free_port(), os.urandom(8).hex()
    py = [sys.executable, "-m"]
    skeleton_topics = [topics.skeleton(side, topic_prefix) for side in SIDES]
    # The replay's stamps follow the capture's schedule, and flow control may run it behind the wall
    # clock on a busy machine: the age check (meant for unsynced clocks) must not drop its frames.
    bridge_args = {"port": port, "udp-port": udp_port, "token": token, "max-rate": 1000.0}
    bridge_args["max-age-s"] = 3600.0
    bridge_args["topic-prefix"] = topic_prefix
    bridge = ChildProcess(py + ["apr_capture.quest_bridge", *_flags(bridge_args)], verbose)
    recorder = None
    try:
        bridge.wait_for(["listening"], MATCH_TIMEOUT_S)
        rec_args = {"out": bag, "storage": storage, "device": meta["device"], "notes": meta["notes"]}
        rec_args |= {"capture-rate-hz": float(meta["capture_rate_hz"]), "source": meta["source"]}
        rec_args["synthetic"] = str(bool(meta["synthetic"])).lower()
        rec_cmd = py + ["apr_capture.reference_recorder", *_flags(rec_args), "--topics", *skeleton_topics]
        recorder = ChildProcess(rec_cmd, verbose)
        # Both sides of discovery before the first frame: the recorder's subscriptions matched the
        # bridge's publishers, and the bridge's publishers matched them (best effort has no handshake).
        recorder.wait_for([f"matched {t}" for t in skeleton_topics], MATCH_TIMEOUT_S)
        with BridgeStatus(port, token) as bridge_status:
            deadline = time.monotonic() + MATCH_TIMEOUT_S
            while min(bridge_status()["subscribers"].values()) < 1:
                if time.monotonic() > deadline:
                    raise RecorderError("the bridge never matched the recorder's subscriptions")
                time.sleep(0.05)
            # Flow control on the bridge's own count: a busy bridge slows the replay down, the kernel
            # never drops a datagram from a full buffer (stamps keep the capture's spacing).
            sent = send_udp(frames, ("127.0.0.1", udp_port), token, speed, received=bridge_status.counted)
            deadline = time.monotonic() + COUNT_TIMEOUT_S
            while (counted := bridge_status.counted()) < sent:
                if time.monotonic() > deadline:
                    raise RecorderError(f"the bridge received {counted} of the {sent} frames sent")
                time.sleep(0.05)
            status = bridge_status()
        time.sleep(LOST_WAIT_S)  # past tracking_timeout_s: the bridge publishes both hands as lost
        if status["dropped"]:
            raise RecorderError(f"the bridge dropped frames of the capture: {status['dropped']}")
    finally:
        rc = recorder.stop() if recorder else None
        bridge.stop()
    if rc != 0:
        raise RecorderError("reference_recorder failed:\n" + "\n".join(recorder.lines[-20:]))
    return bag


def record_demo_bag(
    out_dir: Path | str,
    speed: float = 1.0,
    verbose: bool = False,
    topic_prefix: str = topics.absolute(topics.HANDS),
) -> Path:
    """Replay the bundled SYNTHETIC reference capture through quest_bridge and record a new bag in
    ``out_dir`` (created); returns the bag path. Without the bundled bag, the seeded generator's
    identical capture is used."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bag = out_dir / time.strftime("synthetic_demo_%Y%m%d_%H%M%S")
    n = 1
    while bag.exists():
        bag, n = out_dir / f"{bag.name}_{n}", n + 1
    capture = REFERENCE_BAG if REFERENCE_BAG.is_dir() else write_capture(out_dir / "synthetic_capture.jsonl")
    meta = {
        "synthetic": True,
        "device": "SYNTHETIC (apr_capture.synthetic_capture, seed 0)",
        "notes": f"demo replay of {capture.name} through quest_bridge UDP",
    }
    return record_capture_bag(
        capture, bag, speed=speed, metadata=meta, topic_prefix=topic_prefix, verbose=verbose
    )


REFERENCE_DURATION_S = 18.7  # the paper's clip length (Table II: 374 frames at 20 Hz); ~1.2 MB bag


def make_reference(
    bag: Path, seed: int = 0, duration_s: float = REFERENCE_DURATION_S, verbose: bool = False
) -> Path:
    """Regenerate the bundled SYNTHETIC reference bag: generator -> bridge UDP -> recorder."""
    with tempfile.TemporaryDirectory() as tmp:
        capture = write_capture(Path(tmp) / "synthetic_capture.jsonl", seed=seed, duration_s=duration_s)
        meta = {
            "synthetic": True,
            "device": f"SYNTHETIC (apr_capture.synthetic_capture, seed {seed})",
            "notes": "SYNTHETIC casual piano playing, 20 s, 30 Hz, both hands; not a real capture",
        }
        return record_capture_bag(capture, bag, metadata=meta, verbose=verbose)


def main(argv: list[str] | None = None) -> None:
    """``python -m apr_capture.demo_capture --out DIR`` prints the recorded bag's path."""
    ap = argparse.ArgumentParser(prog="demo_capture", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/capture"), help="directory for the new bag")
    ap.add_argument("--speed", type=float, default=1.0, help="replay speed factor [1.0]")
    ap.add_argument("--make-reference", type=Path, default=None, help="regenerate the bundled bag here")
    ap.add_argument("--duration-s", type=float, default=REFERENCE_DURATION_S, help="--make-reference length")
    ap.add_argument("--verbose", action="store_true", help="echo the nodes' output")
    args = ap.parse_args(argv)
    try:
        if args.make_reference:
            path = make_reference(args.make_reference, duration_s=args.duration_s, verbose=args.verbose)
        else:
            path = record_demo_bag(args.out, args.speed, args.verbose)
    except (RecorderError, ReplayError) as exc:
        print(f"demo_capture: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"recorded bag: {path}")


if __name__ == "__main__":
    main()
