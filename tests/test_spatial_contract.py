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

    assert rods.rod_load_width(RodParams(N=5).structure.pack) == 3  # fx, fy and the link's moment


# ------------------------------------------------------------------ the output map (eq. 12)
def output_map(K, method, consistent, q, om, h, node, fn=None):
    """(ydd0, J) of rod_output_map after rod_step's free step (consistent) or at (q, om) (instantaneous)."""
    fn_step, fn_map = (c_step, c_map) if fn is None else fn
    m = K.act.shape[0]
    fac, fac2, work, q1, v1 = scratch(K, m)
    qf, vf = flat(q, om)
    code = METHODS[method]
    if consistent:
        assert fn_step(K, code, fac, 0, qf, vf, h, _GAMMA * h, np.empty(0), np.empty((0, 6)), q1, v1, work, fac2) == 0
    ydd0, J = np.empty(3), np.empty((3, m))
    assert fn_map(K, code, consistent, fac, qf, vf, q1, v1, h, _GAMMA * h, node, False, ydd0, J, work) == 0
    return ydd0, J


def input_columns(rod):
    """[0; B] (9N, m): each actuator's unit body moment on the moment rows of its link (rodrun.spatial.model)."""
    X = np.zeros((9 * rod.N, rod.m))
    for j in range(rod.N):
        X[9 * j + 6:9 * j + 9] = rod.structure.B[j]
    return X


@pytest.mark.parametrize("node", [3, 8])
def test_instantaneous_output_map_is_the_dense_kkt_solve(node, rng):
    """consistent = 0: ydd0 = the node's acceleration with u = 0 (gravity and the record's static loads), J
    its acceleration per unit input, against numpy's dense solve of the KKT matrix written from the
    model's definitions (tests/test_spatial_model.dense_kkt) and rodrun.spatial.model.accelerations:
    1e-12 relative (a dense LU of a 72 x 72 system: <= 6e-15 measured)."""
    from test_spatial_model import dense_kkt

    rod = spatial_rod(N=8)
    sf, sl = rng.normal(0.0, 0.05, (rod.N, 3)), rng.normal(0.0, 0.01, (rod.N, 3))
    K = spatial_record(rod, static_f=sf, static_l=sl)
    q, om = random_state(rod, rng)
    Kk = dense_kkt(rod, q)
    z = np.linalg.solve(Kk, sm.kkt_rhs(rod, q, om, f_ext=sf, l_ext=sl))
    Z = np.linalg.solve(Kk, input_columns(rod))
    o = 9 * (node - 1) + 3
    ydd0, J = output_map(K, "ros2", 0, q, om, 1e-3, node)
    assert max_rel(ydd0, z[o:o + 3]) < 1e-12 and max_rel(J, Z[o:o + 3]) < 1e-12, (max_rel(ydd0, z[o:o + 3]),
                                                                                    max_rel(J, Z[o:o + 3]))
    acc = sm.accelerations(rod, q, om, f_ext=sf, l_ext=sl)
    assert max_rel(ydd0, acc[node - 1, 3:6]) < 1e-12
    for col in range(rod.m):  # J by linearity of the accelerations in u
        u = np.zeros(rod.m)
        u[col] = 1.0
        d = sm.accelerations(rod, q, om, u, f_ext=sf, l_ext=sl)[node - 1, 3:6] - acc[node - 1, 3:6]
        assert np.abs(d - J[:, col]).max() < 1e-9 * np.abs(J).max()  # the difference of two O(|acc|) values


@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_consistent_ydd0_is_the_free_step(method, rng):
    """consistent: ydd0 = (y_dot(q1, v1) - y_dot(q, v)) / h of the library's free step, bit for bit (the same
    arithmetic: node velocities in the same order)."""
    rod = spatial_rod(N=8)
    q, om = random_state(rod, rng)
    h, node = 1e-3, 6
    ydd0, _ = output_map(spatial_record(rod), method, 1, q, om, h, node)
    q1, om1 = advance(rod, q, om, h, method)
    ref = (sm.node_velocities(rod, q1, om1)[node] - sm.node_velocities(rod, q, om)[node]) / h
    np.testing.assert_array_equal(ydd0, ref)


