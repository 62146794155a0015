"""Crash safety: a reference_recorder killed with kill -9 loses at most ~flush_s of messages, and
bag_repair recovers what is on disk byte for byte (cut at any byte, a damaged chunk in the middle,
sqlite3 WAL); apr_learning.dataset.build / metrics name the repair command and do it with --repair."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from contextlib import closing
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from apr_capture.bag_repair import main as repair_main
from apr_capture.bag_repair import needs_repair, repair_bag
from apr_capture.bag_sink import METADATA_TOPIC, BagSink
from apr_capture.bag_types import HAND_SKELETON, typestore
from apr_capture.errors import BagRepairError
from apr_learning.dataset.bag_reader import BagNeedsRepairError, read_hand_streams
from apr_learning.dataset.build import main as dataset_main
from apr_learning.eval.metrics import main as metrics_main
from capture_helpers import hand_seq_skeleton, hand_topics, hands_publisher_cmd, unique_prefix, wait_for_line
from conftest import spawn_group
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from ruamel.yaml import YAML

RATE_HZ = 90.0  # the bridge's rate in the soak bench: both hands, 180 messages/s
LOSS_BOUND_S = 1.0  # issue 14's promise; the recorder flushes every 0.5 s (flush_s)


def record(bag: Path, seconds: float, *rec_args: str, kill: bool) -> tuple[tuple[str, str], int]:
    """Record both hands from the seq publisher at RATE_HZ for ``seconds`` with a real recorder,
    then stop the publisher and kill -9 (``kill``) or SIGINT the recorder. Returns (topics, sent)."""
    prefix = unique_prefix()
    topics = hand_topics(prefix)
    cmd = [sys.executable, "-m", "apr_capture.reference_recorder", "--out", str(bag), "--topics", *topics]
    with spawn_group() as start:  # each in its own process group; exactly these pids are stopped
        rec = start(cmd + list(rec_args), start_new_session=True)
        pub = start(
            hands_publisher_cmd(prefix, RATE_HZ), start_new_session=True
        )  # publishes once both topics are matched
        wait_for_line(pub, "PUBLISHING")
        for t in topics:
            wait_for_line(rec, f"first message on {t}")
        time.sleep(seconds)
        pub.send_signal(signal.SIGINT)
        if kill:
            rec.kill()  # SIGKILL, mid-stream: no handler, no flush, no close
            assert rec.wait(timeout=10) == -signal.SIGKILL
        lines = wait_for_line(pub, "SENT")
        sent = int(next(m.group(1) for ln in lines if (m := re.search(r"SENT (\d+)", ln))))
        if not kill:
            rec.send_signal(signal.SIGINT)
            assert rec.wait(timeout=15) == 0
    return topics, sent


def bag_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log time, raw CDR)] of a finished bag, read with rosbags."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def snapshot(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def assert_sent_payloads(raws: list[bytes], side: int) -> None:
    """Message k holds exactly what the publisher sent as seq k. Compared canonically (rosbags
    re-serialization): rclpy's serialize_message leaves CDR alignment padding uninitialised."""
    store = typestore()

    def canonical(raw: bytes) -> bytes:
        return bytes(store.serialize_cdr(store.deserialize_cdr(raw, HAND_SKELETON), HAND_SKELETON))

    for seq, raw in enumerate(raws):
        assert canonical(raw) == canonical(serialize_message(hand_seq_skeleton(side, seq))), seq


def original_rows(bag: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of the committed rows of a crashed sqlite3 bag (read from a copy)."""
    with tempfile.TemporaryDirectory() as tmp:
        for p in bag.glob("*.db3*"):
            if not p.name.endswith("-shm"):
                shutil.copyfile(p, Path(tmp) / p.name)
        with closing(sqlite3.connect(next(Path(tmp).glob("*.db3")))) as conn:
            rows = conn.execute(
                "SELECT topics.name, timestamp, data FROM messages JOIN topics ON topics.id = topic_id"
            ).fetchall()
    return [(t, ts, bytes(d)) for t, ts, d in rows]


def stream_read(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, data) of every message the mcap library's streaming reader decodes before
    the file breaks off: the third-party view of what a crash left."""
    topics: dict[int, str] = {}
    out: list[tuple[str, int, bytes]] = []
    try:
        for rec in StreamReader(BytesIO(path.read_bytes())).records:
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.log_time, rec.data))
    except Exception:  # noqa: BLE001 - the reader raises at the cut; everything before it counts
        pass
    return out


