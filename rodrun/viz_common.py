"""The parts of the Rerun mapping both rod kinds share (pure, plus the Arrow column builder).

:mod:`rodrun.viz` maps planar runs (a 2D scene) and holds the sinks, modes and replay;
:mod:`rodrun.viz3d` maps spatial runs (a 3D scene). Both take stacked samples
``channels[name][field]`` (T, ...) in the :mod:`rodrun.channels` layout and send them
column-wise on the duration timeline :data:`TIMELINE`. Points are (..., d) arrays, d = 2
(planar) or 3 (spatial): the helpers here do not care which.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .channels import RunInfo
from .errors import LogError

TIMELINE = "sim_time"
TRACE_SECONDS = 0.5  # s of output-point trace shown behind the tip
TRACE_POINTS = 40  # at most this many points per trace strip
PATH_POINTS = 2000  # at most this many points in the reference path strip

# colours (RGB)
PLANT_COLOR = (70, 130, 230)
ESTIMATE_COLOR = (240, 150, 40)
ACTUATED_COLOR = (220, 40, 60)
SENSOR_COLOR = (40, 190, 90)
REFERENCE_COLOR = (150, 150, 150)
TRACE_COLOR = (170, 90, 220)
PALETTE = ((70, 130, 230), (220, 40, 60), (40, 190, 90), (240, 150, 40), (150, 90, 220))

OUTPUT_COMPONENTS = {"tip_position": ("x", "y"), "node_position": ("x", "y"), "tip_pose": ("x", "y", "angle")}
SPATIAL_COMPONENTS = ("x", "y", "z")


def _rr():
    import rerun as rr  # imported lazily: `rodrun --help` should not pay for it

    return rr


def output_components(info: RunInfo) -> tuple[str, ...]:
    """Names of the output components for ``info.output``, length ``info.m``: planar x, y[, angle];
    spatial x, y, z (tip_position, node_position)."""
    if info.kind == "spatial":
        names = SPATIAL_COMPONENTS if info.m == 3 else ()
    else:
        names = OUTPUT_COMPONENTS.get(info.output, ())
    if len(names) != info.m:
        names = tuple(f"y{j}" for j in range(info.m))
    return names


def rod_points(x: np.ndarray, y: np.ndarray, z: np.ndarray | None = None) -> np.ndarray:
    """Node positions x, y[, z] (T, N+1) m -> (T, N+1, 2 | 3) points."""
    coords = [x, y] if z is None else [x, y, z]
    return np.stack([np.asarray(c, float) for c in coords], axis=-1)


def estimation_errors(plant: np.ndarray, estimate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Observer errors per frame.

    plant: (T, Np+1, d), estimate: (T, Nm+1, d) node positions, m (d = 2 or 3). Returns
    (tip (T,), shape (T,)): the tip distance |p_Np - p_Nm| and the RMS over
    model nodes 1..Nm of the distance to the plant polyline at the same
    arc-length fraction -- per frame, the square root of
    :func:`rodrun.metrics.estimation_error` (the estimation_error_rms metric; the
    interpolation is linear per coordinate, so a third coordinate adds its own term).
    """
    from .geometry import interpolate_polyline

    tip = np.linalg.norm(plant[:, -1] - estimate[:, -1], axis=-1)
    n_m = estimate.shape[1] - 1
    if n_m < 1:
        return tip, np.zeros(len(tip))
    fractions = np.arange(1, n_m + 1) / n_m
    d2 = np.zeros((plant.shape[0], n_m))
    for c in range(plant.shape[-1]):
        ic, _ = interpolate_polyline(plant[..., c], plant[..., c], fractions)
        d2 += np.square(ic - estimate[:, 1:, c])
    return tip, np.sqrt(np.mean(d2, axis=1))


def trace_strips(t: np.ndarray, points: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray]:
    """Trailing traces for frames ``first..T-1``.

    t: (T,) s non-decreasing, points: (T, d). For each frame k >= first, the
    points with t in [t_k - TRACE_SECONDS, t_k], subsampled to at most
    TRACE_POINTS (always including both ends). Returns (flat points (P, d),
    lengths (T - first,)) ready for a partitioned line-strips column.
    """
    k = np.arange(first, len(t))
    start = np.searchsorted(t, t[k] - TRACE_SECONDS, side="left")
    span = k - start
    n = np.minimum(TRACE_POINTS, span + 1)
    offsets = np.concatenate([[0], np.cumsum(n)[:-1]])
    j = np.arange(int(n.sum())) - np.repeat(offsets, n)  # 0..n_k-1 within each strip
    denom = np.repeat(np.maximum(n - 1, 1), n)
    idx = np.repeat(start, n) + np.rint(j * np.repeat(span, n) / denom).astype(int)
    return points[idx], n


def path_strip(points: np.ndarray) -> np.ndarray:
    """(T, d) -> at most PATH_POINTS points along the path (both ends kept)."""
    if len(points) <= PATH_POINTS:
        return points
    idx = np.rint(np.linspace(0, len(points) - 1, PATH_POINTS)).astype(int)
    return points[idx]


