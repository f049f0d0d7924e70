"""A run log read chunk by chunk, reduced to the per-tick series the metrics need.

``read_run`` (rodrun.log.reader) loads every sample of every channel; for a long run that is most
of the memory a ``rodrun sim`` would need (~1.6 kB per tick at N = 20). The metrics only
need small per-tick series, so :func:`read_metric_series` decodes one MCAP chunk at a time
(at most ``rodrun.log.CHUNK_SECONDS`` of simulated time) and keeps, per recorded tick:

- ``/output``: t, error (m,)          (tracking error metrics, settle time)
- ``/control``: t, u (nu,), s (m,); J (m*nu,), u_cmd, active (nu,), a, ydd0 (m,)    (torque, sliding,
  unreachable metrics)
- ``/derived``: t, estimation_d2, mid_offset (planar runs only), polyline_length (1 each): the big
  per-node fields (/plant and /estimate x, y, and z of a spatial run) reduced row by row
  (rodrun.geometry), so the numbers equal those computed from the whole arrays.

Which coordinates a polyline has is decided by the run's rod kind (``RunInfo.kind``; a log
written before it had the field reads as planar), passed in as ``kind``.

The result has the shape of a LoggedRun (info, end, metadata, spec_yaml, metrics,
channels), so ``rodrun.metrics.metrics_from_run`` takes it as is. :func:`series_of` is the
same reduction of an in-memory channels dict (a SimResult, one chunk or one block).

Nothing on the ``rodrun sim`` / ``rodrun metrics`` paths keeps these series for the whole run:
``rodrun.metrics.MetricsRecorder`` (a sink) and ``rodrun.metrics.metrics_from_log`` (chunks of a
log) feed each block's series to a ``rodrun.metrics.MetricsAccumulator`` and drop it. This module
imports nothing of rodrun.metrics (which imports it).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
from mcap.reader import make_reader

from ..errors import LogError
from ..geometry import as_2d, mid_offsets, node_distances_sq, points, polyline_lengths
from . import reader as _log
from . import schema as _schema

#: the fields kept whole: (channel, fields)
KEPT: dict[str, tuple[str, ...]] = {"/output": ("error",), "/control": ("u", "s", "J", "u_cmd", "a", "ydd0", "active")}
DERIVED = "/derived"


#: the node coordinates of each rod kind (RunInfo.kind): the fields of /plant and /estimate a polyline takes
COORDS: dict[str, tuple[str, ...]] = {"planar": ("x", "y"), "spatial": ("x", "y", "z")}


def _field(channels: Mapping, name: str, fld: str) -> np.ndarray | None:
    ch = channels.get(name)
    if ch is None or fld not in ch:
        return None
    return np.asarray(ch[fld], dtype=np.float64)


def _coords(kind: str) -> tuple[str, ...]:
    if kind not in COORDS:
        raise ValueError(f"rod kind must be one of {', '.join(COORDS)}, got {kind!r}")
    return COORDS[kind]


def polylines(channels: Mapping, name: str, kind: str = "planar") -> np.ndarray | None:
    """The node positions (T, n+1, d) of channel ``name`` (/plant or /estimate) of a run of rod ``kind``, or
    None if one of its coordinate fields is absent. A planar run's channels with a non-empty z (a spatial
    run read as planar) are refused: the kind comes from the run (RunInfo.kind), never guessed."""
    coords = [_field(channels, name, c) for c in _coords(kind)]
    if any(c is None for c in coords):
        return None
    z = _field(channels, name, "z")
    if kind == "planar" and z is not None and z.size:
        raise ValueError(f"{name}.z has {as_2d(z).shape[1]} columns: a spatial run, pass kind='spatial'")
    return points([as_2d(c) for c in coords])


def estimation_error(channels: Mapping, kind: str = "planar") -> tuple[np.ndarray, np.ndarray] | None:
    """(t (T,), per-sample mean squared node distance (T,) m^2) between plant and estimate.

    Compared at the model's nodes 1..Nm (arc-length fractions j/Nm) with the
    plant polyline interpolated there, so Np != Nm is fine; the node distance is
    in the plane (x, y) or in space (x, y, z) by the rod ``kind``. None if either
    channel is absent.
    """
    derived = channels.get(DERIVED, {})  # precomputed per tick (a series read back)
    if "estimation_d2" in derived:
        return derived["t"], derived["estimation_d2"]
    p, e = polylines(channels, "/plant", kind), polylines(channels, "/estimate", kind)
    t = _field(channels, "/estimate", "t")
    if t is None:
        t = _field(channels, "/plant", "t")
    if p is None or e is None or t is None:
        return None
    T = min(p.shape[0], e.shape[0], t.shape[0])
    return t[:T], node_distances_sq(p[:T], e[:T])


def series_of(channels: Mapping[str, Mapping[str, np.ndarray]],
              kind: str = "planar") -> dict[str, dict[str, np.ndarray]]:
    """The metric series (module docstring) of a channels dict (T rows) of a run of rod ``kind``
    (RunInfo.kind). mid_offset is planar only: a spatial run's series has none."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for ch, fields in KEPT.items():
        if ch in channels:
            out[ch] = {"t": np.asarray(channels[ch]["t"]), **{f: channels[ch][f] for f in fields if f in channels[ch]}}
    derived: dict[str, np.ndarray] = dict(channels.get(DERIVED, {}))  # already reduced (a series read back)
    est = estimation_error(channels, kind)
    if est is not None:
        derived["t"], derived["estimation_d2"] = est
    p = polylines(channels, "/plant", kind)
    if p is not None:
        derived.setdefault("t", np.asarray(channels["/plant"]["t"]))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if kind == "planar" and p.shape[1] >= 3:
                derived["mid_offset"] = mid_offsets(p[..., 0], p[..., 1])
            derived["polyline_length"] = polyline_lengths(p)
    if derived:
        out[DERIVED] = derived
    return out


