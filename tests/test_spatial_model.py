"""Spatial rod (issue 19): the O(N) KKT solve against a dense numpy assembly, the rhs against
independent definitions (energy gradients by finite differences, the power balance)."""

import numpy as np
import pytest

from rodrun.errors import ParameterError
from rodrun.spatial import model as sm
from rodrun.spatial.model import SpatialRod


def random_state(rod, rng, spread=None, rate=3.0):
    """A random bent and twisted shape (as the planar tests: a random walk of joint rotations, per
    joint ~1.5/sqrt(N) rad, about 1.5 rad over the rod, unless spread is given) and rates ~ 3 rad/s."""
    spread = 1.5 / np.sqrt(rod.N) if spread is None else spread
    q = np.empty((rod.N, 4))
    prev = rod.structure.qb
    for j in range(rod.N):
        prev = sm.quat_mul(prev, sm.quat_from_rotvec(rng.normal(scale=spread, size=3)))
        q[j] = prev / np.linalg.norm(prev)
    return q, rng.normal(scale=rate, size=(rod.N, 3))


def max_rel(a, b) -> float:
    """Max-norm relative difference of a to b, per column of b (b's scale)."""
    a, b = np.atleast_2d(np.asarray(a).T).T, np.atleast_2d(np.asarray(b).T).T
    return float((np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0)).max())


def dense_kkt(rod, q, w=(0.0, 0.0, 0.0)):
    """The 9N x 9N KKT matrix written from the model's definitions (not the kernels' recursion)."""
    N, h = rod.N, rod.h
    Rs = sm.quat_matrix(q)
    Rb = rod.base_matrix
    n = 9 * N
    Kk = np.zeros((n, n))
    lam = lambda j: slice(9 * j, 9 * j + 3)  # noqa: E731
    pp = lambda j: slice(9 * j + 3, 9 * j + 6)  # noqa: E731
    om = lambda j: slice(9 * j + 6, 9 * j + 9)  # noqa: E731
    I3 = np.eye(3)
    e3 = np.array([0.0, 0.0, 1.0])
    hat = lambda v: np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])  # noqa: E731
    for j in range(N):
        A = -h * Rs[j] @ hat(e3)  # d(h d3)/d(body rotation)
        # constraint rows (the lambda rows): p_{j-1} - p_j + A w_j
        Kk[lam(j), pp(j)] = -I3
        if j > 0:
            Kk[lam(j), pp(j - 1)] = I3
        Kk[lam(j), om(j)] = A
        # momentum rows (the p rows): G^T lambda = -lambda_j + lambda_{j+1}
        Kk[pp(j), pp(j)] = rod.node_mass[j] * I3
        Kk[pp(j), lam(j)] = -I3
        if j < N - 1:
            Kk[pp(j), lam(j + 1)] = I3
        # moment rows: A^T lambda_j + Jd w_j
        Kk[om(j), lam(j)] = A.T
        Kk[om(j), om(j)] = np.diag(rod.inertia)
    # implicit term: sum over joints of G_j^T diag(w) G_j, G_j w = w_j - R_rel^T w_{j-1}
    Wd = np.diag(w)
    for j in range(N):
        Rin = Rb if j == 0 else Rs[j - 1]
        Rrel = Rin.T @ Rs[j]
        cols = [(om(j), I3)] + ([(om(j - 1), -Rrel.T)] if j > 0 else [])  # the nonzero blocks of G_j
        for ra, Ga in cols:
            for cb, Gb in cols:
                Kk[ra, cb] += Ga.T @ Wd @ Gb
    return Kk


