"""Time integration of the rod in its minimal state (theta, theta_dot).

Positions are always recovered from theta (eq. 6), so there is no constraint
drift. The rod is very stiff (Kelvin-Voigt damping: the fastest modes decay
at ~1.7e6 1/s for N = 20, growing like N^4), so the linear stiffness and
damping terms are treated implicitly; they only add (c b + c^2 k) Kt to the
theta-theta block of the KKT matrix of eq. (11), so a step costs a few
O(N) KKT solves whatever N and dt.

Protocol: an integrator's ``begin(rod, theta, theta_dot, dt)`` returns a
:class:`StepContext` that owns the factorizations at the current state;
``ctx.advance(u, f_ext, l_ext)`` returns the next state with inputs held over
the step, and ``ctx.output_map(output)`` returns (ydd0, J) of the *discrete*
step (the integrator-consistent feedback linearization; see control.py).

Methods (registry METHODS):
- ``euler``: linearly-implicit Euler (implicit Euler on the linear stiff part,
  first order, L-stable), one factorization per step.
- ``ros2``: the two-stage Rosenbrock-W method ROS2 of Verwer et al. (1999),
  gamma = 1 + 1/sqrt(2): second order for any approximate Jacobian W, L-stable
  for the exact one. W is the linear stiffness/damping part with the reduced
  mass frozen at the step start. Two factorizations per step. Default.
- ``radau``: scipy's adaptive Radau IIA (order 5) over each step at tight
  tolerances: the reference for validation, not for production.
"""

from __future__ import annotations

from typing import Callable, ClassVar, Protocol

import numpy as np

from . import kernels as _kern
from .errors import ParameterError
from .model import (
    KKTFactor,
    RodParams,
    _load_args,
    _singular,
    _vector_arg,
    accelerations,
    stiffness_times,
)
from .outputs import OutputMap


class StepContext(Protocol):
    def advance(self, u=None, f_ext=None, l_ext=None) -> tuple[np.ndarray, np.ndarray]: ...

    def output_map(self, out: OutputMap, f_ext=None, l_ext=None) -> tuple[np.ndarray, np.ndarray]: ...


class Integrator(Protocol):
    name: ClassVar[str]
    order: ClassVar[int]

    def begin(self, rod: RodParams, theta: np.ndarray, theta_dot: np.ndarray, dt: float) -> StepContext: ...


def kkt_output_map(fac: KKTFactor, rod, theta, theta_dot, out: OutputMap, f_ext, l_ext, extra=None):
    """ydd0 = [C 0] K^-1 [F; gamma], J = [C 0] K^-1 [B; 0] (eq. 12) with one factorization, m + 1 RHS
    (kernels.kkt_output_map)."""
    st = rod.structure
    _, fa, la, ea = _load_args(rod, None, f_ext, l_ext, extra)
    ydd0, J = np.empty(out.m), np.empty((out.m, rod.m))
    _kern.kkt_output_map(fac.fac, st.consts, st.gravity_force, st.B, _vector_arg(rod, theta), _vector_arg(rod, theta_dot),
                         fa, la, ea, int(out.node), bool(out.with_angle), ydd0, J)
    return ydd0, J


