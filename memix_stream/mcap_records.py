"""MCAP record layer: opcodes, bounds-checked field parsing, the index data types.

See https://mcap.dev/spec. Every parser raises :class:`Malformed` (never a bare struct/index
error) so that callers can turn it into an error naming the file and byte position.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

try:  # ISA-L's CRC-32 is ~15x faster than zlib's and gives identical values
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; zlib is the fallback
    from zlib import crc32 as _crc32

crc32 = _crc32
"""CRC-32 (IEEE 802.3, as zlib.crc32) used for chunk and summary checks."""

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
OPCODE_NAMES = {
    1: "Header", 2: "Footer", 3: "Schema", 4: "Channel", 5: "Message", 6: "Chunk",
    7: "MessageIndex", 8: "ChunkIndex", 9: "Attachment", 10: "AttachmentIndex",
    11: "Statistics", 12: "Metadata", 13: "MetadataIndex", 14: "SummaryOffset", 15: "DataEnd",
}  # fmt: skip
FOOTER_LEN = 1 + 8 + 20


class Malformed(Exception):
    """Internal: a record's fields run past its end."""


class Buf:
    """Little-endian field reader over one record body (bounds-checked)."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes | memoryview, pos: int = 0, end: int | None = None):
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end

    def _take(self, n: int) -> int:
        p = self.pos
        if n < 0 or p + n > self.end:
            raise Malformed(f"field of {n} bytes at body offset {p} runs past the record end")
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
            raise Malformed(f"string is not UTF-8 ({exc})") from None

    def str_map(self) -> dict[str, str]:
        n = self.u32()
        sub = Buf(self.data, self._take(n), self.pos)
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
    partial: bool = False  # the file ends inside this chunk: only a prefix is available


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


def record_at(data: bytes | memoryview, pos: int, limit: int) -> tuple[int, int, int]:
    """(opcode, body_start, body_end) of the record at ``pos``; raises Malformed."""
    if pos + 9 > limit:
        raise Malformed(f"record header at {pos} runs past the end ({limit})")
    op, n = struct.unpack_from("<BQ", data, pos)
    if pos + 9 + n > limit:
        raise Malformed(
            f"{OPCODE_NAMES.get(op, f'opcode 0x{op:02x}')} record at {pos} claims {n} bytes"
        )
    return op, pos + 9, pos + 9 + n


def parse_schema(b: Buf) -> Schema:
    sid = b.u16()
    name = b.string()
    enc = b.string()
    return Schema(sid, name, enc, b.raw(b.u32()))


def parse_channel(b: Buf) -> Channel:
    cid, sid = b.u16(), b.u16()
    topic = b.string()
    enc = b.string()
    return Channel(cid, sid, topic, enc, b.str_map())


def parse_message_index(b: Buf) -> tuple[int, np.ndarray]:
    cid = b.u16()
    n = b.u32()
    if n % 16:
        raise Malformed(f"message index array of {n} bytes is not a multiple of 16")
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
        except (zstandard.ZstdError, OverflowError, MemoryError) as exc:
            raise ValueError(f"zstd: {exc}") from None
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.decompress(data)
        except (RuntimeError, OverflowError, MemoryError) as exc:
            raise ValueError(f"lz4: {exc}") from None
    raise ValueError(f"unsupported chunk compression {compression!r} (supported: none, zstd, lz4)")


def decompress_partial(compression: str, data: bytes) -> bytes:
    """Best-effort decompression of a chunk cut off by the end of the file: the bytes the
    codec can produce from the prefix it has (complete records in it stay usable)."""
    try:
        if compression == "":
            return data
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except Exception:  # the codecs raise assorted errors on a cut stream
        return b""
    return b""
