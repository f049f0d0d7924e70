"""Independent checks of rodrun.model against the paper (section II, eqs. 6-11).

The oracle is a dense KKT system assembled here, block by block, from the
paper's definitions of M, A, gamma, F and B (section II-B, eqs. 9-11) in the
paper's ordering ``q = [p_1, theta_1, ..., p_N, theta_N]`` (3N) and
``lambda`` (2N). Nothing of rodrun.model's index maps is reused; the model's
interleaved ordering ``[lambda_i, p_i, theta_i]`` is mapped to the paper's by
``model_to_paper`` below, and the comparisons are on the physical quantities
(theta_ddot, p_ddot, internal forces n).

Sign of the multipliers: with phi_i = h t_i - p_i + p_{i-1} (eq. 10) and
M q_ddot + A^T lambda = F (eq. 9), the p_i rows read
m p_ddot_i = f_i + lambda_i - lambda_{i+1}, while eq. (7) reads
m p_ddot_i = f_i + n_{i+1} - n_i: so the lambda solving eq. (9) is -n. The
tests recover n independently from eqs. (7)-(8) (node force balance).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rodrun.errors import ParameterError
from rodrun.model import (
    KKTFactor,
    RodParams,
    accelerations,
    energy,
    energy_rate,
    kkt_rhs,
    mass_times,
    node_positions,
    node_velocities,
)

EPS = np.finfo(float).eps
RHO_I = 2e-5  # kg m: rhoA r^2 / 4 of a solid 1 cm-radius section, a realistic rhoI > 0
GRAVITY = (0.3, -9.81)  # m/s^2, deliberately not axis-aligned


# ------------------------------------------------------------------ the paper's blocks
def actuators_for(N: int) -> tuple[int, ...]:
    """Tip and midpoint links, as in the paper's prototype (one actuator when N = 1)."""
    return (N,) if N == 1 else (N, (N + 1) // 2)


def paper_blocks(rod: RodParams, theta, theta_dot, f_ext=None, l_ext=None):
    """M (3N, 3N), A (2N, 3N), gamma (2N,), F (3N,), B (3N, m) of eqs. (9)-(11).

    Rows/columns in the paper's ordering, 1-based formulas transcribed as written.
    The base is clamped at rest (p_0, theta_0 prescribed, p0_ddot = 0, theta0_dot = 0).
    """
    N, h = rod.N, rod.L / rod.N
    m, J = h * rod.rhoA, h * rod.rhoI  # eq. (7)
    k, b = rod.EI / h, rod.BI / h
    # M = diag(m, m, J, ..., m/2, m/2, J)
    M = np.diag(np.tile([m, m, J], N))
    M[3 * N - 3, 3 * N - 3] = M[3 * N - 2, 3 * N - 2] = m / 2
    A = np.zeros((2 * N, 3 * N))
    gamma = np.zeros(2 * N)
    for i in range(1, N + 1):
        s, c = math.sin(theta[i - 1]), math.cos(theta[i - 1])
        rows = slice(2 * i - 2, 2 * i)
        # columns 3i-2 .. 3i (1-based) hold p_i and theta_i
        A[rows, 3 * i - 3 : 3 * i] = [[-1, 0, -h * s], [0, -1, h * c]]
        if i >= 2:  # columns 3i-5 .. 3i-4 hold p_{i-1}
            A[rows, 3 * i - 6 : 3 * i - 4] = np.eye(2)
        gamma[rows] = h * theta_dot[i - 1] ** 2 * np.array([c, s])
    # theta_0 prescribed by the base; theta_{N+1} never enters (distal row differs)
    th = np.concatenate([[rod.base[2]], theta])
    thd = np.concatenate([[0.0], theta_dot])
    g = np.asarray(rod.gravity)
    F = np.zeros(3 * N)
    for i in range(1, N + 1):
        # gravity is the weight of the mass M lumps on node i (m, and m/2 at the tip)
        f_i = M[3 * i - 3, 3 * i - 3] * g
        if f_ext is not None:
            f_i = f_i + f_ext[i - 1]
        F[3 * i - 3 : 3 * i - 1] = f_i
        if i < N:
            moment = k * (th[i - 1] - 2 * th[i] + th[i + 1]) + b * (thd[i - 1] - 2 * thd[i] + thd[i + 1])
        else:
            moment = k * (th[i - 1] - th[i]) + b * (thd[i - 1] - thd[i])
        F[3 * i - 1] = moment + (0.0 if l_ext is None else l_ext[i - 1])
    B = np.zeros((3 * N, len(rod.actuators)))
    for col, link in enumerate(rod.actuators):
        B[3 * link - 1, col] = 1.0  # element (3i, k), 1-based
    return M, A, gamma, F, B


def paper_kkt(rod, theta, theta_dot, u=None, f_ext=None, l_ext=None):
    """Dense KKT matrix (5N, 5N) and right-hand side (5N,) of eq. (11), paper ordering."""
    M, A, gamma, F, B = paper_blocks(rod, theta, theta_dot, f_ext, l_ext)
    N = rod.N
    K = np.block([[M, A.T], [A, np.zeros((2 * N, 2 * N))]])
    rhs = np.concatenate([F + (0.0 if u is None else B @ np.asarray(u)), gamma])
    return K, rhs


def joint_hessian(N: int) -> np.ndarray:
    """Hessian of sum_i (theta_i - theta_{i-1})^2 / 2 over i = 1..N (eq. 10), theta_0 fixed."""
    H = np.zeros((N, N))
    for i in range(N):  # term (theta_i - theta_{i-1}), 0-based link i
        H[i, i] += 1.0
        if i >= 1:
            H[i - 1, i - 1] += 1.0
            H[i, i - 1] -= 1.0
            H[i - 1, i] -= 1.0
    return H


def model_to_paper(N: int) -> np.ndarray:
    """perm[model index] = paper index for the model's [lambda_i, p_i, theta_i] blocks."""
    perm = np.empty(5 * N, dtype=int)
    for j in range(N):
        perm[5 * j : 5 * j + 2] = 3 * N + 2 * j + np.arange(2)  # lambda_i
        perm[5 * j + 2 : 5 * j + 4] = 3 * j + np.arange(2)  # p_i
        perm[5 * j + 4] = 3 * j + 2  # theta_i
    return perm


def random_state(rng, rod: RodParams):
    """A random bent shape (curvature ~ 1/L per unit sqrt(N)) and random rates ~ 3 rad/s."""
    N = rod.N
    theta = rod.base[2] + np.cumsum(rng.normal(0.0, 1.5 / math.sqrt(N), N))
    theta_dot = rng.normal(0.0, 3.0, N)
    return theta, theta_dot


def random_loads(rng, rod: RodParams):
    u = rng.normal(0.0, 0.05, rod.m)  # N m
    f_ext = rng.normal(0.0, 0.2, (rod.N, 2))  # N
    l_ext = rng.normal(0.0, 0.01, rod.N)  # N m
    return u, f_ext, l_ext


def paper_internal_forces(rod: RodParams, p_ddot, f_ext=None) -> np.ndarray:
    """n_1..n_N (N, 2) from the node force balances, eq. (8) at the tip then eq. (7) inward."""
    N, h = rod.N, rod.L / rod.N
    m = h * rod.rhoA
    g = np.asarray(rod.gravity)
    f = np.empty((N, 2))
    f[:] = m * g
    f[-1] = m / 2 * g
    if f_ext is not None:
        f = f + f_ext
    n = np.empty((N, 2))
    n[-1] = f[-1] - m / 2 * p_ddot[-1]  # -n_N + f_N = m/2 p_ddot_N
    for i in range(N - 2, -1, -1):  # n_{i+1} - n_i + f_i = m p_ddot_i
        n[i] = n[i + 1] + f[i] - m * p_ddot[i]
    return n


def rel_err(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


SIZES = [1, 2, 3, 20, 97]


# ------------------------------------------------------------------ O(N) solve vs dense
@pytest.mark.parametrize("N", SIZES)
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
@pytest.mark.parametrize("gravity", [(0.0, 0.0), GRAVITY])
@pytest.mark.parametrize("loaded", [False, True], ids=["free", "loaded"])
def test_accelerations_equal_dense_solve_of_eq11(rng, N, rhoI, gravity, loaded):
    rod = RodParams(N=N, rhoI=rhoI, gravity=gravity, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod) if loaded else (None, None, None)
    K, rhs = paper_kkt(rod, theta, theta_dot, u, f_ext, l_ext)
    x = np.linalg.solve(K, rhs)
    q_ddot = x[: 3 * N].reshape(N, 3)
    lam = x[3 * N :].reshape(N, 2)
    acc = accelerations(rod, theta, theta_dot, u, f_ext, l_ext)
    assert acc.theta_ddot.shape == (N,) and acc.p_ddot.shape == (N, 2) and acc.lam.shape == (N, 2)
    assert rel_err(acc.theta_ddot, q_ddot[:, 2]) < 1e-9
    assert rel_err(acc.p_ddot, q_ddot[:, :2]) < 1e-9
    # internal forces: model n = -lam, oracle n from eqs. (7)-(8) (and = -lambda of eq. 9)
    n_paper = paper_internal_forces(rod, q_ddot[:, :2], f_ext)
    assert rel_err(-lam, n_paper) < 1e-9
    assert rel_err(-acc.lam, n_paper) < 1e-9


def max_rel(a, b) -> float:
    """Max-norm relative difference of a to b, per column of b (b's scale)."""
    a, b = np.atleast_2d(np.asarray(a).T).T, np.atleast_2d(np.asarray(b).T).T
    return float((np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0)).max())


@pytest.mark.parametrize("N", SIZES + [640])
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
@pytest.mark.parametrize("c", [0.0, 1e-5, 1e-3])
def test_kkt_factor_equals_dense_solve_of_eq11(rng, N, rhoI, c):
    """KKTFactor(implicit=c): the O(N) recursion solves eq. (11) + (c b + c^2 k) Kt on theta-theta.

    Oracle: numpy's dense LU of the paper-ordered matrix. Right-hand sides: the
    m + 1 of the output map (eq. 12: [F; gamma] and the columns of B) and two
    random ones on every row. Tolerance 1e-12 in the max-norm relative to each
    solution column: the measured agreement is 1e-16..5e-13 (the larger values at
    N = 640, where the dense solve's own error, ~cond * eps, dominates).
    """
    rod = RodParams(N=N, rhoI=rhoI, gravity=GRAVITY, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod)
    K, rhs = paper_kkt(rod, theta, theta_dot, None, f_ext, l_ext)
    _, _, _, _, B = paper_blocks(rod, theta, theta_dot)
    th_idx = np.arange(2, 3 * N, 3)
    K[np.ix_(th_idx, th_idx)] += (c * rod.BI / rod.h + c**2 * rod.EI / rod.h) * joint_hessian(N)
    perm = model_to_paper(N)
    rhs_paper = np.column_stack([rhs, np.vstack([B, np.zeros((2 * N, rod.m))]), rng.normal(size=(5 * N, 2))])
    x_paper = np.linalg.solve(K, rhs_paper)
    rhs_model = rhs_paper[perm]  # row r of the model is row perm[r] of the paper
    factor = KKTFactor(rod, theta, implicit=c)
    before = rhs_model.copy()
    x_model = factor.solve(rhs_model)
    np.testing.assert_array_equal(rhs_model, before)  # never in place
    assert x_model.shape == rhs_model.shape
    assert max_rel(x_model, x_paper[perm]) < 1e-12
    x1 = factor.solve(rhs_model[:, -1])
    assert x1.shape == (5 * N,)
    assert max_rel(x1, x_paper[perm, -1]) < 1e-12
    # solve_theta: a load on the theta rows only, one or several columns
    b = rng.normal(size=(N, 2))
    rhs = np.zeros((5 * N, 2))
    rhs[th_idx] = b
    want = np.linalg.solve(K, rhs)[th_idx]
    assert max_rel(factor.solve_theta(b), want) < 1e-12
    assert factor.solve_theta(b[:, 0]).shape == (N,)
    assert max_rel(factor.solve_theta(b[:, 0]), want[:, 0]) < 1e-12
    if c == 0.0:  # accelerations(): the same solve for the loaded right-hand side
        _, rhs_u = paper_kkt(rod, theta, theta_dot, u, f_ext, l_ext)
        x = np.linalg.solve(K, rhs_u).reshape(-1)
        acc = accelerations(rod, theta, theta_dot, u, f_ext, l_ext)
        assert max_rel(acc.theta_ddot, x[th_idx]) < 1e-12
        assert max_rel(acc.p_ddot.ravel(), x[: 3 * N].reshape(N, 3)[:, :2].ravel()) < 1e-12


def test_kkt_factor_of_singular_matrix_raises():
    """A non-finite state (NaN angle) has no positive pivot: LinAlgError, not NaNs passed on."""
    rod = RodParams(N=5, actuators=(5,))
    theta = np.full(5, rod.base[2])
    theta[2] = np.nan
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        KKTFactor(rod, theta)


def test_large_rod_runs_in_linear_memory(rng):
    """N = 10,000 (50,000 unknowns): factor, solve, accelerations and both integrator steps.

    tracemalloc sees every numpy allocation of the Python side (bound: 400 float64 per
    link, 32 MB, against 20 GB for one dense (5N)^2 matrix); the compiled kernels'
    own allocations are invisible to it, so test_large_rod_peak_memory_of_the_process
    bounds the whole process. The solution is checked row by row against eq. (11)
    written out here (the dense oracle does not fit at this size).
    """
    import tracemalloc

    from rodrun.integrate import get_integrator

    N = 10_000
    rod = RodParams(N=N, gravity=GRAVITY, rhoI=RHO_I, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod)
    get_integrator("ros2").begin(RodParams(N=3, actuators=(3,)), np.ones(3), np.zeros(3), 1e-4).advance()
    tracemalloc.start()
    try:
        factor = KKTFactor(rod, theta, implicit=1e-4)
        z = factor.solve(kkt_rhs(rod, theta, theta_dot, u, f_ext, l_ext))
        acc = accelerations(rod, theta, theta_dot, u, f_ext, l_ext)
        for name in ("ros2", "euler"):
            th1, w1 = get_integrator(name).begin(rod, theta, theta_dot, 1e-4).advance(u, f_ext, l_ext)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 400 * 8 * N, peak
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(th1)) and np.all(np.isfinite(w1))
    # eq. (11) row by row in O(N) (eqs. 6-8 written out here): constraint, node and link balances
    h, c, s = rod.h, np.cos(theta), np.sin(theta)
    t_perp = h * np.column_stack([-s, c])
    p_prev = np.vstack([np.zeros((1, 2)), acc.p_ddot[:-1]])
    gamma = h * theta_dot[:, None] ** 2 * np.column_stack([c, s])
    r_con = p_prev - acc.p_ddot + t_perp * acc.theta_ddot[:, None] - gamma
    lam_next = np.vstack([acc.lam[1:], np.zeros((1, 2))])
    f = rod.node_mass[:, None] * np.asarray(GRAVITY) + f_ext
    r_mom = rod.node_mass[:, None] * acc.p_ddot - acc.lam + lam_next - f
    d = np.diff(np.concatenate([[rod.base[2]], theta])) * rod.k + np.diff(np.concatenate([[0.0], theta_dot])) * rod.b
    tau = np.append(d[1:], 0.0) - d + l_ext
    tau[np.asarray(rod.actuators) - 1] += u
    r_th = rod.J * acc.theta_ddot + np.sum(t_perp * acc.lam, axis=1) - tau
    for r, terms in ((r_con, [acc.p_ddot, gamma]), (r_mom, [rod.node_mass[:, None] * acc.p_ddot, acc.lam, f]),
                     (r_th, [np.sum(np.abs(t_perp * acc.lam), axis=1), tau])):
        scale = max(np.abs(t).max() for t in terms)
        # a backward-stable solve leaves residuals of a few eps of the terms (measured 1e-16..4e-16)
        assert np.abs(r).max() <= 1e-14 * scale