# --------------------------------------------------------------- linearly-implicit Euler
class _EulerStep:
    """One linearly-implicit Euler step (arithmetic: rodrun.kernels.euler_advance).

    The factorization at the step start is computed by the first advance() (fused with its
    solve) or by output_map(), and shared by later calls on the same context.
    """

    __slots__ = ("rod", "theta", "theta_dot", "dt", "fac")

    def __init__(self, rod, theta, theta_dot, dt):
        theta, theta_dot = _vector_arg(rod, theta), _vector_arg(rod, theta_dot)
        self.rod, self.theta, self.theta_dot, self.dt = rod, theta, theta_dot, float(dt)
        self.fac = None

    def advance(self, u=None, f_ext=None, l_ext=None):
        rod = self.rod
        st = rod.structure
        ua, fa, la, _ = _load_args(rod, u, f_ext, l_ext)
        th1, w1 = np.empty(rod.N), np.empty(rod.N)
        have = self.fac is not None
        fac = self.fac.fac if have else np.empty((rod.N, _kern.NF))
        info = _kern.euler_advance(fac, have, st.consts, st.node_mass, st.gravity_force, st.B, self.theta,
                                   self.theta_dot, self.dt, ua, fa, la, th1, w1, np.empty(_kern.EULER_WORK * rod.N))
        if info != 0:
            raise _singular(info)
        if not have:
            self.fac = KKTFactor._wrap(rod, self.theta, self.dt, fac)
        return th1, w1

    def output_map(self, out, f_ext=None, l_ext=None):
        """Effective output acceleration of one step, y_dot_{n+1} = y_dot_n + dt (ydd0 + J u).

        Velocity-level, like ros2: ydd0 from the step itself with u = 0, J from
        its exact sensitivity (the step is affine in u: dw = dt S^-1 B, dtheta =
        dt dw). C q_ddot of the same implicit KKT system (``kkt_output_map``)
        agrees to O(dt) but evaluates the centripetal terms at the old rates;
        in the violent transient from the straight start (|theta_dot| ~ 1e3
        rad/s) that difference destabilized the loop (measured: diverged at
        t = 0.06 s on the paper circle; this form tracks at 0.05 mm RMS).
        """
        rod, st = self.rod, self.rod.structure
        th1, w1 = self.advance(None, f_ext, l_ext)
        ydd0, J = np.empty(out.m), np.empty((out.m, rod.m))
        _kern.euler_output_map(self.fac.fac, st.consts, st.B, self.theta, self.theta_dot, th1, w1, self.dt,
                               int(out.node), bool(out.with_angle), ydd0, J)
        return ydd0, J

    def kkt_output_map(self, out, f_ext=None, l_ext=None):
        """C q_ddot and C K^-1 [B; 0] of the implicit step's KKT system (consistent to O(dt))."""
        rod, dt = self.rod, self.dt
        if self.fac is None:
            self.fac = KKTFactor(rod, self.theta, implicit=dt)
        # F(theta_{n+1}, w_{n+1}) = F_n - K (dt w_n + dt^2 a) - D dt a: the -dt K w_n part
        extra = stiffness_times(rod, self.theta_dot, -dt * rod.k)
        return kkt_output_map(self.fac, rod, self.theta, self.theta_dot, out, f_ext, l_ext, extra)


class LinearlyImplicitEuler:
    name: ClassVar[str] = "euler"
    order: ClassVar[int] = 1

    def begin(self, rod, theta, theta_dot, dt):
        return _EulerStep(rod, theta, theta_dot, dt)


# --------------------------------------------------------------- ROS2 (Rosenbrock-W)
_GAMMA = 1.0 + 1.0 / np.sqrt(2.0)


