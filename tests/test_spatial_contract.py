"""The spatial rod behind the rod-kernel contract (rodrun.kernels.rods, rodrun.kernels.spatial; issues 19, 21).

Each kernel against something independent: the library's step (rodrun.spatial.integrate.advance,
the same arithmetic: bit for bit), the library's node kinematics, a dense KKT solve, finite
differences of the step, the planar kernels in a plane, and the kernels' uncompiled twins.
"""

import numpy as np
import pytest

from rodrun.integrate import _GAMMA
from rodrun.kernels import ENABLED, rods, uncompiled
from rodrun.kernels.spatial import SpatialRodK, spatial_record
from rodrun.spatial import model as sm
from rodrun.spatial.integrate import advance
from rodrun.spatial.model import SpatialRod
from test_spatial_model import max_rel, random_state

METHODS = {"ros2": 0, "euler": 1}

py_step = uncompiled(rods.rod_step)
py_map = uncompiled(rods.rod_output_map)
py_geometry = uncompiled(rods.rod_geometry)
py_positions = uncompiled(rods.rod_positions)
py_velocities = uncompiled(rods.rod_velocities)
py_work_size = uncompiled(rods.rod_work_size)

if ENABLED:
    import numba

    # thin compiled callers of the dispatch functions (the contract's kernels have no Python wrapper)
    @numba.njit
    def c_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2):
        return rods.rod_step(rod, method, fac, mode, q, v, h, c, u, f_ext, q1, v1, work, fac2)

    @numba.njit
    def c_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work):
        return rods.rod_output_map(rod, method, consistent, fac, q, v, q1, v1, h, c, node, angle, ydd0, J, work)

    @numba.njit
    def c_nodes(rod, q, v, fac, pos, vel):
        rods.rod_geometry(rod, q, fac)
        rods.rod_positions(rod, fac, pos)
        rods.rod_velocities(rod, fac, v, vel)
        return rods.rod_load_width(rod), rods.rod_work_size(rod, 4), rods.rod_factor(rod).shape[1]
else:  # RODRUN_NO_JIT=1: the same kernels uncompiled
    c_step, c_map = py_step, py_map


def spatial_rod(N=7, **kw):
    kw.setdefault("gravity", (0.4, -9.81, 1.3))
    return SpatialRod(N=N, EI1=0.14, EI2=0.1, GJ=0.09, BI=0.003, BJ=0.002, rhoI=2e-5, rhoJ=3e-5, **kw)


def scratch(K, m):
    N = K.node_mass.shape[0]
    return np.empty((N, 60)), np.empty((N, 60)), np.empty(py_work_size(K, m)), np.empty(4 * N), np.empty(3 * N)


def flat(q, om):
    return np.ascontiguousarray(q).ravel().copy(), np.ascontiguousarray(om).ravel().copy()


def loads(rng, N):
    f = np.zeros((N, 6))
    f[:, :3] = rng.normal(0.0, 0.05, (N, 3))
    f[:, 3:] = rng.normal(0.0, 0.01, (N, 3))
    return f


# ------------------------------------------------------------------ the record, the step, the nodes
@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_rod_step_equals_the_library_step_bit_for_bit(method, rng):
    """rod_step through the contract == rodrun.spatial.integrate.advance with the same forces (f_ext) and
    moments (l_ext): the same arithmetic, so the same bits; compiled == uncompiled."""
    rod = spatial_rod()
    K = spatial_record(rod)
    q, om = random_state(rod, rng)
    u = rng.normal(0.0, 0.02, rod.m)
    f6 = loads(rng, rod.N)
    h = 1e-3
    q_lib, om_lib = advance(rod, q, om, h, method, u, f6[:, :3], f6[:, 3:])
    for fn in (c_step, py_step):
        fac, fac2, work, q1, v1 = scratch(K, rod.m)
        qf, vf = flat(q, om)
        assert fn(K, METHODS[method], fac, 0, qf, vf, h, _GAMMA * h, u, f6, q1, v1, work, fac2) == 0
        np.testing.assert_array_equal(q1, q_lib.ravel())
        np.testing.assert_array_equal(v1, om_lib.ravel())
    # no loads at all ((0, 6)) and no inputs ((0,)): the library's free step
    q_lib, om_lib = advance(rod, q, om, h, method)
    fac, fac2, work, q1, v1 = scratch(K, rod.m)
    qf, vf = flat(q, om)
    c_step(K, METHODS[method], fac, 0, qf, vf, h, _GAMMA * h, np.empty(0), np.empty((0, 6)), q1, v1, work, fac2)
    np.testing.assert_array_equal(q1, q_lib.ravel())
    np.testing.assert_array_equal(v1, om_lib.ravel())


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_step_modes_reuse_geometry_and_factor_with_the_same_bits(method, rng):
    """mode 1 (geometry cached by rod_geometry) and mode 2 (the factor of a step just taken from the same
    state with the same h, other inputs and loads) give mode 0's step bit for bit."""
    rod = spatial_rod(N=9)
    K = spatial_record(rod)
    q, om = random_state(rod, rng)
    qf, vf = flat(q, om)
    h = 2e-4
    code = METHODS[method]
    u, f6 = rng.normal(0.0, 0.02, rod.m), loads(rng, rod.N)
    fac, fac2, work, q1, v1 = scratch(K, rod.m)
    c_step(K, code, fac, 0, qf, vf, h, _GAMMA * h, u, f6, q1, v1, work, fac2)
    ref_q, ref_v = q1.copy(), v1.copy()
    for fn in (c_step, py_step):
        fac, fac2, work, q1, v1 = scratch(K, rod.m)
        (c_nodes if ENABLED and fn is c_step else _py_geometry)(K, qf, vf, fac, np.empty((rod.N + 1, 3)),
                                                             np.empty((rod.N + 1, 3)))
        assert fn(K, code, fac, 1, qf, vf, h, _GAMMA * h, u, f6, q1, v1, work, fac2) == 0
        np.testing.assert_array_equal(q1, ref_q)
        np.testing.assert_array_equal(v1, ref_v)
        fac, fac2, work, q1, v1 = scratch(K, rod.m)
        fn(K, code, fac, 0, qf, vf, h, _GAMMA * h, np.empty(0), np.empty((0, 6)), q1, v1, work, fac2)  # free step
        assert fn(K, code, fac, 2, qf, vf, h, _GAMMA * h, u, f6, q1, v1, work, fac2) == 0
        np.testing.assert_array_equal(q1, ref_q)
        np.testing.assert_array_equal(v1, ref_v)


