"""reference_recorder: bags read back (rosbags and the mcap reader) equal to what was published;
SIGINT mid-recording loses nothing; overwrite, bad paths and a full disk give clear errors."""

from __future__ import annotations

import errno
import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from apr_capture.bag_sink import METADATA_TOPIC, BagSink
from apr_capture.bag_types import HAND_SKELETON, typestore
from apr_capture.errors import RecorderError
from apr_capture.wire import encode_frame, hand_to_wire
from capture_helpers import (
    output_lines,
    publisher_cmd,
    read_dump,
    seq_skeleton,
    start_bridge,
    subscriber_cmd,
    unique_prefix,
    wait_for_line,
    wait_subscribed,
    warm_up,
    ws_url,
    xr_hand,
)
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from websockets.sync.client import connect


def recorder_cmd(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "apr_capture.reference_recorder", "--out", str(out), *args]


def stamp_ns(msg) -> int:
    """header.stamp of a rosbags-deserialised message, in ns (the metadata String has none: 0)."""
    header = getattr(msg, "header", None)
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec if header else 0


def read_bag(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=typestore()) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_equals_what_the_bridge_published(spawn, tmp_path, storage):
    bridge, port, udp_port, token = start_bridge(spawn)
    LEFT, RIGHT = bridge.topics
    bag = tmp_path / "bag"
    args = ["--storage", storage, "--notes", "unit test", "--capture-rate-hz", "60", "--topics", LEFT, RIGHT]
    rec = spawn(recorder_cmd(bag, *args))
    wait_for_line(rec, f"recording {RIGHT}")
    wait_for_line(rec, f"recording {LEFT}")
    dump = tmp_path / "sub.jsonl"
    n = 15
    sub = spawn(subscriber_cmd(dump, 10_000, topics=bridge.topics, idle=1.0))
    wait_for_line(sub, "READY")
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(k: int) -> None:
        hands = [hand_to_wire(s, *xr_hand(s, 0.2 * k)) for s in ("left", "right")]
        frame = encode_frame(time.time(), hands)[:-1] + f',"token":"{token}"}}'
        udp.sendto(frame.encode(), ("127.0.0.1", udp_port))

    with connect(ws_url(port, token)) as ws:
        wait_subscribed(ws)
    needles = [
        (p, f"{word} {t}") for t in bridge.topics for p, word in ((sub, "FIRST"), (rec, "first message on"))
    ]
    t_real = warm_up(lambda: send(-1), needles)
    for k in range(n):
        send(k)
        time.sleep(1 / 60)
    wait_for_line(sub, "DONE", timeout=20)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=15) == 0, "\n".join(output_lines(rec))
    published = [p for p in read_dump(dump) if p["stamp_ns"] > t_real * 1e9]
    everything = read_bag(bag)
    got = {t: [m for m in msgs if stamp_ns(m) > t_real * 1e9] for t, msgs in everything.items()}
    meta = json.loads(everything[METADATA_TOPIC][0].data)
    assert meta["notes"] == "unit test" and meta["capture_rate_hz"] == 60.0 and meta["synthetic"] is False
    for topic in (LEFT, RIGHT):
        want = [p for p in published if p["topic"] == topic]
        msgs = got[topic]
        assert len(msgs) == len(want) == n + 1
        for w, m in zip(want, msgs, strict=True):
            assert stamp_ns(m) == w["stamp_ns"]
            assert m.tracked == w["tracked"] and list(m.valid) == w["valid"]
            pos = [[p.position.x, p.position.y, p.position.z] for p in m.poses]
            np.testing.assert_array_equal(pos, w["positions"])
            np.testing.assert_array_equal(np.float32(m.radii), np.float32(w["radii"]))
    if storage == "mcap":  # a third-party reader decodes every message too
        counts: dict[str, int] = {}
        with open(next(bag.glob("*.mcap")), "rb") as fh:
            for _, channel, _, msg in make_reader(
                fh, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == LEFT:
                    assert len(msg.poses) == 26
        assert counts == {t: len(msgs) for t, msgs in everything.items()} and counts[METADATA_TOPIC] == 1
        assert "custom_data" in (bag / "metadata.yaml").read_text()


def test_sigint_mid_recording_loses_nothing(spawn, tmp_path):
    bag = tmp_path / "bag"
    topic = unique_prefix() + "/seq"
    rec = spawn(recorder_cmd(bag, "--topics", topic))
    pub = spawn(publisher_cmd(topic, 200.0))
    wait_for_line(pub, "PUBLISHING")
    wait_for_line(rec, f"recording {topic}")
    time.sleep(1.0)  # mid-stream
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=15) == 0
    lines = output_lines(rec)
    written = int(next(m.group(1) for ln in lines if (m := re.search(r"wrote (\d+) messages", ln))))
    pub.send_signal(signal.SIGINT)
    wait_for_line(pub, "SENT")
    msgs = read_bag(bag)[topic]
    seqs = [int(m.header.frame_id.split("_")[1]) for m in msgs]
    assert len(msgs) == written > 50
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "gap: a received message was lost"
    assert seqs[0] == 0  # reliable QoS picked from the publisher: nothing before the first either
    for seq, m in zip(seqs, msgs, strict=True):
        want = seq_skeleton(seq)
        assert m.handedness == want.handedness and m.header.stamp.sec == want.header.stamp.sec
        assert m.poses[25].position.x == want.poses[25].position.x


def test_refuses_overwrite_and_bad_paths(tmp_path):
    existing = tmp_path / "exists"
    existing.mkdir()
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    for out, needle in ((existing, "refusing to overwrite"), (not_a_dir / "bag", "not a directory")):
        proc = subprocess.run(recorder_cmd(out), capture_output=True, text=True, timeout=30)
        assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    with pytest.raises(RecorderError, match="storage"):
        BagSink(tmp_path / "x", storage="rosbag1")


def test_full_disk_is_a_clear_error(tmp_path, monkeypatch):
    sink = BagSink(tmp_path / "bag", storage="mcap")
    sink.add_topic("/x", HAND_SKELETON)

    def full(*_args, **_kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sink.writer, "write", full)
    with pytest.raises(RecorderError, match="disk full"):
        sink.write("/x", b"\0" * 8, 1)
    monkeypatch.setattr(sink.writer, "close", full)
    with pytest.raises(RecorderError, match="disk full"):
        sink.close()


def test_typestore_hash_matches_rosidl():
    """The HandSkeleton registered from the .msg text has the hash rosidl generated for the node."""
    from ament_index_python.packages import get_package_share_directory

    desc = json.loads(
        (Path(get_package_share_directory("apr_msgs")) / "msg" / "HandSkeleton.json").read_text()
    )
    want = next(h["hash_string"] for h in desc["type_hashes"] if h["type_name"] == HAND_SKELETON)
    assert typestore().hash_rihs01(HAND_SKELETON) == want
