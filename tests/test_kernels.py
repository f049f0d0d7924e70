"""The compiled kernels (rodrun.kernels) through the integrators, against dense numpy oracles.

The kernels are the one implementation of the core (rodrun.model and
rodrun.integrate only shape arguments). Their single operations are checked
against the paper's dense blocks in test_model.py; here whole integrator
steps and output maps are checked against the same steps written with dense
linear algebra (numpy LU of the paper-ordered KKT matrix of eq. 11 plus the
implicit term, and the dense reduced mass matrix T^T M T). Tolerance: 1e-12
relative in the max-norm; measured 1e-15..1e-13 (the recursion and the dense
LU differ in round-off only, and the 200-step runs are driven open-loop, so
the difference does not grow).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from rodrun import kernels
from rodrun.experiment import Output
from rodrun.integrate import _GAMMA, get_integrator, integrate_fixed
from rodrun.model import KKTFactor, RodParams, accelerations, joint_matrix, kkt_rhs, mass_times
from rodrun.outputs import OutputMap
from test_model import model_to_paper, paper_blocks, paper_kkt

RHO_I = 2e-5  # kg m
TOL = 1e-12


def rel(a, b) -> float:
    """Max-norm relative difference of a to b (b's scale; exact zeros compare absolutely)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = np.abs(b).max()
    return float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a).max())


# ------------------------------------------------------------------ dense oracles
def dense_kkt(rod, theta, theta_dot, u=None, f_ext=None, l_ext=None, w=0.0):
    """KKT matrix (+ w Kt on theta-theta) and right-hand side of eq. (11) in the model's interleaved order."""
    K, rhs = paper_kkt(rod, theta, theta_dot, u, f_ext, l_ext)
    perm = model_to_paper(rod.N)
    K, rhs = K[np.ix_(perm, perm)], rhs[perm]
    th = np.arange(4, 5 * rod.N, 5)
    K[np.ix_(th, th)] += w * joint_matrix(rod.N)
    return K, rhs


def dense_mass(rod, theta):
    """M_eff = T^T M T, T the dense q_dot = T theta_dot of eq. (6) (paper ordering)."""
    N, h = rod.N, rod.h
    M, _, _, _, _ = paper_blocks(rod, theta, np.zeros(N))
    T = np.zeros((3 * N, N))
    for i in range(N):
        T[3 * i, : i + 1] = -h * np.sin(theta[: i + 1])
        T[3 * i + 1, : i + 1] = h * np.cos(theta[: i + 1])
        T[3 * i + 2, i] = 1.0
    return T.T @ M @ T


def dense_theta_solve(K, b):
    """theta rows of K^-1 [0; b] for b (N,) or (N, k) on the theta rows."""
    N = K.shape[0] // 5
    rhs = np.zeros((5 * N,) + b.shape[1:])
    rhs[4::5] = b
    return np.linalg.solve(K, rhs)[4::5]


def oracle_ros2(rod, th, w, dt, u=None, f_ext=None, l_ext=None):
    """ROS2 (rodrun.integrate._Ros2Step's stages) with dense solves."""
    c, k, Kt = _GAMMA * dt, rod.k, joint_matrix(rod.N)
    S, rhs = dense_kkt(rod, th, w, u, f_ext, l_ext, c * rod.b + c * c * k)
    rhs[4::5] -= c * k * Kt @ w
    k1w = np.linalg.solve(S, rhs)[4::5]
    k1t = w + c * k1w
    th_s, w_s = th + dt * k1t, w + dt * k1w
    K2, rhs2 = dense_kkt(rod, th_s, w_s, u, f_ext, l_ext)
    a_s = np.linalg.solve(K2, rhs2)[4::5]
    rt, rw = w_s - 2.0 * k1t, a_s - 2.0 * k1w
    k2w = dense_theta_solve(S, dense_mass(rod, th) @ rw - c * k * Kt @ rt)
    k2t = rt + c * k2w
    return th + dt * (1.5 * k1t + 0.5 * k2t), w + dt * (1.5 * k1w + 0.5 * k2w)


