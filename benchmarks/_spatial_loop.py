"""Helpers of ``bench_closed_loop.py --spatial``: the spatial closed loop's per-tick budget, replayed.

The recorded states of a real run (every tick: plant and estimate quaternions and rates, the sensor
samples, the commanded inputs, J and a - ydd0) are fed, tick by tick, to the stepper's own kernels
(rodrun.kernels.rods dispatch functions, the allocation of rodrun.kernels.control / .tendons) in
compiled loops, so every piece is timed on the run's own varied inputs, not one repeated state.
"""

from __future__ import annotations

import numba
import numpy as np

from rodrun.kernels.control import damped_pinv, observer_forces
from rodrun.kernels.rods import rod_geometry, rod_output_map, rod_positions, rod_step, rod_velocities
from rodrun.kernels.tendons import bounded_allocation


@numba.njit
def plant_loop(rod, method, fac, fac2, Q, V, U, h, c, f, q1, v1, work):
    """The plant's tick: its geometry (sensing's, reused by the step: mode 1) and one step with u held."""
    info = 0
    for k in range(Q.shape[0]):
        rod_geometry(rod, Q[k], fac)
        info |= rod_step(rod, method, fac, 1, Q[k], V[k], h, c, U[k], f, q1, v1, work, fac2)
    return info


@numba.njit
def model_loop(rod, method, fac, fac2, Q, V, h, c, no_u, no_f, node, q1, v1, ydd0, J, work, observe,
               sensed, Zp, Zv, U, Lp, Ld, p_est, v_est, g, q2, v2):
    """The model's tick: the free step of Tc and the consistent output map (eq. 12); with observe, also
    the estimate's nodes, the virtual forces (eq. 16) and the observer step (mode 2: the free step's
    stage-1 factor reused)."""
    info = 0
    for k in range(Q.shape[0]):
        info |= rod_step(rod, method, fac, 0, Q[k], V[k], h, c, no_u, no_f, q1, v1, work, fac2)
        info |= rod_output_map(rod, method, True, fac, Q[k], V[k], q1, v1, h, c, node, False, ydd0, J, work)
        if observe:
            rod_positions(rod, fac, p_est)
            rod_velocities(rod, fac, V[k], v_est)
            observer_forces(sensed, p_est, v_est, Zp[k], Zv[k], Lp, Ld, g)
            info |= rod_step(rod, method, fac, 2, Q[k], V[k], h, c, U[k], g, q2, v2, work, fac2)
    return info


@numba.njit
def pinv_loop(Js, R, beta, u):
    for k in range(Js.shape[0]):
        damped_pinv(Js[k], R[k], beta, u)


@numba.njit
def bounded_loop(Js, R, lo, hi, beta, u, active, alloc, free, counts):
    """The bounded allocation per tick; counts[k] = inputs held at a bound by the result."""
    for k in range(Js.shape[0]):
        bounded_allocation(Js[k], R[k], lo, lo, hi, beta, u, active, alloc, free)
        n = 0
        for c in range(u.shape[0]):
            if u[c] <= lo[c] or u[c] >= hi[c]:
                n += 1
        counts[k] = n
