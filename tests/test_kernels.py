"""The compiled kernels (rodrun.kernels) against the numpy/LAPACK reference path and dense oracles.

Every comparison runs the same public function twice, once with
``kernels.ENABLED`` and once without (the reference path of rodrun.model /
rodrun.integrate), or compares a kernel with scipy's LAPACK wrappers
(dgbtrf/dgbtrs) and numpy's dense solve. Tolerance: 1e-12 relative in the
max-norm (the two paths do the same operations in the same order; what
differs is libm's sin/cos and BLAS' summation order, i.e. round-off).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import lapack

from rodrun import kernels
from rodrun.experiment import Output
from rodrun.integrate import get_integrator
from rodrun.model import (
    KL,
    KU,
    KKTFactor,
    RodParams,
    accelerations,
    assemble_banded,
    kkt_rhs,
    mass_times,
    node_positions,
    node_velocities,
    stiffness_times,
)
from rodrun.outputs import OutputMap

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba not importable or RODRUN_NO_JIT set")

SIZES = [1, 2, 3, 20, 97]
RHO_I = 2e-5  # kg m
TOL = 1e-12


def rel(a, b) -> float:
    """Max-norm relative difference of a to b (b's scale; exact zeros compare absolutely)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = np.abs(b).max()
    return float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a).max())


def on_path(jit: bool, fn, *args, **kwargs):
    """fn(*args) with the compiled kernels on (jit) or the reference path."""
    saved = kernels.ENABLED
    kernels.ENABLED = jit
    try:
        return fn(*args, **kwargs)
    finally:
        kernels.ENABLED = saved


def both(fn, *args, **kwargs):
    return on_path(True, fn, *args, **kwargs), on_path(False, fn, *args, **kwargs)


def band_to_dense(ab: np.ndarray) -> np.ndarray:
    n = ab.shape[1]
    A = np.zeros((n, n))
    for c in range(n):
        for r in range(max(0, c - KU), min(n, c + KL + 1)):
            A[r, c] = ab[KL + KU + r - c, c]
    return A