# --- kill -9 of a real recorder -------------------------------------------------------------------


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_kill9_loses_under_a_second_and_dataset_repairs(tmp_path, storage, capsys):
    bag = tmp_path / "bag"
    (left, right), sent = record(bag, 2.5, "--storage", storage, kill=True)
    assert not (bag / "metadata.yaml").exists() and needs_repair(bag)
    before = snapshot(bag)
    npz = tmp_path / "ref.npz"
    args = [str(bag), "-o", str(npz), "--topics", left, right]
    assert dataset_main(args) == 2
    err = capsys.readouterr().err
    assert f"python -m apr_capture.bag_repair {bag}" in err and "--repair" in err and "interrupted" in err

    assert dataset_main([*args, "--repair"]) == 0
    err = capsys.readouterr().err
    recovered = int(re.search(r"recovered (\d+) messages", err).group(1))
    assert snapshot(bag) == before, "the original bag must stay untouched"
    got = bag_messages(tmp_path / "bag.repaired")
    assert recovered == sum(len(v) for v in got.values())
    assert len(got[METADATA_TOPIC]) == 1
    for side, topic in enumerate((left, right)):
        raws = [raw for _, raw in got[topic]]
        assert len(raws) >= sent - RATE_HZ * LOSS_BOUND_S, f"{topic}: {len(raws)} of {sent} recovered"
        assert_sent_payloads(raws, side)  # seqs 0..k-1 in order: nothing in between lost
    meta = json.loads(str(np.load(npz)["metadata"]))
    assert meta["counts"]["messages"] == len(got[left]) + len(got[right])
    # byte for byte what the recorder had put on disk: for mcap as a third-party streaming reader
    # decodes the original up to its break, for sqlite3 its committed rows
    ours = [(t, lt, raw) for t, msgs in got.items() for lt, raw in msgs]
    on_disk = stream_read(next(bag.glob("*.mcap"))) if storage == "mcap" else original_rows(bag)
    assert sorted(on_disk) == sorted(ours)

    assert dataset_main([*args, "--repair"]) == 0  # a second run reuses the repaired copy
    assert "using the repaired copy" in capsys.readouterr().err


# --- a finished bag, cut or damaged on purpose ----------------------------------------------------


class Layout:
    """The intact mcap file as the mcap library sees it: chunks (start, end) and their messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data = path.read_bytes()
        with path.open("rb") as fh:
            index = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        chunks = [
            r for r in StreamReader(BytesIO(self.data), emit_chunks=True).records if isinstance(r, Chunk)
        ]
        assert len(chunks) == len(index) >= 6
        topics: dict[int, str] = {}
        self.chunks: list[tuple[ChunkIndex, list[tuple[str, int, bytes]]]] = []
        for ci, chunk in zip(index, chunks, strict=True):
            msgs = []
            for rec in breakup_chunk(chunk):
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    msgs.append((topics[rec.channel_id], rec.log_time, rec.data))
            self.chunks.append((ci, msgs))
        self.messages = [m for _, msgs in self.chunks for m in msgs]


@pytest.fixture(scope="module", params=["zstd", "none"])
def finished(request, tmp_path_factory) -> Layout:
    """A bag recorded by a real recorder (both hands, 90 Hz, chunks every 0.2 s), closed cleanly."""
    bag = tmp_path_factory.mktemp(f"finished_{request.param}") / "bag"
    record(bag, 2.0, "--flush-s", "0.2", "--compression", request.param, kill=False)
    assert needs_repair(bag) is None
    return Layout(next(bag.glob("*.mcap")))


def repaired_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    """Messages of a repaired bag read through its index and summary (the mcap seeking reader)."""
    out = []
    with next(bag.glob("*.mcap")).open("rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            out.append((channel.topic, message.log_time, message.data))
    assert len(bag_messages(bag)) >= 1  # rosbags opens it too
    return out


def damaged_copy(data: bytes, folder: Path) -> Path:
    bag = folder / "bag"
    bag.mkdir()
    (bag / "bag.mcap").write_bytes(data)
    return bag


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frac=st.floats(0.0, 1.0))
def test_cut_at_any_byte_recovers_every_complete_chunk(finished: Layout, frac: float):
    cut = int(frac * len(finished.data))
    complete = sum(len(m) for ci, m in finished.chunks if ci.chunk_start_offset + ci.chunk_length <= cut)
    started = sum(len(m) for ci, m in finished.chunks if ci.chunk_start_offset < cut)
    with tempfile.TemporaryDirectory() as tmp:
        bag = damaged_copy(finished.data[:cut], Path(tmp))
        try:
            report = repair_bag(bag)
        except BagRepairError as exc:  # only when not even the first chunk is on disk
            assert complete == 0 and re.search("no decodable|empty|not an MCAP", str(exc)), exc
            return
        got = repaired_messages(report.out)
    assert complete <= len(got) <= started
    assert got == finished.messages[: len(got)], (
        "recovered messages must be the original prefix, byte for byte"
    )
    assert report.messages == len(got)


@pytest.mark.parametrize("damage", ["payload", "length"])
def test_damaged_middle_chunk_recovers_the_chunks_around_it(finished: Layout, tmp_path, damage):
    k = len(finished.chunks) // 2
    ci, lost = finished.chunks[k]
    data = bytearray(finished.data)
    start = ci.chunk_start_offset
    if damage == "payload":  # the compressed records (zstd frame header / first record) overwritten
        at = start + 9 + 8 * 3 + 4 + 4 + len(ci.compression) + 8
        data[at : at + 256] = b"\xa5" * 256
    else:  # the chunk record's length field: the framing is gone, the scan must find the next chunk
        data[start + 1 : start + 9] = b"\xff" * 8
    report = repair_bag(damaged_copy(bytes(data), tmp_path))
    want = [m for i, (_, msgs) in enumerate(finished.chunks) if i != k for m in msgs]
    assert lost and repaired_messages(report.out) == want
    assert report.scan.bad_chunks + (report.scan.skipped_bytes > 0) == 1


def test_intact_bag_repairs_to_the_same_messages(finished: Layout, tmp_path):
    """The `ros2 bag reindex` case: storage intact, metadata.yaml gone: it comes back the same."""
    report = repair_bag(damaged_copy(finished.data, tmp_path))
    assert repaired_messages(report.out) == finished.messages and report.scan.complete

    def info(bag: Path) -> dict:
        return YAML(typ="safe").load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]

    old, new = info(finished.path.parent), info(report.out)
    for key in ("message_count", "starting_time", "duration", "storage_identifier", "version"):
        assert new[key] == old[key], key
    assert new["topics_with_message_count"] == old["topics_with_message_count"]  # types, hashes, QoS
    assert new["custom_data"]["apr_capture"] == old["custom_data"]["apr_capture"]
    assert json.loads(new["custom_data"]["apr_repair"])["messages"] == len(finished.messages)


# --- flush policy, CLI, metrics -------------------------------------------------------------------


def crashed_copy(sink: BagSink, dest: Path) -> Path:
    """What a crash leaves right now: the bag folder's files as they are on disk (no close)."""
    shutil.copytree(sink.path, dest)
    return dest


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sink_puts_messages_on_disk_within_flush_s(tmp_path, storage):
    sink = BagSink(tmp_path / "bag", storage=storage, compression="none", flush_s=1.0)
    sink.write_metadata_message(1)
    sink.flush()  # as the recorder does at start
    sink.add_topic("/apr/hands/right/skeleton", HAND_SKELETON)
    raws = [serialize_message(hand_seq_skeleton(1, i)) for i in range(20)]
    try:
        for i, raw in enumerate(raws):
            sink.write("/apr/hands/right/skeleton", raw, 1_000 + i)
        early = repair_bag(crashed_copy(sink, tmp_path / "early"))
        time.sleep(1.05)
        sink.tick()  # a stream that stopped still reaches the disk
        late = repair_bag(crashed_copy(sink, tmp_path / "late"))
    finally:
        sink.close()
    assert early.per_topic.get("/apr/hands/right/skeleton", 0) < 20  # not all on disk before flush_s
    assert late.per_topic["/apr/hands/right/skeleton"] == 20
    assert [r for _, r in bag_messages(late.out)["/apr/hands/right/skeleton"]] == raws
    if storage == "sqlite3":  # the finished file is a plain database again (WAL folded back)
        with closing(sqlite3.connect(next((tmp_path / "bag").glob("*.db3")))) as conn:
            assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"


