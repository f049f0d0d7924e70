"""The closed-loop tick, written once: ``prepare(exp)`` -> :class:`Plan`, and engines over blocks of ticks.

``prepare`` builds everything fixed for a run from a validated Experiment: the parameter pack
(:class:`TickParams`, declared once in :data:`PARAMS`), the rods' kernel-set records (the
rod-kernel contract, rodrun.kernels.rods), the block layout of :mod:`rodrun.channels` (whose
record offsets the tick writes to). :meth:`Plan.engine` returns an :class:`Engine` whose
``advance(n0, n1, t_out, out)`` runs control ticks n0..n1-1 and writes the recorded ticks
(``n % log.every == 0``) as rows of a block. Per tick (period Tc):

    sensing      z = plant nodes + noise (sample-and-hold every sensor_every ticks), y, y_dot
    outer loop   a, s = eq. (14) (PD) or eq. (15) (sliding mode, sgn smoothed by erf/tanh/sat/none)
    inner loop   ydd0, J at the estimate (eq. 12): of the model's own step of Tc (consistent)
                 or of the instantaneous KKT system (the paper's form)
                 u = (J^T J + beta I)^-1 J^T (a - ydd0) (eq. 13), clipped to the torque limits;
                 tendons: min |J u - (a - ydd0)|^2 + beta |u - T_min|^2, T_min <= u <= T_max (exact,
                 kernels.tendons.bounded_allocation), the bounds held logged in /control.active
    observer     one model step of Tc driven by u and the virtual forces of eq. (16)
    plant        Tc/dt steps with u held (ZOH), first-order actuator lag, disturbances
    check        |theta_dot| <= divergence_bound for plant and estimate (NaN fails it)

One implementation: :func:`advance_ticks` (numba), built from :func:`sense` and :func:`act`
(the tick before and after the outer law) and the kernels. ``engine="python"`` (and
``RODRUN_NO_JIT=1``) runs the *same* functions uncompiled (rodrun.kernels._jit.uncompiled):
the same arithmetic, bit for bit. An outer law without a compiled form (a user's class with a
``law(e, e_dot, r_ddot)``) is called per tick between ``sense`` and ``act`` (compiled); a
reference or torque profile is sampled by Python on the block's tick grid (block boundary).

Random numbers: sensor noise comes from ``numpy.random.Generator(exp.seed)``, a block's worth
drawn at once, per sensor tick: position noise (k, d), velocity noise (k, d), then, if the
output node is not sensed, its position (d,) and velocity (d,) noise.

Adding an outer loop: a ``law(e, e_dot, r_ddot) -> (a, s)`` class in rodrun.control is enough
(it runs through the per-tick hook); for the compiled loop give it a code in
rodrun.kernels.control.OUTER_CODES and a branch in ``outer_law``.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .channels import Layout, RunInfo, field_lengths
from .control import PD, SlidingMode
from .errors import ParameterError
from .integrate import _GAMMA
from .kernels._jit import jit, jit_inline, jit_noref, uncompiled
from .kernels.control import (
    BOUNDED,
    OUTER_CODES,
    PINV,
    SMOOTHING_CODES,
    allocate,
    bounded_inputs,
    observer_forces,
    outer_law,
)
from .kernels.tendons import alloc_work_size
from .kernels.rods import (
    CONSISTENT,
    EULER,
    INSTANTANEOUS,
    KINDS,
    ROS2,
    PlanarRod,
    is_consistent,
    rod_angle,
    rod_applied,
    rod_factor,
    rod_geometry,
    rod_load_width,
    rod_output_map,
    rod_positions,
    rod_step,
    rod_velocities,
    rod_work_size,
)
from .model import _singular
from .outputs import OutputMap
from .tendons import kernel_record

METHOD_CODES = {"ros2": 0, "euler": 1}
#: TickParams.outer beyond the compiled laws' codes
HOOK, OPEN_LOOP = -1, -2
# status slots; codes
S_TICKS, S_ROWS, S_CODE, S_INFO, S_STEPS = range(5)
OK, DIVERGED, SINGULAR = 0, 1, 2

#: The run's parameter pack, declared once: (name, type, meaning). ``int``/``float`` are scalars,
#: ``ints``/``floats`` arrays (int64/float64), ``rod`` a kernel-set record, ``offsets`` the channel
#: table's record offsets, ``token`` a compile-time choice (its type selects the kernel: numba compiles
#: only the chosen one, once per choice). :class:`TickParams` is the namedtuple of these names (compiled code reads
#: ``P.name``); :func:`pack` builds it by name, converting each value to its declared type.
PARAMS: tuple[tuple[str, str, str], ...] = (
    ("plant", "rod", "the plant's kernel-set record (rodrun.kernels.rods)"),
    ("model", "rod", "the model's record (observer and linearization)"),
    ("rec", "offsets", "first column of every channel field in a block row (channels.RecordOffsets)"),
    ("method", "token", "integrator: ROS2 or EULER (kernels.rods' scheme tokens) when plant and model are "
     "PlanarRod records, else the code 0 ros2, 1 euler"),
    ("outer", "int", "outer loop: 0 PD, 1 sliding mode, -1 a Python law (per-tick hook), -2 open loop"),
    ("smooth", "int", "smoothing of sgn (kernels.control.SMOOTHING_CODES)"),
    ("consistent", "token", "ydd0, J of the model's step (CONSISTENT, or True) or of the instantaneous system "
     "(eq. 12; INSTANTANEOUS, or False); the tokens when plant and model are PlanarRod records"),
    ("angle", "int", "1: the output has the link angle as a third component (tip_pose)"),
    ("node_m", "int", "output node of the model, 1..Nm"),
    ("node_p", "int", "output node of the plant, 1..Np"),
    ("out_sensed", "int", "index of the output node among the sensed nodes, -1 if not sensed"),
    ("sens_every", "int", "ticks per sensor sample"),
    ("log_every", "int", "ticks per recorded row"),
    ("sub", "int", "plant steps per tick"),
    ("has_lag", "int", "1: first-order actuator lag"),
    ("has_limit", "int", "1: torque limits"),
    ("alloc", "token", "input allocation (kernels.control.allocate): PINV (eq. 13), or BOUNDED for one-sided bounded "
     "inputs (tendons): the bounded allocation, inputs clamped to [lo, hi]"),
    ("noise_p", "int", "1: position noise"),
    ("noise_v", "int", "1: velocity noise"),
    ("Tc", "float", "control period, s"),
    ("dt", "float", "plant step, s"),
    ("cM", "float", "ROS2's gamma Tc (model step)"),
    ("cP", "float", "ROS2's gamma dt (plant step)"),
    ("beta", "float", "damping of the pseudo-inverse (eq. 13)"),
    ("Lp", "float", "observer position gain (eq. 16)"),
    ("Ld", "float", "observer velocity gain (eq. 16)"),
    ("pn", "float", "position noise standard deviation, m"),
    ("vn", "float", "velocity noise standard deviation, m/s"),
    ("decay", "float", "exp(-dt / lag) of the actuator lag"),
    ("bound", "float", "divergence bound on |theta_dot|, rad/s"),
    ("g1", "float", "outer-loop gain 1 (PD kp; sliding mode alpha)"),
    ("g2", "float", "outer-loop gain 2 (PD kd; sliding mode k)"),
    ("g3", "float", "outer-loop gain 3 (sliding mode c)"),
    ("sensed_p", "ints", "(k,) sensed plant node numbers"),
    ("sensed_m", "ints", "(k,) sensed model node numbers"),
    ("limit", "floats", "(m,) torque limits, or (0,)"),
    ("lo", "floats", "(m,) lower input bounds (tendons: T_min, N), or (0,)"),
    ("hi", "floats", "(m,) upper input bounds (tendons: T_max, N; inf: none), or (0,)"),
    ("loads", "floats", "(Np, w) the static loads on the plant (load rows: node force, link moment), or (0, w)"),
    ("d_t0", "floats", "(nd,) disturbance start times, s"),
    ("d_t1", "floats", "(nd,) disturbance end times, s"),
    ("d_node", "ints", "(nd,) 0-based plant node index into nodes 1..Np"),
    ("d_force", "floats", "(nd, w) disturbance load rows: force (d), N, and moment, N m"),
)
TickParams = namedtuple("TickParams", [name for name, _, _ in PARAMS])

#: the loop's state between ticks (arrays updated in place)
TickState = namedtuple("TickState", "theta theta_dot est est_dot u_applied z_pos z_vel y_meas y_dot_meas status")
#: the tick's scratch arrays (allocated once per engine)
TickWork = namedtuple("TickWork", "fac_p fac_m fac2_p fac2_m work_p work_m th1 w1 e_th1 e_w1 p_pl v_pl p_est v_est "
                      "g f_ext no_force no_u y_true e e_dot a s ydd0 J res u_cmd active alloc free")

_CONVERT = {
    "int": int,
    "float": float,
    "ints": lambda v: np.ascontiguousarray(v, dtype=np.int64),
    "floats": lambda v: np.ascontiguousarray(v, dtype=np.float64),
    "rod": lambda v: v,
    "offsets": lambda v: v,
    "token": lambda v: v,
}


def pack(**values) -> TickParams:
    """TickParams from keyword values, each converted to its declared type; every name must be given."""
    missing = [name for name, _, _ in PARAMS if name not in values]
    extra = sorted(set(values) - {name for name, _, _ in PARAMS})
    if missing or extra:
        raise TypeError(f"pack: missing {missing}, unknown {extra}")
    return TickParams(**{name: _CONVERT[kind](values[name]) for name, kind, _ in PARAMS})


@dataclass
class Plan:
    """Everything fixed for one run (from ``exp.resolved``); see the module docstring."""

    exp: Any
    n_ticks: int
    Tc: float
    log_every: int
    sens_every: int
    m: int  # outputs
    nu: int  # inputs
    k: int
    d: int  # node coordinates
    kind: str  # the rod kind
    sensed_model: np.ndarray  # (k,) model node numbers 1..Nm
    sensed_plant: np.ndarray  # (k,) plant node numbers 1..Np
    noise_per_sample: int  # normal draws per sensor sample
    params: TickParams
    layout: Layout
    law: Any = None  # the outer law called per tick (a Python class without a compiled form), else None
    profile: Any = None  # the open-loop torque profile (rodrun.profiles, resolved to m actuators)
    lengths: dict = field(default_factory=dict)

    @property
    def bound(self) -> float:
        return self.params.bound

    def run_info(self, name: str, spec_yaml: str) -> RunInfo:
        return _run_info(self.exp, self.kind, self.m, self.nu, self.sensed_plant, self.sensed_model, name, spec_yaml)

    def recorded_ticks(self, n0: int, n1: int) -> int:
        """Number of ticks n in [n0, n1) with n % log_every == 0."""
        e = self.log_every
        return (n1 + e - 1) // e - (n0 + e - 1) // e

    def engine(self, compiled: bool = True) -> "Engine":
        return Engine(self, compiled)


def prepare(exp) -> Plan:
    """The fixed part of a run of a validated Experiment (see the module docstring)."""
    res = exp.resolved
    plant, model = res.plant, res.model
    ctrl, sens = exp.controller, exp.sensors
    if exp.sim.method not in METHOD_CODES:
        raise ParameterError(f"sim.method: {exp.sim.method!r} is a validation integrator (rodrun.integrate), not "
                             f"one of the closed loop's: {', '.join(METHOD_CODES)}")
    rec_p = kernel_record(plant, res.tendons_plant, res.drive_plant)  # drives: the inputs are pulls, m
    rec_m = kernel_record(model, res.tendons_model, res.drive_model)
    kind, d = KINDS[type(rec_p)]
    width = uncompiled(rod_load_width)(rec_p)
    if kind == "spatial":  # the output is a node's position (m = 3); no tip angle
        node_m, node_p, with_angle, m = res.output_node_model, res.output_node_plant, False, 3
    else:
        out_model = OutputMap(model, res.output_node_model, ctrl.output.m == 3)
        out_plant = OutputMap(plant, res.output_node_plant, out_model.with_angle)
        node_m, node_p, with_angle, m = out_model.node, out_plant.node, out_model.with_angle, out_model.m
    nu = res.m  # inputs: the tendons, else the point moments
    sensed_model = np.array(res.sensed_model, dtype=np.int64)
    sensed_plant = np.array(res.sensed_plant, dtype=np.int64)
    k = len(sensed_model)
    hits = np.flatnonzero(sensed_model == node_m)
    out_sensed = int(hits[0]) if hits.size else -1
    nd = len(exp.disturbances)
    pn, vn = float(sens.position_noise), float(sens.velocity_noise)
    per = (d * k if pn else 0) + (d * k if vn else 0)
    if out_sensed < 0:
        per += (d if pn else 0) + (d if vn else 0)
    open_loop = getattr(ctrl, "kind", "task_space") == "open_loop"  # issue 14: u from a torque profile
    outer = None if open_loop else ctrl.outer
    law = None
    if open_loop:
        code = OPEN_LOOP
    elif type(outer) in (PD, SlidingMode):  # the compiled laws (subclasses may override law: the hook)
        code = OUTER_CODES[outer.kind]
    else:
        code, law = HOOK, outer
        if getattr(outer, "law", None) is None:
            raise TypeError(f"no outer-loop law: {type(outer).__name__} has no law(e, e_dot, r_ddot) method")
    gains = (0.0, 0.0, 0.0)
    if isinstance(outer, SlidingMode):
        gains = (outer.alpha, outer.k, outer.c)
    elif isinstance(outer, PD):
        gains = (outer.kp, outer.kd, 0.0)
    lengths = field_lengths(_run_info(exp, kind, m, nu, sensed_plant, sensed_model))
    layout = Layout(lengths)
    Tc, dt, lag = res.control_dt, exp.sim.dt, ctrl.actuator_lag
    base_loads = _base_loads(res.loads, plant.N, width)
    consistent = not open_loop and ctrl.linearization == "consistent"
    method, consistent = METHOD_CODES[exp.sim.method], bool(consistent)
    if type(rec_p) is PlanarRod and type(rec_m) is PlanarRod:  # compile only the chosen branches (kernels.rods)
        method, consistent = (ROS2, EULER)[method], CONSISTENT if consistent else INSTANTANEOUS
    params = pack(
        plant=rec_p, model=rec_m, rec=layout.offsets(),
        method=method, outer=code,
        smooth=SMOOTHING_CODES[outer.smoothing] if isinstance(outer, SlidingMode) else 0,
        consistent=consistent, angle=with_angle,
        node_m=node_m, node_p=node_p, out_sensed=out_sensed, sens_every=res.sensor_every,
        log_every=exp.log.every, sub=res.substeps, has_lag=lag is not None, has_limit=res.torque_limit is not None,
        noise_p=pn != 0.0, noise_v=vn != 0.0,
        Tc=Tc, dt=dt, cM=_GAMMA * Tc, cP=_GAMMA * dt,  # ROS2's c = gamma h (integrate._Ros2Step)
        beta=getattr(ctrl, "beta", 0.0), Lp=exp.observer.Lp, Ld=exp.observer.Ld, pn=pn, vn=vn,
        decay=np.exp(-dt / lag) if lag is not None else 0.0, bound=exp.sim.divergence_bound,
        g1=gains[0], g2=gains[1], g3=gains[2], sensed_p=sensed_plant, sensed_m=sensed_model,
        limit=np.empty(0) if res.torque_limit is None else res.torque_limit,
        alloc=BOUNDED if res.tendons_model is not None and res.drive_model is None else PINV,  # pulls: unclamped
        lo=np.empty(0) if res.tendons_model is None else res.tendons_model.limits[:, 0],
        hi=np.empty(0) if res.tendons_model is None else res.tendons_model.limits[:, 1],
        loads=base_loads,
        d_t0=np.array([x.t_start for x in exp.disturbances], float).reshape(nd),
        d_t1=np.array([x.t_end for x in exp.disturbances], float).reshape(nd),
        d_node=np.array([node - 1 for node in res.disturbance_nodes], np.int64).reshape(nd),
        d_force=np.array([_disturbance_row(x, d, width) for x in exp.disturbances], float).reshape(nd, width),
    )
    return Plan(exp=exp, n_ticks=res.n_ticks, Tc=Tc, log_every=exp.log.every, sens_every=res.sensor_every, m=m,
                nu=nu, k=k, d=d, kind=kind, sensed_model=sensed_model, sensed_plant=sensed_plant,
                noise_per_sample=per, params=params, layout=layout, law=law,
                profile=getattr(res, "torque_profile", None) if open_loop else None, lengths=lengths)


def _run_info(exp, kind, m, nu, sensed_plant, sensed_model, name: str = "", spec_yaml: str = "") -> RunInfo:
    res = exp.resolved
    plant, model = res.plant, res.model
    if kind == "spatial":
        base = tuple(float(v) for v in plant.base_position)
        acts_p = tuple(int(lk) for lk, _ in plant.actuators)
        acts_m = tuple(int(lk) for lk, _ in model.actuators)
    else:
        base, acts_p, acts_m = plant.base, plant.actuators, model.actuators
    return RunInfo(
        name=name, seed=exp.seed, N_plant=plant.N, N_model=model.N, L_plant=plant.L, L_model=model.L, base=base,
        actuators_plant=acts_p, actuators_model=acts_m, sensed_nodes_plant=tuple(int(i) for i in sensed_plant),
        sensed_nodes_model=tuple(int(i) for i in sensed_model), output=exp.controller.output.kind, m=m,
        dt=exp.sim.dt, control_dt=res.control_dt, duration=exp.sim.duration, method=exp.sim.method,
        spec_yaml=spec_yaml, kind=kind, n_u=None if nu == m else nu)


def _base_loads(loads, N: int, width: int) -> np.ndarray:
    """The spec's static loads on the plant as load rows (N, width), or (0, width) when there are none."""
    if loads is None:
        return np.zeros((0, width))
    f, lm = loads
    d = f.shape[1]
    out = np.zeros((N, width))
    out[:, :d] = f
    out[:, d:] = np.asarray(lm, float).reshape(N, width - d)
    return out if np.any(out != 0) else np.zeros((0, width))


