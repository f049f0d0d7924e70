"""The MCAP run log: writer sink, reader back to arrays, and a file summary.

One ``.mcap`` file per run (https://mcap.dev/spec). Layout:

- one topic per channel of :data:`rodrun.channels.CHANNELS` (``/plant``,
  ``/estimate``, ...), message encoding ``protobuf``. Each schema is a
  ``google.protobuf.FileDescriptorSet`` built at runtime from the field list
  (no protoc step), e.g. ``/plant`` -> ``rodrun.Plant``::

      message Plant { double t = 1; repeated double theta = 2;
                      repeated double theta_dot = 3; repeated double x = 4; repeated double y = 5; }

  repeated doubles are packed (proto3 default), so Foxglove and Rerun decode
  them with their generic protobuf decoders. ``t`` is the simulation time in s;
  the MCAP ``log_time`` and ``publish_time`` are the same time in integer ns.
- ``/metrics``: one JSON message (message encoding ``json``, schema encoding
  ``jsonschema``, schema name ``rodrun.Metrics``), written once after the run.
  JSON rather than protobuf because the metrics dict is open-ended (names and
  nesting change with the experiment) and Foxglove decodes JSON+jsonschema
  natively; non-finite floats are written as the strings ``"NaN"``,
  ``"Infinity"``, ``"-Infinity"`` (strict JSON has no such numbers) and
  turned back into floats by :func:`read_run`.
- metadata ``rodrun`` (written at start): rodrun version, spec hash (sha256 of
  the resolved spec YAML), seed, name, start time (UTC ISO 8601) and every
  :class:`~rodrun.channels.RunInfo` field as JSON under ``info.<field>``;
  metadata ``rodrun.end`` (written by ``finish``): status, sim_time, wall_time,
  steps, message, end time.
- attachment ``spec.resolved.yaml`` (``application/yaml``): the resolved spec,
  enough to re-run the experiment.
- chunked (``chunk_size`` bytes before compression), zstd-compressed (level 1),
  with summary, statistics, chunk/message/metadata/attachment indexes and
  summary offsets. Written by a lean chunk writer (:class:`_ChunkedWriter`) on
  top of mcap's record classes: a run's tick has a fixed byte layout
  (:class:`_TickBlock`), so a tick costs one ``bytes.join`` of constant bytes and
  the sample's arrays, and a chunk is those ticks plus vectorized stamps. Read
  back through ``mcap.reader.make_reader`` (summary, metadata, attachments)
  plus a struct-based split of each decompressed chunk.

The metadata and the attachment are written at start, before any chunk, so a
run that dies without ``close()`` still carries its spec and description;
:func:`read_run` with ``allow_truncated=True`` recovers every complete chunk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import operator
import os
import struct
import typing
import zlib
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor_pool import DescriptorPool
from google.protobuf.message_factory import GetMessageClass
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from . import __version__
from .channels import CHANNELS, Layout, RunEnd, RunInfo, Sample, field_lengths
from .errors import LogError, LogWriteError, ParameterError

METRICS_TOPIC = "/metrics"
METADATA_RUN = "rodrun"
METADATA_END = "rodrun.end"
SPEC_ATTACHMENT = "spec.resolved.yaml"
SPEC_MEDIA_TYPE = "application/yaml"
SCHEMA_PACKAGE = "rodrun"

_COMPRESSIONS = ("zstd", "lz4", "none")
_MAGIC = b"\x89MCAP0\r\n"
_F64 = np.dtype("<f8")
_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


# ------------------------------------------------------------------- schemas
def message_name(topic: str) -> str:
    """Protobuf message name of a channel topic: '/plant' -> 'Plant'."""
    return "".join(part.capitalize() for part in topic.strip("/").replace("/", "_").split("_"))


def channel_schema(topic: str, fields: Iterable[str]) -> descriptor_pb2.FileDescriptorSet:
    """FileDescriptorSet of ``rodrun.<Name> { double t = 1; repeated double <field> = 2.. }``.

    Field numbers follow the order of ``fields`` (CHANNELS order), starting at 2;
    repeated doubles are explicitly packed.
    """
    name = message_name(topic)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"rodrun/{name.lower()}.proto", package=SCHEMA_PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name=name)
    FD = descriptor_pb2.FieldDescriptorProto
    msg.field.add(name="t", number=1, type=FD.TYPE_DOUBLE, label=FD.LABEL_OPTIONAL, json_name="t")
    for number, fname in enumerate(fields, start=2):
        f = msg.field.add(
            name=fname, number=number, type=FD.TYPE_DOUBLE, label=FD.LABEL_REPEATED, json_name=fname
        )
        f.options.packed = True
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(fdp)
    return fds


_METRICS_JSONSCHEMA = json.dumps(
    {
        "title": "rodrun.Metrics",
        "description": "Final metrics of a rodrun run (rodrun.metrics); non-finite floats as strings.",
        "type": "object",
    },
    sort_keys=True,
).encode()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


class _ChannelEncoder:
    """Hand-rolled protobuf encoding of one channel message, message by message.

    The reference for :class:`_TickBlock`'s fixed layout (the tests check that both
    write identical files) and an encoder for messages of any field lengths.

    Wire format: ``t`` as fixed64 (key 0x09, always written, also when 0.0), then
    each non-empty field as a packed run: key, varint byte length, raw little-endian
    float64 bytes. Byte-identical to what protobuf would emit for the same values
    (except that protobuf omits ``t`` when it is exactly 0.0; both decode the same).
    """

    _T = struct.Struct("<Bd")

    def __init__(self, topic: str, fields: tuple[str, ...]):
        self.topic = topic
        self.fields = fields
        self._keys = [_varint((number << 3) | 2) for number in range(2, len(fields) + 2)]
        # (field index, byte length) -> key + length prefix; filled on first sight
        self._prefix: dict[tuple[int, int], bytes] = {}

    def encode(self, t: float, values: Mapping[str, np.ndarray]) -> bytes:
        parts = [self._T.pack(0x09, t)]
        prefix = self._prefix
        for i, fname in enumerate(self.fields):
            a = values[fname]
            try:  # builtin dtypes are singletons: `is` is the cheap exact test
                raw = a.tobytes() if a.dtype is _F64 else np.asarray(a, _F64).tobytes()
            except AttributeError:  # a list or a Python float
                raw = np.asarray(a, _F64).tobytes()
            n = len(raw)
            if n:
                p = prefix.get((i, n))
                if p is None:
                    p = prefix[(i, n)] = self._keys[i] + _varint(n)
                parts.append(p)
                parts.append(raw)
        return b"".join(parts)


# ------------------------------------------------------------------- writer
def _json_safe(value: Any) -> Any:
    """numpy scalars/arrays -> Python; non-finite floats -> 'NaN'/'Infinity'/'-Infinity'."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    return value