def rod_for(N: int, rhoI: float = 0.0, gravity=(0.3, -9.81)) -> RodParams:
    return RodParams(N=N, rhoI=rhoI, gravity=gravity, actuators=(N,) if N == 1 else (N, (N + 1) // 2))


def random_state(rng, rod):
    return rod.base[2] + rng.normal(scale=0.8, size=rod.N), rng.normal(scale=3.0, size=rod.N)


def random_loads(rng, rod):
    return rng.normal(size=rod.m) * 0.05, rng.normal(size=(rod.N, 2)) * 0.1, rng.normal(size=rod.N) * 0.01


# ------------------------------------------------------------------ factor / solve
@pytest.mark.parametrize("N", SIZES)
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
@pytest.mark.parametrize("implicit", [0.0, 1e-4])
def test_factor_and_solve_equal_lapack_and_dense(rng, N, rhoI, implicit):
    rod = rod_for(N, rhoI)
    theta, _ = random_state(rng, rod)
    ab_jit, ab_ref = both(assemble_banded, rod, theta, implicit)
    assert ab_jit.shape == ab_ref.shape == (2 * KL + KU + 1, 5 * N)
    assert ab_jit.flags.f_contiguous
    assert rel(ab_jit, ab_ref) <= TOL
    np.testing.assert_array_equal(ab_jit[:KL], 0.0)  # pivoting-fill rows start empty

    lu_ref, piv_ref, info = lapack.dgbtrf(ab_ref, KL, KU)
    assert info == 0
    fac = on_path(True, KKTFactor, rod, theta, implicit)
    np.testing.assert_array_equal(fac.piv, piv_ref)  # same pivot choices as LAPACK
    assert fac.piv.dtype == piv_ref.dtype
    assert rel(fac.lu, lu_ref) <= TOL

    A = band_to_dense(ab_ref)
    B = rng.normal(size=(5 * N, 3))
    X_dense = np.linalg.solve(A, B)
    X_lapack, info = lapack.dgbtrs(lu_ref, KL, KU, B, piv_ref)
    assert info == 0
    B_before = B.copy()
    X = on_path(True, fac.solve, B)
    np.testing.assert_array_equal(B, B_before)  # the caller's right-hand sides are not overwritten
    assert X.shape == (5 * N, 3)
    for col in range(3):
        assert rel(X[:, col], X_lapack[:, col]) <= TOL
        assert rel(X[:, col], X_dense[:, col]) <= TOL
        x1 = on_path(True, fac.solve, B[:, col])
        assert x1.shape == (5 * N,)
        assert rel(x1, X_dense[:, col]) <= TOL
    # factors move between the paths: LAPACK solve of the kernel's factors, and the reverse
    assert rel(on_path(False, fac.solve, B), X_dense) <= TOL
    fac_ref = on_path(False, KKTFactor, rod, theta, implicit)
    assert rel(on_path(True, fac_ref.solve, B), X_dense) <= TOL
    # solve_theta: load on the theta rows only
    b = rng.normal(size=(N, 2))
    rhs = np.zeros((5 * N, 2))
    rhs[4::5] = b
    theta_dense = np.linalg.solve(A, rhs)[4::5]
    assert rel(on_path(True, fac.solve_theta, b), theta_dense) <= TOL
    assert rel(on_path(True, fac.solve_theta, b[:, 0]), theta_dense[:, 0]) <= TOL


@pytest.mark.parametrize("n", [1, 4, 11, 12, 60])
def test_band_lu_of_general_indefinite_band(rng, n):
    """gbtrf/gbtrs on random band matrices with zero and tiny diagonals (pivoting exercised everywhere)."""
    A = np.zeros((n, n))
    for r in range(n):
        for c in range(max(0, r - KL), min(n, r + KU + 1)):
            A[r, c] = rng.normal()
    A[np.arange(0, n, 3), np.arange(0, n, 3)] = 0.0
    A[np.arange(1, n, 3), np.arange(1, n, 3)] *= 1e-9
    if n == 1:
        A[0, 0] = 2.5
    ab = np.zeros((2 * KL + KU + 1, n), order="F")
    for c in range(n):
        for r in range(max(0, c - KU), min(n, c + KL + 1)):
            ab[KL + KU + r - c, c] = A[r, c]
    lu_ref, piv_ref, info_ref = lapack.dgbtrf(ab, KL, KU)
    abT = np.ascontiguousarray(ab.T)
    piv = np.empty(n, dtype=np.int32)
    info = kernels.gbtrf(abT, piv)
    assert info == info_ref == 0
    np.testing.assert_array_equal(piv, piv_ref)
    assert rel(abT.T, lu_ref) <= TOL
    B = rng.normal(size=(n, 4))
    X = B.T.copy()  # (k, n) C-ordered, solved in place
    kernels.gbtrs(abT, piv, X)
    X_lapack, _ = lapack.dgbtrs(lu_ref, KL, KU, B, piv_ref)
    for col in range(4):
        assert rel(X[col], X_lapack[:, col]) <= TOL
        # backward error of a stable solve (the random band may be ill-conditioned, so not forward error)
        residual = A @ X[col] - B[:, col]
        assert np.abs(residual).max() <= TOL * (np.abs(A).sum(axis=1).max() * np.abs(X[col]).max() + np.abs(B[:, col]).max())


def test_singular_band_reports_lapack_info():
    """A zero column: the kernel flags the same first zero pivot (1-based info) as dgbtrf."""
    n = 9
    ab = np.zeros((2 * KL + KU + 1, n), order="F")
    ab[KL + KU] = np.arange(1.0, n + 1)
    ab[KL + KU, 4] = 0.0  # column 4 all zero
    _, _, info_ref = lapack.dgbtrf(ab, KL, KU)
    abT = np.ascontiguousarray(ab.T)
    assert kernels.gbtrf(abT, np.empty(n, dtype=np.int32)) == info_ref == 5


# ------------------------------------------------------------------ vectors
@pytest.mark.parametrize("N", SIZES)
@pytest.mark.parametrize("rhoI", [0.0, RHO_I])
def test_vectors_equal_reference(rng, N, rhoI):
    rod = rod_for(N, rhoI)
    theta, theta_dot = random_state(rng, rod)
    u, f_ext, l_ext = random_loads(rng, rod)
    extra = rng.normal(size=N)
    cases = [
        (kkt_rhs, (rod, theta, theta_dot)),
        (kkt_rhs, (rod, theta, theta_dot, u, f_ext, l_ext, extra)),
        (kkt_rhs, (rod, theta, theta_dot, u, None, l_ext)),
        (kkt_rhs, (rod, theta, theta_dot, None, np.array([0.2, -0.1]), None, extra)),  # one force on every node
        (mass_times, (rod, theta, theta_dot)),
        (mass_times, (rod, theta, rng.normal(size=(N, 3)))),
        (mass_times, (rod, theta, np.eye(N))),
        (stiffness_times, (rod, theta_dot, 3.7)),
        (stiffness_times, (rod, rng.normal(size=(N, 2)), 0.25)),
        (node_positions, (rod, theta)),
        (node_velocities, (rod, theta, theta_dot)),
    ]
    for fn, args in cases:
        got, want = both(fn, *args)
        assert got.shape == want.shape, fn.__name__
        assert rel(got, want) <= TOL, fn.__name__
    acc_jit, acc_ref = both(accelerations, rod, theta, theta_dot, u, f_ext, l_ext)
    for field in ("theta_ddot", "p_ddot", "lam"):
        assert rel(getattr(acc_jit, field), getattr(acc_ref, field)) <= TOL, field


def test_kernel_inputs_are_checked_not_trusted(rng):
    """The kernels do no bounds checks, so the wrappers refuse wrong shapes instead of reading past arrays."""
    rod = rod_for(20)
    theta, theta_dot = random_state(rng, rod)
    fac = on_path(True, KKTFactor, rod, theta)
    with pytest.raises(ValueError, match="shape"):
        on_path(True, KKTFactor, rod, theta[:-1])
    with pytest.raises(ValueError, match="rows"):
        on_path(True, fac.solve, np.ones(99))
    with pytest.raises(ValueError, match="actuator"):
        on_path(True, kkt_rhs, rod, theta, theta_dot, np.ones(1))
    with pytest.raises(ValueError):
        on_path(True, kkt_rhs, rod, theta, theta_dot, None, np.ones((19, 2)))
    with pytest.raises(ValueError, match="rows"):
        on_path(True, mass_times, rod, theta, np.ones(21))


# ------------------------------------------------------------------ whole steps
@pytest.mark.parametrize("method", ["ros2", "euler"])
@pytest.mark.parametrize(
    "N, rhoI, kind, node",
    [(20, 0.0, "tip_position", None), (7, RHO_I, "node_position", 4), (12, 0.0, "tip_pose", None)],
)
def test_trajectory_equals_reference(rng, method, N, rhoI, kind, node):
    """200 closed steps (output map at every step, then the step driven by u and node forces)."""
    actuators = (N, N // 2, 2) if kind == "tip_pose" else (N, (N + 1) // 2)
    rod = RodParams(N=N, rhoI=rhoI, gravity=(0.3, -9.81), actuators=actuators)
    out = OutputMap.build(rod, Output(kind=kind, node=node))
    theta0 = rod.base[2] + 0.6 * np.arange(N) / max(N - 1, 1)
    rate0 = rng.normal(scale=0.5, size=N)
    u_seq = rng.normal(scale=0.02, size=(200, rod.m))
    f_seq = rng.normal(scale=0.05, size=(200, N, 2))
    integ = get_integrator(method)

    def run():
        th, w = theta0.copy(), rate0.copy()
        maps, states = [], []
        for n in range(200):
            ctx = integ.begin(rod, th, w, 1e-4)
            ydd0, J = ctx.output_map(out, f_seq[n] if n % 2 else None)
            maps.append(np.concatenate([ydd0, J.ravel()]))
            th, w = ctx.advance(u_seq[n], f_seq[n], None)
            states.append(np.concatenate([th, w]))
        return np.array(maps), np.array(states)

    (maps_jit, states_jit), (maps_ref, states_ref) = both(run)
    assert rel(states_jit[:, :N], states_ref[:, :N]) <= TOL
    assert rel(states_jit[:, N:], states_ref[:, N:]) <= TOL
    for col in range(maps_ref.shape[1]):
        assert rel(maps_jit[:, col], maps_ref[:, col]) <= TOL


def test_no_jit_environment_selects_reference_path():
    env = dict(os.environ, RODRUN_NO_JIT="1")
    code = "import rodrun.kernels as k, rodrun.model; print(k.ENABLED)"
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"