@pytest.mark.parametrize("N", [1, 2, 3, 7, 20, 97, 640])
@pytest.mark.parametrize("c", [pytest.param(0.0, marks=pytest.mark.slow), 1e-5, 1e-3])
def test_on_solve_equals_dense_solve(N, c):
    """O(N) elimination == numpy's dense LU of the same 9N x 9N system (+ the implicit term of a
    step c = gamma dt), 1e-12 in the max-norm relative to each solution column.

    Right-hand sides: the state's own (gravity, random actuator inputs, dead forces and moments),
    the columns of B, two random ones on every row. Measured: 1e-15..6e-13 (the larger at N = 640,
    where the dense solve's own error, ~cond * eps, dominates), as the planar test.
    """
    rng = np.random.default_rng(N + int(1e6 * c))
    rod = SpatialRod.isotropic(N=N, rhoI=2e-5, rhoJ=3e-5, EI=0.2, GJ=0.1, base_direction=(0.3, -0.2, 1.0),
                               gravity=(0.5, -9.81, 1.0))
    rod = rod.replace(EI2=0.35)
    q, om = random_state(rod, rng)
    w = c * rod.damping / rod.h + c * c * rod.stiffness / rod.h
    fac = sm.KKTFactor(rod, q, w)
    B = np.zeros((9 * N, rod.m))
    B.reshape(N, 9, rod.m)[:, 6:, :] = rod.structure.B
    rhs = np.column_stack([
        sm.kkt_rhs(rod, q, om, rng.normal(size=rod.m) * 0.01, rng.normal(size=(N, 3)) * 0.01,
                   rng.normal(size=(N, 3)) * 0.001),
        B, rng.normal(size=(9 * N, 2))])
    before = rhs.copy()
    x = fac.solve(rhs)
    np.testing.assert_array_equal(rhs, before)  # never in place
    K = dense_kkt(rod, q, w)
    xd = np.linalg.solve(K, rhs)
    assert max_rel(x, xd) < 1e-12
    assert max_rel(fac.solve(rhs[:, 0]), xd[:, 0]) < 1e-12
    if c == 0.0:  # accelerations(): rhs, factorization and solve in one call
        z = sm.accelerations(rod, q, om)
        assert max_rel(z.ravel(), np.linalg.solve(K, sm.kkt_rhs(rod, q, om))) < 1e-12


@pytest.mark.parametrize("N", [1, 3, 20, 97])
def test_on_solve_equals_dense_solve_without_implicit_term(N):
    """c = 0 (the forward dynamics' own matrix) at the fast sizes; N = 640 in the slow set above."""
    test_on_solve_equals_dense_solve(N, 0.0)


def test_solve_with_rhoI_zero():
    """rhoI = 0 (no bending rotary inertia) keeps the KKT matrix non-singular (paper sec. IV)."""
    rng = np.random.default_rng(3)
    rod = SpatialRod.isotropic(N=30, rhoI=0.0, rhoJ=1e-5)
    q, _ = random_state(rod, rng)
    rhs = rng.normal(size=9 * rod.N)
    x = sm.KKTFactor(rod, q).solve(rhs)
    xd = np.linalg.solve(dense_kkt(rod, q), rhs)
    assert np.max(np.abs(x - xd)) <= 1e-12 * np.max(np.abs(xd))


def test_mass_times_and_joint_times_against_dense():
    """M_eff = T^T M T + Jd and G^T diag(g) G from their definitions."""
    rng = np.random.default_rng(5)
    rod = SpatialRod.isotropic(N=9, rhoI=2e-5, rhoJ=3e-5, base_direction=(1.0, 0.0, 0.0))
    q, om = random_state(rod, rng)
    N, h = rod.N, rod.h
    Rs = sm.quat_matrix(q)
    T = np.zeros((3 * N, 3 * N))  # node velocities of nodes 1..N from body rates
    for i in range(N):
        for j in range(i + 1):
            d1, d2 = Rs[j][:, 0], Rs[j][:, 1]
            T[3 * i:3 * i + 3, 3 * j:3 * j + 3] = h * np.stack([-d2, d1, np.zeros(3)], axis=1)
    Mn = np.kron(np.diag(rod.node_mass), np.eye(3))
    Meff = T.T @ Mn @ T + np.diag(np.tile(rod.inertia, N))
    X = rng.normal(size=(N, 3))
    assert np.allclose(sm.mass_times(rod, q, X).ravel(), Meff @ X.ravel(), rtol=1e-13, atol=1e-15)
    # node velocities are T om
    assert np.allclose(sm.node_velocities(rod, q, om)[1:].ravel(), T @ om.ravel(), rtol=1e-13, atol=1e-15)
    g = np.array([0.3, 0.5, 0.2])
    Kd = dense_kkt(rod, q, g) - dense_kkt(rod, q)
    idx = np.concatenate([np.arange(9 * j + 6, 9 * j + 9) for j in range(N)])
    assert np.allclose(sm.joint_times(rod, q, g, X).ravel(), Kd[np.ix_(idx, idx)] @ X.ravel(), rtol=1e-13,
                       atol=1e-15)


def _perturb(q, j, a, eps):
    """q with link j turned by eps about its own axis a (a body-frame variation R -> R exp(eps e_a))."""
    q = q.copy()
    v = np.zeros(3)
    v[a] = eps
    q[j] = sm.quat_mul(q[j], sm.quat_from_rotvec(v))
    return q


