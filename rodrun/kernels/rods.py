"""The rod-kernel contract: what the closed-loop stepper needs from a rod kind (docs/architecture.md).

A rod kind is a *kernel set*: a packed-constants record (a namedtuple of float64/int64 arrays:
``PlanarRod``, ``PlanarTendonRod``, ``SpatialRodK`` of rodrun.kernels.spatial) and the functions
below. The stepper (rodrun.stepper) calls only these dispatch functions; numba picks the kernel set
from the record's type when it compiles the stepper (one cached specialization of the stepper per kind), the uncompiled path
(rodrun.kernels._jit.uncompiled) picks it with ``isinstance``. Adding a kind: a module with its
record and kernels, and one branch per function here (a stub line, and its kernel in the overload's
``_kind`` call; the kernel's own decorator says whether it is compiled with reference counting).

State: ``q`` (nq,) and ``v`` (nv,) float64 (planar: theta, theta_dot, nq = nv = N; spatial:
unit quaternions w x y z per link, nq = 4N, and body angular velocities, nv = 3N). Nodes 0..N in
d dimensions (planar d = 2, spatial 3). Loads ``f_ext`` (N, rod_load_width(rod)) on nodes/links
1..N, or (0, width) for none: planar a node force (2); spatial (6) a dead world force on node j+1
(columns 0:3) and a dead world moment on link j+1 (3:6). ``fac``: the kind's per-state
factor/geometry (planar (N, 13), spatial (N, 60)); ``work``: float64 scratch of
``rod_work_size(rod, m)``. Inputs ``u`` (m,) act through the record's input model (planar: the
input matrix ``Bu``, point moments or tendon moment arms; spatial: follower point moments,
``act``/``axes``), never through unit moments hard-coded here. Spatial outputs are node positions
(ydd0 (3,), J (3, m)); ``angle`` is ignored and ``rod_angle`` returns (0, 0).

    rod_work_size(rod, m) -> int
    rod_load_width(rod) -> int                      columns of f_ext per node (planar 2, spatial 6)
    rod_factor(rod) -> fac                          a new (uninitialized) factor array
    rod_geometry(rod, q, fac)                       fill fac's geometry cache at q
    rod_positions(rod, fac, out (N+1, d))           node positions from the cache
    rod_velocities(rod, fac, v, out (N+1, d))       node velocities
    rod_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2) -> info
        one implicit step (method 0 or ROS2: ros2 with c = gamma h, 1 or EULER: euler; a token for a
        PlanarRod only, see scheme tokens below) into q1, v1; mode: 0 fac holds
        nothing, 1 the geometry at q, 2 the step's whole factor; leaves the step's factor in fac;
        info 0 or the (positive) number of the link whose pivot failed
    rod_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work) -> info
        ydd0 (my,), J (my, m) of eq. (12) for the output at node (+ angle): of the step just taken with
        u = 0 (consistent: true or CONSISTENT) or of the instantaneous system (false or INSTANTANEOUS; fac
        refactored)
    rod_angle(rod, q, v, node) -> (angle, rate)    the output's extra component (tip_pose)
    rod_applied(rod, q, u)                          u (m,) in place: the input as the rod sees it at q (a
        displacement drive's tensions, N, for pulls u, m; otherwise u unchanged)

Scheme tokens: for a PlanarRod the integrator and the linearization may be compile-time tokens (ROS2 /
EULER, CONSISTENT / INSTANTANEOUS) instead of run-time values; their *type* selects the planar kernel
branch (planar_ros2_step, planar_kkt_output_map, ...), so a stepper compiled for the paper's ros2 +
consistent run compiles neither the Euler step nor the two other linearizations (~20 % of its first
compile). ``is_consistent(x)`` reads either form. The other kinds take the run-time values.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from ._jit import ENABLED
from .planar import (
    NF,
    PlanarRod,
    planar_geometry,
    planar_euler_output_map,
    planar_euler_step,
    planar_kkt_output_map,
    planar_output_map,
    planar_positions,
    planar_ros2_output_map,
    planar_ros2_step,
    planar_step,
    planar_velocities,
    planar_work_size,
)
from .spatial import (
    SPATIAL_LOAD_WIDTH,
    SPATIAL_NF,
    SpatialRodK,
    spatial_applied,
    spatial_geometry,
    spatial_output_map,
    spatial_positions,
    spatial_step,
    spatial_velocities,
    spatial_work_size,
)
from .tendons import PlanarTendonRod, tendon_applied, tendon_output_map, tendon_step, tendon_work_size

#: the kernel sets: record type -> (kind name, node dimension d)
KINDS = {PlanarRod: ("planar", 2), PlanarTendonRod: ("planar", 2), SpatialRodK: ("spatial", 3)}
#: load columns per node of f_ext (rod_load_width): planar a force (2) and the link's moment (1), spatial a
#: force and a moment (6)
PLANAR_LOAD_WIDTH = 3
#: the planar kernel set serves both records for the geometry (the tendon record adds the routing)
_PLANAR = (PlanarRod, PlanarTendonRod)


Ros2 = namedtuple("Ros2", [])
Euler = namedtuple("Euler", [])
Consistent = namedtuple("Consistent", [])
Instantaneous = namedtuple("Instantaneous", [])
#: the scheme tokens (module docstring); their run-time codes: method 0 ros2, 1 euler; consistent 1, 0
ROS2, EULER, CONSISTENT, INSTANTANEOUS = Ros2(), Euler(), Consistent(), Instantaneous()
_CODES = {Ros2: 0, Euler: 1, Consistent: 1, Instantaneous: 0}


def scheme_code(x):
    """The run-time value of a method or linearization: a token's code, anything else as it is."""
    return _CODES.get(type(x), x)