def _from_json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _from_json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_from_json_safe(v) for v in value]
    if isinstance(value, str) and value in _NONFINITE:
        return _NONFINITE[value]
    return value


def _time_ns(t: float) -> int:
    ns = round(t * 1e9)
    if ns < 0:
        raise LogError(f"MCAP log time must be >= 0 s, got t = {t!r}")
    return ns


def run_metadata(info: RunInfo, start_time: str) -> dict[str, str]:
    """The ``rodrun`` metadata record of a run (all values strings, as MCAP requires)."""
    md = {
        "rodrun_version": __version__,
        "spec_sha256": hashlib.sha256(info.spec_yaml.encode()).hexdigest(),
        "seed": str(info.seed),
        "name": info.name,
        "start_time": start_time,
        "time_base": "log_time = publish_time = simulation time in ns; field t in s",
    }
    for f in dataclasses.fields(RunInfo):
        if f.name != "spec_yaml":
            md[f"info.{f.name}"] = json.dumps(getattr(info, f.name))
    return md


# Message record header: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_HEADER_SIZE = _MESSAGE_HEADER.size  # 31 bytes = 9 record framing + 22
_INDEX_HEADER = struct.Struct("<BQHI")  # Message Index: opcode, length, channel id, records length
_ZSTD_LEVEL = 1  # ~2.3x faster than zstd's default level 3 on rod data, files ~1 % larger
#: simulated time per chunk at most (McapSink.write_block): a killed run keeps all but the open chunk
CHUNK_SECONDS = 0.1
_CHUNK_NS = round(CHUNK_SECONDS * 1e9)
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
        self.value_dtype = np.dtype({"names": [v[0] for v in vals], "formats": [(_F64, (v[1],)) for v in vals],
                                     "offsets": [v[2] for v in vals], "itemsize": size})
        self._stamps = [topic for topic, _, _ in channels]
        # join template: constants at the even places, the tick's arrays go to [1::2]
        self.parts: list[Any] = [None] * (2 * len(consts) - 1)
        self.parts[::2] = consts
        self.copy: list[int] = []  # array places that were not C-contiguous last tick
        self.ticks: list[tuple[int, int, float, bytes]] = []  # committed ticks: (ns, seq, t, bytes)
        self.trigger = 1  # ticks after which the writer must seal/flush (set by the writer)

    def encode_block(self, ns: np.ndarray, seq0: int, t: np.ndarray, columns: list[tuple[str, np.ndarray]]
                     ) -> tuple[bytes, list[tuple[int, np.ndarray, np.ndarray]], int, int]:
        """K ticks at once as a sealed segment (records, [(cid, ns, offsets)], t0, t1) -- the bytes
        of K :meth:`take`-joined ticks, built by numpy: the constant template tiled, then the stamps
        and every field's (K, n) values written through strided structured views.

        columns: ("topic.field", (K, n) float64 values) for every non-empty field.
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
        vview = flat.view(self.value_dtype)
        for name, values in columns:
            vview[name] = values
        del view, vview
        offsets = np.arange(K, dtype=np.int64) * self.size
        entries = [(cid, ns, offsets + off) for cid, off in self.records]
        return flat.tobytes(), entries, int(ns[0]), int(ns[-1])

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

    def __init__(self, f: io.BufferedWriter, *, chunk_size: int, compression: str, library: str):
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
        f.write(_MAGIC)
        self._record(Header(profile="", library=library))

    def _record(self, record: Any) -> tuple[int, int]:
        """Write one record to the data section; returns (file offset, length)."""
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
        records = segments[0][0] if len(segments) == 1 else b"".join(seg[0] for seg in segments)
        compressed = self._compress(records) if self._compress is not None else bytes(records)
        chunk = Chunk(
            compression=self._compression if self._compress is not None else "",
            data=compressed,
            message_start_time=t0,
            message_end_time=t1,
            uncompressed_crc=zlib.crc32(records),
            uncompressed_size=len(records),
        )
        rb = RecordBuilder()
        chunk.write(rb)
        chunk_bytes = rb.end()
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
        chunk_offset = self._f.tell()
        self._f.write(chunk_bytes)
        index_start = chunk_offset + len(chunk_bytes)
        self._f.write(b"".join(index_parts))
        for cid, k in counts.items():
            self._counts[cid] = self._counts.get(cid, 0) + k
        self._chunk_counts.append(counts)
        self._f.flush()  # a killed run keeps every chunk written so far
        self._start_ns = t0 if self._start_ns is None else min(self._start_ns, t0)
        self._end_ns = max(self._end_ns, t1)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=t0,
                message_end_time=t1,
                chunk_start_offset=chunk_offset,
                chunk_length=len(chunk_bytes),
                message_index_offsets={cid: index_start + off for cid, off in index_offsets.items()},
                message_index_length=pos,
                compression=chunk.compression,
                compressed_size=len(compressed),
                uncompressed_size=len(records),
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
    ``compression``: 'zstd' (default), 'lz4' or 'none'.
    ``chunk_size``: bytes of message records per chunk before compression.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str = "zstd", chunk_size: int = 4 << 20):
        if compression not in _COMPRESSIONS:
            raise ParameterError(f"McapSink compression must be one of {list(_COMPRESSIONS)}, got {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size <= 0:
            raise ParameterError(f"McapSink chunk_size must be a positive int (bytes), got {chunk_size!r}")
        self.path = Path(path)
        self.compression = compression
        self.chunk_size = chunk_size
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
                self._file, chunk_size=self.chunk_size, compression=self.compression, library=f"rodrun/{__version__}"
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
        self._block_columns = [(f"{topic}.{fname}", self._layout.slices[topic][fname])
                               for topic, fname, n in self._block.fields if n]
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
        data = np.asarray(data, dtype=_F64)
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
        cols = self._block_columns
        window = (ns // _CHUNK_NS).astype(np.int64)
        cuts = np.flatnonzero(np.diff(window)) + 1
        try:
            for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [K]])):
                if self._chunk_window is not None and window[lo] != self._chunk_window and not w.open_chunk_empty:
                    w.flush_chunk()
                self._chunk_window = int(window[lo])
                seg = block.encode_block(ns[lo:hi], self._seq, t[lo:hi],
                                         [(name, data[lo:hi, sl]) for name, sl in cols])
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


# ------------------------------------------------------------------- reader
@dataclass
class LoggedRun:
    """A run read back from its MCAP log; ``channels`` has SimResult's layout:
    ``channels[topic]["t"]`` (T,) s and ``channels[topic][field]`` (T, len) float64."""

    path: Path
    info: RunInfo
    end: RunEnd | None
    metadata: dict[str, dict[str, str]]
    spec_yaml: str
    metrics: dict | None
    channels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    truncated: bool = False  # True: no valid summary/footer; channels hold the readable prefix


class _Messages:
    """Log times (ns) and payloads of one channel, in file order."""

    __slots__ = ("log_ns", "data")

    def __init__(self) -> None:
        self.log_ns: list[int] = []
        self.data: list[bytes] = []

    def __len__(self) -> int:
        return len(self.data)


@dataclass
class _Raw:
    """Records gathered from a file, by either the indexed or the linear path."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, _Messages] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    truncated: bool = False
    stop_reason: str = ""
    summary: Any = None
    header_library: str = ""

    def add(self, cid: int, log_ns: int, data: bytes) -> None:
        m = self.messages.get(cid)
        if m is None:
            m = self.messages[cid] = _Messages()
        m.log_ns.append(log_ns)
        m.data.append(data)


