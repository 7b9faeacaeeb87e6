"""Low-level MCAP access: an index of message positions built without decoding payloads.

This module reads the MCAP container itself (https://mcap.dev/spec) so that every failure can
be reported with the file and the byte position of the damage. It never holds more than a few
decompressed chunks in memory: the index keeps, per channel, only ``(log_time, chunk, offset)``
for each message (24 bytes per message).

Two ways to build the index, with the same result:

* **summary**: footer → summary section (schemas, channels, chunk indexes, metadata indexes) →
  the message-index records that follow each chunk. No chunk is decompressed.
* **scan**: a linear pass over the data section's record headers, used when the footer or
  summary is missing or damaged (truncated files). Chunks without message indexes are
  decompressed once to list their messages. The scan stops at the first damaged record and
  remembers where (:attr:`McapIndex.damage`); everything before it stays readable.
"""

from __future__ import annotations

import os
import struct
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

from memix_stream.errors import StreamCorruptError, StreamFormatError

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
OPCODE_NAMES = {
    1: "Header", 2: "Footer", 3: "Schema", 4: "Channel", 5: "Message", 6: "Chunk",
    7: "MessageIndex", 8: "ChunkIndex", 9: "Attachment", 10: "AttachmentIndex",
    11: "Statistics", 12: "Metadata", 13: "MetadataIndex", 14: "SummaryOffset", 15: "DataEnd",
}  # fmt: skip
_FOOTER_LEN = 1 + 8 + 20


class _Malformed(Exception):
    """Internal: a record's fields run past its end."""


class _Buf:
    """Little-endian field reader over one record body (bounds-checked)."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes | memoryview, pos: int = 0, end: int | None = None):
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise _Malformed(f"field of {n} bytes at body offset {p} runs past the record end")
        self.pos = p + n
        return p

    def u16(self) -> int:
        return struct.unpack_from("<H", self.data, self._take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.data, self._take(4))[0]

    def u64(self) -> int:
        return struct.unpack_from("<Q", self.data, self._take(8))[0]

    def raw(self, n: int) -> bytes:
        p = self._take(n)
        return bytes(self.data[p : p + n])

    def string(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _Malformed(f"string is not UTF-8 ({exc})") from None

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        sub = _Buf(self.data, self._take(n), self.pos)
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            k = sub.string()
            out[k] = sub.string()
        return out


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
class ChunkInfo:
    """Where one chunk's compressed records lie in the file."""

    offset: int  # file offset of the Chunk record's opcode byte
    data_offset: int  # file offset of the compressed records
    compressed_size: int
    uncompressed_size: int
    uncompressed_crc: int  # 0 = not recorded
    compression: str  # "", "zstd" or "lz4"
    start_time: int = 0  # message_start_time of the chunk header
    end_time: int = 2**64 - 1


@dataclass
class MessageRefs:
    """Positions of one channel's messages, sorted by log time (ties keep file order).

    ``chunk[i] == -1`` means the message sits directly in the data section at file offset
    ``offset[i]``; otherwise ``offset[i]`` is its offset inside chunk ``chunk[i]``'s records.
    """

    log_time: np.ndarray  # int64 ns
    chunk: np.ndarray  # int32
    offset: np.ndarray  # int64

    def __len__(self) -> int:
        return len(self.log_time)


@dataclass(frozen=True)
class Damage:
    position: int
    reason: str


@dataclass(frozen=True)
class RawMessage:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes | memoryview


@dataclass
class McapIndex:
    path: str
    size: int
    profile: str = ""
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkInfo] = field(default_factory=list)
    messages: dict[int, MessageRefs] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    damage: Damage | None = None
    used_summary: bool = False
    problems: list[str] = field(default_factory=list)  # non-fatal damage (e.g. metadata)


