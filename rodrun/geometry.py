"""Geometry of rod polylines (pure: arrays in, arrays out), shared by the metrics, their per-tick series
(rodrun.log.series) and the viewer.

A polyline is the (T, n+1) node coordinates x, y of one rod over T samples; its nodes are equally
spaced in arc length (links of length h = L/N, eq. 6), so node i sits at arc-length fraction i/n.
"""

from __future__ import annotations

import numpy as np


def interpolate_polyline(x: np.ndarray, y: np.ndarray, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of the polylines (T, n+1) at arc-length fractions (k,) in [0, 1] -> (T, k) each.

    A point at fraction s lies on link ceil(s n) at the linear position s n - floor(s n).
    """
    n = x.shape[1] - 1
    pos = np.asarray(fractions, dtype=np.float64) * n
    k = np.clip(np.floor(pos).astype(int), 0, max(n - 1, 0))
    w = pos - k
    if n == 0:
        return x[:, [0] * len(pos)], y[:, [0] * len(pos)]
    return (1.0 - w) * x[:, k] + w * x[:, k + 1], (1.0 - w) * y[:, k] + w * y[:, k + 1]


def mid_offsets(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (T,) m of the mid-arc point of polylines (T, n+1) from their base-to-tip chord.

    > 0 when the mid point lies to the left of the chord looking from node 0 to
    node n (the z component of chord x (mid - base), over |chord|). The sign
    tells the two S-shape branches of a rod whose tip circles above its base.
    """
    mx, my = interpolate_polyline(x, y, np.array([0.5]))
    cx, cy = x[:, -1] - x[:, 0], y[:, -1] - y[:, 0]
    bx, by = mx[:, 0] - x[:, 0], my[:, 0] - y[:, 0]
    return (cx * by - cy * bx) / np.hypot(cx, cy)


def polyline_lengths(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Length (T,) m of polylines (T, n+1): the sum of their link lengths."""
    return np.sum(np.hypot(np.diff(x, axis=1), np.diff(y, axis=1)), axis=1)


def node_distances_sq(px: np.ndarray, py: np.ndarray, ex: np.ndarray, ey: np.ndarray) -> np.ndarray:
    """Per-sample mean squared distance (T,) m^2 between polylines (T, Nm+1) e and the polylines (T, Np+1) p
    interpolated at e's node fractions j/Nm, j = 1..Nm (the shared base node 0 left out; Np may differ
    from Nm). Zeros when e has no link."""
    nm = ex.shape[1] - 1
    if nm < 1:
        return np.zeros(ex.shape[0])
    ix, iy = interpolate_polyline(px, py, np.arange(1, nm + 1) / nm)
    return np.mean(np.square(ix - ex[:, 1:]) + np.square(iy - ey[:, 1:]), axis=1)
