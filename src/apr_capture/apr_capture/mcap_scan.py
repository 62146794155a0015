"""Salvage-read an MCAP file that may be cut short or damaged: every record that still decodes.

A streaming pass over the top-level records (no index or footer needed). Chunks are decompressed
and their schema / channel / message records yielded in file order. A chunk that fails to
decompress, or whose records do not parse, is skipped whole; when a record's framing itself is
broken the scan steps forward to the next byte offset where a self-consistent chunk record starts.
A chunk cut by the end of the file yields the complete records of its readable prefix.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

try:  # Python >= 3.14, else the backport rosbags itself depends on
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the interpreter
    from backports import zstd

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
KNOWN_OPS = frozenset(range(0x01, 0x10))
COMPRESSIONS = ("", "zstd", "lz4")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, uncompressed crc, len(compression)


class McapScanError(ValueError):
    """The file is not an MCAP file at all (no MCAP magic at its start)."""


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


Record = Schema | Channel | Message


@dataclass
class ScanReport:
    """What the scan found: ``complete`` means header to closing magic were all intact."""

    file_bytes: int = 0
    chunks: int = 0  # chunks decoded whole
    partial_chunks: int = 0  # a chunk cut by the end of the file, read up to the cut
    bad_chunks: int = 0  # chunks that did not decode (skipped)
    skipped_bytes: int = 0  # damaged bytes stepped over to reach the next chunk
    truncated: bool = False  # the file ends inside a record / before its footer
    complete: bool = False
    compression: str = ""  # the chunk compression seen ('' = none)


class _Cursor:
    """Little-endian field reader over one record body; IndexError/struct.error when it runs out."""

    def __init__(self, buf: bytes | memoryview) -> None:
        self.buf, self.pos = buf, 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.buf):
            raise IndexError("record field runs past the record")
        out = bytes(self.buf[self.pos : self.pos + n])
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")


def _parse(op: int, body: bytes | memoryview) -> Record | None:
    """A schema, channel or message record (None for other opcodes). Raises on malformed bodies."""
    c = _Cursor(body)
    if op == OP_SCHEMA:
        rec: Record = Schema(c.u16(), c.string(), c.string(), c.take(c.u32()))
    elif op == OP_CHANNEL:
        cid, sid, topic, enc = c.u16(), c.u16(), c.string(), c.string()
        meta, m = {}, _Cursor(c.take(c.u32()))
        while m.pos < len(m.buf):
            key = m.string()
            meta[key] = m.string()
        rec = Channel(cid, sid, topic, enc, meta)
    elif op == OP_MESSAGE:
        cid, seq, log_time, pub_time = c.u16(), c.u32(), c.u64(), c.u64()
        return Message(cid, seq, log_time, pub_time, bytes(body[c.pos :]))
    else:
        return None
    if c.pos != len(body):
        raise ValueError(f"record 0x{op:02x} has {len(body) - c.pos} trailing bytes")
    return rec


def _chunk_fields(body: bytes | memoryview, length: int) -> tuple[int, str, int, int] | None:
    """(uncompressed size, compression, crc, offset of the compressed records) of a chunk record of
    declared ``length`` whose fixed fields are self-consistent; None otherwise."""
    if len(body) < _CHUNK_HEAD.size + 8:
        return None
    start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body)
    if clen > 8 or start > end or len(body) < _CHUNK_HEAD.size + clen + 8:
        return None
    try:
        comp = bytes(body[_CHUNK_HEAD.size : _CHUNK_HEAD.size + clen]).decode("ascii")
    except UnicodeDecodeError:
        return None
    rlen = struct.unpack_from("<Q", body, _CHUNK_HEAD.size + clen)[0]
    at = _CHUNK_HEAD.size + clen + 8
    if comp not in COMPRESSIONS or at + rlen != length or usize > 1 << 34:
        return None
    return usize, comp, crc, at


def _decompress(data: bytes | memoryview, comp: str, usize: int, whole: bool) -> bytes:
    """The chunk's records; for a cut chunk (``whole`` False) the longest decodable prefix."""
    if comp == "":
        out = bytes(data)
    elif comp == "zstd":
        out = zstd.ZstdDecompressor().decompress(bytes(data))
    else:
        from lz4.frame import decompress as lz4_decompress

        out = lz4_decompress(bytes(data))
    if whole and len(out) != usize:
        raise ValueError(f"chunk decompressed to {len(out)} bytes, its header says {usize}")
    return out


