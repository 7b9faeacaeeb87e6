"""Index building: from the summary section, or by a linear scan of the data section.

Both produce the same :class:`~memix_stream.mcap_records.McapIndex`. The scan stops at the
first damaged record and records where (``McapIndex.damage``); chunks without trustworthy
message indexes are decompressed once to list their messages.
"""

from __future__ import annotations

import os
import struct
from typing import BinaryIO

import numpy as np

from memix_stream.errors import StreamCorruptError, StreamFormatError, UnsupportedEncodingError
from memix_stream.mcap_records import (
    FOOTER_LEN,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OPCODE_NAMES,
    Buf,
    Channel,
    ChunkInfo,
    Damage,
    Malformed,
    McapIndex,
    MessageRefs,
    Schema,
    crc32,
    decompress,
    decompress_partial,
    parse_channel,
    parse_message_index,
    parse_schema,
    record_at,
)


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
    if 8 + 9 + n > size:
        raise StreamFormatError(
            f"{path}: the MCAP header record at byte 8 claims {n} bytes, more than the "
            f"{size}-byte file holds (damaged or truncated header)"
        )
    body = f.read(min(n, 1 << 20))
    try:
        b = Buf(body)
        idx.profile, idx.library = b.string(), b.string()
    except Malformed as exc:
        raise StreamFormatError(
            f"{path}: the MCAP header record at byte 8 is damaged ({exc})"
        ) from None
    data_start = 8 + 9 + n
    summary = _Summary()
    if not _from_summary(f, idx, summary):
        idx.schemas.clear()
        idx.channels.clear()
        idx.chunks.clear()
        idx.metadata.clear()
        _scan(f, idx, data_start, summary.chunk_offsets)
        # a valid summary also lists channels that have no message in the data section (a
        # writer may put a channel without messages only there)
        for sid, schema in summary.schemas.items():
            idx.schemas.setdefault(sid, schema)
        for cid, channel in summary.channels.items():
            idx.channels.setdefault(cid, channel)
    if idx.chunks:
        _check_compression(idx, len(idx.chunks) - 1)
    return idx


INT64_MAX = 2**63 - 1
"""Largest log time the index holds (int64 ns, the year 2262); later ones are refused."""


class _Summary:
    """What a summary section that parsed completely (and passed its CRC, when the writer
    recorded one) held, kept for an index built by scanning."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_offsets: frozenset[int] = frozenset()


def _log_time(lt: int) -> int:
    if lt > INT64_MAX:
        raise Malformed(f"message log time {lt} ns is beyond 2^63 - 1 ns (the year 2262)")
    return lt


def _add_definition(idx: McapIndex, op: int, b: Buf) -> bool:
    """Register a Schema or Channel record's body into ``idx``; False (ignored) for other ops."""
    if op == OP_SCHEMA:
        schema = parse_schema(b)
        _check_same(idx.schemas.get(schema.id), schema, "schema", schema.name)
        idx.schemas[schema.id] = schema
    elif op == OP_CHANNEL:
        channel = parse_channel(b)
        _check_same(idx.channels.get(channel.id), channel, "channel", channel.topic)
        idx.channels[channel.id] = channel
    else:
        return False
    return True


def _check_same(old: Schema | Channel | None, new: Schema | Channel, what: str, name: str) -> None:
    """Repeating a definition is allowed (writers repeat them per chunk); changing one is not:
    the messages of that id could no longer be told apart (the MCAP spec forbids it)."""
    if old is not None and old != new:
        was = old.name if isinstance(old, Schema) else old.topic
        raise Malformed(
            f"{what} id {new.id} is redefined with different content ({was!r}, then {name!r}); "
            f"the messages of {what} {new.id} cannot be attributed"
        )