def _check_file(path: Path) -> io.BufferedReader:
    """The open log: a regular file (a FIFO or device is refused, never read) with MCAP's magic."""
    from .safeio import open_user_file

    if not path.exists():
        raise LogError(f"MCAP log not found: {path}")
    if not path.is_file():
        raise LogError(f"MCAP log is not a file: {path}")
    f = open_user_file(path, "MCAP log", LogError)
    if f.read(len(_MAGIC)) != _MAGIC:
        f.close()
        raise LogError(f"not an MCAP file (bad magic bytes): {path}")
    f.seek(0)
    return f


def _describe(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _read_indexed(f: io.BufferedReader) -> _Raw:
    """Read through the summary (raises on a missing/corrupt footer or chunk)."""
    reader = make_reader(f)
    header = reader.get_header()
    summary = reader.get_summary()
    raw = _Raw(header_library=header.library)
    if summary is None:  # a valid file written without a summary: scan it
        f.seek(0)
        return _read_linear(f, tolerant=False)
    raw.summary = summary
    raw.schemas = dict(summary.schemas)
    raw.channels = dict(summary.channels)
    for ci in sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset):
        _read_chunk_messages(f, ci, raw)
    raw.metadata = list(reader.iter_metadata())
    raw.attachments = list(reader.iter_attachments())
    return raw


