"""Crash safety for rosbags' storage writers: put what was written on disk, now (mcap and sqlite3).

rosbags (pinned in requirements.txt) closes an MCAP chunk only once it holds 1 MiB and commits
its sqlite3 transaction only when the bag is closed, so a killed recorder loses up to a minute
of data. ``flush`` ends the open chunk / commits the transaction and fsyncs the file, so a crash
after it loses nothing written before it. These helpers reach into rosbags' writer objects; a
rosbags upgrade that renames them fails loudly here (``DurabilityError``), never silently.
"""

from __future__ import annotations

import os
from pathlib import Path

from apr_hand.atomic_file import fsync_dir
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer

from .errors import RecorderError


class DurabilityError(RecorderError):
    """The storage writer is not one whose internals this module knows (rosbags changed)."""


def prepare(storage: object) -> None:
    """Make a freshly opened storage writer crash-safe: sqlite3 goes to WAL mode with fsync at
    every commit; the new directory entries (bag folder, storage file) are fsynced so that they
    survive a power cut too."""
    if isinstance(storage, Sqlite3Writer):
        storage.conn.commit()
        mode = storage.conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode != "wal":
            raise DurabilityError(f"{storage.path}: sqlite3 refused WAL mode (got {mode!r}); record as mcap")
        storage.conn.execute("PRAGMA synchronous=FULL")
    elif not isinstance(storage, McapWriter):
        raise DurabilityError(f"unknown rosbags storage writer {type(storage).__name__}; pin rosbags==0.11.9")
    bag = Path(storage.path).parent
    fsync_dir(bag)
    fsync_dir(bag.parent)


def pending(storage: object) -> bool:
    """True when messages were written that a crash would lose (not yet flushed)."""
    if isinstance(storage, McapWriter):
        return bool(storage.chunk.msgs)
    if isinstance(storage, Sqlite3Writer):
        return storage.conn.in_transaction
    raise DurabilityError(f"unknown rosbags storage writer {type(storage).__name__}; pin rosbags==0.11.9")


def flush(storage: object) -> bool:
    """End the open MCAP chunk (a complete, indexed chunk record on disk) or commit the sqlite3
    transaction, then fsync. Returns False when there was nothing to flush."""
    if not pending(storage):
        return False
    if isinstance(storage, McapWriter):
        storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())
    else:
        storage.conn.commit()  # WAL + synchronous=FULL: the commit is on disk when this returns
    return True


def finish(storage: object) -> None:
    """Before rosbags closes a sqlite3 bag: checkpoint the WAL into the .db3 and leave WAL mode, so
    the finished file is a plain sqlite3 database (rosbags' reader opens it immutable, ignoring WALs)."""
    if isinstance(storage, Sqlite3Writer):
        storage.conn.commit()
        storage.conn.execute("PRAGMA journal_mode=DELETE")