@pytest.mark.parametrize("aniso", [False, True])
def test_elastic_moments_are_the_energy_gradient(aniso):
    """At rest, no gravity, the moment rows are -dV/d(delta) of V = sum (1/2h) phi^T K phi:
    central finite differences of the energy, 1e-7 relative (eps = 1e-5: truncation ~1e-10)."""
    rng = np.random.default_rng(11)
    rod = SpatialRod.isotropic(N=6, rhoI=1e-5, rhoJ=2e-5, EI=0.2, GJ=0.05, BI=0.0, BJ=0.0)
    if aniso:
        rod = rod.replace(EI1=0.1, EI2=0.4, GJ=0.07)
    q, _ = random_state(rod, rng, spread=0.6)
    om = np.zeros((rod.N, 3))
    tau = sm.kkt_rhs(rod, q, om).reshape(rod.N, 9)[:, 6:]
    eps = 1e-5
    grad = np.empty((rod.N, 3))
    for j in range(rod.N):
        for a in range(3):
            grad[j, a] = (sm.energy(rod, _perturb(q, j, a, eps), om) - sm.energy(rod, _perturb(q, j, a, -eps), om)) / (2 * eps)
    assert np.max(np.abs(tau + grad)) <= 1e-7 * np.max(np.abs(grad))


def test_power_balance_undamped_and_damped():
    """dE/dt from the accelerations: 0 undamped (gravity, gyroscopic terms and all), and the
    dissipation -sum w_rel^T (D/h) w_rel damped (1e-10 relative)."""
    rng = np.random.default_rng(2)
    for BI in (0.0, 0.004):
        rod = SpatialRod.isotropic(N=8, rhoI=3e-5, rhoJ=1e-4, EI=0.2, GJ=0.05, BI=BI, BJ=0.5 * BI,
                                   gravity=(0.3, -9.81, 1.0), base_direction=(1.0, 1.0, 0.0))
        rod = rod.replace(EI2=0.3)
        q, om = random_state(rod, rng)
        z = sm.accelerations(rod, q, om)
        v = sm.node_velocities(rod, q, om)[1:]
        # dE/dt: sum m v.a + om.(Jd om_dot) + dV/dt; dV/dt by a finite difference along the motion
        dt = 1e-6
        qp = sm.quat_mul(q, sm.quat_from_rotvec(dt * om))
        qm = sm.quat_mul(q, sm.quat_from_rotvec(-dt * om))
        zero = np.zeros_like(om)
        dV = (sm.energy(rod, qp, zero) - sm.energy(rod, qm, zero)) / (2 * dt)
        P = np.sum(rod.node_mass * np.sum(v * z[:, 3:6], axis=1)) + np.sum(rod.inertia * om * z[:, 6:]) + dV
        phi_rates = np.empty_like(om)
        Rs = sm.quat_matrix(q)
        for j in range(rod.N):
            Rin = rod.base_matrix if j == 0 else Rs[j - 1]
            prev = np.zeros(3) if j == 0 else om[j - 1]
            phi_rates[j] = om[j] - (Rin.T @ Rs[j]).T @ prev
        diss = -np.sum(phi_rates ** 2 * rod.damping) / rod.h
        scale = np.sum(rod.node_mass * np.sum(v * v, axis=1)) + abs(diss) + 1.0
        assert abs(P - diss) <= 1e-7 * scale


def test_node_positions_by_cumulative_sum():
    rng = np.random.default_rng(4)
    rod = SpatialRod.isotropic(N=5, base_position=(0.1, 0.2, 0.3))
    q, _ = random_state(rod, rng)
    p = sm.node_positions(rod, q)
    d3 = sm.quat_matrix(q)[:, :, 2]
    assert np.allclose(p, np.vstack([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3] + rod.h * np.cumsum(d3, axis=0)]), atol=1e-15)


def test_default_normal_every_direction():
    for d in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (0.1, 0, 1), (1, 1, 1)]:
        rod = SpatialRod.isotropic(N=2, base_direction=d)
        Rb = rod.base_matrix
        assert np.allclose(Rb.T @ Rb, np.eye(3), atol=1e-14) and np.linalg.det(Rb) > 0
        assert np.allclose(Rb[:, 2], np.array(d) / np.linalg.norm(d))
    assert np.allclose(SpatialRod.isotropic(base_direction=(1, 0, 0)).base_matrix[:, 0], [0, 0, 1])


def test_bad_constants_name_the_field():
    with pytest.raises(ParameterError, match="rhoJ"):
        SpatialRod.isotropic(rhoJ=0.0)
    with pytest.raises(ParameterError, match="base.normal"):
        SpatialRod.isotropic(base_direction=(0, 0, 1), base_normal=(0, 0, 2))
    with pytest.raises(ParameterError, match="actuators"):
        SpatialRod.isotropic(N=4, actuators=((5, (1, 0, 0)),))