_RECORD = struct.Struct("<BQ")
_MESSAGE_BODY = struct.Struct("<HIQ")  # channel id, sequence, log time


def _read_chunk_messages(f: io.BufferedReader, ci: ChunkIndex, raw: _Raw) -> None:
    """Decompress one chunk (CRC checked) and collect its messages.

    The chunk record is read with mcap's ``Chunk.read``; the records inside are
    split with ``struct.unpack_from`` on the decompressed bytes, ~10x faster
    than ``McapReader.iter_messages`` (which builds a Message dataclass through
    five reads per record).
    """
    f.seek(ci.chunk_start_offset + 9)
    chunk = Chunk.read(ReadDataStream(f))
    if chunk.compression == "zstd":
        import zstandard

        buf = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        buf = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        buf = chunk.data
    else:
        raise LogError(f"unsupported chunk compression {chunk.compression!r}")
    if len(buf) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(buf) != chunk.uncompressed_crc):
        raise McapError(f"chunk at offset {ci.chunk_start_offset} fails its size/CRC check")
    record, body = _RECORD.unpack_from, _MESSAGE_BODY.unpack_from
    off, n = 0, len(buf)
    while off < n:
        op, length = record(buf, off)
        start = off + 9
        off = start + length
        if off > n:
            raise McapError(f"record overruns chunk at offset {ci.chunk_start_offset}")
        if op == 0x05:
            cid, _seq, log_ns = body(buf, start)
            raw.add(cid, log_ns, buf[start + 22 : off])
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):  # other writers may keep these only in chunks
            rec = (Schema if op == Opcode.SCHEMA else Channel).read(ReadDataStream(io.BytesIO(buf[start:off])))
            known = raw.schemas if op == Opcode.SCHEMA else raw.channels
            known.setdefault(rec.id, rec)


