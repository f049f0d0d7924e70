"""MCAP schema of a rodrun log: topics, protobuf message schemas, payload encoding, metadata.

Part of :mod:`rodrun.log` (the file format is described there).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import struct
from typing import Any, Iterable, Mapping

import numpy as np
from google.protobuf import descriptor_pb2

from .. import __version__
from ..channels import RunInfo
from ..errors import LogError

METRICS_TOPIC = "/metrics"
METADATA_RUN = "rodrun"
METADATA_END = "rodrun.end"
SPEC_ATTACHMENT = "spec.resolved.yaml"
SPEC_MEDIA_TYPE = "application/yaml"
SCHEMA_PACKAGE = "rodrun"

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


# ------------------------------------------------------------------- JSON and metadata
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