def oracle_ros2_output_map(rod, th, w, dt, out, f_ext=None):
    """(ydd0, J) of one ROS2 step: velocity difference of the free step, J with stage 2's geometry frozen."""
    c, Kt = _GAMMA * dt, joint_matrix(rod.N)
    th1, w1 = oracle_ros2(rod, th, w, dt, None, f_ext)
    ydd0 = (out.velocity(th1, w1) - out.velocity(th, w)) / dt
    S, _ = dense_kkt(rod, th, w, w=c * rod.b + c * c * rod.k)
    B = rod.structure.B
    K1w = dense_theta_solve(S, B)
    K1t = c * K1w
    Ts, Ws = dt * K1t, dt * K1w
    Rt = Ws - 2.0 * K1t
    MRw = B - rod.k * Kt @ Ts - rod.b * Kt @ Ws - 2.0 * dense_mass(rod, th) @ K1w
    K2w = dense_theta_solve(S, MRw - c * rod.k * Kt @ Rt)
    K2t = Rt + c * K2w
    dth, dw = dt * (1.5 * K1t + 0.5 * K2t), dt * (1.5 * K1w + 0.5 * K2w)
    Cv, Ct = out.velocity_jacobians(th1, w1)
    return ydd0, (Cv @ dw + Ct @ dth) / dt


def oracle_euler(rod, th, w, dt, u=None, f_ext=None, l_ext=None):
    S, rhs = dense_kkt(rod, th, w, u, f_ext, l_ext, dt * rod.b + dt * dt * rod.k)
    rhs[4::5] -= dt * rod.k * joint_matrix(rod.N) @ w
    w1 = w + dt * np.linalg.solve(S, rhs)[4::5]
    return th + dt * w1, w1


def oracle_euler_output_map(rod, th, w, dt, out, f_ext=None):
    th1, w1 = oracle_euler(rod, th, w, dt, None, f_ext)
    ydd0 = (out.velocity(th1, w1) - out.velocity(th, w)) / dt
    S, _ = dense_kkt(rod, th, w, w=dt * rod.b + dt * dt * rod.k)
    dw = dt * dense_theta_solve(S, rod.structure.B)
    Cv, Ct = out.velocity_jacobians(th1, w1)
    return ydd0, (Cv @ dw + Ct @ (dt * dw)) / dt


ORACLES = {"ros2": (oracle_ros2, oracle_ros2_output_map), "euler": (oracle_euler, oracle_euler_output_map)}


