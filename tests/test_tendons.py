"""Routed tendons on the planar rod (issue 20): geometry, spacer-disk loads, statics, bounded allocation.

Independent references: finite differences of the path length, the point moment T r of the paper,
the circular arc of curvature T r / EI, scipy's Radau (time-exact dynamics) and scipy's lsq_linear.
"""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from rodrun import tendons as td
from rodrun.analysis import static_equilibrium
from rodrun.control import damped_pseudo_inverse
from rodrun.errors import ParameterError
from rodrun.model import RodParams, accelerations, node_positions

# issue 20's arc: E 200 GPa, rod radius 1 mm, L 0.5 m, offset 15.06 mm, T 15 N -> kappa 1.438 1/m
EI_ARC = 200e9 * np.pi * 1e-3**4 / 4
L_ARC, R_ARC, T_ARC = 0.5, 15.06e-3, 15.0


def tendon(offset, kind="straight", limits=(0.0, None), **routing):
    return NS(offset=offset, angle=0.0, routing=NS(kind=kind, **routing), limits=limits)


def table(offsets):
    return NS(offset=None, angle=0.0, routing=NS(kind="table", offset=offsets, angle=None), limits=(0.0, None))


def straight_routing(N, offset, start=0, end=None):
    return td.planar_routing(N, [tendon(offset)], [start], [N if end is None else end])


def mixed(N):
    """Three tendons: straight from the base, converging from link 3, a table from link 2."""
    tt = [tendon(0.01), tendon(-0.008, "converging", end_offset=-0.002),
          table((0.004, -0.006, 0.009, 0.003))]
    return td.planar_routing(N, tt, [0, 3, 2], [N, N - 3, N - 1])


def bent(rod, rng, scale=0.2):
    return rod.base[2] + np.cumsum(rng.normal(0.0, scale, rod.N))


def central(f, x, eps=1e-7):
    """Central differences of f (vector- or matrix-valued) in each component of x: (..., len(x))."""
    cols = [(f(x + eps * e) - f(x - eps * e)) / (2 * eps) for e in np.eye(x.size)]
    return np.stack(cols, axis=-1)


# ------------------------------------------------------------------ geometry
def test_length_jacobian_and_hessian_match_finite_differences(rng):
    rod = RodParams(N=12, L=0.3)
    R = mixed(rod.N)
    th = bent(rod, rng)
    _, L = td.path_lengths(rod, R, th)
    np.testing.assert_allclose(L, central(lambda x: td.path_lengths(rod, R, x)[0], th), atol=1e-8)
    w = np.array([3.0, 2.0, 0.5])
    H = td.banded_to_dense(td.length_hessian(rod, R, th, w))
    np.testing.assert_allclose(H, central(lambda x: w @ td.path_lengths(rod, R, x)[1], th), atol=1e-7)
    np.testing.assert_array_equal(H, H.T)


def test_loads_are_the_gradient_of_tension_times_path_length(rng):
    """The node-force form (F_j at x_j) and Q = -L^T T give the same generalized forces (virtual work)."""
    rod = RodParams(N=15, L=0.3)
    R = mixed(rod.N)
    th = bent(rod, rng)
    T = np.array([3.0, 2.0, 1.0])
    f, mom = td.loads(rod, R, th, T)
    distal = np.cumsum(f[::-1], axis=0)[::-1]  # forces on nodes >= i act through every link <= i
    q_nodes = rod.h * (-np.sin(th) * distal[:, 0] + np.cos(th) * distal[:, 1]) + mom
    q = td.generalized_forces(rod, R, th, T)
    np.testing.assert_allclose(q_nodes, q, rtol=0, atol=1e-14 * np.abs(q).max())
    np.testing.assert_allclose(q, td.input_matrix(rod, R, th) @ T, rtol=1e-14, atol=1e-17)
    np.testing.assert_array_equal(td.input_matrix(rod, R, th), -td.path_lengths(rod, R, th)[1].T)
    # negative tensions load nothing (a tendon never pushes)
    f2, m2 = td.loads(rod, R, th, np.array([3.0, -2.0, 1.0]))
    f3, m3 = td.loads(rod, R, th, np.array([3.0, 0.0, 1.0]))
    np.testing.assert_array_equal(f2, f3)
    np.testing.assert_array_equal(m2, m3)