def _disturbance_row(x, d: int, width: int) -> np.ndarray:
    """A disturbance's load row: its force (d) and its moment (planar scalar, spatial 3; 0 when absent)."""
    row = np.zeros(width)
    row[:d] = x.force
    moment = getattr(x, "moment", None)
    if moment is not None:
        row[d:] = moment
    return row


def _state(plan: Plan) -> TickState:
    """The initial state: the rods' q, v (planar theta, theta_dot; spatial quaternions (4N,), body rates (3N,))."""
    res = plan.exp.resolved
    m, nu, k, d = plan.m, plan.nu, plan.k, plan.d
    return TickState(np.array(res.plant_theta0, float), np.array(res.plant_theta_dot0, float),
                     np.array(res.observer_theta0, float), np.array(res.observer_theta_dot0, float), np.zeros(nu),
                     np.zeros((k, d)), np.zeros((k, d)), np.zeros(m), np.zeros(m), np.zeros(5, np.int64))


def _work(P: TickParams, S: TickState, m: int, nu: int, d: int, width: int) -> TickWork:
    """Scratch of one engine: m outputs, nu inputs, d node coordinates, load rows of width."""
    pl, mo = P.plant, P.model
    Np, Nm = pl.node_mass.shape[0], mo.node_mass.shape[0]
    return TickWork(
        rod_factor(pl), rod_factor(mo), rod_factor(pl), rod_factor(mo),
        np.empty(uncompiled(rod_work_size)(pl, nu)), np.empty(uncompiled(rod_work_size)(mo, nu)),
        np.empty_like(S.theta), np.empty_like(S.theta_dot), np.empty_like(S.est), np.empty_like(S.est_dot),
        np.empty((Np + 1, d)), np.empty((Np + 1, d)), np.empty((Nm + 1, d)), np.empty((Nm + 1, d)),
        np.zeros((Nm, width)), np.zeros((Np, width)), np.empty((0, width)), np.empty(0),
        np.empty(m), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros((m, nu)),
        np.empty(m), np.zeros(nu), np.zeros(nu, np.int8), np.empty(alloc_work_size(nu)), np.empty(nu, np.int64))