_PEAK_PROBE = r"""
import resource, numpy as np
from rodrun.integrate import get_integrator, integrate_fixed
from rodrun.model import KKTFactor, RodParams, accelerations, kkt_rhs
small = RodParams(N=3, actuators=(3,))
for name in ("ros2", "euler"):  # load the compiled code first
    get_integrator(name).begin(small, np.ones(3), np.zeros(3), 1e-4).advance()
    integrate_fixed(get_integrator(name), small, np.ones(3), np.zeros(3), 1e-4, 2e-4)
KKTFactor(small, np.ones(3)).solve(np.ones(15)); accelerations(small, np.ones(3), np.zeros(3))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
N = 10_000
rod = RodParams(N=N, actuators=(N, N // 2))
theta = rod.base[2] + 0.5 * np.arange(N) / N
w = np.linspace(-1.0, 1.0, N)
KKTFactor(rod, theta, implicit=1e-4).solve(kkt_rhs(rod, theta, w))
accelerations(rod, theta, w)
for name in ("ros2", "euler"):
    get_integrator(name).begin(rod, theta, w, 1e-4).advance([0.01, 0.02])
    integrate_fixed(get_integrator(name), rod, theta, w, 1e-4, 3e-4, u=[0.01, 0.02])
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)
"""


def test_large_rod_peak_memory_of_the_process():
    """The process's peak RSS grows by < 64 MB running N = 10,000 (compiled kernels included).

    ru_maxrss (KiB on Linux) of a fresh process, after loading the compiled code, before and
    after factor + solve, accelerations, one step and a 3-step integrate_fixed of each
    integrator. O(N) storage is a few MB here (13 float64 per link per factor); one dense
    (5N)^2 matrix would be 20 GB.
    """
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _PEAK_PROBE], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    grown_kib = int(res.stdout.strip().splitlines()[-1])
    assert grown_kib < 64 * 1024, grown_kib