# ------------------------------------------------------------------ whole steps
@pytest.mark.parametrize("method", ["ros2", "euler"])
@pytest.mark.parametrize(
    "N, rhoI, kind, node",
    [(20, 0.0, "tip_position", None), (7, RHO_I, "node_position", 4), (12, 0.0, "tip_pose", None),
     (1, 0.0, "tip_position", None)],
)
def test_trajectory_equals_dense_oracle(rng, method, N, rhoI, kind, node):
    """200 steps (output map at every step, then the step driven by u and node forces) vs the dense oracle."""
    actuators = (N, N // 2, 2) if kind == "tip_pose" else ((N,) if N == 1 else (N, (N + 1) // 2))
    rod = RodParams(N=N, rhoI=rhoI, gravity=(0.3, -9.81), actuators=actuators)
    if N == 1:  # one actuator, one tip coordinate is not an OutputMap: steps only
        out = None
    else:
        out = OutputMap.build(rod, Output(kind=kind, node=node))
    theta0 = rod.base[2] + 0.6 * np.arange(N) / max(N - 1, 1)
    rate0 = rng.normal(scale=0.5, size=N)
    u_seq = rng.normal(scale=0.02, size=(200, rod.m))
    f_seq = rng.normal(scale=0.05, size=(200, N, 2))
    l_seq = rng.normal(scale=0.002, size=(200, N))
    integ = get_integrator(method)
    step, output_map = ORACLES[method]
    th, w = theta0.copy(), rate0.copy()
    th_o, w_o = theta0.copy(), rate0.copy()
    for n in range(200):
        ctx = integ.begin(rod, th, w, 1e-4)
        if out is not None and n % 10 == 0:  # the dense oracle's output map costs ~m + 3 dense solves
            f = f_seq[n] if n % 20 else None
            ydd0, J = ctx.output_map(out, f)
            ydd0_o, J_o = output_map(rod, th, w, 1e-4, out, f)
            # ydd0 = (y_dot(step) - y_dot) / dt: the states' round-off enters divided by dt, so the
            # scale of its error is |y_dot| / dt, not |ydd0| (measured up to 1.5e-12 of |ydd0|)
            scale = max(np.abs(ydd0_o).max(), np.abs(out.velocity(th, w)).max() / 1e-4)
            assert np.abs(ydd0 - ydd0_o).max() <= TOL * scale
            assert rel(J, J_o) <= TOL
        l_ext = l_seq[n] if n % 3 == 0 else None
        th, w = ctx.advance(u_seq[n], f_seq[n], l_ext)
        th_o, w_o = step(rod, th_o, w_o, 1e-4, u_seq[n], f_seq[n], l_ext)
    assert rel(th, th_o) <= TOL
    assert rel(w, w_o) <= TOL


@pytest.mark.parametrize("method", ["ros2", "euler"])
@pytest.mark.parametrize("substeps", [1, 3])
def test_integrate_fixed_compiled_loop_equals_python_steps(rng, method, substeps):
    """integrate_fixed's compiled loop (kernels.ros2_run / euler_run) is begin(...).advance(...) repeated.

    Same kernels, same operations: equal to round-off (measured exactly equal).
    """
    rod = RodParams(N=9, rhoI=RHO_I, gravity=(0.3, -9.81), actuators=(9, 5))
    theta0 = rod.base[2] + 0.4 * np.arange(9) / 8
    rate0 = rng.normal(scale=0.5, size=9)
    u = np.array([0.02, -0.01])
    f_ext = rng.normal(scale=0.05, size=(9, 2))
    integ = get_integrator(method)
    t, thetas, rates = integrate_fixed(integ, rod, theta0, rate0, 3e-4, 0.003, u=u, f_ext=f_ext, substeps=substeps)
    assert t.shape == (11,) and thetas.shape == rates.shape == (11, 9)
    np.testing.assert_array_equal(thetas[0], theta0)
    th, w = theta0.copy(), rate0.copy()
    for n in range(1, 11):
        for _ in range(substeps):
            th, w = integ.begin(rod, th, w, 3e-4 / substeps).advance(u, f_ext)
        assert rel(thetas[n], th) <= 1e-14
        assert rel(rates[n], w) <= 1e-14


def test_kernel_inputs_are_checked_not_trusted(rng):
    """The kernels do no bounds checks, so the wrappers refuse wrong shapes instead of reading past arrays."""
    rod = RodParams(N=20, gravity=(0.3, -9.81))
    theta = rod.base[2] + rng.normal(scale=0.5, size=20)
    theta_dot = rng.normal(size=20)
    fac = KKTFactor(rod, theta)
    with pytest.raises(ValueError, match="shape"):
        KKTFactor(rod, theta[:-1])
    with pytest.raises(ValueError, match="rows"):
        fac.solve(np.ones(99))
    with pytest.raises(ValueError, match="actuator"):
        kkt_rhs(rod, theta, theta_dot, np.ones(1))
    with pytest.raises(ValueError):
        kkt_rhs(rod, theta, theta_dot, None, np.ones((19, 2)))
    with pytest.raises(ValueError, match="rows"):
        mass_times(rod, theta, np.ones(21))
    with pytest.raises(ValueError, match="shape"):
        get_integrator("ros2").begin(rod, theta, theta_dot[:-1], 1e-4)
    with pytest.raises(ValueError, match="actuator"):
        integrate_fixed(get_integrator("ros2"), rod, theta, theta_dot, 1e-4, 1e-3, u=np.ones(3))


# ------------------------------------------------------------------ RODRUN_NO_JIT and the compiled-code cache
_NO_JIT_PROBE = r"""
import json, numpy as np
from rodrun import kernels
from rodrun.experiment import Output
from rodrun.integrate import get_integrator
from rodrun.model import RodParams, accelerations
from rodrun.outputs import OutputMap
rod = RodParams(N=6, rhoI=2e-5, gravity=(0.3, -9.81), actuators=(6, 3))
th = rod.base[2] + 0.5 * np.arange(6) / 5
w = np.linspace(-1.0, 1.0, 6)
out = {"enabled": kernels.ENABLED, "acc": accelerations(rod, th, w, [0.01, -0.02]).theta_ddot.tolist()}
om = OutputMap.build(rod, Output(kind="tip_position"))
for name in ("ros2", "euler"):
    ctx = get_integrator(name).begin(rod, th, w, 1e-4)
    ydd0, J = ctx.output_map(om)
    out[name] = np.concatenate([np.concatenate(ctx.advance([0.01, -0.02])), ydd0, J.ravel()]).tolist()
print(json.dumps(out))
"""


def _probe(env_extra: dict) -> dict:
    env = dict(os.environ, **env_extra)
    res = subprocess.run([sys.executable, "-c", _NO_JIT_PROBE], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.mark.skipif(not kernels.ENABLED, reason="numba not importable or RODRUN_NO_JIT set")
def test_no_jit_runs_the_same_functions_as_plain_python():
    """RODRUN_NO_JIT=1: the same kernels run uncompiled and give the compiled results, bit for bit."""
    plain = _probe({"RODRUN_NO_JIT": "1"})
    compiled = _probe({})
    assert plain["enabled"] is False and compiled["enabled"] is True
    for key in ("acc", "ros2", "euler"):
        assert plain[key] == compiled[key], key


def test_compiled_code_cache_is_outside_the_package(tmp_path):
    """numba's cache files go to a user cache directory, never into rodrun/ (issue 13, 'Install').

    Files left in site-packages/rodrun/__pycache__ after `pip uninstall` make a namespace
    package that shadows a later editable install. Checked in a fresh process with an
    empty XDG cache: after compiling, the cache directory holds rodrun's index files and
    the package directory holds no numba file.
    """
    import rodrun

    package_dir = os.path.dirname(os.path.abspath(rodrun.__file__))
    cache = tmp_path / "xdg"
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "RODRUN_NO_JIT")}
    env["XDG_CACHE_HOME"] = str(cache)
    def numba_files_in_package():
        return {os.path.join(d, f) for d, _, files in os.walk(package_dir) for f in files if f.endswith((".nbi", ".nbc"))}

    before = numba_files_in_package()  # stale files of older versions may exist; none may be added
    code = ("import rodrun.kernels as k, rodrun.model as m, numpy as np; r = m.RodParams(N=3, actuators=(3,)); "
            "m.accelerations(r, np.ones(3), np.zeros(3)); print(k.CACHE_DIR)")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    cache_dir = res.stdout.strip()
    assert cache_dir == str(cache / "rodrun" / "numba")
    assert not os.path.commonpath([os.path.abspath(cache_dir), package_dir]) == package_dir
    indexes = [f for _, _, files in os.walk(cache_dir) for f in files if f.endswith(".nbi")]
    assert any(f.startswith("planar.") for f in indexes), indexes
    assert numba_files_in_package() - before == set()
    # a user's NUMBA_CACHE_DIR is respected
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    code = "import rodrun.kernels as k; print(k.CACHE_DIR)"
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(tmp_path / "mine")