# ------------------------------------------------------------------ the tick
@jit_noref
def sense(P, S, W, n, i, ref, noise, noise_row):
    """Tick n (row i of ref (T, 3, m) and of the block), up to the outer law: the plant's nodes, the sensor
    sample (every sens_every ticks), the measured and true outputs, e = y - r and e_dot; returns the next
    noise row."""
    d = W.p_pl.shape[1]
    k = P.sensed_p.shape[0]
    m = W.e.shape[0]
    rod_geometry(P.plant, S.theta, W.fac_p)  # kept in fac_p for the plant's first sub-step (mode 1)
    rod_positions(P.plant, W.fac_p, W.p_pl)
    node_p = P.node_p
    if n % P.sens_every == 0:
        rod_velocities(P.plant, W.fac_p, S.theta_dot, W.v_pl)
        noise_p, noise_v, pn, vn = P.noise_p != 0, P.noise_v != 0, P.pn, P.vn
        q = 0
        for j in range(k):
            for c in range(d):
                x = W.p_pl[P.sensed_p[j], c]
                S.z_pos[j, c] = x + pn * noise[noise_row, q + d * j + c] if noise_p else x
        if noise_p:
            q += d * k
        for j in range(k):
            for c in range(d):
                x = W.v_pl[P.sensed_p[j], c]
                S.z_vel[j, c] = x + vn * noise[noise_row, q + d * j + c] if noise_v else x
        if noise_v:
            q += d * k
        if P.out_sensed >= 0:
            for c in range(d):
                S.y_meas[c] = S.z_pos[P.out_sensed, c]
                S.y_dot_meas[c] = S.z_vel[P.out_sensed, c]
        else:
            for c in range(d):
                x = W.p_pl[node_p, c]
                S.y_meas[c] = x + pn * noise[noise_row, q + c] if noise_p else x
            if noise_p:
                q += d
            for c in range(d):
                x = W.v_pl[node_p, c]
                S.y_dot_meas[c] = x + vn * noise[noise_row, q + c] if noise_v else x
        if P.angle != 0:
            S.y_meas[d], S.y_dot_meas[d] = rod_angle(P.plant, S.theta, S.theta_dot, node_p)
        if noise_p or noise_v:
            noise_row += 1
    for c in range(d):
        W.y_true[c] = W.p_pl[node_p, c]
    if P.angle != 0:
        W.y_true[d] = rod_angle(P.plant, S.theta, S.theta_dot, node_p)[0]
    for c in range(m):
        W.e[c] = S.y_meas[c] - ref[i, 0, c]
        W.e_dot[c] = S.y_dot_meas[c] - ref[i, 1, c]
    return noise_row


