"""Reading a run log back: ``read_run`` -> arrays in the layout of rodrun.channels.

Part of :mod:`rodrun.log` (the file format is described there).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import struct
import typing
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor_pool import DescriptorPool
from google.protobuf.message_factory import GetMessageClass
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, ChunkIndex, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..channels import CHANNELS, RunEnd, RunInfo, field_lengths
from ..errors import LogError
from .schema import _F64, _MAGIC, METADATA_END, METADATA_RUN, METRICS_TOPIC, SPEC_ATTACHMENT, _from_json_safe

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


def log_path(target: str | os.PathLike) -> Path:
    """A run directory or its run.mcap -> the run.mcap path (every command's RUN argument takes either)."""
    path = Path(target)
    if path.is_dir() and (path / "run.mcap").exists():
        return path / "run.mcap"
    return path


def _check_file(path: Path) -> io.BufferedReader:
    """The open log: a regular file (a FIFO or device is refused, never read) with MCAP's magic;
    ``path`` is a run.mcap (callers pass it through :func:`log_path`)."""
    from ..safeio import open_user_file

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
    path = log_path(path)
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
        if key not in md and f.default is not dataclasses.MISSING:  # a field newer than the log (kind, n_u)
            continue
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


