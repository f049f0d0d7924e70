"""The MCAP writer of a run: ``McapSink`` (a rodrun.channels sink) on a lean chunk writer.

Part of :mod:`rodrun.log` (the file format is described there).
"""

from __future__ import annotations

import io
import json
import operator
import os
import struct
import zlib
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .. import __version__
from ..channels import (CHANNELS, DEFAULT_LOG_COMPRESSION, LOG_COMPRESSIONS, Layout, RunEnd, RunInfo, Sample,
                        field_lengths)
from ..errors import LogError, LogWriteError, ParameterError
from .schema import (
    _F64,
    _MAGIC,
    _METRICS_JSONSCHEMA,
    METADATA_END,
    METADATA_RUN,
    METRICS_TOPIC,
    SCHEMA_PACKAGE,
    SPEC_ATTACHMENT,
    SPEC_MEDIA_TYPE,
    _json_safe,
    _time_ns,
    _varint,
    channel_schema,
    message_name,
    run_metadata,
)

_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_HEADER_SIZE = _MESSAGE_HEADER.size  # 31 bytes = 9 record framing + 22
_INDEX_HEADER = struct.Struct("<BQHI")  # Message Index: opcode, length, channel id, records length
# zstd level -1 (issue 18 item 18; `benchmarks/bench_logging.py --settings`, 0.5 s of the paper circle,
# writer CPU per tick on one thread / file): -3 5.9 us / 7.97 MiB, -1 7.7 us / 7.75 MiB (-2.7 %),
# 1 9.8 us / 7.49 MiB (-6.1 %), 3 17.1 us / 7.41 MiB (-7.1 %), lz4 6.3 us / 7.94 MiB. The float64 payloads
# are near incompressible (9.34 MiB uncompressed: ratio 1.21 at -1, 1.29 even at level 9), so -1 takes the
# cheap ~40 % of what zstd can find and leaves the rest, which would cost the writer thread 2-3x more
# CPU on the 2 cores the simulation shares with it. Any zstd decoder reads any level.
_ZSTD_LEVEL = -1
#: simulated time per chunk at most (McapSink.write_block): a killed run keeps all but the open chunk
CHUNK_SECONDS = 0.1
_CHUNK_NS = round(CHUNK_SECONDS * 1e9)
_MAX_PENDING = 2  # chunks in flight on the writer thread
_DTYPE = operator.attrgetter("dtype")