def _records(buf: bytes, whole: bool) -> list[Record]:
    """Parse a chunk's records; a cut chunk stops at its last complete record."""
    out: list[Record] = []
    pos = 0
    while pos < len(buf):
        if len(buf) - pos < 9:
            if whole:
                raise ValueError("chunk ends inside a record header")
            break
        op, length = buf[pos], struct.unpack_from("<Q", buf, pos + 1)[0]
        end = pos + 9 + length
        if end > len(buf):
            if whole:
                raise ValueError("chunk record runs past the chunk")
            break
        if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            raise ValueError(f"opcode 0x{op:02x} inside a chunk")
        rec = _parse(op, memoryview(buf)[pos + 9 : end])
        assert rec is not None
        out.append(rec)
        pos = end
    return out


def _resync(data: bytes, pos: int, n: int) -> int:
    """Offset of the next self-consistent chunk record at or after ``pos`` (``n`` if none). Its
    length, compression name and records length must agree: random bytes almost never do."""
    while (pos := data.find(b"\x06", pos)) != -1 and pos + 9 <= n:
        length = struct.unpack_from("<Q", data, pos + 1)[0]
        if length < 1 << 40 and _chunk_fields(data[pos + 9 : pos + 9 + 64], length) is not None:
            return pos
        pos += 1
    return n


def _plausible(op: int, data: bytes, pos: int, length: int) -> bool:
    """Cheap framing check of a non-chunk record (a message index's length follows from its body)."""
    if op == 0x07:
        if length < 6:
            return False
        records_len = struct.unpack_from("<I", data, pos + 11)[0]
        return length == 6 + records_len and records_len % 16 == 0
    return True


def scan(data: bytes, report: ScanReport | None = None) -> Iterator[Record]:
    """Every decodable schema, channel and message record of the MCAP bytes ``data`` (bytes or an
    mmap), in file order. Fills ``report`` as it goes. Raises McapScanError when ``data`` is not
    MCAP at all."""
    report = report if report is not None else ScanReport()
    n = report.file_bytes = len(data)
    if bytes(data[: len(MAGIC)]) != MAGIC:
        raise McapScanError("not an MCAP file: it does not start with the MCAP magic bytes")
    view = memoryview(data)
    pos = len(MAGIC)
    while pos < n:
        if n - pos < 9:
            break
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        end = pos + 9 + length
        fields = _chunk_fields(view[pos + 9 : pos + 9 + 64], length) if op == OP_CHUNK else None
        framed = fields is not None if op == OP_CHUNK else op in KNOWN_OPS and end <= n
        if not framed or (op != OP_CHUNK and not _plausible(op, data, pos, length)):
            nxt = _resync(data, pos + 1, n)  # broken framing: step to the next chunk
            if nxt == n:
                break
            report.skipped_bytes += nxt - pos
            pos = nxt
            continue
        if fields is not None:
            usize, comp, crc, at = fields
            whole = end <= n
            report.compression = comp or report.compression
            try:
                buf = _decompress(view[pos + 9 + at : min(end, n)], comp, usize, whole)
                if whole and crc and zlib.crc32(buf) != crc:
                    raise ValueError("chunk CRC mismatch")
                recs = _records(buf, whole)
            except Exception:  # noqa: BLE001 - any decoder error means this chunk is damaged
                report.bad_chunks += whole
                recs = []
            if whole:
                report.chunks += bool(recs)
            elif recs:
                report.partial_chunks += 1
            yield from recs
            if not whole:
                break
            pos = end
            continue
        if op == OP_FOOTER:
            report.complete = end + len(MAGIC) == n and bytes(data[end:n]) == MAGIC
            break
        try:
            rec = _parse(op, view[pos + 9 : end])
        except (IndexError, ValueError, struct.error):
            nxt = _resync(data, pos + 1, n)
            report.skipped_bytes += nxt - pos
            pos = nxt
            continue
        if rec is not None:
            yield rec
        pos = end
    report.truncated = not report.complete