def _py_geometry(K, q, v, fac, pos, vel):
    py_geometry(K, q, fac)


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_static_loads_in_the_record_are_loads_of_every_step(method, rng):
    """Static dead forces (N, 3) and moments (N, 3) folded into the record give the step with them passed
    as f_ext: the same bits alone (gravity + force either way; the moments are the one moment load),
    to 1e-15 relative on top of other loads (gravity + static + f_ext summed in another order)."""
    rod = spatial_rod()
    sf, sl = rng.normal(0.0, 0.05, (rod.N, 3)), rng.normal(0.0, 0.01, (rod.N, 3))
    K0, Ks = spatial_record(rod), spatial_record(rod, static_f=sf, static_l=sl)
    q, om = random_state(rod, rng)
    qf, vf = flat(q, om)
    u, extra = rng.normal(0.0, 0.02, rod.m), loads(rng, rod.N)
    h = 1e-3
    code = METHODS[method]

    def step(K, f):
        fac, fac2, work, q1, v1 = scratch(K, rod.m)
        assert c_step(K, code, fac, 0, qf, vf, h, _GAMMA * h, u, f, q1, v1, work, fac2) == 0
        return q1, v1

    qa, va = step(Ks, np.empty((0, 6)))
    qb, vb = step(K0, np.hstack([sf, sl]))
    np.testing.assert_array_equal(qa, qb)
    np.testing.assert_array_equal(va, vb)
    qa, va = step(Ks, extra)
    qb, vb = step(K0, np.hstack([sf, sl]) + extra)
    assert np.abs(qa - qb).max() < 1e-15 and max_rel(va, vb) < 1e-15, (np.abs(qa - qb).max(), max_rel(va, vb))
    assert max_rel(va, step(K0, extra)[1]) > 1e-6  # the static loads matter


def test_record_refuses_bad_static_loads():
    rod = spatial_rod(N=4)
    with pytest.raises(ValueError, match="static_f"):
        spatial_record(rod, static_f=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="static_l"):
        spatial_record(rod, static_l=[np.nan, 0.0, 0.0])


def test_positions_and_velocities_are_the_library_nodes(rng):
    """rod_positions / rod_velocities from the geometry cache == rodrun.spatial.model.node_positions /
    node_velocities (the same arithmetic: the same bits), compiled and uncompiled; the contract's sizes."""
    rod = spatial_rod(N=11, base_position=(0.1, -0.2, 0.3), base_direction=(1.0, 2.0, -0.5))
    K = spatial_record(rod)
    q, om = random_state(rod, rng)
    qf, vf = flat(q, om)
    p_lib, v_lib = sm.node_positions(rod, q), sm.node_velocities(rod, q, om)
    fac = np.empty((rod.N, 60))
    pos, vel = np.empty((rod.N + 1, 3)), np.empty((rod.N + 1, 3))
    if ENABLED:
        assert c_nodes(K, qf, vf, fac, pos, vel) == (6, py_work_size(K, 4), 60)
        np.testing.assert_array_equal(pos, p_lib)
        np.testing.assert_array_equal(vel, v_lib)
    py_geometry(K, qf, fac)
    py_positions(K, fac, pos)
    py_velocities(K, fac, vf, vel)
    np.testing.assert_array_equal(pos, p_lib)
    np.testing.assert_array_equal(vel, v_lib)
    assert rods.KINDS[SpatialRodK] == ("spatial", 3)
    assert rods.rod_load_width(K) == 6 and rods.rod_factor(K).shape == (rod.N, 60)
    assert rods.rod_angle(K, qf, vf, rod.N) == (0.0, 0.0)


def test_planar_load_width():
    from rodrun.model import RodParams

    assert rods.rod_load_width(RodParams(N=5).structure.pack) == 2