def test_kkt_rhs_is_the_paper_right_hand_side(rng):
    rod = RodParams(N=20, gravity=GRAVITY, rhoI=RHO_I)
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod)
    _, rhs = paper_kkt(rod, theta, theta_dot, u, f_ext, l_ext)
    got = kkt_rhs(rod, theta, theta_dot, u, f_ext, l_ext)
    np.testing.assert_allclose(got, rhs[model_to_paper(rod.N)], rtol=1e-13, atol=1e-13 * np.abs(rhs).max())


# ------------------------------------------------------------------ constraint consistency
@pytest.mark.parametrize("N", SIZES)
def test_solution_satisfies_acceleration_constraint(rng, N):
    """A(q) q_ddot = gamma (section II-B) for the model's solution, paper's A and gamma."""
    rod = RodParams(N=N, gravity=GRAVITY, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod)
    acc = accelerations(rod, theta, theta_dot, u, f_ext, l_ext)
    _, A, gamma, _, _ = paper_blocks(rod, theta, theta_dot, f_ext, l_ext)
    q_ddot = np.column_stack([acc.p_ddot, acc.theta_ddot]).ravel()
    residual = A @ q_ddot - gamma
    scale = np.abs(A).dot(np.abs(q_ddot)) + np.abs(gamma)  # size of the cancelling terms
    assert np.all(np.abs(residual) <= 1e-12 * scale.max())


