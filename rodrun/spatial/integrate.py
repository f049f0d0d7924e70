"""Time integration of the spatial rod: ROS2 (default) and linearly-implicit Euler on the group.

The arithmetic is rodrun.spatial.steps (its docstring states both methods); this module shapes
arguments. Methods by name as the planar registry (rodrun.integrate.METHODS): ``ros2`` (order 2),
``euler`` (order 1).
"""

from __future__ import annotations

import numpy as np

from ..errors import ParameterError
from ..integrate import _GAMMA, check_step
from . import kernels as _k
from . import steps as _s
from .model import SpatialRod, _load_args, _singular, _state_arg

METHODS = {"ros2": 0, "euler": 1}
ORDER = {"ros2": 2, "euler": 1}


def _method(name: str) -> int:
    try:
        return METHODS[name]
    except KeyError:
        raise ParameterError(f"sim.method: unknown integrator {name!r} for a spatial rod (known: {', '.join(METHODS)})") from None


def advance(rod: SpatialRod, q, om, dt: float, method: str = "ros2", u=None, f_ext=None, l_ext=None):
    """One step of dt with inputs held: (q (N, 4), om (N, 3)) at t + dt."""
    st = rod.structure
    q, om = _state_arg(rod, q, 4, "q"), _state_arg(rod, om, 3, "om")
    ua, fa, la = _load_args(rod, u, f_ext, l_ext)
    q1, om1 = np.empty_like(q), np.empty_like(om)
    fac = np.empty((rod.N, _k.NF))
    work = np.empty(_s.ROS2_WORK * rod.N)
    dt = float(dt)
    if _method(method) == 0:
        info = _s.ros2_advance(fac, np.empty((rod.N, _k.NF)), st.consts, st.node_mass, st.gravity_force, st.act,
                               st.axes, st.qb, q, om, dt, _GAMMA * dt, ua, fa, la, q1, om1, work)
    else:
        info = _s.euler_advance(fac, st.consts, st.node_mass, st.gravity_force, st.act, st.axes, st.qb, q, om, dt,
                                ua, fa, la, q1, om1, work)
    if info != 0:
        raise _singular(abs(info))
    return q1, om1


def integrate_fixed(rod: SpatialRod, q0, om0, dt: float, duration: float, method: str = "ros2", u=None,
                    f_ext=None, l_ext=None, substeps: int = 1):
    """Fixed-step loop in one compiled call: `substeps` steps of dt/substeps per output interval dt.

    Returns t (S+1,), q (S+1, N, 4), om (S+1, N, 3) at the output instants (row 0: the start).
    """
    n = check_step(dt, duration, substeps)
    h = dt / substeps
    st = rod.structure
    q0, om0 = _state_arg(rod, q0, 4, "q"), _state_arg(rod, om0, 3, "om")
    ua, fa, la = _load_args(rod, u, f_ext, l_ext)
    qs = np.empty((n + 1, rod.N, 4))
    oms = np.empty((n + 1, rod.N, 3))
    info = _s.run(_method(method), st.consts, st.node_mass, st.gravity_force, st.act, st.axes, st.qb, q0, om0, h,
                  _GAMMA * h, int(substeps), ua, fa, la, qs, oms)
    if info != 0:
        raise _singular(abs(info))
    return dt * np.arange(n + 1), qs, oms