def _read_linear(f: io.BufferedReader, *, tolerant: bool) -> _Raw:
    """Scan records from the start; with ``tolerant`` stop quietly at the first unreadable one."""
    raw = _Raw()
    records = StreamReader(f, skip_magic=False, validate_crcs=True).records
    saw_footer = False
    while True:
        try:
            record = next(records)
        except StopIteration:
            break
        except Exception as e:  # anything past this point is unreadable
            if not tolerant:
                raise
            raw.truncated = True
            raw.stop_reason = _describe(e)
            break
        kind = type(record).__name__
        if kind == "Header":
            raw.header_library = record.library
        elif isinstance(record, Schema):
            raw.schemas[record.id] = record
        elif isinstance(record, Channel):
            raw.channels[record.id] = record
        elif isinstance(record, Message):
            raw.add(record.channel_id, record.log_time, record.data)
        elif isinstance(record, Metadata):
            raw.metadata.append(record)
        elif isinstance(record, Attachment):
            raw.attachments.append(record)
        elif kind == "Footer":
            saw_footer = True
    if not saw_footer:
        raw.truncated = True
        raw.stop_reason = raw.stop_reason or "end of file before the footer"
    return raw


def _load(path: str | os.PathLike, allow_truncated: bool) -> tuple[Path, _Raw]:
    path = Path(path)
    with _check_file(path) as f:
        try:
            return path, _read_indexed(f)
        except Exception as e:  # the mcap reader raises many kinds on bad bytes
            reason = _describe(e)
            f.seek(-len(_MAGIC), os.SEEK_END)
            if f.read(len(_MAGIC)) != _MAGIC:  # the common case: the writer was killed mid-run
                reason = "no footer at the end of the file: the writing run was killed or is still running"
        if not allow_truncated:
            raise LogError(
                f"truncated or corrupt MCAP log {path} ({reason}); "
                "`rodrun info --allow-truncated` (or read_run(..., allow_truncated=True)) recovers the readable part"
            )
        f.seek(0)
        try:
            raw = _read_linear(f, tolerant=True)
        except Exception as e:
            raise LogError(f"unreadable MCAP log {path}: {_describe(e)}") from None
        raw.truncated = True
        raw.stop_reason = raw.stop_reason or reason
        return path, raw


# -- protobuf decoding
@dataclass(frozen=True)
class _Layout:
    t_number: int | None  # field number of the scalar double 't', if the schema has one
    fields: tuple[tuple[str, int], ...]  # (name, number) of the repeated double fields


def _schema_layout(topic: str, schema: Schema | None) -> tuple[_Layout, Any]:
    """Field layout and protobuf message class of a channel schema; only rodrun-style
    schemas (a double 't' plus repeated doubles) are accepted."""
    if schema is None or schema.encoding != "protobuf":
        enc = None if schema is None else schema.encoding
        raise LogError(f"channel {topic}: expected a protobuf schema, got {enc!r}")
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        pool = DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        desc = pool.FindMessageTypeByName(schema.name)
    except Exception as e:
        raise LogError(f"channel {topic}: unreadable protobuf schema {schema.name!r} ({_describe(e)})") from None
    FD = descriptor_pb2.FieldDescriptorProto
    t_number, fields = None, []
    for fdesc in desc.fields:
        repeated = fdesc.label == FD.LABEL_REPEATED if hasattr(fdesc, "label") else fdesc.is_repeated
        if fdesc.type != FD.TYPE_DOUBLE:
            raise LogError(f"channel {topic}: field {fdesc.name!r} of {schema.name} is not double")
        if fdesc.name == "t" and not repeated:
            t_number = fdesc.number
        elif repeated:
            fields.append((fdesc.name, fdesc.number))
        else:
            raise LogError(f"channel {topic}: scalar field {fdesc.name!r} of {schema.name} is not supported")
    return _Layout(t_number, tuple(fields)), GetMessageClass(desc)


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    """The protobuf varint at data[i:] and the offset just past it."""
    value, shift = 0, 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def _parse_wire(data: bytes) -> list[tuple[int, int, int, int]] | None:
    """(number, wire type, value offset, value length) of each field, or None if not
    of the fixed64 / length-delimited kinds the fast path handles."""
    out, i, n = [], 0, len(data)
    while i < n:
        key, i = _read_varint(data, i)
        number, wt = key >> 3, key & 7
        if wt == 1:
            out.append((number, 1, i, 8))
            i += 8
        elif wt == 2:
            length, i = _read_varint(data, i)
            out.append((number, 2, i, length))
            i += length
        else:
            return None
    return out if i == n else None