def _record_at(data: bytes | memoryview, pos: int, limit: int) -> tuple[int, int, int]:
    """(opcode, body_start, body_end) of the record at ``pos``; raises _Malformed."""
    if pos + 9 > limit:
        raise _Malformed(f"record header at {pos} runs past the end ({limit})")
    op, n = struct.unpack_from("<BQ", data, pos)
    if pos + 9 + n > limit:
        raise _Malformed(
            f"{OPCODE_NAMES.get(op, f'opcode 0x{op:02x}')} record at {pos} claims {n} bytes"
        )
    return op, pos + 9, pos + 9 + n


def _parse_schema(b: _Buf) -> Schema:
    sid = b.u16()
    name = b.string()
    enc = b.string()
    return Schema(sid, name, enc, b.raw(b.u32()))


def _parse_channel(b: _Buf) -> Channel:
    cid, sid = b.u16(), b.u16()
    topic = b.string()
    enc = b.string()
    return Channel(cid, sid, topic, enc, b.str_map())


def _parse_message_index(b: _Buf) -> tuple[int, np.ndarray]:
    cid = b.u16()
    n = b.u32()
    if n % 16:
        raise _Malformed(f"message index array of {n} bytes is not a multiple of 16")
    raw = b.raw(n)
    return cid, np.frombuffer(raw, dtype="<u8").reshape(-1, 2)