def test_n1_step_matches_closed_form():
    """N = 1 (one link, tip mass m/2 at distance h): theta_ddot = (u - k (theta - theta_0) - b w) / (J + m/2 h^2)."""
    rod = RodParams(N=1, rhoI=RHO_I, actuators=(1,))
    th, w = np.array([rod.base[2] + 0.3]), np.array([0.7])
    acc = accelerations(rod, th, w, [0.01])
    I_tip = rod.J + 0.5 * rod.h * rod.rhoA * rod.h**2
    want = (0.01 - rod.k * 0.3 - rod.b * 0.7) / I_tip
    assert math.isclose(acc.theta_ddot[0], want, rel_tol=1e-13)


# ------------------------------------------------------------------ single kernels of the loop vs independent oracles
# Identical inputs, one call each: the difference is the round-off of two arithmetics (LAPACK or scipy
# against the kernels' loops), 1e-16..1e-14 measured; 1e-13 relative leaves room for other BLAS builds.
ORACLE_TOL = 1e-13


@pytest.mark.parametrize("m", [2, 3, 4])
@pytest.mark.parametrize("beta", [0.0, 1e-4, 0.3])
def test_damped_pinv_equals_lapack_normal_equations(rng, m, beta):
    from rodrun.kernels.control import damped_pinv

    for _ in range(20):
        J = rng.normal(size=(m, m)) * 10.0 ** rng.uniform(-2, 2)
        res = rng.normal(size=m)
        u = np.empty(m)
        damped_pinv(J, res, beta, u)
        expected = np.linalg.solve(J.T @ J + beta * np.eye(m), J.T @ res)
        # conditioning: the normal equations' relative error is ~ cond(J^T J) eps
        cond = np.linalg.cond(J.T @ J + beta * np.eye(m))
        assert rel(u, expected) <= ORACLE_TOL * max(1.0, cond / 100.0)
        u_py = np.empty(m)
        kernels.uncompiled(damped_pinv)(J, res, beta, u_py)  # the same function uncompiled: the same bits
        assert np.array_equal(u, u_py)


