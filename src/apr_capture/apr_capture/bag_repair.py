"""bag_repair: turn an interrupted or damaged recording into a finished, readable rosbag2 bag.

    python -m apr_capture.bag_repair BAG [--out DIR] [--force]      (console script: bag_repair)

Like ``ros2 bag reindex``, plus salvage: reads BAG's storage file (``.mcap`` or ``.db3`` with its
WAL) without modifying it, keeps every message that still decodes (complete MCAP chunks before a
cut, the chunks on both sides of a damaged one, committed sqlite3 transactions), and writes a new
bag, by default ``BAG.repaired``, with a rebuilt ``metadata.yaml``. Payloads and log times are
copied byte for byte; the capture metadata comes back from the ``/apr/capture/metadata`` message.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import mmap
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

from .bag_sink import METADATA_KEY, METADATA_TOPIC
from .bag_types import typestore
from .errors import BagRepairError
from .mcap_scan import MAGIC, Channel, McapScanError, Message, Record, ScanReport, Schema, scan
from .sqlite_scan import SqliteReport, scan_db3

REPAIR_KEY = "apr_repair"
SUFFIX = ".repaired"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


@dataclass
class RepairReport:
    """What a repair read and wrote. ``messages`` counts every message in the repaired bag."""

    bag: Path
    source: Path
    out: Path
    storage: str
    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    undecodable: int = 0  # complete message records whose payload does not deserialize
    orphaned: int = 0  # messages of a channel whose definition was lost with a damaged chunk
    scan: ScanReport | SqliteReport | None = None
    reused: bool = False

    def summary(self) -> str:
        topics = ", ".join(f"{t} {n}" for t, n in self.per_topic.items())
        if self.reused:
            return f"{self.bag}: using the repaired copy {self.out} ({self.messages} messages: {topics})"
        s = self.scan
        parts = [f"{self.bag}: recovered {self.messages} messages into {self.out} ({topics})"]
        if isinstance(s, ScanReport):
            parts.append(f"{s.chunks} complete chunk(s), {s.partial_chunks} cut chunk read in part")
            if s.bad_chunks or s.skipped_bytes:
                parts.append(f"{s.bad_chunks} damaged chunk(s) and {s.skipped_bytes} damaged bytes skipped")
            parts.append("file intact" if s.complete else f"no footer: the file ends at byte {s.file_bytes}")
        elif isinstance(s, SqliteReport):
            parts.append(f"sqlite3 integrity {s.integrity!r}, {s.unreadable_rows} unreadable row(s)")
        if self.undecodable or self.orphaned:
            parts.append(f"{self.undecodable} undecodable and {self.orphaned} orphaned message(s) dropped")
        return "; ".join(parts)


def storage_file(bag: Path | str) -> Path:
    """The one .mcap / .db3 file of a bag directory (or the file itself when given one)."""
    bag = Path(bag)
    if bag.is_file():
        if bag.suffix not in STORAGE_SUFFIXES:
            raise BagRepairError(f"{bag}: not a bag storage file (.mcap or .db3); pass the bag directory")
        return bag
    if not bag.is_dir():
        raise BagRepairError(f"{bag}: no such bag directory")
    files = sorted(p for p in bag.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
    if len(files) != 1:
        found = [p.name for p in files] or "none"
        raise BagRepairError(f"{bag}: expected exactly one .mcap or .db3 storage file, found {found}")
    return files[0]


def needs_repair(bag: Path | str) -> str | None:
    """Why ``bag`` is an unfinished recording (None for a finished one, or for no bag at all)."""
    bag = Path(bag)
    directory = bag.parent if bag.is_file() else bag
    try:
        store = storage_file(bag)
    except BagRepairError:
        return None
    if not (directory / "metadata.yaml").is_file():
        return "no metadata.yaml (the recording did not finish: crash, kill or power cut)"
    if store.suffix == ".mcap":
        with store.open("rb") as fh:
            head = fh.read(len(MAGIC))
            fh.seek(max(0, store.stat().st_size - len(MAGIC)))
            tail = fh.read(len(MAGIC))
        if head != MAGIC or tail != MAGIC or store.stat().st_size < 2 * len(MAGIC):
            return "the mcap file ends without its footer (cut short)"
    elif (wal := store.with_name(store.name + "-wal")).is_file() and wal.stat().st_size:
        return "the sqlite3 file has an uncheckpointed WAL (the recording did not finish)"
    return None


def repaired_path(bag: Path | str) -> Path:
    """Where ``bag``'s repaired copy goes by default: ``BAG.repaired`` beside it."""
    bag = Path(bag)
    directory = bag.parent if bag.is_file() else bag
    return directory.with_name(directory.name + SUFFIX)