def _concat(parts: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict[str, np.ndarray]] = {}
    for ch in dict.fromkeys(ch for p in parts for ch in p):
        pieces = [p[ch] for p in parts if ch in p]
        out[ch] = {f: np.concatenate([q[f] for q in pieces]) for f in pieces[0]}
    return out


def iter_chunks(path: str | os.PathLike, topics: tuple[str, ...] = ("/plant", "/estimate", "/output", "/control")
                ) -> Iterator[dict[str, dict[str, np.ndarray]]]:
    """Decoded channels (``channels[topic][field]``) of one MCAP chunk at a time, in time order.

    Needs a finalized log (a summary with chunk indexes): LogError otherwise.
    """
    path = _log.log_path(path)
    with _log._check_file(path) as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception as e:  # the mcap reader raises many kinds on bad bytes
            raise LogError(f"truncated or corrupt MCAP log {path} ({_log._describe(e)})") from None
        if summary is None:
            raise LogError(f"MCAP log {path} has no summary")
        wanted = {cid: ch for cid, ch in summary.channels.items() if ch.topic in topics}
        for ci in sorted(summary.chunk_indexes, key=lambda ci: ci.message_start_time):
            raw = _log._Raw()
            _log._read_chunk_messages(f, ci, raw)
            chunk = {}
            for cid, ch in wanted.items():
                msgs = raw.messages.get(cid)
                if msgs:
                    chunk[ch.topic] = _log._decode_channel(ch.topic, summary.schemas.get(ch.schema_id), msgs)
            if chunk:
                yield chunk


def read_metric_series(path: str | os.PathLike, *, allow_truncated: bool = False) -> "_log.LoggedRun":
    """The run of a log with its channels reduced to the metric series (module docstring), read in chunks.

    A log without a summary (killed run) is read whole with ``read_run(allow_truncated=True)``
    when allowed, then reduced.
    """
    path = Path(path)
    try:
        head = read_head(path)
    except LogError:
        if not allow_truncated:
            raise
        run = _log.read_run(path, allow_truncated=True)
        run.channels = series_of(run.channels, run.info.kind)
        return run
    parts = [series_of(chunk, head.info.kind) for chunk in iter_chunks(path)]
    head.channels = _concat(parts) if parts else {}
    return head


def read_head(path: Path) -> "_log.LoggedRun":
    """Everything of a finalized log but its samples: info, end, metadata, spec, metrics."""
    path = _log.log_path(path)
    with _log._check_file(path) as f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise LogError(f"MCAP log {path} has no summary")
            metadata = {rec.name: dict(rec.metadata) for rec in reader.iter_metadata()}
            spec_yaml = ""
            for att in reader.iter_attachments():
                if att.name == _schema.SPEC_ATTACHMENT:
                    spec_yaml = att.data.decode()
            metrics = None
            mid = [cid for cid, ch in summary.channels.items() if ch.topic == _schema.METRICS_TOPIC]
            if mid:
                for _sch, _chan, message in reader.iter_messages(topics=[_schema.METRICS_TOPIC]):
                    metrics = _schema._from_json_safe(json.loads(message.data))
        except LogError:
            raise
        except Exception as e:
            raise LogError(f"truncated or corrupt MCAP log {path} ({_log._describe(e)})") from None
    if _schema.METADATA_RUN not in metadata:
        raise LogError(f"MCAP log {path} has no '{_schema.METADATA_RUN}' metadata: not a rodrun log")
    info = _log._run_info(metadata[_schema.METADATA_RUN], spec_yaml, path)
    if info.kind not in COORDS:
        raise LogError(f"MCAP log {path}: metadata info.kind is {info.kind!r}, expected one of {', '.join(COORDS)}")
    end = _log._run_end(metadata[_schema.METADATA_END], path) if _schema.METADATA_END in metadata else None
    return _log.LoggedRun(path=path, info=info, end=end, metadata=metadata, spec_yaml=spec_yaml, metrics=metrics)
