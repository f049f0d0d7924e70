"""The closed loop in compiled code: ``prepare(exp)`` -> :class:`Plan`, and a stepper over blocks of ticks.

``prepare`` builds everything fixed for a run from a validated Experiment (rods in the kernels'
packed form, index maps, rates, limits, disturbance tables, the block layout of
:mod:`rodrun.channels`); :meth:`Plan.compiled_engine` / :meth:`Plan.python_engine` return an
engine whose ``advance(n0, n1, t_out, out)`` runs control ticks n0..n1-1 and writes the
recorded ticks (``n % log.every == 0``) as rows of a block. Per tick (period Tc):

    sensing      z = plant nodes + noise (sample-and-hold every sensor_every ticks), y, y_dot
    outer loop   a, s = eq. (14) (PD) or eq. (15) (sliding mode, sgn smoothed by erf/tanh/sat/none)
    inner loop   ydd0, J at the estimate (eq. 12): of the model's own step of Tc (consistent)
                 or of the instantaneous KKT system (the paper's form)
                 u = (J^T J + beta I)^-1 J^T (a - ydd0) (eq. 13), clipped to the torque limits
    observer     one model step of Tc driven by u and the virtual forces of eq. (16)
    plant        Tc/dt steps with u held (ZOH), first-order actuator lag, disturbance forces
    check        |theta_dot| <= divergence_bound for plant and estimate (NaN fails it)

The compiled engine (:func:`advance_ticks`, numba) is used when every component has a
compiled form: integrator ``ros2`` or ``euler``, outer loop :class:`~rodrun.control.PD` or
:class:`~rodrun.control.SlidingMode`. Anything else (``radau``, a user's outer-law class)
runs the per-tick Python engine (:class:`PythonEngine`), which computes the same thing through
the library's Python API (rodrun.integrate step contexts, rodrun.control laws); the tests
use it as the oracle of the compiled one (states equal to 1e-9 relative).

Random numbers: sensor noise comes from ``numpy.random.Generator(exp.seed)``, drawn in the
same order by both engines (per sensor tick: position noise (k, 2), velocity noise (k, 2),
then, if the output node is not sensed, its position (2,) and velocity (2,) noise); the
compiled engine draws a block's worth at once (the stream is the same).

Adding an outer loop: a ``law(e, e_dot, r_ddot) -> (a, s)`` class in rodrun.control is
enough (it runs on the Python engine); for the compiled engine give it a code in
:data:`OUTER_CODES` and a branch in :func:`_outer`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kernels as _kern
from .channels import Layout, RunInfo, field_lengths
from .control import PD, SlidingMode, damped_pseudo_inverse, observer_forces, outer_loop
from .integrate import _GAMMA, get_integrator, kkt_output_map
from .model import KKTFactor, _singular, node_positions, node_velocities
from .outputs import OutputMap

_njit = getattr(_kern, "_njit", None)


def _jit(fn):
    return _njit(cache=True, nogil=True)(fn) if _njit is not None else fn


if _njit is not None:
    from numba import types as _types
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _fma(typingctx, a, b, c):
        """a * b + c with one rounding (LLVM's fma)."""
        sig = _types.float64(_types.float64, _types.float64, _types.float64)

        def codegen(context, builder, signature, args):
            return builder.fma(*args)

        return sig, codegen
else:  # pragma: no cover - RODRUN_NO_JIT: the compiled engine is not used
    def _fma(a, b, c):
        return a * b + c


METHOD_CODES = {"ros2": 0, "euler": 1}
#: outer loops with a compiled branch in _outer: class -> code
OUTER_CODES: dict[type, int] = {PD: 0, SlidingMode: 1}
SMOOTHING_CODES = {"erf": 0, "tanh": 1, "sat": 2, "none": 3}

# ipar / fpar slots of advance_ticks
(I_METHOD, I_OUTER, I_SMOOTH, I_CONSISTENT, I_ANGLE, I_NODE_M, I_NODE_P, I_OUT_SENSED, I_SENS_EVERY,
 I_LOG_EVERY, I_SUB, I_LAG, I_LIMIT, I_OPEN_LOOP, I_M, I_NOISE_P, I_NOISE_V) = range(17)
(F_TC, F_DT, F_CM, F_CP, F_BETA, F_LP, F_LD, F_PN, F_VN, F_DECAY, F_BOUND, F_G1, F_G2, F_G3,
 F_PX0, F_PY0, F_MX0, F_MY0) = range(18)
# status slots
S_TICKS, S_ROWS, S_CODE, S_INFO, S_STEPS = range(5)
OK, DIVERGED, SINGULAR = 0, 1, 2


@dataclass
class Plan:
    """Everything fixed for one run (from ``exp.resolved``); see the module docstring."""

    exp: Any
    n_ticks: int
    substeps: int
    Tc: float
    dt: float
    sens_every: int
    log_every: int
    bound: float
    m: int
    k: int
    out_model: OutputMap
    out_plant: OutputMap
    sensed_model: np.ndarray  # (k,) model node numbers 1..Nm
    sensed_plant: np.ndarray  # (k,) plant node numbers 1..Np
    out_sensed: int  # index into the sensed nodes of the output node, -1 if it is not sensed
    limit: np.ndarray | None  # (m,) N m
    lag: float | None
    dist_t0: np.ndarray  # (nd,) s
    dist_t1: np.ndarray
    dist_node: np.ndarray  # (nd,) 0-based plant node index into nodes 1..Np
    dist_force: np.ndarray  # (nd, 2) N
    noise_per_sample: int  # normal draws per sensor sample
    compiled_reason: str  # "" if the compiled engine applies, else why not
    open_loop: bool = False  # controller.kind open_loop: u = profile(t_n), no outer loop or linearization
    profile: Any = None  # the open-loop torque profile (rodrun.profiles, resolved to m actuators)
    lengths: dict = field(default_factory=dict)
    layout: Layout | None = None
    ipar: np.ndarray | None = None
    fpar: np.ndarray | None = None

    def run_info(self, name: str, spec_yaml: str) -> RunInfo:
        exp, res = self.exp, self.exp.resolved
        plant, model = res.plant, res.model
        return RunInfo(
            name=name, seed=exp.seed, N_plant=plant.N, N_model=model.N, L_plant=plant.L, L_model=model.L,
            base=plant.base, actuators_plant=plant.actuators, actuators_model=model.actuators,
            sensed_nodes_plant=tuple(int(i) for i in self.sensed_plant),
            sensed_nodes_model=tuple(int(i) for i in self.sensed_model),
            output=exp.controller.output.kind, m=self.m, dt=self.dt, control_dt=self.Tc,
            duration=exp.sim.duration, method=exp.sim.method, spec_yaml=spec_yaml,
        )

    def recorded_ticks(self, n0: int, n1: int) -> int:
        """Number of ticks n in [n0, n1) with n % log_every == 0."""
        e = self.log_every
        return (n1 + e - 1) // e - (n0 + e - 1) // e

    def compiled_engine(self) -> "CompiledEngine":
        return CompiledEngine(self)

    def python_engine(self) -> "PythonEngine":
        return PythonEngine(self)


def prepare(exp) -> Plan:
    """The fixed part of a run of a validated Experiment (see the module docstring)."""
    res = exp.resolved
    plant, model = res.plant, res.model
    ctrl, sens = exp.controller, exp.sensors
    out_model = OutputMap(model, res.output_node_model, ctrl.output.m == 3)
    out_plant = OutputMap(plant, res.output_node_plant, out_model.with_angle)
    m = out_model.m
    sensed_model = np.array(res.sensed_model, dtype=np.int64)
    sensed_plant = np.array(res.sensed_plant, dtype=np.int64)
    k = len(sensed_model)
    hits = np.flatnonzero(sensed_model == out_model.node)
    out_sensed = int(hits[0]) if hits.size else -1
    nd = len(exp.disturbances)
    dist_t0 = np.array([d.t_start for d in exp.disturbances], float).reshape(nd)
    dist_t1 = np.array([d.t_end for d in exp.disturbances], float).reshape(nd)
    dist_node = np.array([node - 1 for node in res.disturbance_nodes], np.int64).reshape(nd)
    dist_force = np.array([np.asarray(d.force, float) for d in exp.disturbances], float).reshape(nd, 2)
    pn, vn = float(sens.position_noise), float(sens.velocity_noise)
    per = (2 * k if pn else 0) + (2 * k if vn else 0)
    if out_sensed < 0:
        per += (2 if pn else 0) + (2 if vn else 0)
    open_loop = getattr(ctrl, "kind", "task_space") == "open_loop"  # issue 14: u from a torque profile
    outer = None if open_loop else ctrl.outer
    reasons = []
    if not _kern.ENABLED:
        reasons.append("numba is disabled (RODRUN_NO_JIT) or not installed")
    if exp.sim.method not in METHOD_CODES:
        reasons.append(f"sim.method {exp.sim.method!r} has no compiled step")
    if not open_loop and type(outer) not in OUTER_CODES:
        reasons.append(f"outer loop {type(outer).__name__} has no compiled form")
    plan = Plan(
        exp=exp, n_ticks=res.n_ticks, substeps=res.substeps, Tc=res.control_dt, dt=exp.sim.dt,
        sens_every=res.sensor_every, log_every=exp.log.every, bound=exp.sim.divergence_bound, m=m, k=k,
        out_model=out_model, out_plant=out_plant, sensed_model=sensed_model, sensed_plant=sensed_plant,
        out_sensed=out_sensed,
        limit=None if res.torque_limit is None else np.asarray(res.torque_limit, float),
        lag=ctrl.actuator_lag, dist_t0=dist_t0, dist_t1=dist_t1, dist_node=dist_node, dist_force=dist_force,
        noise_per_sample=per, compiled_reason="; ".join(reasons), open_loop=open_loop,
        profile=getattr(res, "torque_profile", None) if open_loop else None,
    )
    plan.lengths = field_lengths(plan.run_info("", ""))
    plan.layout = Layout(plan.lengths)
    if not reasons:
        ip = np.zeros(17, np.int64)
        ip[I_METHOD] = METHOD_CODES[exp.sim.method]
        ip[I_OUTER] = OUTER_CODES[type(outer)] if not open_loop else 0
        ip[I_SMOOTH] = SMOOTHING_CODES[outer.smoothing] if isinstance(outer, SlidingMode) else 0
        ip[I_CONSISTENT] = not open_loop and ctrl.linearization == "consistent"
        ip[I_ANGLE] = out_model.with_angle
        ip[I_NODE_M], ip[I_NODE_P] = out_model.node, out_plant.node
        ip[I_OUT_SENSED] = out_sensed
        ip[I_SENS_EVERY], ip[I_LOG_EVERY], ip[I_SUB] = plan.sens_every, plan.log_every, plan.substeps
        ip[I_LAG] = plan.lag is not None
        ip[I_LIMIT] = plan.limit is not None
        ip[I_OPEN_LOOP] = open_loop
        ip[I_M] = m
        ip[I_NOISE_P], ip[I_NOISE_V] = pn != 0.0, vn != 0.0
        fp = np.zeros(18)
        fp[F_TC], fp[F_DT] = plan.Tc, plan.dt
        fp[F_CM], fp[F_CP] = _GAMMA * plan.Tc, _GAMMA * plan.dt  # ROS2's c = gamma h (integrate._Ros2Step)
        fp[F_BETA], fp[F_LP], fp[F_LD] = getattr(ctrl, "beta", 0.0), exp.observer.Lp, exp.observer.Ld
        fp[F_PN], fp[F_VN] = pn, vn
        fp[F_DECAY] = np.exp(-plan.dt / plan.lag) if plan.lag is not None else 0.0
        fp[F_BOUND] = plan.bound
        if isinstance(outer, PD):
            fp[F_G1], fp[F_G2] = outer.kp, outer.kd
        elif isinstance(outer, SlidingMode):
            fp[F_G1], fp[F_G2], fp[F_G3] = outer.alpha, outer.k, outer.c
        fp[F_PX0], fp[F_PY0] = plant.base[0], plant.base[1]
        fp[F_MX0], fp[F_MY0] = model.base[0], model.base[1]
        plan.ipar, plan.fpar = ip, fp
    return plan


class _State:
    """The loop's state between ticks (both engines): plant, estimate, held sensor sample, lag."""

    def __init__(self, plan: Plan):
        res = plan.exp.resolved
        m, k = plan.m, plan.k
        self.theta = np.array(res.plant_theta0, float)
        self.theta_dot = np.array(res.plant_theta_dot0, float)
        self.est = np.array(res.observer_theta0, float)
        self.est_dot = np.array(res.observer_theta_dot0, float)
        self.u_applied = np.zeros(m)
        self.z_pos = np.zeros((k, 2))
        self.z_vel = np.zeros((k, 2))
        self.y_meas = np.zeros(m)
        self.y_dot_meas = np.zeros(m)
        self.steps = 0

    def finite(self) -> bool:
        return all(np.all(np.isfinite(x)) for x in (self.theta, self.theta_dot, self.est, self.est_dot))


@dataclass
class Advance:
    """What one engine call did: ticks run, rows written, and how it stopped."""

    ticks: int
    rows: int
    status: str = "running"  # or "diverged"
    message: str = ""
    t_end: float | None = None  # s, when diverged (the Python engine's arithmetic: n Tc + Tc, or n Tc)


# ------------------------------------------------------------------ Python engine (the oracle)
class PythonEngine:
    """The per-tick Python loop through the library's components (any integrator, any outer law)."""

    def __init__(self, plan: Plan):
        self.plan = plan
        self.state = _State(plan)
        self.rng = np.random.default_rng(plan.exp.seed)
        self.integ = get_integrator(plan.exp.sim.method)

    def advance(self, n0: int, n1: int, t_out: np.ndarray, out: np.ndarray) -> Advance:
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                return self._advance(n0, n1, t_out, out)
        except _Failure as f:
            return f.result

    def _advance(self, n0, n1, t_out, out):
        p, st, exp = self.plan, self.state, self.plan.exp
        res = exp.resolved
        plant, model = res.plant, res.model
        ctrl, obs, sens = exp.controller, exp.observer, exp.sensors
        integ, rng, reference = self.integ, self.rng, res.reference
        Tc, dt, sub, m, k = p.Tc, p.dt, p.substeps, p.m, p.k
        out_model, out_plant = p.out_model, p.out_plant
        consistent = not p.open_loop and ctrl.linearization == "consistent"
        nd = p.dist_t0.shape[0]
        no_ref = np.full(m, np.nan)  # an open-loop run without a reference logs r (and the error) as NaN
        rows = 0
        lay = p.layout.slices
        for n in range(n0, n1):
            t = n * Tc
            try:
                p_pl = node_positions(plant, st.theta)
                if n % p.sens_every == 0:
                    v_pl = node_velocities(plant, st.theta, st.theta_dot)
                    sp = p.sensed_plant
                    st.z_pos = p_pl[sp] + sens.position_noise * rng.standard_normal((k, 2)) if sens.position_noise else p_pl[sp]
                    st.z_vel = v_pl[sp] + sens.velocity_noise * rng.standard_normal((k, 2)) if sens.velocity_noise else v_pl[sp]
                    y_true_now = (p_pl[out_plant.node] if not out_model.with_angle
                                  else np.append(p_pl[out_plant.node], st.theta[out_plant.node - 1]))
                    if p.out_sensed >= 0:
                        st.y_meas = st.z_pos[p.out_sensed].copy()
                        st.y_dot_meas = st.z_vel[p.out_sensed].copy()
                        if out_model.with_angle:
                            st.y_meas = np.append(st.y_meas, y_true_now[2])
                            st.y_dot_meas = np.append(st.y_dot_meas, st.theta_dot[out_plant.node - 1])
                    else:
                        pad = np.zeros(m - 2)
                        st.y_meas = (y_true_now + np.concatenate([sens.position_noise * rng.standard_normal(2), pad])
                                     if sens.position_noise else y_true_now)
                        st.y_dot_meas = out_plant.velocity(st.theta, st.theta_dot)
                        if sens.velocity_noise:
                            st.y_dot_meas = st.y_dot_meas + np.concatenate([sens.velocity_noise * rng.standard_normal(2), pad])
                y_true = (p_pl[out_plant.node] if not out_model.with_angle
                          else np.append(p_pl[out_plant.node], st.theta[out_plant.node - 1]))
                r, r_dot, r_ddot = reference.evaluate(t) if reference is not None else (no_ref, no_ref, no_ref)
                ctx = integ.begin(model, st.est, st.est_dot, Tc)
                if p.open_loop:  # u from the profile on the tick grid; nothing of the feedback law
                    u_cmd = np.asarray(p.profile.evaluate(t), float)
                    a, s, ydd0, J = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros((m, m))
                else:
                    a, s = outer_loop(ctrl.outer, st.y_meas - r, st.y_dot_meas - r_dot, r_ddot)
                    if consistent:
                        ydd0, J = ctx.output_map(out_model)
                    else:
                        ydd0, J = kkt_output_map(KKTFactor(model, st.est), model, st.est, st.est_dot, out_model,
                                                 None, None)
                    u_cmd = damped_pseudo_inverse(J, a - ydd0, ctrl.beta)
                if p.limit is not None:
                    u_cmd = np.clip(u_cmd, -p.limit, p.limit)
                p_est = node_positions(model, st.est)
                if n % p.log_every == 0:
                    row = out[rows]
                    t_out[rows] = t
                    values = {
                        "/plant": (st.theta, st.theta_dot, p_pl[:, 0], p_pl[:, 1]),
                        "/estimate": (st.est, st.est_dot, p_est[:, 0], p_est[:, 1]),
                        "/sensors": (st.z_pos.ravel(), st.z_vel.ravel()),
                        "/reference": (r, r_dot, r_ddot),
                        "/output": (st.y_meas, st.y_dot_meas, y_true, y_true - r),
                        "/control": (st.u_applied if p.lag is not None else u_cmd, u_cmd, a, s, ydd0, J.ravel()),
                    }
                    for ch, vals in values.items():
                        for sl, v in zip(lay[ch].values(), vals):
                            row[sl] = v
                    rows += 1
                v_est = node_velocities(model, st.est, st.est_dot)
                g = observer_forces(model.N, p.sensed_model, p_est, v_est, st.z_pos, st.z_vel, obs.Lp, obs.Ld)
                st.est, st.est_dot = ctx.advance(u_cmd, g)
                for j in range(sub):
                    tj = t + j * dt
                    if p.lag is not None:
                        st.u_applied = u_cmd + (st.u_applied - u_cmd) * np.exp(-dt / p.lag)
                    else:
                        st.u_applied = u_cmd
                    f_ext = None
                    for i in range(nd):
                        if p.dist_t0[i] <= tj < p.dist_t1[i]:
                            if f_ext is None:
                                f_ext = np.zeros((plant.N, 2))
                            f_ext[p.dist_node[i]] += p.dist_force[i]
                    st.theta, st.theta_dot = integ.begin(plant, st.theta, st.theta_dot, dt).advance(st.u_applied, f_ext)
                    st.steps += 1
            except (FloatingPointError, np.linalg.LinAlgError, ValueError) as err:
                # a ValueError is numerical only when the state went non-finite (LAPACK refuses NaN input);
                # otherwise it is a programming error and must not pass for a diverged run
                if type(err) is ValueError and st.finite():  # (LinAlgError, a ValueError subclass, is numerical)
                    raise
                raise _Failure(Advance(n - n0, rows, "diverged", f"numerical failure at t = {t:.6g} s: {err}", t)) from None
            # NaN fails every comparison, so one reduction per state catches non-finite values too
            if not (np.abs(st.theta_dot).max() <= p.bound and np.abs(st.est_dot).max() <= p.bound):
                return Advance(n + 1 - n0, rows, "diverged",
                               f"state left the bound |theta_dot| <= {p.bound:g} rad/s at t = {t + Tc:.6g} s", t + Tc)
        return Advance(n1 - n0, rows)


class _Failure(Exception):
    def __init__(self, result: Advance):
        self.result = result


# ------------------------------------------------------------------ compiled engine
class CompiledEngine:
    """advance_ticks over blocks: the reference sampled on the block's tick grid, the noise pre-drawn."""

    def __init__(self, plan: Plan):
        if plan.compiled_reason:
            raise ValueError(f"no compiled engine for this experiment: {plan.compiled_reason}")
        self.plan = plan
        self.state = _State(plan)
        self.rng = np.random.default_rng(plan.exp.seed)
        res = plan.exp.resolved
        self.plant_st, self.model_st = res.plant.structure, res.model.structure
        self.reference = res.reference
        self.status = np.zeros(5, np.int64)
        self.limit = plan.limit if plan.limit is not None else np.empty(0)
        self.u_profile = np.empty((0, plan.m))
        # an empty call: loads (or compiles) the machine code now, before the run's clock starts
        self.advance(0, 0, np.empty(1), np.empty((1, plan.layout.width)))

    def advance(self, n0: int, n1: int, t_out: np.ndarray, out: np.ndarray) -> Advance:
        p, st = self.plan, self.state
        tn = np.arange(n0, n1) * p.Tc  # the tick grid, t_n = n Tc as the Python engine computes it
        ref = np.empty((n1 - n0, 3, p.m))
        reference = self.reference
        if reference is not None:
            r, r_dot, r_ddot = reference.evaluate_many(tn)
            ref[:, 0], ref[:, 1], ref[:, 2] = r, r_dot, r_ddot
        else:
            ref[:] = np.nan
        u_profile = self.u_profile
        if p.open_loop:
            u_profile = np.ascontiguousarray(p.profile.sample(tn), dtype=np.float64).reshape(n1 - n0, p.m)
        e = p.sens_every
        n_samples = (n1 + e - 1) // e - (n0 + e - 1) // e
        if p.noise_per_sample:
            noise = self.rng.standard_normal((n_samples, p.noise_per_sample))
        else:
            noise = np.empty((0, 0))
        ps, ms = self.plant_st, self.model_st
        status = self.status
        status[:] = 0
        status[S_STEPS] = st.steps
        advance_ticks(n0, n1, p.ipar, p.fpar, ps.consts, ps.node_mass, ps.gravity_force, ps.act,
                      ms.consts, ms.node_mass, ms.gravity_force, ms.act, p.sensed_plant, p.sensed_model,
                      self.limit, p.dist_t0, p.dist_t1, p.dist_node, p.dist_force, ref, noise, u_profile,
                      st.theta, st.theta_dot, st.est, st.est_dot, st.u_applied, st.z_pos, st.z_vel,
                      st.y_meas, st.y_dot_meas, t_out, out, status)
        st.steps = int(status[S_STEPS])
        ticks, rows, code = int(status[S_TICKS]), int(status[S_ROWS]), int(status[S_CODE])
        if code == OK:
            return Advance(ticks, rows)
        t = (n0 + ticks - 1) * p.Tc  # ticks counts the failed/diverged tick too
        if code == DIVERGED:
            return Advance(ticks, rows, "diverged",
                           f"state left the bound |theta_dot| <= {p.bound:g} rad/s at t = {t + p.Tc:.6g} s", t + p.Tc)
        return Advance(ticks - 1, rows, "diverged",
                       f"numerical failure at t = {t:.6g} s: {_singular(int(status[S_INFO]))}", t)


@_jit
def _sgn(x, c, kind):
    """Smoothed sgn of eq. (15): erf, tanh, saturation or the pure sign (control.smooth_sign)."""
    if kind == 0:
        return math.erf(c * x)
    if kind == 1:
        return math.tanh(c * x)
    if kind == 2:
        return min(max(c * x, -1.0), 1.0)
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x  # 0 (and NaN stays NaN, as np.sign)


@_jit
def _outer(kind, smooth, g1, g2, g3, e, e_dot, ref, n, a, s):
    """a, s of eq. (14) (kind 0: PD, kp = g1, kd = g2; s = 0) or eq. (15) (kind 1: alpha, k, c);
    r_ddot = ref[n, 2] (indexed, not a row view: views cost atomic reference counts)."""
    for i in range(e.shape[0]):
        if kind == 0:
            a[i] = ref[n, 2, i] - g2 * e_dot[i] - g1 * e[i]
            s[i] = 0.0
        else:
            s[i] = e_dot[i] + g1 * e[i]
            a[i] = ref[n, 2, i] - g1 * e_dot[i] - g2 * _sgn(s[i], g3, smooth)


@_jit
def _pinv(J, res, beta, u):
    """u = (J^T J + beta I)^-1 J^T res, eq. (13) (closed form for 2 x 2, as control.damped_pseudo_inverse)."""
    m = J.shape[1]
    if m == 2 and J.shape[0] == 2:
        # J^T J and J^T res as numpy's matmul computes them here (BLAS with fused multiply-add:
        # fma(J1i, J1j, J0i J0j)), so u is bit-identical to control.damped_pseudo_inverse: the
        # closed form divides by det(J^T J + beta I), which cancels digits, and a chattering loop
        # (PD from the straight start) amplifies one ulp to 1e-5 rad within 200 ticks (scalars: no allocation)
        a11 = _fma(J[1, 0], J[1, 0], J[0, 0] * J[0, 0]) + beta
        a12 = _fma(J[1, 0], J[1, 1], J[0, 0] * J[0, 1])
        a21 = _fma(J[1, 1], J[1, 0], J[0, 1] * J[0, 0])
        a22 = _fma(J[1, 1], J[1, 1], J[0, 1] * J[0, 1]) + beta
        b0 = _fma(J[1, 0], res[1], J[0, 0] * res[0])
        b1 = _fma(J[1, 1], res[1], J[0, 1] * res[0])
        det = a11 * a22 - a12 * a21
        u[0] = (a22 * b0 - a12 * b1) / det
        u[1] = (a11 * b1 - a21 * b0) / det
        return
    A = np.zeros((m, m))
    b = np.zeros(m)
    for i in range(m):  # numpy's (BLAS) accumulation: J0i J0j, then fused multiply-adds
        for j in range(m):
            acc = J[0, i] * J[0, j]
            for r in range(1, J.shape[0]):
                acc = _fma(J[r, i], J[r, j], acc)
            A[i, j] = acc
        acc = J[0, i] * res[0]
        for r in range(1, J.shape[0]):
            acc = _fma(J[r, i], res[r], acc)
        b[i] = acc
    for i in range(m):
        A[i, i] += beta
    x = np.linalg.solve(A, b)
    for i in range(m):
        u[i] = x[i]


@_jit
def _out_velocity(vel, theta_dot, node, angle, out):
    """OutputMap.velocity from node velocities vel (N+1, 2)."""
    out[0] = vel[node, 0]
    out[1] = vel[node, 1]
    if angle:
        out[2] = theta_dot[node - 1]


@_jit
def _euler_output_map(fac, consts, act, est, est_dot, th1, w1, Tc, node, angle, vel0, vel1, ydd0, J):
    """integrate._EulerStep.output_map after the free step (est, est_dot) -> (th1, w1), fac at est.

    ydd0 = (y_dot(th1, w1) - y_dot(est, est_dot)) / Tc; dw = Tc S^-1 B; J = (Cv dw + Ct Tc dw) / Tc
    with the output's velocity Jacobians at the step's end.
    """
    N = est.shape[0]
    m = act.shape[0]
    my = ydd0.shape[0]
    h = consts[_kern.H]
    _kern.node_velocities(th1, w1, consts, vel1)
    _kern.node_velocities(est, est_dot, consts, vel0)
    v1 = np.empty(my)
    v0 = np.empty(my)
    _out_velocity(vel1, w1, node, angle, v1)
    _out_velocity(vel0, est_dot, node, angle, v0)
    for r in range(my):
        ydd0[r] = (v1[r] - v0[r]) / Tc
    X = np.zeros((m, 5 * N))
    for col in range(m):
        X[col, 5 * act[col] + 4] = 1.0
    _kern.kkt_solve(fac, X)
    for r in range(my):
        for col in range(m):
            J[r, col] = 0.0
    for col in range(m):
        cv0 = 0.0
        cv1 = 0.0
        ct0 = 0.0
        ct1 = 0.0
        for i in range(node):
            dw = Tc * X[col, 5 * i + 4]
            s1 = math.sin(th1[i])
            c1 = math.cos(th1[i])
            cv0 += -h * s1 * dw
            cv1 += h * c1 * dw
            ct0 += -h * c1 * w1[i] * (Tc * dw)
            ct1 += -h * s1 * w1[i] * (Tc * dw)
        J[0, col] = (cv0 + ct0) / Tc
        J[1, col] = (cv1 + ct1) / Tc
        if angle:
            J[2, col] = (Tc * X[col, 5 * (node - 1) + 4]) / Tc


@_jit
def _kkt_output_map(fac, consts, node_mass, grav, act, est, est_dot, node, angle, ydd0, J):
    """integrate.kkt_output_map at the estimate: eq. (12) with one factorization and m + 1 right-hand sides."""
    N = est.shape[0]
    m = act.shape[0]
    info = _kern.kkt_factor(est, consts, node_mass, 0.0, fac)
    if info != 0:
        return info
    X = np.zeros((1 + m, 5 * N))
    _kern.kkt_rhs(est, est_dot, consts, grav, act, np.empty(0), np.empty((0, 2)), np.empty(0), np.empty(0), X[0])
    for col in range(m):
        X[1 + col, 5 * act[col] + 4] = 1.0
    _kern.kkt_solve(fac, X)
    o = 5 * (node - 1)
    ydd0[0] = X[0, o + 2]
    ydd0[1] = X[0, o + 3]
    if angle:
        ydd0[2] = X[0, o + 4]
    for col in range(m):
        J[0, col] = X[1 + col, o + 2]
        J[1, col] = X[1 + col, o + 3]
        if angle:
            J[2, col] = X[1 + col, o + 4]
    return 0


@_kern._jit_inline  # inlined: a call costs an atomic incref/decref per array argument
def _step(method, fac, mode, consts, node_mass, grav, act, th, w, h, c, u, f_ext, no_l, th1, w1, work, fac2):
    """One plant/model step of the integrator (kernels.ros2_advance_mode or euler_advance_mode); 0 or the info.

    mode: what fac already holds at th (0 nothing, 1 its sin/cos, 2 the step's whole factor)."""
    if method == 0:
        info = _kern.ros2_advance_mode(fac, mode, consts, node_mass, grav, act, th, w, h, c, u, f_ext, no_l,
                                       th1, w1, work, fac2)
        return abs(info)
    return _kern.euler_advance_mode(fac, mode, consts, node_mass, grav, act, th, w, h, u, f_ext, no_l,
                                    th1, w1, work)


@_jit
def advance_ticks(n0, n1, ipar, fpar, p_consts, p_mass, p_grav, p_act, m_consts, m_mass, m_grav, m_act,
                  sensed_p, sensed_m, limit, d_t0, d_t1, d_node, d_force, ref, noise, u_profile,
                  theta, theta_dot, est, est_dot, u_applied, z_pos, z_vel, y_meas, y_dot_meas, t_out, out, status):
    """Control ticks n0..n1-1 of the closed loop (module docstring), in place on the state arrays.

    ref (n1-n0, 3, m): r, r_dot, r_ddot on the tick grid; noise (sensor samples in the block, d):
    standard normal draws in the Python engine's order; u_profile (n1-n0, m) the torques of an
    open-loop tick (ipar[I_OPEN_LOOP]), else empty. Writes the recorded ticks' rows into out
    (rows, W) and their times into t_out. status: [ticks run, rows, code (0 ok, 1 diverged,
    2 singular solve), solver info, plant steps (in: so far)].
    """
    method, outer, smooth = ipar[I_METHOD], ipar[I_OUTER], ipar[I_SMOOTH]
    consistent, angle = ipar[I_CONSISTENT] != 0, ipar[I_ANGLE] != 0
    node_m, node_p, out_sensed = ipar[I_NODE_M], ipar[I_NODE_P], ipar[I_OUT_SENSED]
    sens_every, log_every, sub = ipar[I_SENS_EVERY], ipar[I_LOG_EVERY], ipar[I_SUB]
    has_lag, has_limit, open_loop, m = ipar[I_LAG] != 0, ipar[I_LIMIT] != 0, ipar[I_OPEN_LOOP] != 0, ipar[I_M]
    noise_p, noise_v = ipar[I_NOISE_P] != 0, ipar[I_NOISE_V] != 0
    Tc, dt, cM, cP = fpar[F_TC], fpar[F_DT], fpar[F_CM], fpar[F_CP]
    beta, Lp, Ld, pn, vn, decay, bound = (fpar[F_BETA], fpar[F_LP], fpar[F_LD], fpar[F_PN], fpar[F_VN],
                                          fpar[F_DECAY], fpar[F_BOUND])
    g1, g2, g3 = fpar[F_G1], fpar[F_G2], fpar[F_G3]
    Np, Nm, k, nd = theta.shape[0], est.shape[0], sensed_p.shape[0], d_t0.shape[0]
    NF = _kern.NF
    fac_p = np.empty((Np, NF))
    fac_m = np.empty((Nm, NF))
    fac2_p = np.empty((Np, NF))  # stage 2's factors
    fac2_m = np.empty((Nm, NF))
    wmax = max(_kern.ROS2_WORK, _kern.EULER_WORK)
    work_p = np.empty(wmax * Np)
    work_m = np.empty(wmax * Nm)
    th1 = np.empty(Np)
    w1 = np.empty(Np)
    e_th1 = np.empty(Nm)
    e_w1 = np.empty(Nm)
    p_pl = np.empty((Np + 1, 2))
    v_pl = np.empty((Np + 1, 2))
    p_est = np.empty((Nm + 1, 2))
    v_est = np.empty((Nm + 1, 2))
    vel1 = np.empty((Nm + 1, 2))
    g = np.zeros((Nm, 2))
    f_ext = np.zeros((Np, 2))
    no_force = np.empty((0, 2))
    no_u = np.empty(0)
    no_l = np.empty(0)
    sens_work = np.empty(_kern.sensitivity_work_size(Nm, m))
    y_true = np.empty(m)
    e = np.empty(m)
    e_dot = np.empty(m)
    a = np.zeros(m)
    s = np.zeros(m)
    ydd0 = np.zeros(m)
    J = np.zeros((m, m))
    res = np.empty(m)
    u_cmd = np.empty(m)
    rows = 0
    noise_row = 0
    steps = status[S_STEPS]
    for n in range(n0, n1):
        i = n - n0
        t = n * Tc
        # --- sensing (sample-and-hold at the sensor rate); sin/cos of theta once, kept in fac_p for the
        # plant's first sub-step (same values, so the same arithmetic as computing them there)
        _kern._trig(theta, fac_p)
        _kern.node_positions_sc(fac_p, p_consts, fpar[F_PX0], fpar[F_PY0], p_pl)
        if n % sens_every == 0:
            _kern.node_velocities_sc(fac_p, theta_dot, p_consts, v_pl)
            q = 0
            for j in range(k):
                for c in range(2):
                    z_pos[j, c] = p_pl[sensed_p[j], c] + pn * noise[noise_row, q + 2 * j + c] if noise_p else p_pl[sensed_p[j], c]
            if noise_p:
                q += 2 * k
            for j in range(k):
                for c in range(2):
                    z_vel[j, c] = v_pl[sensed_p[j], c] + vn * noise[noise_row, q + 2 * j + c] if noise_v else v_pl[sensed_p[j], c]
            if noise_v:
                q += 2 * k
            if out_sensed >= 0:
                y_meas[0], y_meas[1] = z_pos[out_sensed, 0], z_pos[out_sensed, 1]
                y_dot_meas[0], y_dot_meas[1] = z_vel[out_sensed, 0], z_vel[out_sensed, 1]
                if angle:
                    y_meas[2] = theta[node_p - 1]
                    y_dot_meas[2] = theta_dot[node_p - 1]
            else:
                for c in range(2):
                    y_meas[c] = p_pl[node_p, c] + pn * noise[noise_row, q + c] if noise_p else p_pl[node_p, c]
                if noise_p:
                    q += 2
                for c in range(2):
                    y_dot_meas[c] = v_pl[node_p, c] + vn * noise[noise_row, q + c] if noise_v else v_pl[node_p, c]
                if angle:
                    y_meas[2] = theta[node_p - 1] + 0.0
                    y_dot_meas[2] = theta_dot[node_p - 1] + 0.0
            if noise_p or noise_v:
                noise_row += 1
        y_true[0], y_true[1] = p_pl[node_p, 0], p_pl[node_p, 1]
        if angle:
            y_true[2] = theta[node_p - 1]
        # --- the model's step context at the estimate: the factor is shared with the observer step
        have = False
        if open_loop:  # issue 14: u from a profile on the tick grid; no outer loop, no linearization
            for c in range(m):
                u_cmd[c] = u_profile[i, c]
                a[c] = 0.0
                s[c] = 0.0
                ydd0[c] = 0.0
            J[:, :] = 0.0
        else:
            for c in range(m):
                e[c] = y_meas[c] - ref[i, 0, c]
                e_dot[c] = y_dot_meas[c] - ref[i, 1, c]
            _outer(outer, smooth, g1, g2, g3, e, e_dot, ref, i, a, s)
            if consistent:
                info = _step(method, fac_m, 0, m_consts, m_mass, m_grav, m_act, est, est_dot, Tc, cM, no_u,
                             no_force, no_l, e_th1, e_w1, work_m, fac2_m)
                if info != 0:
                    status[S_TICKS], status[S_ROWS], status[S_CODE], status[S_INFO] = i + 1, rows, 2, info
                    status[S_STEPS] = steps
                    return
                have = True
                if method == 0:
                    _kern.ros2_output_sensitivity_w(fac_m, m_consts, m_mass, m_act, est, est_dot, e_th1, e_w1, Tc,
                                                    cM, node_m, angle, ydd0, J, sens_work)
                else:
                    _euler_output_map(fac_m, m_consts, m_act, est, est_dot, e_th1, e_w1, Tc, node_m, angle,
                                      v_est, vel1, ydd0, J)
            else:
                info = _kkt_output_map(fac_m, m_consts, m_mass, m_grav, m_act, est, est_dot, node_m, angle, ydd0, J)
                if info != 0:
                    status[S_TICKS], status[S_ROWS], status[S_CODE], status[S_INFO] = i + 1, rows, 2, info
                    status[S_STEPS] = steps
                    return
            for c in range(m):
                res[c] = a[c] - ydd0[c]
            _pinv(J, res, beta, u_cmd)
        if has_limit:
            for c in range(m):
                u_cmd[c] = min(max(u_cmd[c], -limit[c]), limit[c])
        # fac_m holds sin/cos of est from the linearization's step or factorization (open loop: here)
        if open_loop:
            _kern._trig(est, fac_m)
        _kern.node_positions_sc(fac_m, m_consts, fpar[F_MX0], fpar[F_MY0], p_est)
        # --- record the sample at t_n (u is what acts over [t_n, t_n + Tc))
        if n % log_every == 0:
            t_out[rows] = t
            o = 0
            for j in range(Np):
                out[rows, o + j] = theta[j]
            o += Np
            for j in range(Np):
                out[rows, o + j] = theta_dot[j]
            o += Np
            for j in range(Np + 1):
                out[rows, o + j] = p_pl[j, 0]
            o += Np + 1
            for j in range(Np + 1):
                out[rows, o + j] = p_pl[j, 1]
            o += Np + 1
            for j in range(Nm):
                out[rows, o + j] = est[j]
            o += Nm
            for j in range(Nm):
                out[rows, o + j] = est_dot[j]
            o += Nm
            for j in range(Nm + 1):
                out[rows, o + j] = p_est[j, 0]
            o += Nm + 1
            for j in range(Nm + 1):
                out[rows, o + j] = p_est[j, 1]
            o += Nm + 1
            for j in range(k):
                out[rows, o + 2 * j] = z_pos[j, 0]
                out[rows, o + 2 * j + 1] = z_pos[j, 1]
            o += 2 * k
            for j in range(k):
                out[rows, o + 2 * j] = z_vel[j, 0]
                out[rows, o + 2 * j + 1] = z_vel[j, 1]
            o += 2 * k
            for c in range(m):
                out[rows, o + c] = ref[i, 0, c]
                out[rows, o + m + c] = ref[i, 1, c]
                out[rows, o + 2 * m + c] = ref[i, 2, c]
            o += 3 * m
            for c in range(m):
                out[rows, o + c] = y_meas[c]
                out[rows, o + m + c] = y_dot_meas[c]
                out[rows, o + 2 * m + c] = y_true[c]
                out[rows, o + 3 * m + c] = y_true[c] - ref[i, 0, c]
            o += 4 * m
            for c in range(m):
                out[rows, o + c] = u_applied[c] if has_lag else u_cmd[c]
                out[rows, o + m + c] = u_cmd[c]
                out[rows, o + 2 * m + c] = a[c]
                out[rows, o + 3 * m + c] = s[c]
                out[rows, o + 4 * m + c] = ydd0[c]
            o += 5 * m
            for r_ in range(m):
                for c in range(m):
                    out[rows, o + r_ * m + c] = J[r_, c]
            rows += 1
        # --- observer: one model step driven by u and the virtual forces (eq. 16)
        _kern.node_velocities_sc(fac_m, est_dot, m_consts, v_est)
        for j in range(Nm):
            g[j, 0] = 0.0
            g[j, 1] = 0.0
        for j in range(k):
            idx = sensed_m[j]
            for c in range(2):
                g[idx - 1, c] = Ld * (z_vel[j, c] - v_est[idx, c]) + Lp * (z_pos[j, c] - p_est[idx, c])
        info = _step(method, fac_m, 2 if have else 1, m_consts, m_mass, m_grav, m_act, est, est_dot, Tc, cM, u_cmd,
                     g, no_l, e_th1, e_w1, work_m, fac2_m)
        if info != 0:
            status[S_TICKS], status[S_ROWS], status[S_CODE], status[S_INFO] = i + 1, rows, 2, info
            status[S_STEPS] = steps
            return
        for j in range(Nm):
            est[j] = e_th1[j]
            est_dot[j] = e_w1[j]
        # --- plant: sub steps with u held (ZOH), optional first-order actuator lag, disturbances
        for jj in range(sub):
            tj = t + jj * dt
            for c in range(m):
                if has_lag:
                    u_applied[c] = u_cmd[c] + (u_applied[c] - u_cmd[c]) * decay
                else:
                    u_applied[c] = u_cmd[c]
            active = False
            for d in range(nd):
                if d_t0[d] <= tj and tj < d_t1[d]:
                    if not active:
                        f_ext[:, :] = 0.0
                        active = True
                    f_ext[d_node[d], 0] += d_force[d, 0]
                    f_ext[d_node[d], 1] += d_force[d, 1]
            info = _step(method, fac_p, 1 if jj == 0 else 0, p_consts, p_mass, p_grav, p_act, theta, theta_dot, dt, cP,
                         u_applied, f_ext if active else no_force, no_l, th1, w1, work_p, fac2_p)
            if info != 0:
                status[S_TICKS], status[S_ROWS], status[S_CODE], status[S_INFO] = i + 1, rows, 2, info
                status[S_STEPS] = steps
                return
            for j in range(Np):
                theta[j] = th1[j]
                theta_dot[j] = w1[j]
            steps += 1
        # NaN fails every comparison
        ok = True
        for j in range(Np):
            if not abs(theta_dot[j]) <= bound:
                ok = False
        for j in range(Nm):
            if not abs(est_dot[j]) <= bound:
                ok = False
        if not ok:
            status[S_TICKS], status[S_ROWS], status[S_CODE] = i + 1, rows, 1
            status[S_STEPS] = steps
            return
    status[S_TICKS], status[S_ROWS], status[S_CODE] = n1 - n0, rows, 0
    status[S_STEPS] = steps