def fd_jacobian(rod, K, method, q, om, h, node, eps=1e-4):
    """Central differences of y_dot(q1(u), v1(u)) / h after one rod_step from (q, om), per input."""
    m = rod.m
    Jfd = np.empty((3, m))
    qf, vf = flat(q, om)
    for col in range(m):
        ys = []
        for sgn in (1.0, -1.0):
            u = np.zeros(m)
            u[col] = sgn * eps
            fac, fac2, work, q1, v1 = scratch(K, m)
            c_step(K, METHODS[method], fac, 0, qf, vf, h, _GAMMA * h, u, np.empty((0, 6)), q1, v1, work, fac2)
            ys.append(sm.node_velocities(rod, q1.reshape(-1, 4), v1.reshape(-1, 3))[node])
        Jfd[:, col] = (ys[0] - ys[1]) / (2.0 * eps * h)
    return Jfd


def test_consistent_euler_jacobian_is_the_step_derivative(rng):
    """Euler: v1 is linear in u and q1 = q exp(h v1), so J (with the right Jacobian of exp) is the step's
    exact derivative: against central differences (eps = 1e-4 on the inputs) to 1e-8 of max |J| at
    h = 1e-3, 1e-4 (measured 2.7e-11, 6.0e-11; without J_r it was 6e-4 at h = 1e-3: (h |Omega|)^2 / 2)."""
    rod = spatial_rod(N=8)
    K = spatial_record(rod)
    q, om = random_state(rod, rng)
    for h in (1e-3, 1e-4):
        _, J = output_map(K, "euler", 1, q, om, h, 6)
        Jfd = fd_jacobian(rod, K, "euler", q, om, h, 6)
        assert np.abs(J - Jfd).max() < 1e-8 * np.abs(Jfd).max(), (h, np.abs(J - Jfd).max() / np.abs(Jfd).max())


def test_consistent_ros2_jacobian_is_first_order_in_the_step(rng):
    """ROS2: stage 2 is linearized with the geometry frozen at the step start (the planar map's
    approximation), so J is the step's derivative up to O(h) relative: measured (tip output, gently bent
    N = 20 rod, rates ~3 rad/s) 7.3e-3, 2.4e-4, 1.4e-5 of max |J| at h = 1e-3, 1e-4, 1e-5; asserted: below
    3e-2 / 1e-3 / 5e-5 and falling at least 10x per decade of h from 1e-4 (first order or better)."""
    rod = spatial_rod(N=20)
    K = spatial_record(rod)
    q, om = random_state(rod, rng, spread=0.05)
    errs = []
    for h, bound in ((1e-3, 3e-2), (1e-4, 1e-3), (1e-5, 5e-5)):
        _, J = output_map(K, "ros2", 1, q, om, h, rod.N)
        Jfd = fd_jacobian(rod, K, "ros2", q, om, h, rod.N)
        errs.append(np.abs(J - Jfd).max() / np.abs(Jfd).max())
        assert errs[-1] < bound, (h, errs)
    assert errs[2] < errs[1] / 10.0, errs


def in_plane(N=12, theta0=1.2):
    """A planar rod's record and the spatial rod's of the same constants in the x-y plane (as
    test_spatial_integrate.in_plane_pair: base tangent (cos, sin, 0) theta0, d1 = +z the plane normal,
    in-plane bending about d1, the actuators' moments about d1), static in-plane node forces on both."""
    from test_spatial_integrate import in_plane_pair

    planar, spatial = in_plane_pair(N=N, theta0=theta0)
    rng = np.random.default_rng(7)
    sf = np.zeros((N, 3))
    sf[:, :2] = rng.normal(0.0, 0.05, (N, 2))
    P = planar.structure.pack
    P = P._replace(grav=np.ascontiguousarray(P.grav + sf[:, :2]))
    return planar, spatial, P, spatial_record(spatial, static_f=sf)


def in_plane_state(planar, spatial, rng):
    """A planar state (theta, theta_dot) and the same spatial state: link j turned about z by theta_j - theta0,
    body rate (theta_dot_j, 0, 0) about d1 = z."""
    N, theta0 = planar.N, planar.base[2]
    th = theta0 + np.cumsum(rng.normal(0.0, 0.15, N))
    w = rng.normal(0.0, 3.0, N)
    rot = sm.quat_from_rotvec(np.outer(th - theta0, [0.0, 0.0, 1.0]))
    q = sm.quat_mul(rot, np.broadcast_to(spatial.structure.qb, (N, 4)))
    om = np.zeros((N, 3))
    om[:, 0] = w
    return th, w, q, om