def test_straight_rod_loads_are_the_point_moment_at_the_termination():
    """Straight rod: no load on the interior points, -T t at the termination node, moment T r on its link."""
    rod = RodParams(N=20, actuators=(14,))
    T, r = 7.0, 0.012
    R = straight_routing(rod.N, r, end=14)
    th = np.full(rod.N, rod.base[2])
    f, mom = td.loads(rod, R, th, [T])
    t = np.array([np.cos(rod.base[2]), np.sin(rod.base[2])])
    expect_f = np.zeros((rod.N, 2))
    expect_f[13] = -T * t
    expect_m = np.zeros(rod.N)
    expect_m[13] = T * r
    np.testing.assert_allclose(f, expect_f, rtol=1e-15, atol=1e-15 * T)
    np.testing.assert_allclose(mom, expect_m, rtol=1e-15, atol=0)
    # the axial force does nothing to the inextensible straight rod: the same accelerations
    w = np.zeros(rod.N)
    a_t = accelerations(rod, th, w, f_ext=f, l_ext=mom).theta_ddot
    a_m = accelerations(rod, th, w, u=[T * r]).theta_ddot
    np.testing.assert_allclose(a_t, a_m, rtol=1e-12, atol=1e-12 * np.abs(a_m).max())


def test_a_tendon_bends_only_the_links_it_spans():
    rod = RodParams(N=24, EI=0.14)
    R = straight_routing(rod.N, 0.01, start=6, end=18)
    th = td.tendon_statics(rod, R, tensions=[5.0])
    d = np.diff(th, prepend=rod.base[2])
    assert np.abs(d[:6]).max() < 1e-12  # links 1..6: straight, along the base
    assert np.abs(d[18:]).max() < 1e-12  # beyond the termination: straight
    np.testing.assert_allclose(d[6:18], 5.0 * 0.01 / rod.k, rtol=1e-3)  # curvature T r / EI between


# ------------------------------------------------------------------ against the point moment and the arc
def test_statics_difference_to_point_moment_falls_like_h2():
    diffs, Ns = [], (10, 20, 40, 80)
    for N in Ns:
        rod = RodParams(N=N, L=L_ARC, EI=EI_ARC, actuators=(N,))
        th = td.tendon_statics(rod, straight_routing(N, R_ARC), tensions=[T_ARC])
        th_m = static_equilibrium(rod, u=[T_ARC * R_ARC])
        diffs.append(np.linalg.norm(node_positions(rod, th)[-1] - node_positions(rod, th_m)[-1]))
    slope = np.polyfit(np.log(Ns), np.log(diffs), 1)[0]
    assert -2.1 < slope < -1.9, (slope, diffs)


def test_open_loop_difference_to_point_moment_falls_like_h2():
    """Dynamics from rest, time-exact (Radau at 1e-9): tip distance between tendon and point moment."""
    from scipy.integrate import solve_ivp

    r, T, diffs, Ns = 0.01, 20.0, [], (6, 12, 24)
    for N in Ns:
        rod = RodParams(N=N, actuators=(N,), BI=0.03)
        R = straight_routing(N, r)

        def with_tendon(t, y):
            f, mom = td.loads(rod, R, y[:N], [T])
            return np.concatenate([y[N:], accelerations(rod, y[:N], y[N:], f_ext=f, l_ext=mom).theta_ddot])

        def with_moment(t, y):
            return np.concatenate([y[N:], accelerations(rod, y[:N], y[N:], u=[T * r]).theta_ddot])

        y0 = np.concatenate([np.full(N, rod.base[2]), np.zeros(N)])
        ends = [solve_ivp(fn, (0.0, 0.03), y0, method="Radau", rtol=1e-9, atol=1e-11).y[:N, -1]
                for fn in (with_tendon, with_moment)]
        diffs.append(np.linalg.norm(node_positions(rod, ends[0])[-1] - node_positions(rod, ends[1])[-1]))
    slope = np.polyfit(np.log(Ns), np.log(diffs), 1)[0]
    assert -2.15 < slope < -1.85, (slope, diffs)