def select_window(
    channels: Mapping[str, Mapping[str, np.ndarray]], t_from: float | None, t_to: float | None
) -> dict[str, dict[str, np.ndarray]]:
    """Rows with t_from <= t <= t_to of every channel (None = open end)."""
    if t_from is not None and t_to is not None and t_to < t_from:
        raise LogError(f"--to {t_to} s is before --from {t_from} s")
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, fields in channels.items():
        t = np.asarray(fields["t"])
        keep = np.ones(len(t), bool)
        if t_from is not None:
            keep &= t >= t_from
        if t_to is not None:
            keep &= t <= t_to
        out[name] = {f: np.asarray(a)[keep] for f, a in fields.items()}
    return out


@dataclass
class TraceHistory:
    """Output-point and reference positions of frames already sent (live streaming)."""

    t: np.ndarray
    tip: np.ndarray  # (H, d) m
    ref: np.ndarray  # (H, d) m

    @classmethod
    def empty(cls, d: int = 2) -> "TraceHistory":
        return cls(np.zeros(0), np.zeros((0, d)), np.zeros((0, d)))

    def extended(self, t: np.ndarray, tip: np.ndarray, ref: np.ndarray) -> "TraceHistory":
        return TraceHistory(np.concatenate([self.t, t]), np.concatenate([self.tip, tip]),
                            np.concatenate([self.ref, ref]))


def strips_column(points: np.ndarray, strip_lengths: np.ndarray, strips_per_row: int = 1):
    """A LineStrips2D or LineStrips3D ``strips`` column (by the points' dimension d), built straight in
    Arrow (rerun's per-strip Python path is slow).

    points: (P, d) m, all strips back to back; strip_lengths: (S,) points per
    strip; strips_per_row: strips in each frame (S must be a multiple).
    """
    import pyarrow as pa

    rr = _rr()
    from rerun.components import LineStrip2DBatch, LineStrip3DBatch

    d = points.shape[-1]
    batch, archetype = (LineStrip2DBatch, rr.LineStrips2D) if d == 2 else (LineStrip3DBatch, rr.LineStrips3D)
    arrow_type = batch._ARROW_DATATYPE  # list<fixed_size_list<float32 not null>[d] not null>
    flat = pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1))
    inner = pa.FixedSizeListArray.from_arrays(flat, type=arrow_type.value_type)
    offsets = np.concatenate([[0], np.cumsum(strip_lengths)]).astype(np.int32)
    strips = pa.ListArray.from_arrays(pa.array(offsets), inner, type=arrow_type)
    rows = len(strip_lengths) // strips_per_row
    return rr.ComponentColumn(archetype.descriptor_strips(), batch(strips), lengths=np.full(rows, strips_per_row))


def senders(rec, t: np.ndarray):
    """(send(path, columns), scalars(path, values (T,))) sending column batches to ``rec`` on the
    :data:`TIMELINE` column of the frame times t (T,) s."""
    rr = _rr()
    idx = [rr.TimeColumn(TIMELINE, duration=t)]

    def send(path: str, columns) -> None:
        rec.send_columns(path, indexes=idx, columns=columns, strict=True)

    def scalars(path: str, values: np.ndarray) -> None:
        send(path, rr.Scalars.columns(scalars=np.asarray(values, float)))

    return send, scalars


def log_traces(send, rec, t: np.ndarray, tip: np.ndarray, ref: np.ndarray,
               history: TraceHistory | None) -> TraceHistory:
    """The output point's trailing trace (/world/tip_trace) and the reference path (/world/reference/path)
    of frames at t (T,) s with output points tip (T, d) and reference points ref (T, d).

    history None (replay): the path is one static strip of these frames; else (live) the path so far,
    per frame, and the traces continue the history's. Returns the history extended by these frames.
    """
    rr = _rr()
    hist = history if history is not None else TraceHistory.empty(tip.shape[1])
    new = hist.extended(t, tip, ref)
    pts, lengths = trace_strips(new.t, new.tip, len(hist.t))
    send("/world/tip_trace", [strips_column(pts, lengths)])
    path = "/world/reference/path"
    if history is None:
        archetype = rr.LineStrips2D if ref.shape[1] == 2 else rr.LineStrips3D
        rec.log(path, archetype(strips=[path_strip(ref)]), static=True)
    else:
        strips = [path_strip(new.ref[: len(hist.t) + k + 1]) for k in range(len(t))]
        send(path, [strips_column(np.concatenate(strips), np.array([len(p) for p in strips]))])
    return new


def log_sliding_and_estimation(scalars, info: RunInfo, channels: Mapping[str, Mapping[str, np.ndarray]],
                               plant: np.ndarray, estimate: np.ndarray) -> None:
    """The sliding variables per output component (/plots/sliding/<c>) and the observer's errors
    (/plots/estimation/tip, /shape) of frames with node positions plant (T, Np+1, d), estimate (T, Nm+1, d)."""
    s = np.asarray(channels["/control"]["s"], float)
    for j, c in enumerate(output_components(info)[: s.shape[1]]):
        scalars(f"/plots/sliding/{c}", s[:, j])
    tip_err, shape_err = estimation_errors(plant, estimate)
    scalars("/plots/estimation/tip", tip_err)
    scalars("/plots/estimation/shape", shape_err)