@jit_inline
def _fail(S, i, rows, code, info):
    S.status[S_TICKS] = i + 1
    S.status[S_ROWS] = rows
    S.status[S_CODE] = code
    S.status[S_INFO] = info


@jit_noref
def act(P, S, W, n, i, ref, u_profile, t_out, out, rows):
    """Tick n after the outer law (W.a, W.s set): linearization (eq. 12), damped pseudo-inverse (eq. 13),
    limits, the record row, the observer step, the plant's sub-steps, the divergence check. Returns the
    rows written so far; a failure is left in S.status (code != 0, ticks = i + 1)."""
    mo, pl = P.model, P.plant
    m = W.u_cmd.shape[0]  # inputs
    my = W.a.shape[0]  # outputs
    width = W.f_ext.shape[1]  # a load row: node force, link moment
    Tc = P.Tc
    have = False
    if P.outer == OPEN_LOOP:  # u from a profile on the tick grid; no outer loop, no linearization
        for c in range(m):
            W.u_cmd[c] = u_profile[i, c]
        for r in range(my):
            W.a[r] = 0.0
            W.s[r] = 0.0
            W.ydd0[r] = 0.0
            for c in range(m):
                W.J[r, c] = 0.0
        rod_geometry(mo, S.est, W.fac_m)
    else:
        if is_consistent(P.consistent):  # the model's free step of Tc: its factor is shared with the observer step
            info = rod_step(mo, P.method, W.fac_m, 0, S.est, S.est_dot, Tc, P.cM, W.no_u, W.no_force, W.e_th1,
                            W.e_w1, W.work_m, W.fac2_m)
            if info != 0:
                _fail(S, i, rows, SINGULAR, info)
                return rows
            have = True
        info = rod_output_map(mo, P.method, P.consistent, W.fac_m, S.est, S.est_dot, W.e_th1, W.e_w1, Tc,
                              P.cM, P.node_m, P.angle != 0, W.ydd0, W.J, W.work_m)
        if info != 0:
            _fail(S, i, rows, SINGULAR, info)
            return rows
        for r in range(my):
            W.res[r] = W.a[r] - W.ydd0[r]
        # eq. (13), or for one-sided inputs min |J u - res|^2 + beta |u - T_min|^2, T_min <= u <= T_max
        allocate(P.alloc, W.J, W.res, P.lo, P.hi, P.beta, W.u_cmd, W.active, W.alloc, W.free)
    if bounded_inputs(P.alloc):  # the plant never receives a tension outside the limits (never negative)
        for c in range(m):
            x = W.u_cmd[c]
            if x < P.lo[c]:  # a profile below T_min (the allocation itself stays inside)
                W.u_cmd[c] = P.lo[c]
            elif x > P.hi[c]:
                W.u_cmd[c] = P.hi[c]
            W.active[c] = -1 if W.u_cmd[c] <= P.lo[c] else (1 if W.u_cmd[c] >= P.hi[c] else 0)
    elif P.has_limit != 0:
        for c in range(m):
            x = W.u_cmd[c]
            W.u_cmd[c] = min(max(x, -P.limit[c]), P.limit[c])
            W.active[c] = -1 if x < -P.limit[c] else (1 if x > P.limit[c] else 0)
    # fac_m holds the estimate's geometry (from the step or the factorization of the linearization)
    rod_positions(mo, W.fac_m, W.p_est)
    if n % P.log_every == 0:
        _record(P.rec, P.plant, S, W, ref, i, n * Tc, P.has_lag != 0, t_out, out, rows)
        rows += 1
    # --- observer: one model step driven by u and the virtual forces (eq. 16)
    rod_velocities(mo, W.fac_m, S.est_dot, W.v_est)
    observer_forces(P.sensed_m, W.p_est, W.v_est, S.z_pos, S.z_vel, P.Lp, P.Ld, W.g)
    info = rod_step(mo, P.method, W.fac_m, 2 if have else 1, S.est, S.est_dot, Tc, P.cM, W.u_cmd, W.g, W.e_th1,
                    W.e_w1, W.work_m, W.fac2_m)
    if info != 0:
        _fail(S, i, rows, SINGULAR, info)
        return rows
    for j in range(S.est.shape[0]):
        S.est[j] = W.e_th1[j]
    for j in range(S.est_dot.shape[0]):
        S.est_dot[j] = W.e_w1[j]
    # --- plant: sub steps with u held (ZOH), optional first-order actuator lag, disturbances
    t = n * Tc
    nd = P.d_t0.shape[0]
    for jj in range(P.sub):
        tj = t + jj * P.dt
        for c in range(m):
            if P.has_lag != 0:
                S.u_applied[c] = W.u_cmd[c] + (S.u_applied[c] - W.u_cmd[c]) * P.decay
            else:
                S.u_applied[c] = W.u_cmd[c]
        active = P.loads.shape[0] > 0  # static loads throughout, disturbances over their windows
        if active:  # loops, not f_ext[:, :] = loads (a broadcast compiles its shape check's message)
            for j in range(P.loads.shape[0]):
                for c in range(width):
                    W.f_ext[j, c] = P.loads[j, c]
        for q in range(nd):
            if P.d_t0[q] <= tj and tj < P.d_t1[q]:
                if not active:
                    for j in range(W.f_ext.shape[0]):
                        for c in range(width):
                            W.f_ext[j, c] = 0.0
                    active = True
                for c in range(width):
                    W.f_ext[P.d_node[q], c] += P.d_force[q, c]
        info = rod_step(pl, P.method, W.fac_p, 1 if jj == 0 else 0, S.theta, S.theta_dot, P.dt, P.cP, S.u_applied,
                        W.f_ext if active else W.no_force, W.th1, W.w1, W.work_p, W.fac2_p)
        if info != 0:
            _fail(S, i, rows, SINGULAR, info)
            return rows
        for j in range(S.theta.shape[0]):
            S.theta[j] = W.th1[j]
        for j in range(S.theta_dot.shape[0]):
            S.theta_dot[j] = W.w1[j]
        S.status[S_STEPS] += 1
    # NaN fails every comparison
    ok = True
    for j in range(S.theta_dot.shape[0]):
        if not abs(S.theta_dot[j]) <= P.bound:
            ok = False
    for j in range(S.est_dot.shape[0]):
        if not abs(S.est_dot[j]) <= P.bound:
            ok = False
    if not ok:
        _fail(S, i, rows, DIVERGED, 0)
    return rows