def decompress(compression: str, data: bytes, size: int) -> bytes:
    """Decompress one chunk's records; raises ValueError with the codec's reason."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"zstd: {exc}") from None
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.decompress(data)
        except RuntimeError as exc:
            raise ValueError(f"lz4: {exc}") from None
    raise ValueError(f"unsupported chunk compression {compression!r} (supported: none, zstd, lz4)")


class McapFile:
    """An open MCAP file: its index plus random access to messages through a small chunk cache.

    Args:
        path: the ``.mcap`` file.
        validate_crcs: check chunk CRCs (when the writer recorded them) on decompression.
        cache_chunks: how many decompressed chunks to keep (bounds memory).
        prefetch: read and decompress the next chunk in a background thread.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        validate_crcs: bool = True,
        cache_chunks: int = 4,
        prefetch: bool = True,
    ):
        self.path = os.fspath(path)
        self.validate_crcs = validate_crcs
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cache_size = max(1, cache_chunks)
        self._prefetch = prefetch
        self._pool = None
        self._pending: dict = {}
        self._lock = threading.Lock()
        try:
            self._f: BinaryIO = open(self.path, "rb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise StreamFormatError(f"{self.path}: cannot open: {exc.strerror}") from None
        try:
            self.index = build_index(self._f, self.path)
        except BaseException:
            self._f.close()
            raise

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending.clear()
        self._f.close()
        self._cache.clear()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _err(self, msg: str, position: int) -> StreamCorruptError:
        return StreamCorruptError(
            f"{self.path}: {msg} (byte {position})", path=self.path, position=position
        )

    def _pread(self, offset: int, n: int) -> bytes:
        with self._lock:
            self._f.seek(offset)
            return self._f.read(n)

    def _load_chunk(self, i: int) -> bytes:
        c = self.index.chunks[i]
        comp = self._pread(c.data_offset, c.compressed_size)
        if len(comp) != c.compressed_size:
            raise self._err(f"chunk {i} is cut off: file ends at {self.index.size}", c.offset)
        try:
            data = decompress(c.compression, comp, c.uncompressed_size)
        except ValueError as exc:
            raise self._err(f"chunk {i} cannot be decompressed ({exc})", c.offset) from None
        if len(data) != c.uncompressed_size:
            raise self._err(
                f"chunk {i} decompresses to {len(data)} bytes, header says {c.uncompressed_size}",
                c.offset,
            )
        if self.validate_crcs and c.uncompressed_crc and zlib.crc32(data) != c.uncompressed_crc:
            raise self._err(f"chunk {i} fails its CRC check (flipped or damaged bytes)", c.offset)
        return data

    def _schedule(self, j: int) -> None:
        """Read-ahead: load chunk ``j`` in a worker thread (decompression and CRC release
        the GIL), so a sequential replay overlaps I/O with decoding."""
        if not self._prefetch or j >= len(self.index.chunks) or j in self._cache or self._pending:
            return
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(1, thread_name_prefix="memix-stream-prefetch")
        self._pending[j] = self._pool.submit(self._load_chunk, j)

    def chunk_records(self, i: int) -> bytes:
        """The decompressed records of chunk ``i`` (cached, CRC-checked)."""
        hit = self._cache.get(i)
        if hit is not None:
            self._cache.move_to_end(i)
            return hit
        fut = self._pending.pop(i, None)
        if fut is None:
            for other in self._pending.values():  # a read-ahead we do not need: drop it
                other.cancel()
            self._pending.clear()
        data = fut.result() if fut is not None else self._load_chunk(i)
        self._cache[i] = data
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        self._schedule(i + 1)
        return data

    def read_message(self, channel_id: int, i: int) -> RawMessage:
        """Message ``i`` (in log-time order) of ``channel_id``."""
        refs = self.index.messages[channel_id]
        ci, off = int(refs.chunk[i]), int(refs.offset[i])
        if ci < 0:
            head = self._pread(off, 9)
            if len(head) < 9:
                raise self._err("message record is cut off", off)
            n = struct.unpack_from("<Q", head, 1)[0]
            body = self._pread(off + 9, n)
            buf, start, where = head + body, 0, off
        else:
            buf, start, where = self.chunk_records(ci), off, self.index.chunks[ci].offset
        try:
            op, b0, b1 = _record_at(buf, start, len(buf))
            if op != OP_MESSAGE:
                raise _Malformed(f"expected a Message record, found opcode 0x{op:02x}")
            cid, seq, lt, pt = struct.unpack_from("<HIQQ", buf, b0)
        except (_Malformed, struct.error) as exc:
            raise self._err(
                f"bad message index entry for channel {channel_id}: {exc}", where
            ) from None
        if cid != channel_id or lt != int(refs.log_time[i]):
            raise self._err(
                f"message index says channel {channel_id} at log time {int(refs.log_time[i])}, "
                f"record says channel {cid} at {lt} (damaged index or chunk)",
                where,
            )
        return RawMessage(cid, seq, lt, pt, memoryview(buf)[b0 + 22 : b1])


# --------------------------------------------------------------------------- index building


def build_index(f: BinaryIO, path: str) -> McapIndex:
    """Index ``f`` (an open binary file) from its summary, or by scanning when that fails."""
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(0)
    head = f.read(8)
    if head != MAGIC:
        raise StreamFormatError(
            f"{path}: not an MCAP file (first bytes {head[:8]!r}, expected {MAGIC!r})"
        )
    idx = McapIndex(path=path, size=size)
    f.seek(8)
    hdr = f.read(9)
    if len(hdr) < 9 or hdr[0] != OP_HEADER:
        raise StreamFormatError(f"{path}: the MCAP header record at byte 8 is missing or damaged")
    n = struct.unpack_from("<Q", hdr, 1)[0]
    body = f.read(min(n, 1 << 20))
    try:
        b = _Buf(body)
        idx.profile, idx.library = b.string(), b.string()
    except _Malformed as exc:
        raise StreamFormatError(
            f"{path}: the MCAP header record at byte 8 is damaged ({exc})"
        ) from None
    data_start = 8 + 9 + n
    if not _from_summary(f, idx):
        idx.schemas.clear()
        idx.channels.clear()
        idx.chunks.clear()
        idx.metadata.clear()
        _scan(f, idx, data_start)
    return idx


def _from_summary(f: BinaryIO, idx: McapIndex) -> bool:
    size = idx.size
    if size < 8 + _FOOTER_LEN + 8:
        return False
    f.seek(size - 8 - _FOOTER_LEN)
    tail = f.read(_FOOTER_LEN + 8)
    if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
        return False
    summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
    footer_pos = size - 8 - _FOOTER_LEN
    if summary_start == 0 or not (8 < summary_start <= footer_pos):
        return False
    f.seek(summary_start)
    summ = f.read(footer_pos - summary_start)
    if summary_crc and zlib.crc32(tail[:-12], zlib.crc32(summ)) != summary_crc:
        return False
    chunk_idx: list[tuple[int, int, dict[int, int], int, str, int, int]] = []
    stats: dict[int, int] | None = None
    try:
        pos = 0
        while pos < len(summ):
            op, b0, b1 = _record_at(summ, pos, len(summ))
            b = _Buf(summ, b0, b1)
            if op == OP_SCHEMA:
                s = _parse_schema(b)
                idx.schemas[s.id] = s
            elif op == OP_CHANNEL:
                c = _parse_channel(b)
                idx.channels[c.id] = c
            elif op == OP_CHUNK_INDEX:
                b.u64(), b.u64()
                start, length = b.u64(), b.u64()
                mio: dict[int, int] = {}
                nbytes = b.u32()
                sub = _Buf(summ, b._take(nbytes), b.pos)
                while sub.pos < sub.end:
                    cid = sub.u16()
                    mio[cid] = sub.u64()
                mil = b.u64()
                comp = b.string()
                csize, usize = b.u64(), b.u64()
                chunk_idx.append((start, length, mio, mil, comp, csize, usize))
            elif op == OP_STATISTICS:
                b.u64(), b.u16(), b.u32(), b.u32(), b.u32(), b.u32(), b.u64(), b.u64()
                nbytes = b.u32()
                sub = _Buf(summ, b._take(nbytes), b.pos)
                stats = {}
                while sub.pos < sub.end:
                    cid = sub.u16()
                    stats[cid] = sub.u64()
            elif op == OP_METADATA_INDEX:
                moff, mlen = b.u64(), b.u64()
                f.seek(moff)
                rec = f.read(mlen)
                try:
                    rop, r0, r1 = _record_at(rec, 0, len(rec))
                    if rop == OP_METADATA:
                        rb = _Buf(rec, r0, r1)
                        idx.metadata.append((rb.string(), rb.str_map()))
                except _Malformed as exc:
                    idx.problems.append(
                        f"metadata record at byte {moff} is damaged ({exc}); skipped"
                    )
            pos = b1
    except (_Malformed, struct.error):
        return False
    if not chunk_idx:
        return False  # unchunked file or no chunk index: scan the data section instead
    chunk_idx.sort(key=lambda c: c[0])
    per_channel: dict[int, list[tuple[np.ndarray, int]]] = {}
    for start, length, mio, mil, _comp, _cs, _us in chunk_idx:
        f.seek(start)
        info = _chunk_info(f.read(min(length + 9, 1 << 16)), start, idx.size)
        if info is None:
            return False
        ci = len(idx.chunks)
        idx.chunks.append(info)
        if mil == 0:
            return False  # a chunk without message indexes: let the scan list its messages
        f.seek(start + length)
        region = f.read(mil)
        if len(region) != mil:
            return False
        found: dict[int, np.ndarray] = {}
        try:
            p = 0
            while p < mil:
                op, b0, b1 = _record_at(region, p, mil)
                if op == OP_MESSAGE_INDEX:
                    cid, arr = _parse_message_index(_Buf(region, b0, b1))
                    if mio.get(cid) != start + length + p:
                        raise _Malformed(
                            f"message index for channel {cid} is not where the chunk index says"
                        )
                    _check_entries(arr, info)
                    found[cid] = arr
                p = b1
            if set(found) != set(mio):
                raise _Malformed("message indexes do not match the chunk index")
        except _Malformed:
            try:  # list the chunk's messages from its records instead
                _list_chunk(f, idx, ci, per_channel)
            except StreamCorruptError as exc:
                del idx.chunks[ci:]
                idx.damage = Damage(exc.position, str(exc).split(": ", 1)[-1])
                break
            continue
        for cid, arr in found.items():
            per_channel.setdefault(cid, []).append((arr, ci))
    if stats is not None and idx.damage is None:
        counts = {cid: sum(len(a) for a, _ in parts) for cid, parts in per_channel.items()}
        if any(counts.get(cid, 0) != n for cid, n in stats.items()):
            return False  # the summary disagrees with itself: rebuild by scanning
    _finish_refs(idx, per_channel)
    idx.used_summary = True
    return True


def _check_entries(arr: np.ndarray, c: ChunkInfo) -> None:
    """Message-index entries must lie inside their chunk's time range and records."""
    if len(arr) and (
        int(arr[:, 0].min()) < c.start_time
        or int(arr[:, 0].max()) > c.end_time
        or int(arr[:, 1].max()) >= c.uncompressed_size
    ):
        raise _Malformed("message index entries fall outside their chunk")


def _chunk_info(head: bytes, offset: int, size: int) -> ChunkInfo | None:
    """Parse a Chunk record's header fields from its first bytes (None if inconsistent)."""
    try:
        op, n = struct.unpack_from("<BQ", head, 0)
        if op != OP_CHUNK:
            return None
        b = _Buf(head, 9, len(head))
        t0, t1 = b.u64(), b.u64()
        usize, crc = b.u64(), b.u32()
        comp = b.string()
        csize = b.u64()
    except (_Malformed, struct.error):
        return None
    if b.pos + csize != 9 + n or offset + 9 + n > size:
        return None
    return ChunkInfo(offset, offset + b.pos, csize, usize, crc, comp, t0, t1)


def _scan(f: BinaryIO, idx: McapIndex, pos: int) -> None:
    """Linear pass over the data section; stops at the first damaged record."""
    size = idx.size
    per_channel: dict[int, list[tuple[np.ndarray, int]]] = {}
    direct: dict[int, list[tuple[int, int]]] = {}
    pending: int | None = None  # chunk whose message indexes we are collecting
    pending_ix: list[tuple[int, np.ndarray]] = []

    def close_pending(complete: bool = True) -> bool:
        """Register the pending chunk's messages; False if the chunk turned out damaged."""
        nonlocal pending, pending_ix
        if pending is None:
            return True
        ci, ix = pending, pending_ix
        pending, pending_ix = None, []
        try:
            for _, arr in ix:
                _check_entries(arr, idx.chunks[ci])
        except _Malformed:
            complete = False
        if complete and ix and all(cid in idx.channels for cid, _ in ix):
            for cid, arr in ix:
                per_channel.setdefault(cid, []).append((arr, ci))
            return True
        try:
            _list_chunk(f, idx, ci, per_channel)
        except StreamCorruptError as exc:
            del idx.chunks[ci:]
            idx.damage = Damage(exc.position, str(exc).split(": ", 1)[-1])
            return False
        return True

    while True:
        if pos + 9 > size:
            if close_pending(complete=False):
                idx.damage = Damage(pos, f"file ends at byte {size} without a footer (truncated)")
            break
        f.seek(pos)
        head = f.read(9)
        op, n = struct.unpack_from("<BQ", head)
        name = OPCODE_NAMES.get(op)
        if name is None or op == OP_HEADER or pos + 9 + n > size:
            if close_pending(complete=False):
                why = (
                    f"invalid record (opcode 0x{op:02x}) where a record should start"
                    if name is None or op == OP_HEADER
                    else f"{name} record of {n} bytes is cut off at the file end {size} (truncated)"
                )
                idx.damage = Damage(pos, why)
            break
        if op != OP_MESSAGE_INDEX and not close_pending():
            break
        if op in (OP_FOOTER, OP_DATA_END):
            break
        f.seek(pos + 9)  # close_pending may have read elsewhere
        try:
            if op == OP_CHUNK:
                info = _chunk_info(head + f.read(min(n, 1 << 16)), pos, size)
                if info is None:
                    raise _Malformed("chunk header fields are inconsistent with its length")
                idx.chunks.append(info)
                pending = len(idx.chunks) - 1
            elif op == OP_MESSAGE_INDEX:
                cid, arr = _parse_message_index(_Buf(f.read(n)))
                if pending is not None:
                    pending_ix.append((cid, arr))
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_METADATA):
                b = _Buf(f.read(n))
                if op == OP_SCHEMA:
                    s = _parse_schema(b)
                    idx.schemas[s.id] = s
                elif op == OP_CHANNEL:
                    c = _parse_channel(b)
                    idx.channels[c.id] = c
                else:
                    try:
                        idx.metadata.append((b.string(), b.str_map()))
                    except _Malformed as exc:
                        idx.problems.append(
                            f"metadata record at byte {pos} is damaged ({exc}); skipped"
                        )
            elif op == OP_MESSAGE:
                b = _Buf(f.read(min(n, 22)))
                cid, _seq, lt = b.u16(), b.u32(), b.u64()
                direct.setdefault(cid, []).append((lt, pos))
        except _Malformed as exc:
            if close_pending(complete=False):
                idx.damage = Damage(pos, f"damaged {name} record: {exc}")
            break
        pos += 9 + n
    for cid, items in direct.items():
        arr = np.array(items, dtype=np.int64)
        per_channel.setdefault(cid, []).append((arr, -1))
    _finish_refs(idx, per_channel)


