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

import contextlib
import os
import struct
import threading
from collections import OrderedDict
from typing import BinaryIO

from memix_stream.errors import StreamCorruptError, StreamFormatError
from memix_stream.mcap_index import build_index
from memix_stream.mcap_records import (
    OP_MESSAGE,
    Channel,
    ChunkInfo,
    Damage,
    Malformed,
    McapIndex,
    MessageRefs,
    RawMessage,
    Schema,
    crc32,
    decompress,
    decompress_partial,
    record_at,
)

__all__ = [
    "Channel",
    "ChunkInfo",
    "Damage",
    "McapFile",
    "McapIndex",
    "MessageRefs",
    "RawMessage",
    "Schema",
    "build_index",
]


_HAS_PREAD = hasattr(os, "pread")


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

    @property
    def closed(self) -> bool:
        return self._f.closed

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._pending.clear()
        self._f.close()
        self._cache.clear()

    def __del__(self) -> None:  # an unclosed file still stops its read-ahead thread
        with contextlib.suppress(Exception):
            self.close()

    def __enter__(self) -> McapFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _err(self, msg: str, position: int) -> StreamCorruptError:
        return StreamCorruptError(
            f"{self.path}: {msg} (byte {position})", path=self.path, position=position
        )

    def _pread(self, offset: int, n: int) -> bytes:
        """``n`` bytes at ``offset`` (fewer at the end of the file); thread-safe."""
        if _HAS_PREAD:
            out = os.pread(self._f.fileno(), n, offset)
            if len(out) == n or not out:
                return out
            parts = [out]  # pread may return short counts on some filesystems
            got = len(out)
            while got < n:
                more = os.pread(self._f.fileno(), n - got, offset + got)
                if not more:
                    break
                parts.append(more)
                got += len(more)
            return b"".join(parts)
        with self._lock:
            self._f.seek(offset)
            return self._f.read(n)

    def _load_chunk(self, i: int) -> bytes:
        c = self.index.chunks[i]
        comp = self._pread(c.data_offset, c.compressed_size)
        if c.partial:  # cut by the end of the file: only complete records are indexed
            return decompress_partial(c.compression, comp)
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
        if self.validate_crcs and c.uncompressed_crc and crc32(data) != c.uncompressed_crc:
            raise self._err(f"chunk {i} fails its CRC check (flipped or damaged bytes)", c.offset)
        return data

    def check_chunks(self) -> list[tuple[int, StreamCorruptError]]:
        """Decompress every chunk and verify its size and CRC (whatever ``validate_crcs``
        says); returns ``(chunk index, error)`` per damaged chunk (the message names the chunk,
        the problem and the byte), in file order. Nothing is cached: memory stays at one
        chunk."""
        problems = []
        validate, self.validate_crcs = self.validate_crcs, True
        try:
            for i in range(len(self.index.chunks)):
                try:
                    self._load_chunk(i)
                except StreamCorruptError as exc:
                    problems.append((i, exc))
        finally:
            self.validate_crcs = validate
        return problems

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
            op, b0, b1 = record_at(buf, start, len(buf))
            if op != OP_MESSAGE:
                raise Malformed(f"expected a Message record, found opcode 0x{op:02x}")
            cid, seq, lt, pt = struct.unpack_from("<HIQQ", buf, b0)
        except (Malformed, struct.error) as exc:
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