@pytest.mark.parametrize("method,consistent", [("ros2", 1), ("euler", 1), ("ros2", 0)])
def test_in_plane_output_map_is_the_planar_one(method, consistent, rng):
    """A spatial rod whose state, inputs (moments about the plane normal) and loads lie in its plane has the
    planar kernels' ydd0 and J (rodrun.kernels.planar.planar_output_map, the same formulas lifted): to 1e-12
    relative (measured <= 1.2e-14), the out-of-plane row zero to 1e-12 of the in-plane scale (<= 6e-16); the
    steps' node positions agree."""
    planar, spatial, P, K = in_plane()
    N, m = planar.N, len(planar.actuators)
    th, w, q, om = in_plane_state(planar, spatial, rng)
    h = 1e-3
    code = METHODS[method]
    for node in (N, N // 2):
        fac, fac2 = np.empty((N, 13)), np.empty((N, 13))
        work = np.empty(py_work_size(P, m))
        th1, w1 = np.empty(N), np.empty(N)
        if consistent:
            assert c_step(P, code, fac, 0, th, w, h, _GAMMA * h, np.empty(0), np.empty((0, 2)), th1, w1, work, fac2) == 0
        yp, Jp = np.empty(2), np.empty((2, m))
        assert c_map(P, code, consistent, fac, th, w, th1, w1, h, _GAMMA * h, node, False, yp, Jp, work) == 0
        ys, Js = output_map(K, method, consistent, q, om, h, node)
        assert max_rel(ys[:2], yp) < 1e-12 and max_rel(Js[:2], Jp) < 1e-12, (max_rel(ys[:2], yp), max_rel(Js[:2], Jp))
        assert abs(ys[2]) < 1e-12 * np.abs(yp).max() and np.abs(Js[2]).max() < 1e-12 * np.abs(Jp).max()
    if consistent:  # the free steps themselves
        fac, fac2, work, q1, v1 = scratch(K, m)
        qf, vf = flat(q, om)
        c_step(K, code, fac, 0, qf, vf, h, _GAMMA * h, np.empty(0), np.empty((0, 6)), q1, v1, work, fac2)
        from rodrun.model import node_positions as planar_nodes

        err = np.abs(sm.node_positions(spatial, q1.reshape(N, 4))[:, :2] - planar_nodes(planar, th1)).max()
        assert err < 1e-14, err


@pytest.mark.skipif(not ENABLED, reason="numba disabled: nothing compiled to compare")
@pytest.mark.parametrize("method", ["ros2", "euler"])
def test_output_map_compiled_equals_uncompiled(method, rng):
    """rod_output_map (consistent and instantaneous) compiled == its uncompiled twin, bit for bit."""
    rod = spatial_rod(N=9)
    K = spatial_record(rod, static_l=rng.normal(0.0, 0.01, (rod.N, 3)))
    q, om = random_state(rod, rng)
    for consistent in (1, 0):
        a = output_map(K, method, consistent, q, om, 1e-3, 7)
        b = output_map(K, method, consistent, q, om, 1e-3, 7, fn=(py_step, py_map))
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_tendon_columns_kept_for_their_state_are_the_fresh_ones(rng):
    """The spatial tendon record keeps its columns (rod.B) for the state they were computed at (rod.Bq): an
    output map after maps at other states, and a step at the state of the last map, give the bits of a
    fresh record's (compiled path; the same calls as the stepper's: map, then the observer step)."""
    from rodrun.spec import load_spec
    from rodrun.tendons import kernel_record

    res = load_spec("configs/spatial/tdcr_circle.yaml", []).resolved
    rod, routing = res.model, res.tendons_model

    def fresh():
        return kernel_record(rod, routing)

    K = fresh()
    assert np.isnan(K.Bq).all()
    nt, h, c = K.first.shape[0], 1e-4, _GAMMA * 1e-4
    states = [flat(*random_state(rod, rng, spread=0.05, rate=1.0)) for _ in range(2)]
    u = np.full(nt, 3.0)

    def map_and_step(rec, q, v):
        fac, fac2, work, q1, v1 = scratch(rec, nt)
        ydd0, J = np.empty(3), np.empty((3, nt))
        c_step(rec, 0, fac, 0, q, v, h, c, np.empty(0), np.empty((0, 6)), q1, v1, work, fac2)
        c_map(rec, 0, True, fac, q, v, q1, v1, h, c, rod.N, False, ydd0, J, work)
        c_step(rec, 0, fac, 2, q, v, h, c, u, np.empty((0, 6)), q1, v1, work, fac2)
        return ydd0, J, q1, v1

    for i in (0, 1, 1, 0):  # new state, the same again (kept), another, back
        q, v = states[i]
        got = map_and_step(K, q, v)
        ref = map_and_step(fresh(), q, v)
        np.testing.assert_array_equal(K.Bq, q)
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a, b)
        assert np.abs(K.B).max() > 0.1  # the columns are loads per newton: not zero