@pytest.mark.parametrize("N", SIZES)
def test_node_positions_keep_link_length(rng, N):
    """p_i - p_{i-1} = h (cos theta_i, sin theta_i) (eq. 6) to round-off; p_0 = base."""
    base = (0.4, -1.2, 0.7)
    rod = RodParams(N=N, base=base, actuators=actuators_for(N))
    theta, _ = random_state(rng, rod)
    p = node_positions(rod, theta)
    assert p.shape == (N + 1, 2)
    np.testing.assert_array_equal(p[0], base[:2])
    links = np.diff(p, axis=0)
    # cumulative sums round at the size of |p| (<= |base| + L), a few ulps per step
    tol = 8 * EPS * (np.hypot(*base[:2]) + rod.L)
    assert np.all(np.abs(np.hypot(links[:, 0], links[:, 1]) - rod.h) <= tol)
    np.testing.assert_allclose(links, rod.h * np.column_stack([np.cos(theta), np.sin(theta)]), rtol=0, atol=tol)


@pytest.mark.parametrize("N", SIZES)
def test_node_velocities_are_time_derivative_of_positions(rng, N):
    """Central difference of node_positions along theta + t theta_dot.

    Error bound: truncation eps_t^2/6 * max|d^3 p/dt^3| <= eps_t^2/6 * h sum|theta_dot|^3,
    plus round-off 2 * 8 eps (|p|) / (2 eps_t).
    """
    rod = RodParams(N=N, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    dt = 1e-5
    fd = (node_positions(rod, theta + dt * theta_dot) - node_positions(rod, theta - dt * theta_dot)) / (2 * dt)
    v = node_velocities(rod, theta, theta_dot)
    assert v.shape == (N + 1, 2)
    np.testing.assert_array_equal(v[0], 0.0)  # the base is at rest
    tol = dt**2 / 6 * rod.h * np.sum(np.abs(theta_dot) ** 3) + 8 * EPS * rod.L / dt
    assert np.max(np.abs(v - fd)) <= tol


@pytest.mark.parametrize("N", SIZES)
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
def test_mass_times_equals_dense_TtMT(rng, N, rhoI):
    """mass_times = T^T M T v, T (3N x N) the paper-ordered q_dot = T theta_dot of eq. (6)."""
    rod = RodParams(N=N, rhoI=rhoI, actuators=actuators_for(N))
    theta, _ = random_state(rng, rod)
    M, _, _, _, _ = paper_blocks(rod, theta, np.zeros(N))
    T = np.zeros((3 * N, N))
    for i in range(N):  # p_dot_i = sum_{j <= i} h (-sin theta_j, cos theta_j) theta_dot_j
        for j in range(i + 1):
            T[3 * i, j] = -rod.h * math.sin(theta[j])
            T[3 * i + 1, j] = rod.h * math.cos(theta[j])
        T[3 * i + 2, i] = 1.0
    Meff = T.T @ M @ T
    v = rng.normal(size=N)
    V = rng.normal(size=(N, 4))
    np.testing.assert_allclose(mass_times(rod, theta, v), Meff @ v, rtol=1e-12, atol=1e-12 * np.abs(Meff @ v).max())
    np.testing.assert_allclose(mass_times(rod, theta, V), Meff @ V, rtol=1e-12, atol=1e-12 * np.abs(Meff @ V).max())


# ------------------------------------------------------------------ energy
def kinetic_power_scale(rod, theta, theta_dot, acc) -> float:
    """Sum of |terms| of the kinetic-energy rate: the size the cancellation works against."""
    v = node_velocities(rod, theta, theta_dot)[1:]
    return float(np.sum(rod.node_mass * np.abs(np.sum(v * acc.p_ddot, axis=1))) + rod.J * np.abs(theta_dot @ acc.theta_ddot))


@pytest.mark.parametrize("N", [1, 2, 20, 97])
@pytest.mark.parametrize("gravity", [(0.0, 0.0), GRAVITY])
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
def test_energy_conserved_without_damping_or_input(rng, N, gravity, rhoI):
    rod = RodParams(N=N, BI=0.0, rhoI=rhoI, gravity=gravity, actuators=actuators_for(N))
    for _ in range(5):
        theta, theta_dot = random_state(rng, rod)
        acc = accelerations(rod, theta, theta_dot)
        scale = kinetic_power_scale(rod, theta, theta_dot, acc)
        assert scale > 0
        assert abs(energy_rate(rod, theta, theta_dot, acc)) <= 1e-10 * scale


@pytest.mark.parametrize("N", [1, 2, 20, 97])
@pytest.mark.parametrize("gravity", [(0.0, 0.0), GRAVITY])
def test_energy_rate_is_power_balance(rng, N, gravity):
    """dE/dt = (input power) - b sum (theta_dot_i - theta_dot_{i-1})^2 (eq. 3 dissipation)."""
    rod = RodParams(N=N, gravity=gravity, actuators=actuators_for(N))
    for _ in range(5):
        theta, theta_dot = random_state(rng, rod)
        acc = accelerations(rod, theta, theta_dot)
        dissipation = rod.BI / rod.h * np.sum(np.diff(theta_dot, prepend=0.0) ** 2)
        rate = energy_rate(rod, theta, theta_dot, acc)
        assert rate <= 0.0
        scale = kinetic_power_scale(rod, theta, theta_dot, acc) + dissipation
        assert abs(rate + dissipation) <= 1e-10 * scale
        # torques, link moments and node forces do work u . theta_dot + l . theta_dot + f . v
        u, f_ext, l_ext = random_loads(rng, rod)
        acc = accelerations(rod, theta, theta_dot, u, f_ext, l_ext)
        v = node_velocities(rod, theta, theta_dot)[1:]
        power_in = u @ theta_dot[np.asarray(rod.actuators) - 1] + l_ext @ theta_dot + np.sum(f_ext * v)
        scale = kinetic_power_scale(rod, theta, theta_dot, acc) + dissipation + abs(power_in)
        assert abs(energy_rate(rod, theta, theta_dot, acc) - (power_in - dissipation)) <= 1e-10 * scale


@pytest.mark.parametrize("N", [1, 20, 97])
def test_energy_rate_is_derivative_of_energy(rng, N):
    """energy_rate = dE/dt(theta) . theta_dot + dE/dtheta_dot . theta_ddot by differences of energy.

    E is quadratic in theta_dot, so the central difference along theta_ddot is exact up
    to round-off for any step; along theta_dot (in theta) it has an O(dt^2) error.
    """
    rod = RodParams(N=N, rhoI=RHO_I, gravity=GRAVITY, actuators=actuators_for(N))
    theta, theta_dot = random_state(rng, rod)
    acc = accelerations(rod, theta, theta_dot)
    dt = 1e-6
    d_theta = (energy(rod, theta + dt * theta_dot, theta_dot) - energy(rod, theta - dt * theta_dot, theta_dot)) / (2 * dt)
    s = np.abs(theta_dot).max() / np.abs(acc.theta_ddot).max()
    d_rate = (energy(rod, theta, theta_dot + s * acc.theta_ddot) - energy(rod, theta, theta_dot - s * acc.theta_ddot)) / (2 * s)
    scale = kinetic_power_scale(rod, theta, theta_dot, acc) + rod.BI / rod.h * np.sum(np.diff(theta_dot, prepend=0.0) ** 2)
    assert abs(energy_rate(rod, theta, theta_dot, acc) - (d_theta + d_rate)) <= 1e-6 * scale


# ------------------------------------------------------------------ bad input
BAD_PARAMS = [
    ("N", {"N": 0}),
    ("N", {"N": -3}),
    ("N", {"N": 2.5}),
    ("N", {"N": True}),
    ("EI", {"EI": 0.0}),
    ("EI", {"EI": -0.14}),
    ("EI", {"EI": math.inf}),
    ("EI", {"EI": math.nan}),
    ("rhoA", {"rhoA": 0.0}),
    ("rhoA", {"rhoA": -1.0}),
    ("rhoA", {"rhoA": math.nan}),
    ("L", {"L": 0.0}),
    ("L", {"L": -0.275}),
    ("L", {"L": math.inf}),
    ("BI", {"BI": -1e-3}),
    ("BI", {"BI": math.nan}),
    ("rhoI", {"rhoI": -1e-5}),
    ("rhoI", {"rhoI": math.inf}),
    ("actuators", {"actuators": (0,)}),
    ("actuators", {"actuators": (21,)}),
    ("actuators", {"actuators": (20, -1)}),
    ("actuators", {"actuators": (2.5,)}),
    ("actuators", {"actuators": (10, 10)}),
    ("actuators", {"actuators": ()}),
    ("base", {"base": (0.0, 0.0)}),
    ("base", {"base": (0.0, 0.0, 0.0, 0.0)}),
    ("base", {"base": (0.0, math.nan, 0.0)}),
    ("gravity", {"gravity": (0.0, -9.81, 0.0)}),
    ("gravity", {"gravity": (-9.81,)}),
    ("gravity", {"gravity": (0.0, math.inf)}),
]


@pytest.mark.parametrize("field,changes", BAD_PARAMS, ids=[f"{f}={list(c.values())[0]!r}" for f, c in BAD_PARAMS])
def test_invalid_parameter_raises_naming_the_field(field, changes):
    with pytest.raises(ParameterError) as info:
        RodParams(**changes)  # N = 20 by default, so link 21 is out of range
    message = str(info.value)
    assert field in message
    assert "\n" not in message


NON_FINITE_INTEGERS = [
    ("N", {"N": math.nan}),
    ("N", {"N": math.inf}),
    ("actuators", {"actuators": (math.nan,)}),
    ("actuators", {"actuators": (math.inf,)}),
]


@pytest.mark.parametrize(
    "field,changes", NON_FINITE_INTEGERS, ids=[f"{f}={list(c.values())[0]!r}" for f, c in NON_FINITE_INTEGERS]
)
def test_non_finite_integer_field_raises_naming_the_field(field, changes):
    with pytest.raises(ParameterError) as info:
        RodParams(**changes)
    assert field in str(info.value)