def _digest(source: Path) -> str:
    h = hashlib.sha256()
    for path in (source, source.with_name(source.name + "-wal")):
        if path.is_file():
            with path.open("rb") as fh:
                while block := fh.read(1 << 20):
                    h.update(block)
    return "sha256:" + h.hexdigest()


def _existing(out: Path) -> dict | None:
    """The apr_repair record of an earlier repaired bag at ``out`` (None if it is not one)."""
    try:
        meta = YAML(typ="safe").load((out / "metadata.yaml").read_text())
        return json.loads(meta["rosbag2_bagfile_information"]["custom_data"][REPAIR_KEY])
    except (OSError, KeyError, TypeError, ValueError):
        return None


class _Types:
    """Message types from the bag's own schemas (falling back to Jazzy + apr_msgs)."""

    def __init__(self) -> None:
        self.stores: dict[str, Typestore] = {}

    def add(self, schema: Schema) -> None:
        if schema.name in self.stores:
            return
        text = schema.data.decode("utf-8", "replace")
        if not text.strip():
            if schema.name in typestore().fielddefs:
                self.stores[schema.name] = typestore()
            return
        store = get_typestore(Stores.EMPTY)
        try:
            parsed = get_types_from_idl(text) if schema.encoding == "ros2idl" else None
            store.register(parsed or get_types_from_msg(text, schema.name))
            store.hash_rihs01(schema.name)
        except Exception:  # noqa: BLE001 - an unparsable definition: the topic cannot be decoded
            if schema.name in typestore().fielddefs:
                self.stores[schema.name] = typestore()
            return
        self.stores[schema.name] = store


