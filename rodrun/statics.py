"""Static equilibrium of either rod kind behind one entry point (``rodrun statics``).

One function per kind: rodrun.analysis.static_equilibrium (planar, theta) and
rodrun.spatial.statics.static_equilibrium (spatial, quaternions); :func:`solve` dispatches on the rod
and returns the same record for both, the fields of ``rodrun statics --json``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ConvergenceError, ParameterError
from .model import RodParams, node_positions


def solve(rod, u=None, f_ext=None, l_ext=None, routing=None, drive=None) -> dict[str, Any]:
    """{"s" (N+1,) m, "nodes" (N+1, 2 | 3) m, "converged", "iterations", "residual" (N m)} of the rod's
    equilibrium under its gravity, the actuators' constant inputs u (m,), dead node forces f_ext
    (N, 2 | 3) on nodes 1..N and dead link moments l_ext (N,) planar / (N, 3) spatial.
    routing: the rod's tendons (rodrun.tendons.Routing); u are then their tensions, N >= 0, or with
    their drive (rodrun.tendons.DisplacementDrive) the pulls, m: the record then also has "tensions"
    (m,) N at the equilibrium and "slack" (the 0-based numbers of the tendons at zero tension)."""
    out = _solve(rod, u, f_ext, l_ext, routing, drive)
    tensions = out.pop("tensions", None)
    if drive is not None:
        out["tensions"] = None if tensions is None else [float(t) for t in tensions]
        out["slack"] = None if tensions is None else [k for k, t in enumerate(tensions) if not t > 0.0]
    return out


def _solve(rod, u, f_ext, l_ext, routing, drive) -> dict[str, Any]:
    s = rod.h * np.arange(rod.N + 1)
    if isinstance(rod, RodParams):
        from .analysis import _static_residual
        from .tendons import _tensions, actuator_statics, generalized_forces, path_lengths

        stats: dict = {}
        try:
            theta = actuator_statics(rod, u, routing, drive, f_ext=f_ext, l_ext=l_ext, stats=stats)
        except ParameterError as err:
            if str(err).startswith("--input"):  # bad inputs (tendons.actuator_statics), not a failed continuation
                raise
            return {"s": s, "nodes": None, "converged": False, "iterations": stats.get("iterations", 0),
                    "residual": float("nan")}
        force = np.outer(rod.node_mass, rod.gravity) + (0.0 if f_ext is None else np.asarray(f_ext, float))
        moment = np.zeros(rod.N) + (0.0 if l_ext is None else np.asarray(l_ext, float))
        if routing is None:
            moment = moment + (rod.structure.B @ np.asarray(u, float) if u is not None else 0.0)
        tensions = None
        if routing is not None:  # the tendons' generalized forces at the solution, full tension (pull)
            tensions = (np.maximum(_tensions(routing, 0.0 if u is None else u), 0.0) if drive is None else
                        drive.tensions(path_lengths(rod, routing, theta)[0], 0.0 if u is None else u))
            moment = moment + generalized_forces(rod, routing, theta, tensions)
        g, _ = _static_residual(rod, theta, force, moment)
        return {"s": s, "nodes": node_positions(rod, theta), "converged": True, "iterations": stats["iterations"],
                "residual": float(np.abs(g).max()), "tensions": tensions}
    from .spatial.statics import static_equilibrium as spatial_equilibrium

    if routing is None:
        res = spatial_equilibrium(rod, u, f_ext, l_ext)
    else:  # the tendons are the actuators: no follower moments
        from .tendons import actuator_inputs

        x = actuator_inputs(routing.m, u, tensions=drive is None)
        res = spatial_equilibrium(rod, None, f_ext, l_ext, routing=routing, drive=drive,
                                  **({"tensions": x} if drive is None else {"displacements": x}))
    return {"s": s, "nodes": res.nodes, "converged": res.converged, "iterations": res.iterations,
            "residual": res.residual, "tensions": res.tensions}


def require_converged(result: dict[str, Any]) -> dict[str, Any]:
    """The result, or ConvergenceError (exit 3) saying the continuation did not converge."""
    if not result["converged"]:
        raise ConvergenceError(f"statics: Newton continuation did not converge (residual {result['residual']:.3g} N m)")
    return result