def _list_chunk(f: BinaryIO, idx: McapIndex, ci: int, per_channel: dict) -> None:
    """Decompress chunk ``ci`` to learn its schemas, channels and message positions."""
    c = idx.chunks[ci]
    f.seek(c.data_offset)
    comp = f.read(c.compressed_size)
    try:
        data = decompress(c.compression, comp, c.uncompressed_size)
        if len(data) != c.uncompressed_size:
            raise ValueError(
                f"decompresses to {len(data)} bytes, header says {c.uncompressed_size}"
            )
        if c.uncompressed_crc and zlib.crc32(data) != c.uncompressed_crc:
            raise ValueError("CRC mismatch (flipped or damaged bytes)")
    except ValueError as exc:
        raise StreamCorruptError(
            f"{idx.path}: chunk {ci} is damaged ({exc}) (byte {c.offset})",
            path=idx.path,
            position=c.offset,
        ) from None
    msgs: dict[int, list[tuple[int, int]]] = {}
    p = 0
    try:
        while p < len(data):
            op, b0, b1 = _record_at(data, p, len(data))
            b = _Buf(data, b0, b1)
            if op == OP_SCHEMA:
                s = _parse_schema(b)
                idx.schemas[s.id] = s
            elif op == OP_CHANNEL:
                ch = _parse_channel(b)
                idx.channels[ch.id] = ch
            elif op == OP_MESSAGE:
                cid, _seq, lt = b.u16(), b.u32(), b.u64()
                msgs.setdefault(cid, []).append((lt, p))
            p = b1
    except _Malformed as exc:
        raise StreamCorruptError(
            f"{idx.path}: chunk {ci} holds a damaged record ({exc}) (byte {c.offset})",
            path=idx.path,
            position=c.offset,
        ) from None
    for cid, items in msgs.items():
        per_channel.setdefault(cid, []).append((np.array(items, dtype=np.int64), ci))


def _finish_refs(idx: McapIndex, per_channel: dict[int, list[tuple[np.ndarray, int]]]) -> None:
    for cid, parts in per_channel.items():
        lt = np.concatenate([p[:, 0].astype(np.int64) for p, _ in parts])
        off = np.concatenate([p[:, 1].astype(np.int64) for p, _ in parts])
        ch = np.concatenate([np.full(len(p), c, dtype=np.int32) for p, c in parts])
        order = np.lexsort((off, ch, lt))  # log time, then file order
        idx.messages[cid] = MessageRefs(lt[order], ch[order], off[order])