def _decode_fast(layout: _Layout, payloads: list[bytes]) -> dict[str, np.ndarray] | None:
    """Vectorized decode when every message has the same byte layout (what McapSink
    writes): one (T, L) byte matrix, checked key/length bytes, strided float64 views."""
    L = len(payloads[0])
    if L == 0 or any(len(p) != L for p in payloads):
        return None
    try:
        wire = _parse_wire(payloads[0])
    except IndexError:
        return None
    if wire is None:
        return None
    numbers = [w[0] for w in wire]
    if len(set(numbers)) != len(numbers):
        return None
    by_number = {w[0]: w for w in wire}
    if layout.t_number is not None and layout.t_number in by_number and by_number[layout.t_number][1] != 1:
        return None
    T = len(payloads)
    rows = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(T, L)
    framing = np.ones(L, dtype=bool)
    for _num, _wt, off, length in wire:
        framing[off : off + length] = False
    if framing.any() and not (rows[:, framing] == rows[0, framing]).all():
        return None
    out: dict[str, np.ndarray] = {}

    def take(off: int, length: int) -> np.ndarray:
        # always a fresh, aligned, writable copy (rows is a read-only view of the payload bytes)
        return np.array(rows[:, off : off + length], order="C").view(_F64).reshape(T, length // 8)

    if layout.t_number is not None and layout.t_number in by_number:
        _, _, off, length = by_number[layout.t_number]
        out["t"] = take(off, length)[:, 0].copy()
    for name, number in layout.fields:
        w = by_number.get(number)
        if w is None:
            out[name] = np.zeros((T, 0))
        elif w[1] != 2 or w[3] % 8:
            return None
        else:
            out[name] = take(w[2], w[3])
    return out


def _decode_generic(topic: str, layout: _Layout, cls: Any, payloads: list[bytes]) -> dict[str, np.ndarray]:
    """Per-message protobuf decode (messages written by other tools / changing layout)."""
    cols: dict[str, list] = {name: [] for name, _ in layout.fields}
    ts = []
    for k, data in enumerate(payloads):
        msg = cls()
        try:
            msg.ParseFromString(data)
        except Exception as e:
            raise LogError(f"channel {topic}: message {k} does not decode ({_describe(e)})") from None
        if layout.t_number is not None:
            ts.append(msg.t)
        for name, _ in layout.fields:
            cols[name].append(np.asarray(getattr(msg, name), dtype=np.float64))
    out: dict[str, np.ndarray] = {}
    if layout.t_number is not None:
        out["t"] = np.asarray(ts, dtype=np.float64)
    for name, vals in cols.items():
        lengths = {v.shape[0] for v in vals}
        if len(lengths) > 1:
            raise LogError(f"channel {topic}: field {name!r} changes length within the log ({sorted(lengths)})")
        out[name] = np.stack(vals) if vals else np.zeros((0, 0))
    return out


def _decode_channel(topic: str, schema: Schema | None, messages: _Messages) -> dict[str, np.ndarray]:
    layout, cls = _schema_layout(topic, schema)
    log_ns = np.asarray(messages.log_ns, dtype=np.int64)
    payloads = messages.data
    if np.any(np.diff(log_ns) < 0):
        order = np.argsort(log_ns, kind="stable")
        payloads = [payloads[i] for i in order]
        log_ns = log_ns[order]
    if not payloads:
        out = {name: np.zeros((0, 0)) for name, _ in layout.fields}
    else:
        out = _decode_fast(layout, payloads)
        if out is None:
            out = _decode_generic(topic, layout, cls, payloads)
    if "t" not in out:
        out["t"] = log_ns * 1e-9
    return {"t": out.pop("t"), **out}


# -- metadata back to RunInfo / RunEnd
_RUNINFO_TYPES = typing.get_type_hints(RunInfo)


def _run_info(md: Mapping[str, str], spec_yaml: str, path: Path) -> RunInfo:
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(RunInfo):
        if f.name == "spec_yaml":
            continue
        key = f"info.{f.name}"
        if key not in md:
            raise LogError(f"MCAP log {path}: metadata '{METADATA_RUN}' lacks {key!r}")
        try:
            value = json.loads(md[key])
        except json.JSONDecodeError:
            raise LogError(f"MCAP log {path}: metadata {key!r} is not JSON: {md[key]!r}") from None
        if typing.get_origin(_RUNINFO_TYPES[f.name]) is tuple:
            value = tuple(value)
        kwargs[f.name] = value
    return RunInfo(**kwargs, spec_yaml=spec_yaml)


def _run_end(md: Mapping[str, str], path: Path) -> RunEnd:
    try:
        return RunEnd(
            status=md["status"],  # type: ignore[arg-type]
            sim_time=float(md["sim_time"]),
            wall_time=float(md["wall_time"]),
            steps=int(md["steps"]),
            message=md.get("message", ""),
        )
    except (KeyError, ValueError) as e:
        raise LogError(f"MCAP log {path}: bad '{METADATA_END}' metadata ({_describe(e)})") from None


def read_run(path: str | os.PathLike, *, allow_truncated: bool = False) -> LoggedRun:
    """Read a run log back into arrays (the layout of SimResult.channels).

    Raises LogError (one line) for a missing file, a non-MCAP file, or a
    truncated/corrupt one. With ``allow_truncated=True`` a file without a valid
    summary is scanned from the start and everything up to the first unreadable
    record is returned, with ``truncated=True`` (``end`` is then usually None).
    """
    path, raw = _load(path, allow_truncated)
    metadata: dict[str, dict[str, str]] = {}
    for rec in raw.metadata:
        metadata[rec.name] = dict(rec.metadata)
    if METADATA_RUN not in metadata:
        raise LogError(f"MCAP log {path} has no '{METADATA_RUN}' metadata: not a rodrun log")
    spec_yaml = ""
    for att in raw.attachments:
        if att.name == SPEC_ATTACHMENT:
            spec_yaml = att.data.decode()
    info = _run_info(metadata[METADATA_RUN], spec_yaml, path)
    end = _run_end(metadata[METADATA_END], path) if METADATA_END in metadata else None

    channels: dict[str, dict[str, np.ndarray]] = {}
    metrics = None
    for cid, ch in sorted(raw.channels.items()):
        msgs = raw.messages.get(cid, _Messages())
        if ch.topic == METRICS_TOPIC:
            if msgs:
                try:
                    metrics = _from_json_safe(json.loads(msgs.data[-1]))
                except (json.JSONDecodeError, UnicodeDecodeError) as e:
                    raise LogError(f"MCAP log {path}: {METRICS_TOPIC} message is not JSON ({e})") from None
            continue
        if ch.message_encoding != "protobuf":
            continue  # not one of ours; leave foreign channels alone
        arrays = _decode_channel(ch.topic, raw.schemas.get(ch.schema_id), msgs)
        if not msgs and ch.topic in CHANNELS:  # no tick recorded: give the fields their widths
            widths = field_lengths(info)[ch.topic]
            arrays = {"t": arrays["t"], **{f: np.zeros((0, widths.get(f, 0))) for f in arrays if f != "t"}}
        channels[ch.topic] = arrays
    return LoggedRun(
        path=path,
        info=info,
        end=end,
        metadata=metadata,
        spec_yaml=spec_yaml,
        metrics=metrics,
        channels=channels,
        truncated=raw.truncated,
    )


# ------------------------------------------------------------------- summary
def summarize(path: str | os.PathLike, *, allow_truncated: bool = False) -> dict:
    """Facts about a log for ``rodrun info`` (JSON-serializable dict).

    Keys: path, size_bytes, library, truncated, stop_reason, message_count,
    start_time / end_time / duration (simulation time, s), chunk_count,
    compression, channels (topic, schema, schema_encoding, message_encoding,
    message_count), metadata {name: {key: value}}, attachments (name,
    media_type, size_bytes).
    """
    path, raw = _load(path, allow_truncated)
    if not any(rec.name == METADATA_RUN for rec in raw.metadata):  # the same words as read_run
        raise LogError(f"MCAP log {path} has no '{METADATA_RUN}' metadata: not a rodrun log")
    schemas = raw.schemas
    chans = []
    counts = {cid: len(msgs) for cid, msgs in raw.messages.items()}
    stats = raw.summary.statistics if raw.summary is not None else None
    if stats is not None:
        counts = dict(stats.channel_message_counts)
    for cid, ch in sorted(raw.channels.items()):
        sch = schemas.get(ch.schema_id)
        chans.append(
            {
                "topic": ch.topic,
                "schema": sch.name if sch else "",
                "schema_encoding": sch.encoding if sch else "",
                "message_encoding": ch.message_encoding,
                "message_count": int(counts.get(cid, 0)),
            }
        )
    all_ns = [ns for msgs in raw.messages.values() for ns in msgs.log_ns]
    if stats is not None and stats.message_count:
        start_ns, end_ns = stats.message_start_time, stats.message_end_time
    elif all_ns:
        start_ns, end_ns = min(all_ns), max(all_ns)
    else:
        start_ns = end_ns = 0
    chunk_indexes = raw.summary.chunk_indexes if raw.summary is not None else []
    return {
        "path": str(path),
        "size_bytes": path.stat().st_size,
        "library": raw.header_library,
        "truncated": raw.truncated,
        "stop_reason": raw.stop_reason,
        "message_count": int(sum(c["message_count"] for c in chans)),
        "start_time": start_ns * 1e-9,
        "end_time": end_ns * 1e-9,
        "duration": (end_ns - start_ns) * 1e-9,
        "chunk_count": len(chunk_indexes) if raw.summary is not None else None,
        "compression": sorted({ci.compression or "none" for ci in chunk_indexes}),
        "channels": chans,
        "metadata": {rec.name: dict(rec.metadata) for rec in raw.metadata},
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "size_bytes": len(a.data)} for a in raw.attachments
        ],
    }