@jit_inline
def _copy(out, row, o, x):
    for j in range(x.shape[0]):
        out[row, o + j] = x[j]


@jit_inline
def _copy_col(out, row, o, x, c):
    for j in range(x.shape[0]):
        out[row, o + j] = x[j, c]


@jit_inline
def _copy_rows(out, row, o, x):
    n = x.shape[1]
    for j in range(x.shape[0]):
        for c in range(n):
            out[row, o + n * j + c] = x[j, c]


@jit_noref
def _record(L, pl, S, W, ref, i, t, has_lag, t_out, out, row):
    """Row `row` of the block: every field of the channel table at its offset (L: RecordOffsets; the
    rod kind's state fields: planar theta, theta_dot; spatial quat, omega and the nodes' z). /control u:
    the input the plant pl sees (rod_applied: a displacement drive's tensions at the plant's state)."""
    t_out[row] = t
    if W.p_pl.shape[1] == 2:
        _copy(out, row, L.plant_theta, S.theta)
        _copy(out, row, L.plant_theta_dot, S.theta_dot)
        _copy(out, row, L.estimate_theta, S.est)
        _copy(out, row, L.estimate_theta_dot, S.est_dot)
    else:
        _copy(out, row, L.plant_quat, S.theta)
        _copy(out, row, L.plant_omega, S.theta_dot)
        _copy(out, row, L.estimate_quat, S.est)
        _copy(out, row, L.estimate_omega, S.est_dot)
        _copy_col(out, row, L.plant_z, W.p_pl, 2)
        _copy_col(out, row, L.estimate_z, W.p_est, 2)
    _copy_col(out, row, L.plant_x, W.p_pl, 0)
    _copy_col(out, row, L.plant_y, W.p_pl, 1)
    _copy_col(out, row, L.estimate_x, W.p_est, 0)
    _copy_col(out, row, L.estimate_y, W.p_est, 1)
    _copy_rows(out, row, L.sensors_position, S.z_pos)
    _copy_rows(out, row, L.sensors_velocity, S.z_vel)
    for c in range(W.a.shape[0]):
        out[row, L.reference_r + c] = ref[i, 0, c]
        out[row, L.reference_r_dot + c] = ref[i, 1, c]
        out[row, L.reference_r_ddot + c] = ref[i, 2, c]
        out[row, L.output_y + c] = S.y_meas[c]
        out[row, L.output_y_dot + c] = S.y_dot_meas[c]
        out[row, L.output_y_true + c] = W.y_true[c]
        out[row, L.output_error + c] = W.y_true[c] - ref[i, 0, c]
        out[row, L.control_a + c] = W.a[c]
        out[row, L.control_s + c] = W.s[c]
        out[row, L.control_ydd0 + c] = W.ydd0[c]
    for c in range(W.u_cmd.shape[0]):
        out[row, L.control_u + c] = S.u_applied[c] if has_lag else W.u_cmd[c]
        out[row, L.control_u_cmd + c] = W.u_cmd[c]
        out[row, L.control_active + c] = W.active[c]
    rod_applied(pl, S.theta, out[row, L.control_u : L.control_u + W.u_cmd.shape[0]])
    _copy_rows(out, row, L.control_J, W.J)