def _from_summary(f: BinaryIO, idx: McapIndex, summary: _Summary) -> bool:
    size = idx.size
    if size < 8 + FOOTER_LEN + 8:
        return False
    f.seek(size - 8 - FOOTER_LEN)
    tail = f.read(FOOTER_LEN + 8)
    if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
        return False
    summary_start, _, summary_crc = struct.unpack_from("<QQI", tail, 9)
    footer_pos = size - 8 - FOOTER_LEN
    if summary_start == 0 or not (8 < summary_start <= footer_pos):
        return False
    f.seek(summary_start)
    summ = f.read(footer_pos - summary_start)
    if summary_crc and crc32(tail[:-12], crc32(summ)) != summary_crc:
        return False
    chunk_idx: list[tuple[int, int, dict[int, int], int, str, int, int]] = []
    stats: dict[int, int] | None = None
    try:
        pos = 0
        while pos < len(summ):
            op, b0, b1 = record_at(summ, pos, len(summ))
            b = Buf(summ, b0, b1)
            if op == OP_CHUNK_INDEX:
                b.u64(), b.u64()
                start, length = b.u64(), b.u64()
                mio: dict[int, int] = {}
                nbytes = b.u32()
                sub = Buf(summ, b._take(nbytes), b.pos)
                while sub.pos < sub.end:
                    cid = sub.u16()
                    mio[cid] = sub.u64()
                mil = b.u64()
                comp = b.string()
                csize, usize = b.u64(), b.u64()
                if not 8 < start <= start + length + mil <= summary_start:
                    raise Malformed(f"chunk index points outside the data section ({start})")
                chunk_idx.append((start, length, mio, mil, comp, csize, usize))
            elif op == OP_STATISTICS:
                b.u64(), b.u16(), b.u32(), b.u32(), b.u32(), b.u32(), b.u64(), b.u64()
                nbytes = b.u32()
                sub = Buf(summ, b._take(nbytes), b.pos)
                stats = {}
                while sub.pos < sub.end:
                    cid = sub.u16()
                    stats[cid] = sub.u64()
            elif op == OP_METADATA_INDEX:
                moff, mlen = b.u64(), b.u64()
                if not 8 < moff <= moff + mlen <= summary_start:
                    raise Malformed(f"metadata index points outside the data section ({moff})")
                f.seek(moff)
                rec = f.read(mlen)
                try:
                    rop, r0, r1 = record_at(rec, 0, len(rec))
                    if rop == OP_METADATA:
                        rb = Buf(rec, r0, r1)
                        idx.metadata.append((rb.string(), rb.str_map()))
                except Malformed as exc:
                    idx.problems.append(
                        f"metadata record at byte {moff} is damaged ({exc}); skipped"
                    )
            else:
                _add_definition(idx, op, b)
            pos = b1
    except (Malformed, struct.error):
        return False
    summary.schemas, summary.channels = dict(idx.schemas), dict(idx.channels)
    summary.chunk_offsets = frozenset(c[0] for c in chunk_idx)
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
                op, b0, b1 = record_at(region, p, mil)
                if op == OP_MESSAGE_INDEX:
                    cid, arr = parse_message_index(Buf(region, b0, b1))
                    if mio.get(cid) != start + length + p:
                        raise Malformed(
                            f"message index for channel {cid} is not where the chunk index says"
                        )
                    _check_entries(arr, info)
                    found[cid] = arr
                p = b1
            if set(found) != set(mio):
                raise Malformed("message indexes do not match the chunk index")
        except Malformed:
            try:  # list the chunk's messages from its records instead
                _list_chunk(f, idx, ci, per_channel)
            except StreamCorruptError as exc:
                del idx.chunks[ci:]
                idx.damage = Damage(exc.position, str(exc).split(": ", 1)[-1])
                break
            continue
        for cid, arr in found.items():
            per_channel.setdefault(cid, []).append((arr, ci))
    if any(cid not in idx.channels for cid in per_channel):
        return False  # channels recorded only inside chunks: the scan reads them there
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
        or int(arr[:, 0].max()) > min(c.end_time, INT64_MAX)
        or int(arr[:, 1].max()) >= c.uncompressed_size
    ):
        raise Malformed("message index entries fall outside their chunk")


def _chunk_info(head: bytes, offset: int, size: int) -> ChunkInfo | None:
    """Parse a Chunk record's header fields from its first bytes (None if inconsistent)."""
    try:
        op, n = struct.unpack_from("<BQ", head, 0)
        if op != OP_CHUNK:
            return None
        b = Buf(head, 9, len(head))
        t0, t1 = b.u64(), b.u64()
        usize, crc = b.u64(), b.u32()
        comp = b.string()
        csize = b.u64()
    except (Malformed, struct.error):
        return None
    if b.pos + csize != 9 + n or offset + 9 + n > size or usize > 1 << 40:
        return None
    return ChunkInfo(offset, offset + b.pos, csize, usize, crc, comp, t0, t1)