def _human_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def format_summary(d: Mapping[str, Any]) -> str:
    """Human-readable text of :func:`summarize`'s dict (for ``rodrun info``)."""
    run = d["metadata"].get(METADATA_RUN, {})
    end = d["metadata"].get(METADATA_END)
    lines = [
        f"file:        {d['path']} ({_human_bytes(d['size_bytes'])})",
        f"library:     {d['library']}",
    ]
    if d["truncated"]:
        lines.append(f"TRUNCATED:   no valid summary/footer ({d['stop_reason']}); showing the readable part")
    if run:
        lines += [
            f"run:         {run.get('name', '?')}  seed {run.get('seed', '?')}  rodrun {run.get('rodrun_version', '?')}",
            f"started:     {run.get('start_time', '?')}",
            f"spec sha256: {run.get('spec_sha256', '?')}",
        ]
    if end:
        msg = f"  ({end['message']})" if end.get("message") else ""
        lines.append(
            f"status:      {end.get('status', '?')}  sim {float(end.get('sim_time', 'nan')):.4g} s"
            f"  wall {float(end.get('wall_time', 'nan')):.3g} s  steps {end.get('steps', '?')}{msg}"
        )
    else:
        lines.append("status:      unknown (no 'rodrun.end' record: the run did not finish)")
    comp = ", ".join(d["compression"]) or "-"
    chunks = "?" if d["chunk_count"] is None else d["chunk_count"]
    lines.append(
        f"messages:    {d['message_count']} in {chunks} chunk{'' if chunks == 1 else 's'} ({comp}); "
        f"t = {d['start_time']:.6g} .. {d['end_time']:.6g} s (duration {d['duration']:.6g} s)"
    )
    lines.append("channels:")
    width = max((len(c["topic"]) for c in d["channels"]), default=0)
    for c in d["channels"]:
        lines.append(
            f"  {c['topic']:<{width}}  {c['message_count']:>8}  {c['schema']} ({c['message_encoding']})"
        )
    if d["attachments"]:
        lines.append("attachments:")
        for a in d["attachments"]:
            lines.append(f"  {a['name']}  {a['media_type']}  {_human_bytes(a['size_bytes'])}")
    other = {k: v for k, v in d["metadata"].items() if k not in (METADATA_RUN, METADATA_END)}
    for name, md in other.items():
        lines.append(f"metadata {name}: " + ", ".join(f"{k}={v}" for k, v in md.items()))
    return "\n".join(lines)