class _Ros2Step:
    """One ROS2 step; the arithmetic is rodrun.kernels.ros2_advance / ros2_output_sensitivity:

    stage 1: S k1w = M a_n - c K w_n, k1t = w_n + c k1w (S = M_eff + c D + c^2 K, c = gamma dt,
             the augmented KKT solve with the implicit term gives k1w directly);
    stage 2: a_s = accelerations at y_n + dt k1 (a new factorization, no implicit term),
             S k2w = M (a_s - 2 k1w) - c K (w_s - 2 k1t), k2t = w_s - 2 k1t + c k2w;
    y_{n+1} = y_n + dt (3/2 k1 + 1/2 k2).
    """

    __slots__ = ("rod", "theta", "theta_dot", "dt", "c", "S")

    def __init__(self, rod, theta, theta_dot, dt):
        theta, theta_dot = _vector_arg(rod, theta), _vector_arg(rod, theta_dot)
        self.rod, self.theta, self.theta_dot, self.dt = rod, theta, theta_dot, float(dt)
        self.c = _GAMMA * self.dt
        # S = M_eff + c D + c^2 K, the W-matrix (I - gamma dt W) in KKT form: factored by the first
        # advance() (fused with stage 1's solve), then shared by later calls on this context
        self.S = None

    def advance(self, u=None, f_ext=None, l_ext=None):
        rod = self.rod
        st = rod.structure
        ua, fa, la, _ = _load_args(rod, u, f_ext, l_ext)
        th1, w1 = np.empty(rod.N), np.empty(rod.N)
        have = self.S is not None
        fac = self.S.fac if have else np.empty((rod.N, _kern.NF))
        info = _kern.ros2_advance(fac, have, st.consts, st.node_mass, st.gravity_force, st.B, self.theta,
                                  self.theta_dot, self.dt, self.c, ua, fa, la, th1, w1,
                                  np.empty(_kern.ROS2_WORK * rod.N))
        if info != 0:
            raise _singular(abs(info))
        if not have:
            self.S = KKTFactor._wrap(rod, self.theta, self.c, fac)
        return th1, w1

    def output_map(self, out, f_ext=None, l_ext=None):
        """Effective output acceleration of one ROS2 step, y_dot_{n+1} = y_dot_n + dt (ydd0 + J u).

        ydd0 comes from the step itself with u = 0 (exact); J from the step's
        sensitivity to u, linear in u except for the geometry of stage 2,
        which is frozen at the step start (an O(dt) relative error in J).
        ``out``: an OutputMap (position of node ``out.node``, and the angle of that link if ``out.with_angle``).
        """
        rod = self.rod
        if not 1 <= out.node <= rod.N:
            raise ValueError(f"output node {out.node} is not in 1..N = 1..{rod.N}")
        st = rod.structure
        th1, w1 = self.advance(None, f_ext, l_ext)
        ydd0, J = np.empty(out.m), np.empty((out.m, rod.m))
        _kern.ros2_output_sensitivity(self.S.fac, st.consts, st.node_mass, st.B, self.theta, self.theta_dot,
                                      th1, w1, self.dt, self.c, int(out.node), bool(out.with_angle), ydd0, J)
        return ydd0, J


class Ros2:
    name: ClassVar[str] = "ros2"
    order: ClassVar[int] = 2

    def begin(self, rod, theta, theta_dot, dt):
        return _Ros2Step(rod, theta, theta_dot, dt)


# --------------------------------------------------------------- adaptive reference
def rhs_function(rod: RodParams, u=None, f_ext=None, l_ext=None) -> Callable[[float, np.ndarray], np.ndarray]:
    """First-order form y = [theta, theta_dot], y' = [theta_dot, theta_ddot] with inputs held."""
    N = rod.N

    def f(t, y):
        return np.concatenate([y[N:], accelerations(rod, y[:N], y[N:], u, f_ext, l_ext).theta_ddot])

    return f


class _RadauStep:
    def __init__(self, integ, rod, theta, theta_dot, dt):
        self.integ, self.rod, self.theta, self.theta_dot, self.dt = integ, rod, theta, theta_dot, dt

    def advance(self, u=None, f_ext=None, l_ext=None):
        from scipy.integrate import solve_ivp  # lazily: only the radau reference integrator needs scipy

        N = self.rod.N
        sol = solve_ivp(
            rhs_function(self.rod, u, f_ext, l_ext),
            (0.0, self.dt),
            np.concatenate([self.theta, self.theta_dot]),
            method="Radau",
            rtol=self.integ.rtol,
            atol=self.integ.atol,
        )
        if not sol.success:
            raise ParameterError(f"sim.method 'radau' failed: {sol.message}")
        y = sol.y[:, -1]
        return y[:N], y[N:]

    def output_map(self, out, f_ext=None, l_ext=None):
        fac = KKTFactor(self.rod, self.theta)
        return kkt_output_map(fac, self.rod, self.theta, self.theta_dot, out, f_ext, l_ext)


class RadauReference:
    """Adaptive Radau IIA on each step (validation only; slow)."""

    name: ClassVar[str] = "radau"
    order: ClassVar[int] = 5

    def __init__(self, rtol: float = 1e-10, atol: float = 1e-12):
        self.rtol, self.atol = rtol, atol

    def begin(self, rod, theta, theta_dot, dt):
        return _RadauStep(self, rod, theta, theta_dot, dt)


