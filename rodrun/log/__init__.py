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
- chunked (``chunk_size`` bytes before compression), uncompressed by default (``log.compression``:
  zstd level -1 or lz4 on request),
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
Chunks hold at most ``CHUNK_SECONDS`` (0.1 s) of simulated time and each is flushed
to the file when written, so a killed run keeps all but its last fraction of a second.

Modules: :mod:`~rodrun.log.schema` (topics, protobuf schemas, payload encoding,
metadata), :mod:`~rodrun.log.writer` (``McapSink``, the chunk writer),
:mod:`~rodrun.log.reader` (``read_run``), :mod:`~rodrun.log.series` (a log read
chunk by chunk into the metric series), :mod:`~rodrun.log.summary` (``rodrun info``).
This package re-exports their public names.
"""

from __future__ import annotations

from ..channels import field_lengths
from .reader import (
    LoggedRun,
    _check_file,
    log_path,
    _decode_channel,
    _describe,
    _load,
    _Messages,
    _Raw,
    _read_chunk_messages,
    _run_end,
    _run_info,
    read_run,
)
from .schema import (
    _MAGIC,
    METADATA_END,
    METADATA_RUN,
    METRICS_TOPIC,
    SCHEMA_PACKAGE,
    SPEC_ATTACHMENT,
    SPEC_MEDIA_TYPE,
    _ChannelEncoder,
    _from_json_safe,
    _json_safe,
    channel_schema,
    message_name,
    run_metadata,
)
from .summary import format_summary, summarize
from .writer import CHUNK_SECONDS, McapSink, _ChunkedWriter, _TickBlock

__all__ = [
    "CHUNK_SECONDS", "METADATA_END", "METADATA_RUN", "METRICS_TOPIC", "SCHEMA_PACKAGE", "SPEC_ATTACHMENT",
    "SPEC_MEDIA_TYPE", "LoggedRun", "McapSink", "channel_schema", "field_lengths", "format_summary",
    "log_path", "message_name", "read_run", "run_metadata", "summarize",
]