def is_consistent(x):
    """True for the consistent linearization (CONSISTENT, or a true run-time value)."""
    return bool(scheme_code(x))


def _kind_error(rod):
    return TypeError(f"no rod kernel set for {type(rod).__name__}")


def rod_load_width(rod):
    if isinstance(rod, _PLANAR):
        return PLANAR_LOAD_WIDTH
    if isinstance(rod, SpatialRodK):
        return SPATIAL_LOAD_WIDTH
    raise _kind_error(rod)


def rod_work_size(rod, m):
    if isinstance(rod, SpatialRodK):
        return spatial_work_size(rod, m)
    if isinstance(rod, PlanarTendonRod):
        return tendon_work_size(rod, m)
    if isinstance(rod, PlanarRod):
        return planar_work_size(rod, m)
    raise _kind_error(rod)


def rod_factor(rod):
    if isinstance(rod, _PLANAR):
        return np.empty((rod.node_mass.shape[0], NF))
    if isinstance(rod, SpatialRodK):
        return np.empty((rod.node_mass.shape[0], SPATIAL_NF))
    raise _kind_error(rod)


def rod_geometry(rod, q, fac):
    if isinstance(rod, _PLANAR):
        return planar_geometry(rod, q, fac)
    if isinstance(rod, SpatialRodK):
        return spatial_geometry(rod, q, fac)
    raise _kind_error(rod)


def rod_positions(rod, fac, out):
    if isinstance(rod, _PLANAR):
        return planar_positions(rod, fac, out)
    if isinstance(rod, SpatialRodK):
        return spatial_positions(rod, fac, out)
    raise _kind_error(rod)


def rod_velocities(rod, fac, v, out):
    if isinstance(rod, _PLANAR):
        return planar_velocities(rod, fac, v, out)
    if isinstance(rod, SpatialRodK):
        return spatial_velocities(rod, fac, v, out)
    raise _kind_error(rod)


def rod_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
    if isinstance(rod, SpatialRodK):
        return spatial_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)
    if isinstance(rod, PlanarTendonRod):
        return tendon_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)
    if isinstance(rod, PlanarRod):
        return planar_step(rod, scheme_code(method), fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)
    raise _kind_error(rod)


def rod_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
    if isinstance(rod, SpatialRodK):
        return spatial_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
    if isinstance(rod, PlanarTendonRod):
        return tendon_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)
    if isinstance(rod, PlanarRod):
        return planar_output_map(rod, scheme_code(method), is_consistent(consistent), fac, q, v, q1, v1, h, c, node,
                                 angle, ydd0, J, work)
    raise _kind_error(rod)


def rod_angle(rod, q, v, node):
    if isinstance(rod, _PLANAR):
        return q[node - 1], v[node - 1]
    if isinstance(rod, SpatialRodK):
        return 0.0, 0.0
    raise _kind_error(rod)


def rod_applied(rod, q, u):
    if isinstance(rod, SpatialRodK):
        return spatial_applied(rod, q, u)
    if isinstance(rod, PlanarTendonRod):
        return tendon_applied(rod, q, u)
    if isinstance(rod, PlanarRod):
        return None
    raise _kind_error(rod)


