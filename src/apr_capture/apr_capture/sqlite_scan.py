"""Salvage-read a rosbag2 sqlite3 storage file (and its WAL) as the schema/channel/message records
of ``mcap_scan``, without touching the original: the database is read from a private copy.

A recorder killed while recording in WAL mode leaves ``X.db3`` plus ``X.db3-wal``: the committed
transactions live in the WAL until a checkpoint. Opening the copy replays them (sqlite's own crash
recovery); rows that cannot be read (a damaged page) are skipped and counted.
"""

from __future__ import annotations

import shutil
import sqlite3
import tempfile
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

from .mcap_scan import Channel, Message, Record, Schema

BATCH = 2000


@dataclass
class SqliteReport:
    """``integrity`` is sqlite's quick_check verdict ("ok" for an undamaged database)."""

    file_bytes: int = 0
    wal_bytes: int = 0
    integrity: str = ""
    unreadable_rows: int = 0
    compression: str = ""  # never set: rosbags' sqlite3 storage has no compression
    complete: bool = False  # the bag's own metadata row is there (rosbags writes it on close)


def _rows(conn: sqlite3.Connection, report: SqliteReport) -> Iterator[tuple[int, int, int, bytes]]:
    """(id, topic_id, timestamp, data) of every readable message row, in id order."""
    last = -1
    top = conn.execute("SELECT max(id) FROM messages").fetchone()[0] or -1
    while last < top:
        try:
            rows = conn.execute(
                "SELECT id, topic_id, timestamp, data FROM messages WHERE id > ? ORDER BY id LIMIT ?",
                (last, BATCH),
            ).fetchall()
        except sqlite3.DatabaseError:
            rows = []
            for rid in range(last + 1, min(top, last + BATCH) + 1):  # row by row past the damage
                try:
                    rows += conn.execute(
                        "SELECT id, topic_id, timestamp, data FROM messages WHERE id = ?", (rid,)
                    ).fetchall()
                except sqlite3.DatabaseError:
                    report.unreadable_rows += 1
            last = min(top, last + BATCH)
            yield from rows
            continue
        if not rows:
            return
        yield from rows
        last = rows[-1][0]


def scan_db3(db3: Path, report: SqliteReport | None = None) -> Iterator[Record]:
    """Schemas (message_definitions), channels (topics) and messages of ``db3`` in id order."""
    report = report if report is not None else SqliteReport()
    wal = db3.with_name(db3.name + "-wal")
    report.file_bytes = db3.stat().st_size
    report.wal_bytes = wal.stat().st_size if wal.is_file() else 0
    with tempfile.TemporaryDirectory(prefix="apr-repair-") as tmp:
        copy = Path(tmp) / db3.name
        shutil.copyfile(db3, copy)
        if wal.is_file():
            shutil.copyfile(wal, copy.with_name(copy.name + "-wal"))
        with closing(sqlite3.connect(copy)) as conn:
            conn.text_factory = str
            try:
                report.integrity = str(conn.execute("PRAGMA quick_check").fetchone()[0])
            except sqlite3.DatabaseError as exc:
                report.integrity = str(exc)
            report.complete = bool(conn.execute("SELECT count(*) FROM metadata").fetchone()[0])
            schema_ids: dict[str, int] = {}
            for sid, name, enc, text in conn.execute(
                "SELECT id, topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                schema_ids[name] = sid
                yield Schema(sid, name, enc, text.encode())
            for cid, topic, msgtype, fmt, qos in conn.execute(
                "SELECT id, name, type, serialization_format, offered_qos_profiles FROM topics ORDER BY id"
            ):
                if msgtype not in schema_ids:  # no stored definition: the reader's typestore must know it
                    schema_ids[msgtype] = -len(schema_ids) - 1
                    yield Schema(schema_ids[msgtype], msgtype, "", b"")
                yield Channel(cid, schema_ids[msgtype], topic, fmt, {"offered_qos_profiles": qos})
            for n, (_, cid, stamp, data) in enumerate(_rows(conn, report)):
                yield Message(cid, n, stamp, stamp, bytes(data))