class _TickBlock:
    """The fixed byte layout of one tick, and the committed ticks of the open chunk.

    Every field length of a run is fixed by its RunInfo (:func:`field_lengths`), so
    one tick -- one MCAP Message record per channel, in CHANNELS order, each with
    its protobuf payload -- has the same byte layout for the whole run::

        per channel: 0x05 | record length u64 | channel id u16 | sequence u32 |
                     log_time u64 | publish_time u64 |                  (31 bytes)
                     0x09 | t f64 | for each non-empty field: key, varint byte length, n f64

    Everything but the field values and the sequence/time stamps is constant, so a
    tick is ``b"".join(consts[0], a_0, consts[1], a_1, ..., consts[-1])`` of the
    sample's arrays ``a_i`` (their raw float64 bytes, through the buffer protocol)
    and precomputed constant bytes with zeroed stamps: per tick the hot path
    (``McapSink.write``) gathers the arrays, checks their lengths and dtypes with
    two ``map`` calls, places them with one slice assignment and joins -- no
    per-field numpy or struct call -- and commits with one ``ticks.append``.
    :meth:`take` joins the committed ticks into the chunk's records stream and
    writes the sequence/time stamps of all ticks at once through a numpy
    structured view (``stamp_dtype``: the stamp fields of one tick at their byte
    offsets, itemsize = tick size); message index offsets are arithmetic
    (``tick * size + record offset``). The bytes equal those of
    :class:`_ChannelEncoder` + :meth:`_ChunkedWriter.add_tick` (tested).
    """

    def __init__(self, channels: list[tuple[str, int, tuple[str, ...]]], lengths: Mapping[str, Mapping[str, int]]):
        names: list[str] = []
        formats: list[Any] = []
        offsets: list[int] = []
        consts: list[bytes] = []
        pending = bytearray()  # constant bytes since the last array slot
        size = 0
        self.records: list[tuple[int, int]] = []  # (channel id, record offset in the tick)
        self.fields: list[tuple[str, str, int]] = []  # (topic, field, length) in slot order
        self.getters: list[tuple[str, Any]] = []  # (topic, values mapping -> tuple of its arrays)
        self.lengths: list[int] = []  # len() of every array
        for topic, cid, fields in channels:
            rec = size
            self.records.append((cid, rec))
            n_by_field = [int(lengths[topic][f]) for f in fields]
            payload_len = 9 + sum(len(_varint((k << 3) | 2)) + len(_varint(8 * n)) + 8 * n
                                  for k, n in enumerate(n_by_field, start=2) if n)
            pending += _MESSAGE_HEADER.pack(0x05, 22 + payload_len, cid, 0, 0, 0) + b"\x09" + bytes(8)
            size += _MESSAGE_HEADER_SIZE + 9
            for suffix, fmt, off in (("seq", "<u4", 11), ("log", "<u8", 15), ("pub", "<u8", 23), ("t", _F64, 32)):
                names.append(f"{topic}#{suffix}")
                formats.append(fmt)
                offsets.append(rec + off)
            for number, (fname, n) in enumerate(zip(fields, n_by_field), start=2):
                self.fields.append((topic, fname, n))
                self.lengths.append(n)
                if n:
                    key = _varint((number << 3) | 2) + _varint(8 * n)
                    pending += key
                    size += len(key) + 8 * n
                consts.append(bytes(pending))
                pending.clear()
            get = operator.itemgetter(*fields)
            self.getters.append((topic, get if len(fields) > 1 else (lambda d, get=get: (get(d),))))
        consts.append(bytes(pending))
        self.size = size
        # byte offset of every field's values in the tick (for the block encoder, write_block)
        self.field_offsets: list[int] = []
        pos = 0
        for c, (_topic, _fname, n) in zip(consts, self.fields):
            pos += len(c)
            self.field_offsets.append(pos)
            pos += 8 * n
        self.template = np.frombuffer(
            b"".join(c + bytes(8 * n) for c, (_t, _f, n) in zip(consts, self.fields)) + consts[-1], dtype=np.uint8)
        self.dtypes = [_F64] * len(self.fields)
        self.stamp_dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})
        vals = [(f"{topic}.{fname}", n, off) for (topic, fname, n), off in zip(self.fields, self.field_offsets) if n]
        # every non-empty field's values as one opaque item of 8 n bytes ("V8n"): numpy copies a void item
        # with one memcpy, twice as fast as (n,) float64 items at the unaligned offsets of the tick
        self.value_dtype = np.dtype({"names": [v[0] for v in vals], "formats": [f"V{8 * v[1]}" for v in vals],
                                     "offsets": [v[2] for v in vals], "itemsize": size})
        self.source_dtype: np.dtype | None = None  # the same fields in a block row (set_source)
        self._stamps = [topic for topic, _, _ in channels]
        # join template: constants at the even places, the tick's arrays go to [1::2]
        self.parts: list[Any] = [None] * (2 * len(consts) - 1)
        self.parts[::2] = consts
        self.copy: list[int] = []  # array places that were not C-contiguous last tick
        self.ticks: list[tuple[int, int, float, bytes]] = []  # committed ticks: (ns, seq, t, bytes)
        self.trigger = 1  # ticks after which the writer must seal/flush (set by the writer)

    def set_source(self, columns: Mapping[str, slice], width: int) -> None:
        """Where each non-empty field's values sit in a row of the blocks :meth:`encode_block` gets:
        columns {"topic.field": column slice} of (K, width) float64 blocks."""
        names = list(self.value_dtype.names)
        self.source_dtype = np.dtype({"names": names, "formats": [self.value_dtype.fields[n][0] for n in names],
                                      "offsets": [8 * columns[n].start for n in names], "itemsize": 8 * width})

    def encode_block(self, ns: np.ndarray, seq0: int, t: np.ndarray, data: np.ndarray
                     ) -> tuple[bytes, list[tuple[int, np.ndarray, np.ndarray]], int, int]:
        """K ticks at once as a sealed segment (records, [(cid, ns, offsets)], t0, t1) -- the bytes
        of K :meth:`take`-joined ticks, built by numpy: the constant template tiled, then the stamps
        written through a strided structured view and every field's values copied, as one void item
        per field and tick, from the block's rows.

        data: (K, width) C-contiguous float64 rows, the fields where :meth:`set_source` put them.
        """
        K = ns.shape[0]
        buf = np.empty((K, self.size), dtype=np.uint8)
        buf[:] = self.template
        flat = buf.reshape(-1)
        view = flat.view(self.stamp_dtype)
        seq = np.arange(seq0, seq0 + K, dtype="<u4")
        for topic in self._stamps:
            view[f"{topic}#seq"] = seq
            view[f"{topic}#log"] = ns
            view[f"{topic}#pub"] = ns
            view[f"{topic}#t"] = t
        np.copyto(flat.view(self.value_dtype), data.reshape(-1).view(np.uint8).view(self.source_dtype))
        del view
        offsets = np.arange(K, dtype=np.int64) * self.size
        entries = [(cid, ns, offsets + off) for cid, off in self.records]
        return memoryview(flat), entries, int(ns[0]), int(ns[-1])

    def take(self) -> tuple[bytearray, list[tuple[int, np.ndarray, np.ndarray]], int, int] | None:
        """Detach the committed ticks: (records, [(cid, ns (n,), offsets (n,))], t0, t1)."""
        ticks, self.ticks = self.ticks, []
        n = len(ticks)
        if not n:
            return None
        ns = np.fromiter((r[0] for r in ticks), dtype="<u8", count=n)
        seq = np.fromiter((r[1] for r in ticks), dtype="<u4", count=n)
        t = np.fromiter((r[2] for r in ticks), dtype=_F64, count=n)
        records = bytearray().join([r[3] for r in ticks])
        view = np.frombuffer(records, dtype=self.stamp_dtype, count=n)
        for topic in self._stamps:
            view[f"{topic}#seq"] = seq
            view[f"{topic}#log"] = ns
            view[f"{topic}#pub"] = ns
            view[f"{topic}#t"] = t
        del view
        offsets = np.arange(n, dtype=np.int64) * self.size
        entries = [(cid, ns, offsets + off) for cid, off in self.records]
        return records, entries, int(ns.min()), int(ns.max())