if ENABLED:
    from numba.extending import overload

    # The overloads that select a kernel return that kernel's own Python function, compiled once as the
    # call's implementation (inline="never": an inlined overload is compiled *and* then inlined, the IR
    # inliner's copy of planar_step also tripped numba's NumbaIRAssumptionWarning); the one-line ones are
    # inlined.
    # Reference counting as the kernel's own decorator says (rodrun.kernels._jit): an implementation takes
    # the overload's options, not its kernel's, so each dispatch function is registered twice, without
    # reference counting (_NOREF) for a jit_noref kernel and with it (_CALL) for the others, which may
    # allocate (a displacement drive's tendon step does). With _nrt=True the planar kernels' calls cost
    # ~10 atomic reference-count operations each, ~5 % of a planar closed-loop tick (issue 17 item 7).
    _CALL = {"cache": True, "nogil": True, "no_cpython_wrapper": True, "no_cfunc_wrapper": True, "_nrt": True}
    _NOREF = {**_CALL, "_nrt": False}
    _LINE = {"cache": True, "nogil": True}

    def _is(rod, cls) -> bool:
        return getattr(rod, "instance_class", None) is cls

    def _planar(rod) -> bool:
        return any(_is(rod, cls) for cls in _PLANAR)

    def _kind(rod, planar, tendon, spatial):
        """The kernel of the rod's kind, or None (no kernel set: numba reports the failed typing)."""
        if _is(rod, SpatialRodK):
            return spatial
        if _is(rod, PlanarTendonRod):
            return tendon
        if _is(rod, PlanarRod):
            return planar
        return None

    def _dispatch(fn, select):
        """Overloads of the dispatch function fn: select(*types) -> the kernel, its Python function the
        implementation, compiled with reference counting unless the kernel's decorator is jit_noref."""
        for noref, options in ((True, _NOREF), (False, _CALL)):
            def typer(*args, _noref=noref):
                kernel = select(*args)
                if kernel is not None and (kernel.targetoptions.get("_nrt") is False) == _noref:
                    return kernel.py_func
                return None

            overload(fn, jit_options=options, strict=False)(typer)

    def _step(rod, method, *_):
        planar = planar_ros2_step if _is(method, Ros2) else planar_euler_step if _is(method, Euler) else planar_step
        return _kind(rod, planar, tendon_step, spatial_step)

    def _output_map(rod, method, consistent, *_):
        planar = planar_output_map
        if _is(consistent, Instantaneous):
            planar = planar_kkt_output_map
        elif _is(consistent, Consistent) and _is(method, Ros2):
            planar = planar_ros2_output_map
        elif _is(consistent, Consistent) and _is(method, Euler):
            planar = planar_euler_output_map
        return _kind(rod, planar, tendon_output_map, spatial_output_map)

    _dispatch(rod_work_size, lambda rod, m: _kind(rod, planar_work_size, tendon_work_size, spatial_work_size))
    _dispatch(rod_geometry, lambda rod, *_: _kind(rod, planar_geometry, planar_geometry, spatial_geometry))
    _dispatch(rod_positions, lambda rod, *_: _kind(rod, planar_positions, planar_positions, spatial_positions))
    _dispatch(rod_velocities, lambda rod, *_: _kind(rod, planar_velocities, planar_velocities, spatial_velocities))
    _dispatch(rod_step, _step)
    _dispatch(rod_output_map, _output_map)

    @overload(rod_load_width, jit_options=_LINE, inline="always")
    def _ov_load_width(rod):
        if _planar(rod):
            return lambda rod: PLANAR_LOAD_WIDTH
        if _is(rod, SpatialRodK):
            return lambda rod: SPATIAL_LOAD_WIDTH

    @overload(rod_factor, jit_options=_LINE, inline="always")
    def _ov_factor(rod):
        if _planar(rod):
            return lambda rod: np.empty((rod.node_mass.shape[0], NF))
        if _is(rod, SpatialRodK):
            return lambda rod: np.empty((rod.node_mass.shape[0], SPATIAL_NF))

    @overload(is_consistent, jit_options=_LINE, inline="always")
    def _ov_is_consistent(x):
        if _is(x, Consistent) or _is(x, Instantaneous):
            flag = _is(x, Consistent)
            return lambda x: flag
        return lambda x: x != 0

    @overload(rod_angle, jit_options=_LINE, inline="always")
    def _ov_angle(rod, q, v, node):
        if _planar(rod):
            return lambda rod, q, v, node: (q[node - 1], v[node - 1])
        if _is(rod, SpatialRodK):
            return lambda rod, q, v, node: (0.0, 0.0)

    @overload(rod_applied, jit_options=_LINE, inline="always")
    def _ov_planar_applied(rod, q, u):
        if _is(rod, PlanarRod):
            return lambda rod, q, u: None

    _dispatch(rod_applied, lambda rod, *_: _kind(rod, None, tendon_applied, spatial_applied))