@jit
def advance_ticks(n0, n1, P, S, W, ref, noise, u_profile, t_out, out):
    """Control ticks n0..n1-1 of the closed loop (module docstring), in place on the state S.

    ref (n1-n0, 3, m): r, r_dot, r_ddot on the tick grid; noise (sensor samples in the block, draws):
    standard normal draws; u_profile (n1-n0, m): the inputs of an open-loop tick, else empty. Writes the
    recorded ticks' rows into out (rows, W) and their times into t_out. S.status: [ticks run, rows, code
    (0 ok, 1 diverged, 2 singular solve), solver info, plant steps (in: so far)].
    """
    rows = 0
    noise_row = 0
    for n in range(n0, n1):
        i = n - n0
        noise_row = sense(P, S, W, n, i, ref, noise, noise_row)
        if P.outer >= 0:
            outer_law(P.outer, P.smooth, P.g1, P.g2, P.g3, W.e, W.e_dot, ref, i, W.a, W.s)
        rows = act(P, S, W, n, i, ref, u_profile, t_out, out, rows)
        if S.status[S_CODE] != 0:
            return
    S.status[S_TICKS] = n1 - n0
    S.status[S_ROWS] = rows


@jit
def hook_sense(P, S, W, n, i, ref, noise, noise_row):
    """sense, called from Python (the per-tick hook of a Python outer law)."""
    return sense(P, S, W, n, i, ref, noise, noise_row)


