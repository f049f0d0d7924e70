"""Initial states of the rods from the spec's ``plant.initial`` / ``observer.initial`` sections
(rodrun.experiment's Straight, Arc, Explicit, told apart by their ``shape``): arrays in the kernels' layout.
Its own module, below the schema: it reads the sections' fields only."""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import SpecError


def initial_state(rod, ic: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(theta (N,), theta_dot (N,)) of an initial condition on a rod."""
    N, theta0 = rod.N, rod.base[2]

    def vec(values, what):
        if values is None:
            return np.zeros(N)
        if len(values) != N:
            raise SpecError(f"{where}.{what}: needs {N} values (one per link), got {len(values)}")
        return np.asarray(values, dtype=float)

    if ic.shape == "straight":
        return np.full(N, theta0), np.zeros(N)
    if ic.shape == "arc":
        if ic.axis is not None:
            raise SpecError(f"{where}.axis: a planar arc bends about +z (axis is for spatial rods), got {list(ic.axis)}")
        return theta0 + ic.tip_angle * np.arange(N) / max(N - 1, 1), vec(ic.theta_dot, "theta_dot")
    if ic.quat is not None or ic.omega is not None:
        raise SpecError(f"{where}.quat: quaternions and omega are for spatial rods; a planar rod takes theta")
    if ic.theta is None:
        raise SpecError(f"{where}.theta: an explicit planar state needs theta (N,), got null")
    return vec(ic.theta, "theta"), vec(ic.theta_dot, "theta_dot")


def spatial_initial_state(rod, ic: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(q (4N,), omega (3N,)) of an initial condition on a spatial rod: straight along the base frame, an arc
    about a world axis (default the base's d1), or explicit quaternions (normalized) and body rates."""
    from .spatial.model import arc_state, straight_state

    N = rod.N
    if ic.shape == "straight":
        q, om = straight_state(rod)
    elif ic.shape == "arc":
        if ic.theta_dot is not None:
            raise SpecError(f"{where}.theta_dot: a spatial arc starts at rest (use shape explicit with omega)")
        axis = ic.axis if ic.axis is not None else rod.base_normal
        if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) == 0:
            raise SpecError(f"{where}.axis: must be a non-zero vector, got {list(axis)}")
        q, om = arc_state(rod, axis, ic.tip_angle)
    else:
        if ic.theta is not None or ic.theta_dot is not None:
            raise SpecError(f"{where}.theta: a spatial rod takes quat (4N,) and omega (3N,), not theta")
        if ic.quat is None or len(ic.quat) != 4 * N:
            raise SpecError(f"{where}.quat: needs {4 * N} values (4 per link), got "
                            f"{'null' if ic.quat is None else len(ic.quat)}")
        q = np.asarray(ic.quat, float).reshape(N, 4)
        norms = np.linalg.norm(q, axis=1)
        if not np.all(norms > 1e-9):
            raise SpecError(f"{where}.quat: link {int(np.argmin(norms)) + 1}'s quaternion is zero")
        q = q / norms[:, None]
        if ic.omega is not None and len(ic.omega) != 3 * N:
            raise SpecError(f"{where}.omega: needs {3 * N} values (3 per link), got {len(ic.omega)}")
        om = np.zeros((N, 3)) if ic.omega is None else np.asarray(ic.omega, float).reshape(N, 3)
    return np.ascontiguousarray(q).reshape(4 * N), np.ascontiguousarray(om).reshape(3 * N)