def _scan(
    f: BinaryIO, idx: McapIndex, pos: int, chunk_offsets: frozenset[int] = frozenset()
) -> None:
    """Linear pass over the data section; stops at the first damaged record.

    Records with opcodes 0x80-0xFF (reserved by the spec for application extensions) are
    skipped, except where the summary's chunk index (``chunk_offsets``) says a chunk starts.
    """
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
        except Malformed:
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
        if op >= 0x80 and pos not in chunk_offsets and pos + 9 + n <= size:
            pos += 9 + n  # an extension record this reader does not know
            continue
        if name is None or op == OP_HEADER or pos + 9 + n > size:
            if close_pending(complete=False):
                why = (
                    f"invalid record (opcode 0x{op:02x}) where a record should start"
                    if name is None or op == OP_HEADER
                    else f"{name} record of {n} bytes is cut off at the file end {size} (truncated)"
                )
                idx.damage = Damage(pos, why)
                if op == OP_CHUNK:
                    _salvage(f, idx, pos, size, per_channel)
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
                    raise Malformed("chunk header fields are inconsistent with its length")
                idx.chunks.append(info)
                pending = len(idx.chunks) - 1
            elif op == OP_MESSAGE_INDEX:
                cid, arr = parse_message_index(Buf(f.read(n)))
                if pending is not None:
                    pending_ix.append((cid, arr))
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_METADATA):
                b = Buf(f.read(n))
                if not _add_definition(idx, op, b):
                    try:
                        idx.metadata.append((b.string(), b.str_map()))
                    except Malformed as exc:
                        idx.problems.append(
                            f"metadata record at byte {pos} is damaged ({exc}); skipped"
                        )
            elif op == OP_MESSAGE:
                b = Buf(f.read(min(n, 22)))
                cid, _seq, lt = b.u16(), b.u32(), b.u64()
                direct.setdefault(cid, []).append((_log_time(lt), pos))
        except Malformed as exc:
            if close_pending(complete=False):
                idx.damage = Damage(pos, f"damaged {name} record: {exc}")
            break
        pos += 9 + n
    for cid, items in direct.items():
        arr = np.array(items, dtype=np.int64)
        per_channel.setdefault(cid, []).append((arr, -1))
    _finish_refs(idx, per_channel)


def _salvage(f: BinaryIO, idx: McapIndex, pos: int, size: int, per_channel: dict) -> None:
    """List the complete messages in the prefix of a chunk that the end of the file cuts."""
    f.seek(pos)
    head = f.read(min(size - pos, 1 << 16))
    try:
        b = Buf(head, 9, len(head))
        t0, t1 = b.u64(), b.u64()
        usize, _crc = b.u64(), b.u32()
        comp = b.string()
        csize = b.u64()
    except Malformed:
        return
    if comp not in ("", "zstd", "lz4") or usize > 1 << 40:
        return
    avail = min(csize, size - (pos + b.pos))
    idx.chunks.append(ChunkInfo(pos, pos + b.pos, avail, usize, 0, comp, t0, t1, partial=True))
    try:
        _list_chunk(f, idx, len(idx.chunks) - 1, per_channel)
    except StreamCorruptError:
        del idx.chunks[-1]


def _check_compression(idx: McapIndex, ci: int) -> None:
    """Refuse a file written with a compressor this reader lacks: chunks 0..ci all use the
    same unsupported one. A single odd chunk among readable ones is damage instead (a flipped
    byte in its header), reported when it is read, so that the frames before it stay readable."""
    c = idx.chunks[ci]
    known = ("", "zstd", "lz4")
    if c.compression not in known and all(
        d.compression == c.compression for d in idx.chunks[: ci + 1]
    ):
        raise UnsupportedEncodingError(
            f"{idx.path}: {'chunk 0 uses' if ci == 0 else f'chunks 0..{ci} use'} compression "
            f"{c.compression!r} (supported: none, zstd, lz4)"
        )


def _list_chunk(f: BinaryIO, idx: McapIndex, ci: int, per_channel: dict) -> None:
    """Decompress chunk ``ci`` to learn its schemas, channels and message positions."""
    c = idx.chunks[ci]
    _check_compression(idx, ci)
    f.seek(c.data_offset)
    comp = f.read(c.compressed_size)
    if c.partial:
        _list_records(idx, ci, decompress_partial(c.compression, comp), per_channel, partial=True)
        return
    try:
        data = decompress(c.compression, comp, c.uncompressed_size)
        if len(data) != c.uncompressed_size:
            raise ValueError(
                f"decompresses to {len(data)} bytes, header says {c.uncompressed_size}"
            )
        if c.uncompressed_crc and crc32(data) != c.uncompressed_crc:
            raise ValueError("CRC mismatch (flipped or damaged bytes)")
    except ValueError as exc:
        raise StreamCorruptError(
            f"{idx.path}: chunk {ci} is damaged ({exc}) (byte {c.offset})",
            path=idx.path,
            position=c.offset,
        ) from None
    _list_records(idx, ci, data, per_channel)


def _list_records(
    idx: McapIndex, ci: int, data: bytes, per_channel: dict, partial: bool = False
) -> None:
    """Register the schemas, channels and message positions in one chunk's records. For a
    ``partial`` chunk, listing stops quietly at the first incomplete record."""
    c = idx.chunks[ci]
    msgs: dict[int, list[tuple[int, int]]] = {}
    p = 0
    try:
        while p < len(data):
            try:
                op, b0, b1 = record_at(data, p, len(data))
            except Malformed:
                if partial:
                    break
                raise
            b = Buf(data, b0, b1)
            if op == OP_MESSAGE:
                cid, _seq, lt = b.u16(), b.u32(), b.u64()
                msgs.setdefault(cid, []).append((_log_time(lt), p))
            else:
                _add_definition(idx, op, b)
            p = b1
    except Malformed as exc:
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
