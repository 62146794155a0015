"""Writing rosbag2 bags (mcap or sqlite3) with rosbags: exact CDR bytes, metadata, clear errors."""

from __future__ import annotations

import errno
import json
import os
import time
from pathlib import Path

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from apr_hand import topics

from . import durable
from .bag_types import STRING, typestore
from .errors import RecorderError

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
FLUSH_S = 0.5  # default crash-loss bound: written messages reach the disk at least this often
METADATA_TOPIC = topics.absolute(topics.CAPTURE_METADATA)
METADATA_KEY = "apr_capture"


def _os_error(exc: OSError, path: Path) -> RecorderError:
    if exc.errno == errno.ENOSPC:
        return RecorderError(f"disk full while writing {path}: free space or record to another --out")
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return RecorderError(f"cannot write {path}: permission denied / read-only; choose a writable --out")
    return RecorderError(f"cannot write {path}: {exc.strerror or exc}; choose another --out")


def check_output(path: Path) -> None:
    """Refuse to overwrite, and fail early with the fix when the bag cannot be created."""
    if path.exists():
        raise RecorderError(f"{path} already exists; refusing to overwrite (pick a new --out or delete it)")
    parent = path.parent
    if not parent.is_dir():
        raise RecorderError(f"parent {parent} does not exist or is not a directory; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RecorderError(f"cannot write in {parent}: permission denied; choose a writable --out")


class BagSink:
    """A rosbag2 bag open for writing. ``metadata`` (JSON-able) goes into the bag twice: as
    ``custom_data['apr_capture']`` in metadata.yaml, and as the first message of the latched-style
    ``/apr/capture/metadata`` std_msgs/String topic (so plain mcap readers see it too).

    Crash safety: what was written is flushed to disk (a complete MCAP chunk, or a committed
    sqlite3 WAL transaction, then fsync) at least every ``flush_s`` seconds, checked on every
    ``write`` and ``tick``: a killed recorder loses at most the last ``flush_s`` of messages, and
    ``python -m apr_capture.bag_repair`` turns what is on disk into a readable bag."""

    def __init__(
        self,
        path: Path | str,
        storage: str = "mcap",
        compression: str = "zstd",
        metadata=None,
        flush_s: float = FLUSH_S,
    ):
        self.path = Path(path)
        if not flush_s > 0:
            raise RecorderError(f"flush_s must be > 0 s (the crash-loss bound), got {flush_s!r}")
        self.flush_s = float(flush_s)
        if storage not in STORAGES:
            raise RecorderError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if compression not in ("zstd", "none"):
            raise RecorderError(f"compression must be 'zstd' or 'none', got {compression!r}")
        check_output(self.path)
        self.store = typestore()
        self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        if compression == "zstd" and storage == "mcap":
            # Standard MCAP chunk compression: every MCAP reader decodes it transparently.
            self.writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.connections: dict[str, object] = {}
        self.count = 0
        self.metadata = dict(metadata or {})
        try:
            self.writer.open()
        except (OSError, WriterError) as exc:
            cause = exc if isinstance(exc, OSError) else exc.__cause__
            if isinstance(cause, OSError):
                raise _os_error(cause, self.path) from None
            raise RecorderError(f"cannot create bag {self.path}: {exc}") from None
        try:
            durable.prepare(self.writer.storage)
        except OSError as exc:
            raise _os_error(exc, self.path) from None
        self.flushes = 0
        self._last_flush = time.monotonic()
        self.writer.set_custom_data(METADATA_KEY, json.dumps(self.metadata, sort_keys=True))

    def add_topic(self, topic: str, msgtype: str) -> None:
        if topic in self.connections:
            return
        if msgtype not in self.store.fielddefs:
            raise RecorderError(f"{topic}: type {msgtype} is unknown to apr_capture.bag_types.typestore()")
        self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.store)

    def write_metadata_message(self, t_ns: int) -> None:
        msg = self.store.types[STRING](data=json.dumps(self.metadata, sort_keys=True))
        self.add_topic(METADATA_TOPIC, STRING)
        self.write(METADATA_TOPIC, self.store.serialize_cdr(msg, STRING), t_ns, count=False)

    def write(self, topic: str, data: bytes, t_ns: int, count: bool = True) -> None:
        try:
            self.writer.write(self.connections[topic], t_ns, data)
        except OSError as exc:
            raise _os_error(exc, self.path) from None
        self.count += count
        self.tick()

    def tick(self) -> None:
        """Flush if the oldest unflushed message may be ``flush_s`` old (call it periodically too,
        so a stream that stops still reaches the disk)."""
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Put every message written so far on disk now."""
        try:
            self.flushes += durable.flush(self.writer.storage)
        except OSError as exc:
            raise _os_error(exc, self.path) from None
        self._last_flush = time.monotonic()

    def close(self) -> None:
        try:
            durable.finish(self.writer.storage)
            self.writer.close()
        except OSError as exc:
            raise _os_error(exc, self.path) from None