def reference_solution(rod: RodParams, theta0, theta_dot0, t_eval, u=None, f_ext=None, l_ext=None,
                       rtol: float = 1e-10, atol: float = 1e-12):
    """Adaptive Radau solution at times t_eval: (theta (T, N), theta_dot (T, N))."""
    N = rod.N
    t_eval = np.asarray(t_eval, float)
    from scipy.integrate import solve_ivp  # lazily (start-up)

    sol = solve_ivp(
        rhs_function(rod, u, f_ext, l_ext),
        (0.0, float(t_eval[-1])),
        np.concatenate([theta0, theta_dot0]),
        method="Radau",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )
    if not sol.success:  # pragma: no cover
        raise RuntimeError(f"reference Radau failed: {sol.message}")
    return sol.y[:N].T, sol.y[N:].T


METHODS: dict[str, type] = {"euler": LinearlyImplicitEuler, "ros2": Ros2, "radau": RadauReference}
DEFAULT_METHOD = "ros2"


def get_integrator(name: str) -> Integrator:
    try:
        return METHODS[name]()
    except KeyError:
        raise ParameterError(f"sim.method: unknown integrator {name!r} (known: {', '.join(METHODS)})") from None


def check_step(dt: float, duration: float, substeps: int = 1) -> int:
    """Validate the step settings; return the number of steps covering `duration`."""
    dt, duration = float(dt), float(duration)
    if not np.isfinite(duration) or duration <= 0:
        raise ParameterError(f"sim.duration must be > 0 s, got {duration!r}")
    if not np.isfinite(dt) or dt <= 0:
        raise ParameterError(f"sim.dt must be > 0 s, got {dt!r}")
    if dt > duration:
        raise ParameterError(f"sim.dt = {dt!r} s exceeds sim.duration = {duration!r} s")
    if int(substeps) != substeps or substeps < 1:
        raise ParameterError(f"substeps must be an integer >= 1, got {substeps!r}")
    n = duration / dt
    if abs(n - round(n)) > 1e-6 * max(n, 1.0):
        raise ParameterError(f"sim.duration = {duration!r} s is not a whole number of steps sim.dt = {dt!r} s")
    return int(round(n))


def integrate_fixed(
    integrator: Integrator,
    rod: RodParams,
    theta0,
    theta_dot0,
    dt: float,
    duration: float,
    u=None,
    f_ext=None,
    l_ext=None,
    substeps: int = 1,
):
    """Fixed-step driver: `substeps` plant steps of dt/substeps per output interval dt, inputs held.

    Returns t (S+1,), theta (S+1, N), theta_dot (S+1, N) at the output instants.
    For ``ros2`` and ``euler`` the whole loop runs in one compiled call
    (kernels.ros2_run / euler_run: the same step arithmetic as ``begin(...).advance``);
    any other integrator steps through its ``begin``/``advance`` from Python.
    """
    n = check_step(dt, duration, substeps)
    h = dt / substeps
    th = np.array(theta0, float)
    w = np.array(theta_dot0, float)
    kind = type(integrator)
    if kind is Ros2 or kind is LinearlyImplicitEuler:  # the whole time loop in one compiled call
        st = rod.structure
        th, w = _vector_arg(rod, th), _vector_arg(rod, w)
        ua, fa, la, _ = _load_args(rod, u, f_ext, l_ext)
        thetas = np.empty((n + 1, rod.N))
        rates = np.empty((n + 1, rod.N))
        if kind is Ros2:
            info = _kern.ros2_run(st.consts, st.node_mass, st.gravity_force, st.B, th, w, h, _GAMMA * h,
                                  int(substeps), ua, fa, la, thetas, rates)
        else:
            info = _kern.euler_run(st.consts, st.node_mass, st.gravity_force, st.B, th, w, h, int(substeps),
                                   ua, fa, la, thetas, rates)
        if info != 0:
            raise _singular(abs(info))
        return dt * np.arange(n + 1), thetas, rates
    thetas = np.empty((n + 1, rod.N))
    rates = np.empty((n + 1, rod.N))
    thetas[0], rates[0] = th, w
    for i in range(n):
        for _ in range(substeps):
            th, w = integrator.begin(rod, th, w, h).advance(u, f_ext, l_ext)
        thetas[i + 1], rates[i + 1] = th, w
    return dt * np.arange(n + 1), thetas, rates