def test_repair_cli(tmp_path, finished: Layout):
    bag = damaged_copy(finished.data[: len(finished.data) // 2], tmp_path)
    cmd = [sys.executable, "-m", "apr_capture.bag_repair", str(bag)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and re.search(r"recovered \d+ messages into .*bag\.repaired", proc.stdout)
    assert repair_main([str(bag)]) == 2  # the repaired copy exists: refuse to overwrite
    assert repair_main([str(bag), "--force"]) == 0
    assert repair_main([str(tmp_path / "bag.repaired")]) == 0  # a finished bag: nothing to do
    assert repair_main([str(tmp_path / "nope")]) == 2
    assert repair_main([str(bag), "--out", str(bag / "inside")]) == 2  # never write into the original
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "empty.mcap").write_bytes(b"")
    assert repair_main([str(empty)]) == 2


def test_metrics_names_the_repair_and_repairs(tmp_path, capsys):
    """apr_learning.eval.metrics on a crashed capture (default hand topics, written by the real sink)."""
    sink = BagSink(tmp_path / "rec", flush_s=0.05)
    sink.write_metadata_message(1)
    for side, topic in enumerate(("/apr/hands/left/skeleton", "/apr/hands/right/skeleton")):
        sink.add_topic(topic, HAND_SKELETON)
        for i in range(150):
            sink.write(topic, serialize_message(hand_seq_skeleton(side, i)), 1_000 + i)
    sink.flush()
    bag = crashed_copy(sink, tmp_path / "crashed")
    sink.close()
    with pytest.raises(BagNeedsRepairError, match="bag_repair"):
        read_hand_streams(bag)
    assert metrics_main([str(bag)]) == 2
    assert "python -m apr_capture.bag_repair" in capsys.readouterr().err
    assert metrics_main([str(bag), "--repair"]) == 0
    out = capsys.readouterr()
    assert "recovered 301 messages" in out.err
    doc = json.loads(out.out)
    assert doc["kind"] == "bag" and doc["metrics"]["right_num_samples"] > 0
