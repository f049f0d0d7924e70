"""Geometry of rod polylines (pure: arrays in, arrays out), shared by the metrics, their per-tick series
(rodrun.log.series) and the viewer.

A polyline is the (T, n+1, d) node positions of one rod over T samples, d = 2 (x, y: a planar rod) or
d = 3 (x, y, z: a spatial rod); :func:`points` stacks a rod's coordinate arrays (T, n+1) into one. Its
nodes are equally spaced in arc length (links of length h = L/N, eq. 6), so node i sits at arc-length
fraction i/n. Every function here takes either d; only :func:`mid_offsets` is planar (a signed distance
in the plane: a spatial polyline has no "left of the chord").
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def as_2d(a: np.ndarray) -> np.ndarray:
    """Per-sample values (T, ...) -> (T, n); (T,) -> (T, 1); also for T = 0 (a salvaged log with no complete tick)."""
    return a.reshape(a.shape[0], math.prod(a.shape[1:]))


def points(coords: Sequence[np.ndarray]) -> np.ndarray:
    """Coordinate arrays x, y(, z), each (T, n+1), -> polylines (T, n+1, d) float64."""
    if len(coords) not in (2, 3):
        raise ValueError(f"a polyline has 2 or 3 coordinates, got {len(coords)}")
    return np.stack([np.asarray(c, dtype=np.float64) for c in coords], axis=-1)


def interpolate_points(p: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points of polylines p (T, n+1, d) at arc-length fractions (k,) in [0, 1] -> (T, k, d).

    A point at fraction s lies on link ceil(s n) at the linear position s n - floor(s n).
    """
    p = np.asarray(p, dtype=np.float64)
    n = p.shape[1] - 1
    pos = np.asarray(fractions, dtype=np.float64) * n
    if n == 0:
        return p[:, [0] * len(pos)]
    k = np.clip(np.floor(pos).astype(int), 0, n - 1)
    w = (pos - k)[None, :, None]
    # (1 - w) p_k + w p_k+1 with the products and the sum in place on np.take's copies (half the time of the
    # expression's temporaries, the same operations). C order, as np.take returns it: a reduction's summation
    # order follows the layout; row-major keeps every per-row sum the same whatever the number of rows
    # (chunks = whole run)
    a = np.take(p, k, axis=1)
    b = np.take(p, k + 1, axis=1)
    a *= 1.0 - w
    b *= w
    a += b
    return a


def interpolate_polyline(x: np.ndarray, y: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interpolate_points` of planar polylines given as x, y (T, n+1) -> x, y (T, k) each."""
    q = interpolate_points(points((x, y)), fractions)
    return q[..., 0], q[..., 1]


def mid_offsets(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (T,) m of the mid-arc point of planar polylines (T, n+1) from their base-to-tip chord.

    > 0 when the mid point lies to the left of the chord looking from node 0 to
    node n (the z component of chord x (mid - base), over |chord|). The sign
    tells the two S-shape branches of a rod whose tip circles above its base.
    Planar only: in space the offset has no sign (rodrun.metrics reports it null for spatial runs).
    """
    mx, my = interpolate_polyline(x, y, np.array([0.5]))
    cx, cy = x[:, -1] - x[:, 0], y[:, -1] - y[:, 0]
    bx, by = mx[:, 0] - x[:, 0], my[:, 0] - y[:, 0]
    return (cx * by - cy * bx) / np.hypot(cx, cy)


def _norms(v: np.ndarray) -> np.ndarray:
    """|v| over the last axis (d = 2 or 3) by hypot: a zero z leaves the planar value unchanged, bit for bit."""
    out = np.hypot(v[..., 0], v[..., 1])
    return np.ascontiguousarray(np.hypot(out, v[..., 2]) if v.shape[-1] == 3 else out)


def polyline_lengths(p: np.ndarray) -> np.ndarray:
    """Length (T,) m of polylines (T, n+1, d): the sum of their link lengths."""
    return np.sum(_norms(np.diff(p, axis=1)), axis=1)


def node_distances_sq(p: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Per-sample mean squared distance (T,) m^2 between polylines e (T, Nm+1, d) and the polylines
    p (T, Np+1, d) interpolated at e's node fractions j/Nm, j = 1..Nm (the shared base node 0 left out;
    Np may differ from Nm). Zeros when e has no link."""
    nm = e.shape[1] - 1
    if nm < 1:
        return np.zeros(e.shape[0])
    diff = interpolate_points(p, np.arange(1, nm + 1) / nm) - e[:, 1:]
    sq = np.square(diff[..., 0]) + np.square(diff[..., 1])  # in the order of the planar sum
    if diff.shape[-1] == 3:
        sq = sq + np.square(diff[..., 2])
    return np.mean(np.ascontiguousarray(sq), axis=1)  # row-major: per-row sums independent of the row count