def _records(source: Path, report: ScanReport | SqliteReport) -> Iterator[Record]:
    if source.suffix == ".db3":
        yield from scan_db3(source, report)  # type: ignore[arg-type]
        return
    with source.open("rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            raise BagRepairError(f"{source}: the file is empty: nothing was recorded to disk")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            try:
                yield from scan(data, report)  # type: ignore[arg-type]
            except McapScanError as exc:
                raise BagRepairError(f"{source}: {exc}; nothing to recover") from None


def _write(records: Iterator[Record], writer: Writer, rep: RepairReport) -> None:
    types = _Types()
    schemas: dict[int, Schema] = {}
    conns: dict[int, object] = {}
    msgtypes: dict[int, str] = {}
    for rec in records:
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
            types.add(rec)
        elif isinstance(rec, Channel):
            schema = schemas.get(rec.schema_id)
            if rec.id in conns or schema is None or schema.name not in types.stores:
                continue
            store = types.stores[schema.name]
            msgdef = schema.data.decode() if schema.data.strip() else None
            conns[rec.id] = writer.add_connection(
                rec.topic,
                schema.name,
                typestore=store,
                msgdef=msgdef,
                rihs01=store.hash_rihs01(schema.name) if msgdef else None,
                serialization_format=rec.message_encoding,
                offered_qos_profiles=parse_qos(rec.metadata.get("offered_qos_profiles", "")),
            )
            msgtypes[rec.id] = schema.name
            rep.per_topic.setdefault(rec.topic, 0)
        elif isinstance(rec, Message):
            conn = conns.get(rec.channel_id)
            if conn is None:
                rep.orphaned += 1
                continue
            msgtype = msgtypes[rec.channel_id]
            try:
                msg = types.stores[msgtype].deserialize_cdr(rec.data, msgtype)
            except Exception:  # noqa: BLE001 - rosbags raises several types for bad CDR
                rep.undecodable += 1
                continue
            if conn.topic == METADATA_TOPIC and METADATA_KEY not in writer.custom_data:
                writer.set_custom_data(METADATA_KEY, str(msg.data))
            writer.write(conn, rec.log_time, rec.data)
            rep.messages += 1
            rep.per_topic[conn.topic] += 1


def repair_bag(
    bag: Path | str, out: Path | str | None = None, *, force: bool = False, reuse: bool = False
) -> RepairReport:
    """Write the repaired copy of ``bag`` to ``out`` (default ``BAG.repaired``) and report on it.

    ``reuse``: an existing repaired copy made from the same bytes is returned as is. ``force``:
    an existing repaired copy (only one made by this tool) is replaced. The original is only read.
    """
    bag = Path(bag)
    source = storage_file(bag)
    out = Path(out) if out is not None else repaired_path(bag)
    original = source.parent.resolve()
    if out.resolve() == original or original in out.resolve().parents:
        raise BagRepairError(f"{out}: the output must be outside the original bag; pick another --out")
    storage = STORAGE_SUFFIXES[source.suffix]
    rep = RepairReport(bag, source, out, storage)
    digest = _digest(source)
    if out.exists():
        old = _existing(out)
        if reuse and old is not None and old.get("source_sha256") == digest:
            rep.reused, rep.messages, rep.per_topic = True, old["messages"], old["per_topic"]
            return rep
        if not force or old is None:
            what = "a repaired copy of other bytes" if old else "not a repaired bag"
            raise BagRepairError(
                f"{out} already exists ({what}); delete it, pass --force to replace a repaired copy, "
                "or choose --out"
            )
    if not out.parent.is_dir() or not os.access(out.parent, os.W_OK):
        raise BagRepairError(f"cannot write in {out.parent}: choose a writable --out")
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    rep.scan = SqliteReport() if storage == "sqlite3" else ScanReport()
    records = _records(source, rep.scan)
    try:
        first = next(records, None)  # scanned up to the first chunk: its compression is known now
        writer = Writer(tmp / out.name, version=9, storage_plugin=StoragePlugin[storage.upper()])
        if rep.scan.compression:  # the original's chunks were compressed: so are the repaired ones
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
        try:
            if first is not None:
                _write(_chain(first, records), writer, rep)
            if rep.messages == 0:
                raise BagRepairError(f"{source}: no decodable message in it ({rep.summary()})")
            record = {"source": str(source), "source_sha256": digest, "messages": rep.messages}
            record |= {"per_topic": rep.per_topic, "undecodable": rep.undecodable, "orphaned": rep.orphaned}
            record["scan"] = asdict(rep.scan)
            writer.set_custom_data(REPAIR_KEY, json.dumps(record, sort_keys=True))
            writer.close()
        except BaseException:
            if writer.storage is not None:
                writer.abort()
            raise
        if out.exists():
            shutil.rmtree(out)  # force: the old repaired copy (checked above)
        (tmp / out.name).rename(out)
    except OSError as exc:
        raise BagRepairError(f"cannot write the repaired bag {out}: {exc.strerror or exc}") from None
    finally:
        records.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return rep


def _chain(first: Record, rest: Iterator[Record]) -> Iterator[Record]:
    yield first
    yield from rest


def readable(bag: Path | str, repair: bool, log: Callable[[str], None] | None = None) -> Path:
    """The bag to read for ``bag``: itself when it is finished; else (``repair``) its repaired copy,
    made or reused, with ``log`` told what was recovered; else a BagRepairError naming the fix."""
    reason = needs_repair(bag)
    if reason is None:
        return Path(bag)
    if not repair:
        raise BagRepairError(
            f"{bag}: {reason}: an interrupted recording. Recover what is on disk with "
            f"`python -m apr_capture.bag_repair {bag}` (writes {repaired_path(bag)}) and read that, "
            "or pass --repair"
        )
    rep = repair_bag(bag, reuse=True)
    (log or _stderr)(rep.summary())
    return rep.out


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """CLI: ``bag_repair BAG [--out DIR] [--force]``; exit 0 repaired or nothing to do, 2 error."""
    ap = argparse.ArgumentParser(prog="bag_repair", description=__doc__.splitlines()[0])
    ap.add_argument("bag", type=Path, help="the bag directory (or its .mcap / .db3 file)")
    ap.add_argument("--out", type=Path, default=None, help="repaired bag to create [BAG.repaired]")
    ap.add_argument("--force", action="store_true", help="replace an earlier repaired copy at --out")
    ap.add_argument("--always", action="store_true", help="rewrite even a bag that looks finished")
    args = ap.parse_args(argv)
    try:
        reason = needs_repair(args.bag)
        storage_file(args.bag)
        if reason is None and not args.always:
            print(f"{args.bag}: a finished bag (metadata.yaml, intact storage file): nothing to repair")
            return 0
        rep = repair_bag(args.bag, args.out, force=args.force)
    except BagRepairError as exc:
        print(f"bag_repair: error: {exc}", file=sys.stderr)
        return 2
    print(rep.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