@jit
def hook_act(P, S, W, n, i, ref, u_profile, t_out, out, rows):
    """act, called from Python (the per-tick hook of a Python outer law)."""
    return act(P, S, W, n, i, ref, u_profile, t_out, out, rows)


@dataclass
class Advance:
    """What one engine call did: ticks run, rows written, and how it stopped."""

    ticks: int
    rows: int
    status: str = "running"  # or "diverged"
    message: str = ""
    t_end: float | None = None  # s, when diverged


class Engine:
    """advance_ticks over blocks (compiled, or the same functions uncompiled): the reference and the
    profile sampled on the block's tick grid, the noise pre-drawn; a Python outer law per tick."""

    def __init__(self, plan: Plan, compiled: bool = True):
        self.plan = plan
        self.compiled = compiled
        P = plan.params
        self.state = _state(plan)
        self.work = _work(P, self.state, plan.m, plan.nu, plan.d, uncompiled(rod_load_width)(P.plant))
        self.rng = np.random.default_rng(plan.exp.seed)
        self.reference = plan.exp.resolved.reference
        fns = (advance_ticks, hook_sense, hook_act)
        self._advance, self._sense, self._act = fns if compiled else tuple(uncompiled(f) for f in fns)
        self._no_profile = np.empty((0, plan.nu))
        if compiled:  # an empty call: loads (or compiles) the machine code now, before the run's clock starts
            self.advance(0, 0, np.empty(1), np.empty((1, plan.layout.width)))

    @property
    def steps(self) -> int:
        return int(self.state.status[S_STEPS])

    def advance(self, n0: int, n1: int, t_out: np.ndarray, out: np.ndarray) -> Advance:
        p, S = self.plan, self.state
        tn = np.arange(n0, n1) * p.Tc  # the tick grid, t_n = n Tc
        ref = np.empty((n1 - n0, 3, p.m))
        if self.reference is not None:
            r, r_dot, r_ddot = self.reference.evaluate_many(tn)
            ref[:, 0], ref[:, 1], ref[:, 2] = r, r_dot, r_ddot
        else:
            ref[:] = np.nan  # an open-loop run without a reference logs r (and the error) as NaN
        u_profile = self._no_profile
        if p.profile is not None:
            u_profile = np.ascontiguousarray(p.profile.sample(tn), dtype=np.float64).reshape(n1 - n0, p.nu)
        e = p.sens_every
        n_samples = (n1 + e - 1) // e - (n0 + e - 1) // e
        noise = self.rng.standard_normal((n_samples, p.noise_per_sample)) if p.noise_per_sample else np.empty((0, 0))
        st = S.status
        st[S_TICKS] = st[S_ROWS] = st[S_CODE] = st[S_INFO] = 0
        if p.law is None:
            self._advance(n0, n1, p.params, S, self.work, ref, noise, u_profile, t_out, out)
        else:
            self._hooked(n0, n1, ref, noise, u_profile, t_out, out)
        ticks, rows, code = int(st[S_TICKS]), int(st[S_ROWS]), int(st[S_CODE])
        if code == OK:
            return Advance(ticks, rows)
        t = (n0 + ticks - 1) * p.Tc  # ticks counts the failed/diverged tick too
        if code == DIVERGED:
            rate = "theta_dot" if p.kind == "planar" else "omega"  # the link rates: angles' or body angular velocities
            return Advance(ticks, rows, "diverged",
                           f"state left the bound |{rate}| <= {p.bound:g} rad/s at t = {t + p.Tc:.6g} s", t + p.Tc)
        return Advance(ticks - 1, rows, "diverged",
                       f"numerical failure at t = {t:.6g} s: {_singular(int(st[S_INFO]))}", t)

    def _hooked(self, n0, n1, ref, noise, u_profile, t_out, out):
        """The tick with a Python outer law between sense and act (compiled or not, as the engine)."""
        P, S, W, law = self.plan.params, self.state, self.work, self.plan.law
        rows = noise_row = 0
        for n in range(n0, n1):
            i = n - n0
            noise_row = self._sense(P, S, W, n, i, ref, noise, noise_row)
            a, s = law.law(W.e.copy(), W.e_dot.copy(), ref[i, 2].copy())
            W.a[:], W.s[:] = a, s
            rows = self._act(P, S, W, n, i, ref, u_profile, t_out, out, rows)
            if S.status[S_CODE] != 0:
                return
        S.status[S_TICKS] = n1 - n0
        S.status[S_ROWS] = rows