class _ChunkedWriter:
    """A lean chunked MCAP writer (https://mcap.dev/spec) for one run.

    Why not ``mcap.writer.Writer``: it builds every message record in pure
    Python (a dataclass, five struct.pack calls, BytesIO seeks, per-message
    index and statistics bookkeeping), ~10 us per message, i.e. ~60 us per
    control tick here. This writer takes the ticks as rows of a preallocated
    :class:`_TickBlock` (the fixed layout of one tick) and any other message
    (``/metrics``) through :meth:`add_tick`, which frames it with one
    ``struct.pack``. Every other record (header, schema, channel, chunk,
    metadata, attachment, indexes, statistics, summary offsets, footer) is
    written with mcap's own record classes, and the file is read by the stock
    ``mcap.reader`` in the tests (CRCs validated).

    Schemas and channels are written in the data section (before the first
    chunk) and repeated in the summary, so a linear scan of a truncated file
    can still decode every complete chunk.

    The open chunk is a list of sealed segments (records bytes + index entries)
    followed by the block's committed rows; ticks keep their order relative to
    ``add_tick`` messages (the block is sealed first).

    Interrupt safety: a tick is committed with a single ``list.append`` (of the
    block's row metadata, or of a segment), and segments and rows are detached
    from the writer before a chunk is written, so a KeyboardInterrupt anywhere
    never leaves a half-built record for ``finish`` to write (at worst the tick
    or chunk in flight is lost).
    """

    def __init__(self, f: io.BufferedWriter, *, chunk_size: int, compression: str, library: str,
                 threaded: bool = False):
        self._f = f
        self._chunk_size = chunk_size
        self._compression = compression
        if compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor(level=_ZSTD_LEVEL).compress
        elif compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        else:
            self._compress = None
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # sealed segments of the open chunk: (records, [(cid, ns, offset in records)], t0, t1)
        self._segments: list[tuple[bytes, list, int, int]] = []
        self._sealed_bytes = 0
        self.block: _TickBlock | None = None
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._counts: dict[int, int] = {}
        self._chunk_counts: list[dict[int, int]] = []  # messages per channel of each chunk written (salvage)
        self._start_ns: int | None = None
        self._end_ns = 0
        self.prologue_end = 0  # file offset after the records written before the first chunk (salvage)
        self._pool = None  # the writer thread (threaded=True): compresses and writes chunks
        self._pending: list = []
        if threaded:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rodrun-mcap")
        f.write(_MAGIC)
        self._record(Header(profile="", library=library))

    def _record(self, record: Any) -> tuple[int, int]:
        """Write one record to the data section; returns (file offset, length)."""
        if self._pending:
            self.drain()
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        offset = self._f.tell()
        self._f.write(data)
        return offset, len(data)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={}
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset, length = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, name: str, media_type: str, data: bytes, *, create_time: int, log_time: int) -> None:
        att = Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)
        offset, length = self._record(att)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    def set_block(self, channels: list[tuple[str, int, tuple[str, ...]]], lengths: Mapping[str, Mapping[str, int]]
                  ) -> _TickBlock:
        """Lay out the fixed-size tick of ``channels`` [(topic, cid, fields)] (before any tick)."""
        self.block = _TickBlock(channels, lengths)
        self._update_trigger()
        return self.block

    def _update_trigger(self) -> None:
        """Ticks after which :meth:`block_full` must run (the open chunk is full)."""
        b = self.block
        if b is not None:
            b.trigger = max(1, -(-(self._chunk_size - self._sealed_bytes) // b.size))

    def _seal(self) -> None:
        """Move the block's committed rows into a sealed segment."""
        if self.block is not None:
            seg = self.block.take()
            if seg is not None:
                self._segments.append(seg)
                self._sealed_bytes += len(seg[0])
                self._update_trigger()

    def block_full(self) -> None:
        """Called by the sink when the block holds ``trigger`` rows."""
        b = self.block
        if self._sealed_bytes + len(b.ticks) * b.size >= self._chunk_size:
            self.flush_chunk()
        else:
            self._seal()

    def add_segment(self, segment: tuple[bytes, list, int, int]) -> None:
        """Append a sealed segment of ticks (``_TickBlock.encode_block``) to the open chunk;
        the chunk is written when it reaches ``chunk_size`` bytes."""
        self._seal()  # ticks already in the block come first
        self._segments.append(segment)  # the commit point
        self._sealed_bytes += len(segment[0])
        self._update_trigger()
        if self._sealed_bytes >= self._chunk_size:
            self.flush_chunk()

    @property
    def open_chunk_empty(self) -> bool:
        return not self._segments and (self.block is None or not self.block.ticks)

    def add_tick(self, ns: int, seq: int, messages: list[tuple[int, bytes]]) -> None:
        """Append the messages (channel id, payload) of one time ``ns`` to the open chunk."""
        parts = []
        entries = []
        offset = 0
        pack = _MESSAGE_HEADER.pack
        for cid, data in messages:
            n = len(data)
            parts.append(pack(0x05, 22 + n, cid, seq, ns, ns))
            parts.append(data)
            entries.append((cid, ns, offset))
            offset += _MESSAGE_HEADER_SIZE + n
        self._seal()  # ticks already in the block come first
        self._segments.append((b"".join(parts), entries, ns, ns))  # the commit point
        self._sealed_bytes += offset
        self._update_trigger()
        if self._sealed_bytes >= self._chunk_size:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Compress the open chunk and write it with its message indexes."""
        self._seal()
        segments, self._segments, self._sealed_bytes = self._segments, [], 0
        self._update_trigger()
        if not segments:
            return
        index: dict[int, tuple[list, list]] = {}  # cid -> ([ns pieces], [offset pieces])
        base = 0
        t0, t1 = segments[0][2], segments[0][3]
        for data, entries, s0, s1 in segments:
            for cid, ns, off in entries:
                pieces = index.get(cid)
                if pieces is None:
                    pieces = index[cid] = ([], [])
                pieces[0].append(np.asarray(ns, dtype=np.int64).reshape(-1))
                pieces[1].append(np.asarray(off, dtype=np.int64).reshape(-1) + base)
            base += len(data)
            t0, t1 = min(t0, s0), max(t1, s1)
        parts = [seg[0] for seg in segments]  # joined into the chunk's records by _write_chunk
        index_parts, index_offsets, counts, pos = [], {}, {}, 0
        for cid in sorted(index):
            ns_pieces, off_pieces = index[cid]
            k = sum(len(p) for p in ns_pieces)
            pairs = np.empty((k, 2), dtype="<u8")
            pairs[:, 0] = np.concatenate(ns_pieces)
            pairs[:, 1] = np.concatenate(off_pieces)
            raw = pairs.tobytes()
            index_offsets[cid] = pos
            counts[cid] = k
            rec = _INDEX_HEADER.pack(0x07, 6 + len(raw), cid, len(raw)) + raw
            index_parts.append(rec)
            pos += len(rec)
        job = (parts, t0, t1, b"".join(index_parts), index_offsets, counts, pos)
        if self._pool is None:
            self._write_chunk(*job)
            return
        # compression and the file write run on the writer thread (zstd, crc32 and write release the
        # GIL), overlapping the next block's simulation; at most _MAX_PENDING chunks in flight
        while len(self._pending) >= _MAX_PENDING:
            self._pending.pop(0).result()
        self._pending.append(self._pool.submit(self._write_chunk, *job))

    def drain(self) -> None:
        """Wait for the chunks in flight (re-raising a write error of the writer thread)."""
        pending, self._pending = self._pending, []
        err = None
        for fut in pending:
            try:
                fut.result()
            except BaseException as e:  # noqa: BLE001 - the first one is raised below
                err = err or e
        if err is not None:
            raise err

    def close_pool(self) -> None:
        if self._pool is not None:
            try:
                self.drain()
            finally:
                self._pool.shutdown(wait=True)
                self._pool = None

    def _write_chunk(self, parts, t0, t1, index_bytes, index_offsets, counts, pos) -> None:
        """Compress one chunk's records (joined) or, uncompressed, take its parts as they are (no copy);
        write the chunk record and its message indexes."""
        if self._compress is not None:
            records = parts[0] if len(parts) == 1 else b"".join(parts)
            n, crc = len(records), zlib.crc32(records)
            body = [self._compress(records)]
        else:
            body, n, crc = parts, 0, 0
            for part in parts:
                n += len(part)  # (memoryviews of bytes: len is the byte count)
                crc = zlib.crc32(part, crc)
        compression = (self._compression if self._compress is not None else "").encode()
        size = sum(len(b) for b in body)
        # the Chunk record (mcap.records.Chunk.write) framed here: no copy of the data into a builder
        head = struct.pack("<BQQQQI", Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + size,
                           t0, t1, n, crc) + struct.pack("<I", len(compression)) + compression + \
            struct.pack("<Q", size)
        chunk_len = len(head) + size
        chunk_offset = self._f.tell()
        self._f.write(head)
        for b in body:
            self._f.write(b)
        index_start = chunk_offset + chunk_len
        self._f.write(index_bytes)
        self._f.flush()  # a killed run keeps every chunk written so far
        for cid, k in counts.items():
            self._counts[cid] = self._counts.get(cid, 0) + k
        self._chunk_counts.append(counts)
        self._start_ns = t0 if self._start_ns is None else min(self._start_ns, t0)
        self._end_ns = max(self._end_ns, t1)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_len,
                message_index_offsets={cid: index_start + off for cid, off in index_offsets.items()},
                message_index_length=pos,
                compression=compression.decode(),
                compressed_size=size,
                uncompressed_size=n,
            )
        )

    def salvage(self, path: Path, end: Callable[[float], dict[str, str]]) -> float | None:
        """After a failed write (full disk, ``ulimit -f``): finalize the file at a complete chunk.

        The open file object is dropped with whatever it still buffered; the file is reopened,
        cut back to the end of the last chunk that is complete on disk, and DataEnd, a summary
        of the chunks kept and the footer are written there -- dropping one more chunk at a time
        if even that does not fit. ``end(t)`` gives the ``rodrun.end`` metadata to record when
        the kept data end at ``t`` s (added only if the original end record is lost). Returns
        that ``t`` (s) or None if nothing could be finalized.
        """
        try:
            self.close_pool()
        except Exception:  # noqa: BLE001 - the write error is the one already being reported
            self._pool = None
        try:
            self._f.close()
        except OSError:
            pass
        try:
            size = path.stat().st_size
        except OSError:
            return None
        ends = [ci.chunk_start_offset + ci.chunk_length + ci.message_index_length for ci in self._chunk_indexes]
        chunks, counts = list(self._chunk_indexes), list(self._chunk_counts)
        metadata, attachments = list(self._metadata_indexes), list(self._attachment_indexes)
        for keep in range(len(chunks), -1, -1):
            cut = ends[keep - 1] if keep else self.prologue_end
            if cut > size or cut < self.prologue_end:
                continue
            try:
                f = open(path, "r+b")
            except OSError:
                return None
            try:
                f.truncate(cut)
                f.seek(cut)
                self._f = f
                self._segments, self._sealed_bytes, self.block = [], 0, None
                self._chunk_indexes, self._chunk_counts = chunks[:keep], counts[:keep]
                self._counts = {cid: 0 for cid in self._counts}
                for c in self._chunk_counts:
                    for cid, k in c.items():
                        self._counts[cid] += k
                self._start_ns = min((ci.message_start_time for ci in self._chunk_indexes), default=None)
                self._end_ns = max((ci.message_end_time for ci in self._chunk_indexes), default=0)
                self._metadata_indexes = [m for m in metadata if m.offset + m.length <= cut]
                self._attachment_indexes = [a for a in attachments if a.offset + a.length <= cut]
                t_end = self._end_ns * 1e-9
                if not any(m.name == METADATA_END for m in self._metadata_indexes):
                    self.add_metadata(METADATA_END, end(t_end))
                self.finish()
                f.close()
                return t_end
            except OSError:
                try:
                    f.close()
                except OSError:
                    pass
        return None

    def finish(self) -> None:
        """Flush the open chunk, write DataEnd, summary (with offsets) and footer."""
        self.flush_chunk()
        self.close_pool()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._f.tell()
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            start = rb.count
            for r in records:
                r.write(rb)
            if rb.count > start:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=rb.count - start))

        stats = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_ns or 0,
            message_end_time=self._end_ns,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._f.write(summary)
        rb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(rb)
        self._f.write(rb.end())
        self._f.write(_MAGIC)
        self._f.flush()


class McapSink:
    """Sink (rodrun.channels.Sink) that writes a run to one MCAP file.

    Lifecycle: ``start(info)`` opens the file and writes schemas, channels, the
    ``rodrun`` metadata and the spec attachment; ``write(t, sample)`` once per
    recorded tick; ``finish(end)`` records how the run ended (the first call
    wins: later calls are ignored); ``write_metrics(metrics)`` (optional, also
    after ``finish``); ``close()`` writes summary and indexes and closes the
    file. ``close()`` is idempotent and safe in a ``finally`` (it is also
    called by ``__exit__``); a run closed without ``finish`` has no
    ``rodrun.end`` record (``read_run(...).end is None``).

    ``path``: output file (parent directories are created).
    ``compression``: 'none' (default: :data:`rodrun.channels.DEFAULT_LOG_COMPRESSION`), 'zstd' (level -1) or 'lz4'.
    ``chunk_size``: bytes of message records per chunk before compression.
    ``threaded``: compress and write chunks on a writer thread (overlapping the simulation).
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = DEFAULT_LOG_COMPRESSION,
                 chunk_size: int = 4 << 20, threaded: bool = True):
        if compression not in LOG_COMPRESSIONS:
            raise ParameterError(f"McapSink compression must be one of {list(LOG_COMPRESSIONS)}, got {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ParameterError(f"McapSink chunk_size must be a positive int (bytes), got {chunk_size!r}")
        self.path = Path(path)
        self.compression = compression
        self.chunk_size = chunk_size
        self.threaded = bool(threaded)  # chunks compressed and written by a writer thread
        self._file: io.BufferedWriter | None = None
        self._writer: _ChunkedWriter | None = None
        self._channel_ids: dict[str, int] = {}
        self._block: _TickBlock | None = None
        self._metrics_channel = 0
        self._seq = 0
        self._last_ns = 0
        self._end: RunEnd | None = None
        self._closed = False

    # -- Sink protocol
    def start(self, info: RunInfo) -> None:
        if self._writer is not None or self._closed:
            raise LogError(f"McapSink for {self.path} was already started")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
            w = _ChunkedWriter(
                self._file, chunk_size=self.chunk_size, compression=self.compression, library=f"rodrun/{__version__}",
                threaded=self.threaded,
            )
            for topic, fields in CHANNELS.items():
                sid = w.add_schema(
                    f"{SCHEMA_PACKAGE}.{message_name(topic)}", "protobuf", channel_schema(topic, fields).SerializeToString()
                )
                self._channel_ids[topic] = w.add_channel(topic, "protobuf", sid)
            msid = w.add_schema("rodrun.Metrics", "jsonschema", _METRICS_JSONSCHEMA)
            self._metrics_channel = w.add_channel(METRICS_TOPIC, "json", msid)
            now = datetime.now(timezone.utc)
            w.add_metadata(METADATA_RUN, run_metadata(info, now.isoformat(timespec="milliseconds")))
            w.add_attachment(
                SPEC_ATTACHMENT, SPEC_MEDIA_TYPE, info.spec_yaml.encode(), create_time=int(now.timestamp() * 1e9), log_time=0
            )
        except OSError as e:
            raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None
        self._block = w.set_block(
            [(topic, self._channel_ids[topic], fields) for topic, fields in CHANNELS.items()], field_lengths(info)
        )
        w.prologue_end = self._file.tell()
        self._layout = Layout(field_lengths(info))
        self._block.set_source({f"{topic}.{fname}": self._layout.slices[topic][fname]
                                for topic, fname, n in self._block.fields if n}, self._layout.width)
        self._chunk_window = None
        self._writer = w

    def write(self, t: float, sample: Sample) -> None:
        """Log one tick: copy every field into the next row of the tick block, then commit.

        Each field must have the length :func:`field_lengths` gives for the run's
        RunInfo (any array-like, any real dtype: converted to float64); a missing
        or wrong-sized field raises LogError naming it, and nothing of the tick is kept.
        """
        w, block = self._writer, self._block
        if w is None:
            raise LogError(f"McapSink.write on {self.path}: sink is not started or already closed")
        arrays: list[Any] = []
        try:
            for topic, get in block.getters:
                arrays += get(sample[topic])
        except KeyError as e:
            raise LogError(f"McapSink.write at t = {t!r}: sample lacks channel/field {e.args[0]!r}") from None
        try:
            ok = list(map(len, arrays)) == block.lengths and list(map(_DTYPE, arrays)) == block.dtypes
        except (TypeError, AttributeError):  # a Python float, a 0-d array, a list
            ok = False
        given = arrays
        if not ok:
            arrays = self._values_slow(t, arrays)
        elif block.copy:
            arrays = arrays.copy()
            for i in block.copy:  # e.g. the column views p[:, 0] the simulator hands
                arrays[i] = arrays[i].tobytes()
        parts = block.parts
        parts[1::2] = arrays
        try:
            tick = b"".join(parts)
        except (TypeError, ValueError, BufferError):  # an array that is not C-contiguous
            block.copy = [i for i, a in enumerate(arrays) if not isinstance(a, bytes) and not a.flags.c_contiguous]
            parts[1::2] = [a if isinstance(a, bytes) else a.tobytes() for a in arrays]
            tick = b"".join(parts)
        if len(tick) != block.size:  # e.g. an (n, 2) array where (n,) is due: len() alone passes it
            parts[1::2] = self._values_slow(t, given)
            tick = b"".join(parts)
        ns = _time_ns(t)
        seq = self._seq
        block.ticks.append((ns, seq, t, tick))  # the commit point: the tick is complete
        self._seq = seq + 1
        self._last_ns = ns
        if len(block.ticks) >= block.trigger:
            try:
                w.block_full()
            except OSError as e:
                raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None:
        """Log K ticks at once: t (K,) s, data (K, W) in the block layout of rodrun.channels.

        The block is encoded in one go (:meth:`_TickBlock.encode_block`); chunks are cut at
        multiples of :data:`CHUNK_SECONDS` of simulated time (and at ``chunk_size`` bytes), and
        each chunk is flushed to the file when written, so a killed run loses at most the
        open chunk.
        """
        w, block = self._writer, self._block
        if w is None:
            raise LogError(f"McapSink.write_block on {self.path}: sink is not started or already closed")
        t = np.asarray(t, dtype=_F64)
        data = np.ascontiguousarray(data, dtype=_F64)
        K = t.shape[0]
        if data.ndim != 2 or data.shape != (K, self._layout.width):
            raise LogError(f"McapSink.write_block on {self.path}: data of shape {data.shape}, expected "
                           f"({K}, {self._layout.width}) (the block layout of the run's RunInfo)")
        if K == 0:
            return
        ns = np.round(t * 1e9).astype(np.int64)
        if ns[0] < 0:
            raise LogError(f"MCAP log time must be >= 0 s, got t = {float(t[0])!r}")
        ns = ns.astype("<u8")
        window = (ns // _CHUNK_NS).astype(np.int64)
        cuts = np.flatnonzero(np.diff(window)) + 1
        try:
            for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [K]])):
                if self._chunk_window is not None and window[lo] != self._chunk_window and not w.open_chunk_empty:
                    w.flush_chunk()
                self._chunk_window = int(window[lo])
                seg = block.encode_block(ns[lo:hi], self._seq, t[lo:hi], data[lo:hi])
                w.add_segment(seg)
                self._seq += int(hi - lo)
        except OSError as e:
            raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None
        self._last_ns = int(ns[-1])

    def _values_slow(self, t: float, arrays: list[Any]) -> list[bytes]:
        """Raw float64 bytes of each field when they are not all (n,) float64 arrays (lists,
        other dtypes, other shapes of the right size); LogError naming a wrong-sized field."""
        parts = []
        for (topic, name, n), value in zip(self._block.fields, arrays):
            try:
                flat = np.asarray(value, dtype=_F64).reshape(-1)
            except (TypeError, ValueError) as e:
                raise LogError(f"McapSink.write at t = {t!r}: {topic} field {name!r} is not numeric ({e})") from None
            if flat.shape[0] != n:
                raise LogError(
                    f"McapSink.write at t = {t!r}: {topic} field {name!r} has {flat.shape[0]} values, "
                    f"expected {n} (from the run's RunInfo)"
                )
            parts.append(flat.tobytes())
        return parts

    def drain(self) -> None:
        """Write the open chunk and wait until every chunk is in the file (``simulate`` calls it before it
        reads the run's wall clock: the run's wall time covers finishing the log)."""
        if self._writer is None or self._end is not None:
            return
        try:
            self._writer.flush_chunk()
            self._writer.drain()
        except OSError as e:
            raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None

    def finish(self, end: RunEnd) -> None:
        if self._writer is None or self._end is not None:
            return
        self._end = end
        try:
            # every tick before the end record: a file cut after it then holds the whole run
            self._writer.flush_chunk()
            self._writer.add_metadata(
                METADATA_END,
                {
                    "status": end.status,
                    "sim_time": repr(float(end.sim_time)),
                    "wall_time": repr(float(end.wall_time)),
                    "steps": str(int(end.steps)),
                    "message": end.message,
                    "end_time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                },
            )
        except OSError as e:
            raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None

    # -- extras
    def write_metrics(self, metrics: Mapping[str, Any]) -> None:
        """Write the final metrics as one JSON message on /metrics (log time = end of run)."""
        if self._writer is None:
            raise LogError(f"McapSink.write_metrics on {self.path}: sink is not started or already closed")
        try:
            data = json.dumps(_json_safe(metrics), sort_keys=True, allow_nan=False).encode()
        except (TypeError, ValueError) as e:
            raise LogError(f"metrics for {self.path} are not JSON-serializable: {e}") from None
        ns = self._last_ns if self._end is None else max(self._last_ns, _time_ns(self._end.sim_time))
        try:
            self._writer.add_tick(ns, 0, [(self._metrics_channel, data)])
        except OSError as e:
            raise LogWriteError(f"cannot write MCAP log {self.path}: {e.strerror or e}") from None

    def close(self) -> None:
        """Finalize (summary, indexes, footer) and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        w, f = self._writer, self._file
        self._writer = self._file = None
        self._block = None
        if f is None:
            return
        try:
            if w is not None:
                w.finish()
            f.close()
        except OSError as e:
            t_end = self._salvage(w) if w is not None else None
            self.salvaged_to = t_end
            raise LogWriteError(f"cannot finalize MCAP log {self.path}: {e.strerror or e}{self.salvage_note()}") from None
        finally:
            if not f.closed:
                try:
                    f.close()
                except OSError:
                    pass

    def _salvage(self, w: "_ChunkedWriter") -> float | None:
        end = self._end

        def end_record(t: float) -> dict[str, str]:
            why = "the log could not be written to its end (disk full or file size limit)"
            return {
                "status": "interrupted" if end is None or end.status == "completed" else end.status,
                "sim_time": repr(float(t)),
                "wall_time": repr(float(end.wall_time) if end is not None else 0.0),
                "steps": str(int(end.steps) if end is not None else 0),
                "message": why if end is None or not end.message else f"{end.message}; {why}",
                "end_time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            }

        return w.salvage(self.path, end_record)

    def salvage_note(self) -> str:
        """'; finalized up to t = ... s' after a failed write, or '' (for error messages)."""
        t = getattr(self, "salvaged_to", None)
        if t is None:
            return "; the log could not be finalized" if hasattr(self, "salvaged_to") else ""
        return f"; the log is finalized with the data up to t = {t:.6g} s (status interrupted)"

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "McapSink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