@pytest.mark.parametrize("kind, oracle", [("erf", "erf"), ("tanh", "tanh"), ("sat", "sat"), ("none", "sign")])
def test_smooth_sign_equals_scipy(rng, kind, oracle):
    from scipy.special import erf

    from rodrun.control import smooth_sign

    x = np.concatenate([rng.normal(scale=0.05, size=2000), [0.0, -0.0, 1e-300, -1e-300]])
    ref = {"erf": erf(40.0 * x), "tanh": np.tanh(40.0 * x), "sat": np.clip(40.0 * x, -1, 1), "sign": np.sign(x)}[oracle]
    got = smooth_sign(x, 40.0, kind)
    # libm's erf and scipy's differ in the last digit on some arguments: at most 2 ulp
    assert np.all(np.abs(got - ref) <= 2 * np.spacing(np.abs(ref)))


@pytest.mark.parametrize("kind", ["tip_position", "tip_pose"])
def test_instantaneous_output_map_equals_dense_kkt(rng, kind):
    """kernels.kkt_output_map (eq. 12): [C 0] K^-1 [F; gamma] and [C 0] K^-1 [B; 0] with a dense solve."""
    N = 9
    rod = RodParams(N=N, rhoI=RHO_I, gravity=(0.0, -9.81), actuators=(N, 5, 2) if kind == "tip_pose" else None)
    out = OutputMap.build(rod, Output(kind=kind))
    th = rod.base[2] + rng.normal(scale=0.3, size=N)
    w = rng.normal(scale=2.0, size=N)
    f = rng.normal(scale=0.1, size=(N, 2))
    from rodrun.integrate import kkt_output_map

    ydd0, J = kkt_output_map(KKTFactor(rod, th), rod, th, w, out, f, None)
    K, rhs = dense_kkt(rod, th, w, None, f)
    B = np.zeros((5 * N, rod.m))
    B[4::5] = rod.structure.B
    z = np.linalg.solve(K, np.column_stack([rhs, B]))
    rows = out.kkt_rows
    assert rel(ydd0, z[rows, 0]) <= ORACLE_TOL * 10 and rel(J, z[rows, 1:]) <= ORACLE_TOL * 10


def test_input_matrix_is_the_actuator_model(rng):
    """A general input matrix (e.g. tendon moment arms on several links) enters the right-hand side as B u."""
    N = 6
    rod = RodParams(N=N, actuators=(6, 3))
    th, w = rod.base[2] + rng.normal(scale=0.2, size=N), rng.normal(size=N)
    st = rod.structure
    Bu = rng.normal(size=(N, 2))
    u = rng.normal(size=2)
    out = np.empty(5 * N)
    kernels.kkt_rhs(th, w, st.consts, st.gravity_force, Bu, u, kernels.EMPTY2, kernels.EMPTY1, kernels.EMPTY1, out)
    base = np.empty(5 * N)
    kernels.kkt_rhs(th, w, st.consts, st.gravity_force, Bu, kernels.EMPTY1, kernels.EMPTY2, kernels.EMPTY1,
                    kernels.EMPTY1, base)
    assert np.allclose(out[4::5] - base[4::5], Bu @ u, rtol=0, atol=1e-15)
    assert np.array_equal(out[np.arange(5 * N) % 5 != 4], base[np.arange(5 * N) % 5 != 4])


@pytest.mark.skipif(not kernels.ENABLED, reason="numba disabled: nothing cached")
def test_cached_kernels_are_stamped_with_every_kernel_source():
    """A cached kernel contains the machine code of the kernels it calls from other files, so its cache
    stamp covers all of them: the stepper's and the spatial steps' stamps are the hash of every source
    file with compiled code (rodrun.kernels._jit.kernels_stamp), not of their own file only."""
    import hashlib

    from rodrun import stepper
    from rodrun.spatial import steps

    J = sys.modules["rodrun.kernels._jit"]
    files = J.kernel_sources()
    names = {os.path.relpath(p, J._PACKAGE_DIR) for p in files}
    assert {"stepper.py", "kernels/planar.py", "kernels/rods.py", "spatial/kernels.py", "spatial/steps.py"} <= names
    assert "kernels/prebuild.py" not in names  # it runs a compile but holds no compiled code
    digest = hashlib.sha256()
    for p in files:
        digest.update(os.path.relpath(p, J._PACKAGE_DIR).encode())
        with open(p, "rb") as f:
            digest.update(f.read())
    assert J.kernels_stamp() == digest.hexdigest()
    for fn in (stepper.advance_ticks, steps.ros2_advance):
        assert fn._cache._impl.locator.get_source_stamp() == J.kernels_stamp()