def test_straight_routing_gives_the_circular_arc():
    """No gravity: the arc of curvature T r / EI (1.438 1/m); tip within 0.5 % of L at N = 160, falling with N."""
    kappa = T_ARC * R_ARC / EI_ARC
    assert kappa == pytest.approx(1.438, abs=5e-4)
    # base at the origin along +y, bending counterclockwise (toward -x)
    tip = np.array([-(1 - np.cos(kappa * L_ARC)) / kappa, np.sin(kappa * L_ARC) / kappa])
    errors = []
    for N in (20, 40, 80, 160):
        rod = RodParams(N=N, L=L_ARC, EI=EI_ARC, base=(0.0, 0.0, np.pi / 2))
        th = td.tendon_statics(rod, straight_routing(N, R_ARC), tensions=[T_ARC])
        errors.append(np.linalg.norm(node_positions(rod, th)[-1] - tip) / L_ARC)
    assert errors[-1] < 5e-3, errors
    assert all(b < a for a, b in zip(errors, errors[1:])), errors


# ------------------------------------------------------------------ routing kinds
def test_routing_kinds_place_their_offsets():
    N = 10
    R = td.planar_routing(N, [tendon(0.01, "converging", end_offset=0.002),
                              table((0.001, 0.002, 0.003, 0.004, 0.005, 0.006)),
                              table((0.0, 0.01))], [0, 5, 2], [N, N, 7])
    np.testing.assert_allclose(R.offsets[0], np.linspace(0.01, 0.002, N + 1), rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(R.offsets[1, 5:], np.arange(1, 7) * 1e-3, rtol=1e-15)  # one value per point
    np.testing.assert_array_equal(R.offsets[1, :5], 0.0)
    np.testing.assert_allclose(R.offsets[2, 2:8], np.linspace(0.0, 0.01, 6), rtol=1e-15, atol=1e-18)
    assert R.per_link()[2][0] == (2, 0.0) and R.per_link()[2][-1][0] == 7


@pytest.mark.parametrize("bad, message", [
    (dict(t=tendon(0.01, "helical", turns=1.0)), "helical routing needs a spatial rod"),
    (dict(t=NS(offset=0.01, angle=0.3, routing=NS(kind="straight"), limits=(0.0, None))), "angle"),
    (dict(t=tendon(0.01), start=5, end=5), "start 5 must lie before end 5"),
    (dict(t=tendon(None)), "straight routing needs an offset"),
])
def test_planar_routing_rejects(bad, message):
    with pytest.raises(ParameterError, match=message):
        td.planar_routing(10, [bad["t"]], [bad.get("start", 0)], [bad.get("end", 10)])


# ------------------------------------------------------------------ displacement-driven tendons
def test_displacement_drive_stiffness_is_the_derivative_of_its_loads(rng):
    rod = RodParams(N=14, L=0.3)
    R = mixed(rod.N)
    drive = td.displacement_drive(rod, R, k_t=[2000.0, 3000.0, 1500.0], T0=[0.5, 0.0, 0.2])
    th = bent(rod, rng, 0.05)
    d = np.array([0.004, 0.002, 0.003])

    def q(x):
        return td.generalized_forces(rod, R, x, drive.tensions(td.path_lengths(rod, R, x)[0], d))

    T = drive.tensions(td.path_lengths(rod, R, th)[0], d)
    assert np.all(T > 0)
    band, W = td.tendon_stiffness(rod, R, th, T, drive)
    K = td.banded_to_dense(band) + W.T @ W
    np.testing.assert_allclose(K, -central(q, th), rtol=1e-6, atol=1e-7 * np.abs(K).max())
    # the potential V = T^2 / (2 k_t): Q = -dV/dtheta (wider steps: V holds k_t (l - l0), which cancels)
    V = lambda x: np.sum(drive.tensions(td.path_lengths(rod, R, x)[0], d) ** 2 / (2 * drive.k_t))  # noqa: E731
    np.testing.assert_allclose(q(th), -central(V, th, 1e-5), rtol=1e-6, atol=1e-7 * np.abs(q(th)).max())
    # a slack tendon (pulled out, no pretension) is no load and no stiffness
    assert drive.tensions(td.path_lengths(rod, R, th)[0], [-0.05, -0.05, -0.05]).max() == 0.0


def test_displacement_statics_equals_tension_statics_at_its_tension():
    rod = RodParams(N=30, L=L_ARC, EI=EI_ARC)
    R = straight_routing(rod.N, R_ARC)
    drive = td.displacement_drive(rod, R, k_t=5000.0, T0=1.0)
    th = td.tendon_statics(rod, R, displacements=[0.004], drive=drive)
    T = drive.tensions(td.path_lengths(rod, R, th)[0], [0.004])
    assert 1.0 < T[0] < 1.0 + 5000.0 * 0.004  # bending toward the tendon shortens its path: less than k_t d
    th_T = td.tendon_statics(rod, R, tensions=T)
    np.testing.assert_allclose(th_T, th, rtol=0, atol=1e-10)


# ------------------------------------------------------------------ bounded allocation
def _random_problem(rng, trial):
    m, my = int(rng.integers(1, 7)), int(rng.integers(1, 7))
    J = rng.normal(size=(my, m)) * 10 ** rng.uniform(-1, 1)
    if trial % 3 == 0 and m > 1:
        J[:, -1] = J[:, 0] * rng.normal()  # rank-deficient
    if trial % 11 == 0:
        J[:] = 0.0  # degenerate: only the damping term
    a = rng.normal(size=my) * 50
    beta = 10 ** rng.uniform(-2, 0)
    lo = rng.uniform(0.0, 2.0, m)
    hi = lo + rng.uniform(0.1, 20.0, m)
    if trial % 5 == 0:
        hi[0] = np.inf
    return J, a, rng.uniform(-1, 5, m), lo, hi, beta


def test_allocation_without_active_bounds_is_the_damped_pseudo_inverse_about_u_ref(rng):
    for _ in range(200):
        m, my = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        J, a, u_ref = rng.normal(size=(my, m)), rng.normal(size=my), rng.normal(size=m)
        beta = 10 ** rng.uniform(-2, 0)
        u, state, _ = td.bounded_allocation(J, a, u_ref, -np.inf, np.inf, beta)
        expect = u_ref + np.linalg.solve(J.T @ J + beta * np.eye(m), J.T @ (a - J @ u_ref))
        np.testing.assert_allclose(u, expect, rtol=1e-10, atol=1e-12)
        assert not state.any()
    # moment actuators: eq. (13) as rodrun.control computes it (u_ref = 0, no bounds)
    J, a = rng.normal(size=(2, 2)), rng.normal(size=2)
    u, _, _ = td.bounded_allocation(J, a, 0.0, -np.inf, np.inf, 0.1)
    np.testing.assert_allclose(u, damped_pseudo_inverse(J, a, 0.1), rtol=1e-12)


def test_allocation_with_active_bounds_equals_lsq_linear(rng):
    from scipy.optimize import lsq_linear

    n_active = 0
    for trial in range(1500):
        J, a, u_ref, lo, hi, beta = _random_problem(rng, trial)
        u, state, _ = td.bounded_allocation(J, a, u_ref, lo, hi, beta)
        m = J.shape[1]
        A = np.vstack([J, np.sqrt(beta) * np.eye(m)])
        b = np.concatenate([a, np.sqrt(beta) * u_ref])
        ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(u, ref, rtol=0, atol=1e-9 * max(1.0, np.abs(ref).max()))
        assert np.all(u >= lo) and np.all(u <= hi)
        np.testing.assert_array_equal(u[state == -1], lo[state == -1])
        np.testing.assert_array_equal(u[state == 1], hi[state == 1])
        n_active += bool(state.any())
    assert n_active > 1000  # the cases do exercise the bounds


def test_allocation_is_optimal_when_ill_conditioned(rng):
    """KKT conditions of the bounded problem where lsq_linear and this solver differ by round-off."""
    for trial in range(300):
        J, a, u_ref, lo, hi, _ = _random_problem(rng, trial)
        J *= 100.0
        beta = 1e-3
        u, state, _ = td.bounded_allocation(J, a, u_ref, lo, hi, beta)
        g = (J.T @ J + beta * np.eye(J.shape[1])) @ u - (J.T @ a + beta * u_ref)
        scale = 1e-10 * (np.abs(J.T @ J).max() * np.abs(u).max() + np.abs(J.T @ a).max() + 1.0)
        assert np.all(np.abs(g[state == 0]) <= scale)
        assert np.all(g[state == -1] >= -scale) and np.all(g[state == 1] <= scale)
        assert np.all(u >= lo)


def test_allocation_rejects_zero_damping_and_crossed_bounds():
    with pytest.raises(ParameterError, match="beta must be > 0"):
        td.bounded_allocation(np.eye(2), np.ones(2), 0.0, 0.0, 1.0, 0.0)
    with pytest.raises(ParameterError, match="lower"):
        td.bounded_allocation(np.eye(2), np.ones(2), 0.0, [0.0, 2.0], [1.0, 1.0], 0.1)


# ------------------------------------------------------------------ spatial loads (any rod kind's poses)
def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _random_poses(rng, N, h=0.02):
    frames = [np.eye(3)[:, [1, 2, 0]]]  # base: d3 along +x... any right-handed frame
    for _ in range(N):
        frames.append(_rotation(rng.normal(size=3), rng.normal(0, 0.2)) @ frames[-1])
    frames = np.array(frames)
    pos = np.zeros((N + 1, 3))
    for j in range(1, N + 1):
        pos[j] = pos[j - 1] + h * frames[j][:, 2]
    return pos, frames


def spatial(N, tendons, starts, ends):
    return td.spatial_routing(N, tendons, starts, ends)


def test_spatial_loads_of_a_planar_pose_are_the_planar_loads(rng):
    rod = RodParams(N=12, L=0.3)
    th = bent(rod, rng)
    R = td.planar_routing(rod.N, [tendon(0.01), tendon(-0.008, "converging", end_offset=-0.002)], [0, 3], [12, 9])
    S = spatial(rod.N, [NS(offset=0.01, angle=0.0, routing=NS(kind="straight"), limits=(0.0, None)),
                        NS(offset=0.008, angle=np.pi, routing=NS(kind="converging", end_offset=0.002), limits=(0.0, None))],
                [0, 3], [12, 9])
    phi = np.concatenate([[rod.base[2]], th])  # frame angle at nodes 0..N
    d3 = np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=1)
    d1 = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], axis=1)  # the planar left normal
    d2 = np.cross(d3, d1)
    frames = np.stack([d1, d2, d3], axis=2)
    pos = np.concatenate([node_positions(rod, th), np.zeros((rod.N + 1, 1))], axis=1)
    T = np.array([3.0, 2.0])
    f3, m3, l3 = td.spatial_loads(S, pos, frames, T)
    f2, m2 = td.loads(rod, R, th, T)
    np.testing.assert_allclose(f3[:, :2], f2, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(m3[:, 2], m2, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(f3[:, 2], 0.0, atol=1e-15)
    np.testing.assert_allclose(m3[:, :2], 0.0, atol=1e-16)
    np.testing.assert_allclose(l3, td.path_lengths(rod, R, th)[0], rtol=1e-14)


def test_spatial_loads_are_minus_tension_times_the_length_gradient(rng):
    N = 10
    pos, frames = _random_poses(rng, N)
    S = spatial(N, [NS(offset=0.01, angle=0.3, routing=NS(kind="helical", turns=0.75), limits=(0.0, None)),
                    NS(offset=None, angle=0.0, routing=NS(kind="table", offset=(0.0, 0.01, 0.004), angle=(1.0, 2.0)),
                       limits=(0.0, None))], [0, 2], [N, 8])
    T = np.array([4.0, 1.5])
    f, mom, _ = td.spatial_loads(S, pos, frames, T)
    energy = lambda p, fr: T @ td.spatial_loads(S, p, fr, 0.0)[2]  # noqa: E731 (T . l)
    eps = 1e-7
    for j in range(1, N + 1):
        for a in range(3):
            dp = np.zeros_like(pos)
            dp[j, a] = eps
            fd = (energy(pos + dp, frames) - energy(pos - dp, frames)) / (2 * eps)
            assert abs(f[j - 1, a] + fd) < 1e-7 * max(1.0, np.abs(f).max())
            rot = frames.copy(), frames.copy()
            rot[0][j] = _rotation(np.eye(3)[a], eps) @ frames[j]
            rot[1][j] = _rotation(np.eye(3)[a], -eps) @ frames[j]
            fd = (energy(pos, rot[0]) - energy(pos, rot[1])) / (2 * eps)
            assert abs(mom[j - 1, a] + fd) < 1e-8, (j, a, mom[j - 1, a], fd)


def test_spatial_loads_of_a_tendon_off_the_base_are_self_equilibrated(rng):
    """All points on the rod (start on link 2): zero net force and zero net moment about the origin."""
    N = 14
    pos, frames = _random_poses(rng, N)
    S = spatial(N, [NS(offset=0.012, angle=-0.5, routing=NS(kind="helical", turns=-1.5), limits=(0.0, None))], [2], [13])
    f, mom, _ = td.spatial_loads(S, pos, frames, [9.0])
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-13)
    np.testing.assert_allclose((np.cross(pos[1:], f) + mom).sum(axis=0), 0.0, atol=1e-14)
    assert np.abs(f).max() > 0.1


# ------------------------------------------------------------------ the implicit step with tendons
def two_tendons(N):
    return td.planar_routing(N, [tendon(0.01), tendon(-0.01)], [0, 0], [N, N // 2])


def test_tendon_step_with_tensions_is_the_euler_step_with_the_loads(rng):
    from rodrun.integrate import LinearlyImplicitEuler

    rod = RodParams(N=12)
    R = two_tendons(rod.N)
    th, w = bent(rod, rng, 0.05), rng.normal(0.0, 1.0, rod.N)
    th1, w1, _ = td.euler_step(rod, R, th, w, 1e-4, tensions=[3.0, 1.0])
    f, mom = td.loads(rod, R, th, [3.0, 1.0])
    th2, w2 = LinearlyImplicitEuler().begin(rod, th, w, 1e-4).advance(None, f, mom)
    np.testing.assert_allclose(th1, th2, rtol=0, atol=1e-14)
    np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-12 * np.abs(w2).max())


def test_displacement_driven_step_converges_at_first_order_to_radau():
    from scipy.integrate import solve_ivp

    from rodrun.model import KKTFactor, kkt_rhs

    rod = RodParams(N=12)
    N, R = rod.N, two_tendons(rod.N)
    drive = td.displacement_drive(rod, R, k_t=[2e4, 2e4], T0=0.5)
    d = np.array([0.003, 0.001])

    def rhs(t, y):
        ln, jac = td.path_lengths(rod, R, y[:N])
        q = -jac.T @ drive.tensions(ln, d)
        acc = KKTFactor(rod, y[:N]).solve(kkt_rhs(rod, y[:N], y[N:], None, None, None, q))[rod.structure.th]
        return np.concatenate([y[N:], acc])

    y0 = np.concatenate([np.full(N, rod.base[2]), np.zeros(N)])
    duration = 0.05
    ref = solve_ivp(rhs, (0.0, duration), y0, method="Radau", rtol=1e-10, atol=1e-12).y[:N, -1]
    errors, steps = [], (4e-4, 2e-4, 1e-4)
    for dt in steps:
        th, w = y0[:N].copy(), y0[N:].copy()
        for _ in range(int(round(duration / dt))):
            th, w, T = td.euler_step(rod, R, th, w, dt, displacements=d, drive=drive)
        errors.append(np.linalg.norm(node_positions(rod, th)[-1] - node_positions(rod, ref)[-1]))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert 0.9 < slope < 1.1, (slope, errors)
    assert np.all(T > 0)


def test_stiff_tendons_need_their_implicit_stiffness():
    """A near-inextensible tendon (k_t r^2 = 1e5 N m/rad against k = 6 N m/rad) at dt = 1e-4: with its
    stiffness implicit the rod settles at the statics; with the tension frozen over each step (explicit)
    the tendon chatters between slack and taut and the rod never gets there."""
    rod = RodParams(N=12)
    R = two_tendons(rod.N)
    drive = td.displacement_drive(rod, R, k_t=1e9, T0=0.0)
    d = np.array([2e-6, 0.0])
    statics = td.tendon_statics(rod, R, displacements=d, drive=drive)
    deflection = statics[-1] - rod.base[2]
    th0, w0 = np.full(rod.N, rod.base[2]), np.zeros(rod.N)
    th, w = th0.copy(), w0.copy()
    for _ in range(3000):
        th, w, _ = td.euler_step(rod, R, th, w, 1e-4, displacements=d, drive=drive)
    assert np.abs(th - statics).max() < 1e-4 * deflection and np.abs(w).max() < 1e-6
    th, w, slack = th0.copy(), w0.copy(), 0
    for _ in range(3000):
        T = drive.tensions(td.path_lengths(rod, R, th)[0], d)
        slack += T[0] == 0.0
        th, w, _ = td.euler_step(rod, R, th, w, 1e-4, tensions=T)
    assert np.abs(th - statics).max() > 0.1 * deflection and slack > 100


# ------------------------------------------------------------------ continuous routing (Rucker and Webster in the plane)
def continuum_tip(EI, L, T, offset, d_offset, s0, theta0=np.pi / 2):
    """Tip of the inextensible rod under one tendon of offset r(s) from arc length s0 to its termination at
    the tip (Rucker and Webster's continuous routing, IEEE T-RO 27(6) 2011, reduced to the plane).

    The plane makes the problem statically determinate: the distal free body (rod and tendon beyond s,
    no other load) gives the rod's bending moment as the tendon tension's moment at the cut about the
    centreline, EI kappa = T r (1 - r kappa) / sqrt((1 - r kappa)^2 + r'^2) (the tendon's tangent
    is x' = (1 - r kappa) t + r' n), and kappa = 0 before s0 (inside the backbone). Solved for kappa
    at each s by Newton and integrated from the base (scipy, 1e-12)."""
    from scipy.integrate import solve_ivp

    def kappa(s):
        if s < s0:
            return 0.0
        r, dr, k = offset(s), d_offset(s), T * offset(s) / EI
        for _ in range(50):
            a = 1.0 - r * k
            g = EI * k - T * r * a / np.hypot(a, dr)
            dg = EI + T * r * r * dr * dr / np.hypot(a, dr) ** 3
            k, step = k - g / dg, g / dg
            if abs(step) < 1e-15 * max(1.0, abs(k)):
                break
        return k

    def rhs(s, y):
        return [np.cos(y[2]), np.sin(y[2]), kappa(s)]

    sol = solve_ivp(rhs, (0.0, L), [0.0, 0.0, theta0], rtol=1e-12, atol=1e-14, max_step=L / 200)
    return sol.y[:2, -1]


@pytest.mark.parametrize("case", ["straight", "converging", "table_from_link"])
def test_routed_tendon_converges_to_continuous_routing(case):
    """The spacer-disk tendon against the continuum: tip within 1 % of L at N = 160 (issue 20), falling with N."""
    L, EI, T = L_ARC, EI_ARC, T_ARC
    r0, r1 = 0.02, 0.005
    errors = []
    for N in (40, 80, 160):
        rod = RodParams(N=N, L=L, EI=EI, base=(0.0, 0.0, np.pi / 2))
        if case == "straight":
            R, s0 = straight_routing(N, R_ARC), 0.0
            offset, d_offset = (lambda s: R_ARC), (lambda s: 0.0)
        elif case == "converging":
            R, s0 = td.planar_routing(N, [tendon(r0, "converging", end_offset=r1)], [0], [N]), 0.0
            offset, d_offset = (lambda s: r0 + (r1 - r0) * s / L), (lambda s: (r1 - r0) / L)
        else:  # a table (one value per point: offset 0.01 + 0.01 f^2) from a quarter of the rod
            start = N // 4
            f = np.linspace(0.0, 1.0, N - start + 1)
            R = td.planar_routing(N, [table(tuple(0.01 + 0.01 * f * f))], [start], [N])
            s0, span = start * L / N, L - start * L / N
            offset = lambda s: 0.01 + 0.01 * ((s - s0) / span) ** 2  # noqa: E731
            d_offset = lambda s: 0.02 * (s - s0) / span**2  # noqa: E731
        th = td.tendon_statics(rod, R, tensions=[T])
        tip = continuum_tip(EI, L, T, offset, d_offset, s0)
        errors.append(np.linalg.norm(node_positions(rod, th)[-1] - tip) / L)
    assert errors[-1] < 1e-2, errors
    assert errors[0] > errors[1] > errors[2], errors
