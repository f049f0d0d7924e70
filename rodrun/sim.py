"""simulate(): the only place where plant, sensors, observer, controller and sinks meet.

Closed loop of the paper's Fig. 2, sampled-data form:

    every control tick t_n (period Tc = 1/rate_hz, or the plant step dt):
        z_n      = sensors(plant) + noise                 (sample-and-hold at the sensor rate)
        y_n      = measured output; e = y - r, e_dot
        a, s     = outer loop (eq. 14 or 15)
        ydd0, J  = linearization at the estimate (eq. 12; instantaneous, or
                   of the model's own step of size Tc: integrator-consistent)
        u_cmd    = damped pseudo-inverse (eq. 13), then torque limits
        estimate <- one model step of Tc driven by u_cmd + observer forces (eq. 16)
        plant    <- Tc/dt plant steps with u held (zero-order hold), actuator lag,
                   disturbances

The observer is driven by the commanded (limited) torque: an actuator lag is
plant dynamics the model does not know, like the parameter mismatch. The
measured output is the sensor reading of the output node when it is sensed,
else a reading of it with the same noise model (tip angle, for tip_pose: noiseless).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from .channels import CHANNELS, RunEnd, RunInfo, SimResult, Sink
from .control import damped_pseudo_inverse, observer_forces, outer_loop
from .errors import ParameterError
from .experiment import Arc, Experiment, Explicit, InitialCondition, Straight
from .integrate import check_step, get_integrator, kkt_output_map
from .model import KKTFactor, RodParams, node_positions, node_velocities
from .outputs import OutputMap


def initial_state(rod: RodParams, ic: InitialCondition, where: str) -> tuple[np.ndarray, np.ndarray]:
    """(theta (N,), theta_dot (N,)) of an initial condition."""
    N, theta0 = rod.N, rod.base[2]
    if isinstance(ic, Straight):
        return np.full(N, theta0), np.zeros(N)
    if isinstance(ic, Arc):
        frac = np.arange(N) / max(N - 1, 1)
        theta = theta0 + float(ic.tip_angle) * frac
        rate = np.zeros(N) if ic.theta_dot is None else _vector(ic.theta_dot, N, f"{where}.theta_dot")
        return theta, rate
    if isinstance(ic, Explicit):
        theta = _vector(ic.theta, N, f"{where}.theta")
        rate = np.zeros(N) if ic.theta_dot is None else _vector(ic.theta_dot, N, f"{where}.theta_dot")
        return theta, rate
    raise ParameterError(f"{where}: unknown initial condition {ic!r}")


def _vector(values, n: int, where: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).ravel()
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ParameterError(f"{where} must be {n} finite numbers, got {len(v)}")
    return v


def map_node(node: int, n_from: int, n_to: int) -> int:
    """Node at the same arc-length fraction on a rod with n_to links (0..n_to)."""
    return int(min(max(round(node * n_to / n_from), 0), n_to))


def _ticks(exp: Experiment) -> tuple[int, int, float]:
    """(number of control ticks, plant steps per tick, control period)."""
    n_steps = check_step(exp.dt, exp.duration)
    rate = exp.controller.rate_hz
    if rate is None:
        return n_steps, 1, exp.dt
    if not np.isfinite(rate) or rate <= 0:
        raise ParameterError(f"controller.rate_hz must be > 0 Hz or null, got {rate!r}")
    sub = (1.0 / rate) / exp.dt
    if abs(sub - round(sub)) > 1e-6 * sub or round(sub) < 1:
        raise ParameterError(
            f"controller.rate_hz = {rate!r} Hz: the control period must be a whole number of plant steps dt = {exp.dt!r} s"
        )
    sub = int(round(sub))
    return n_steps // sub, sub, sub * exp.dt


def simulate(
    exp: Experiment,
    sinks: Sequence[Sink] = (),
    *,
    name: str = "run",
    spec_yaml: str = "",
    stop: Callable[[], bool] | None = None,
) -> SimResult:
    """Run the closed loop of one experiment; stream samples to sinks; return everything recorded.

    Returns when the run completes, diverges (non-finite state, |theta_dot|
    above exp.divergence_bound, or a singular solve), or when stop() is true
    (status "interrupted"). Never raises for numerical failure of the run.
    """
    plant, model = exp.plant, exp.model
    ctrl, obs, sens = exp.controller, exp.observer, exp.sensors
    integ = get_integrator(exp.method)
    n_ticks, sub, Tc = _ticks(exp)
    if exp.log_every < 1 or int(exp.log_every) != exp.log_every:
        raise ParameterError(f"log.every must be an integer >= 1, got {exp.log_every!r}")
    out_model = OutputMap.build(model, ctrl.output)
    m = out_model.m
    if plant.m != m:
        raise ParameterError(f"plant.actuators: the plant has {plant.m} actuators, the model {m}")
    out_plant = OutputMap(plant, map_node(out_model.node, model.N, plant.N), out_model.with_angle)
    sensed_model = np.array(obs.sensed_nodes or (model.N,), dtype=int)
    if np.any(sensed_model < 1) or np.any(sensed_model > model.N) or len(set(sensed_model)) != len(sensed_model):
        raise ParameterError(f"observer.sensed_nodes must be distinct model nodes in 1..{model.N}, got {list(sensed_model)}")
    sensed_plant = np.array([map_node(i, model.N, plant.N) for i in sensed_model], dtype=int)
    limit = None
    if ctrl.torque_limit is not None:
        limit = np.broadcast_to(np.asarray(ctrl.torque_limit, float), (m,)).copy()
        if np.any(limit <= 0):
            raise ParameterError(f"controller.torque_limit must be > 0 N m, got {list(ctrl.torque_limit)}")
    lag = ctrl.actuator_lag
    if lag is not None and not lag > 0:
        raise ParameterError(f"controller.actuator_lag must be > 0 s or null, got {lag!r}")
    sens_every = 1
    if sens.rate_hz is not None:
        se = (1.0 / sens.rate_hz) / Tc
        if se < 1 - 1e-9 or abs(se - round(se)) > 1e-6 * se:
            raise ParameterError(
                f"sensors.rate_hz = {sens.rate_hz!r} Hz must divide the control rate {1 / Tc:g} Hz"
            )
        sens_every = int(round(se))
    out_sensed = np.flatnonzero(sensed_model == out_model.node)
    consistent = ctrl.linearization == "consistent"
    if ctrl.linearization not in ("consistent", "instantaneous"):
        raise ParameterError(f"controller.linearization: unknown form {ctrl.linearization!r}")

    theta, theta_dot = initial_state(plant, exp.plant_initial, "plant.initial")
    est, est_dot = initial_state(model, exp.observer_initial, "observer.initial")
    rng = np.random.default_rng(exp.seed)
    k = len(sensed_model)

    info = RunInfo(
        name=name, seed=exp.seed, N_plant=plant.N, N_model=model.N, L_plant=plant.L, L_model=model.L,
        base=plant.base, actuators_plant=plant.actuators, actuators_model=model.actuators,
        sensed_nodes_plant=tuple(int(i) for i in sensed_plant), sensed_nodes_model=tuple(int(i) for i in sensed_model),
        output=ctrl.output.kind, m=m, dt=exp.dt, control_dt=Tc, duration=exp.duration, method=exp.method,
        spec_yaml=spec_yaml,
    )
    n_rec = (n_ticks + exp.log_every - 1) // exp.log_every
    sizes = {
        "/plant": (plant.N, plant.N, plant.N + 1, plant.N + 1),
        "/estimate": (model.N, model.N, model.N + 1, model.N + 1),
        "/sensors": (2 * k, 2 * k),
        "/reference": (m, m, m),
        "/output": (m, m, m, m),
        "/control": (m, m, m, m, m, m * m),
    }
    store = {ch: {f: np.empty((n_rec, n)) for f, n in zip(CHANNELS[ch], sizes[ch])} for ch in CHANNELS}
    times = np.empty(n_rec)
    for snk in sinks:
        snk.start(info)

    # disturbances as (t0, t1, plant node index, force)
    dist = []
    for d in exp.disturbances:
        if not 1 <= d.node <= plant.N:
            raise ParameterError(f"disturbances.node must be a plant node in 1..{plant.N}, got {d.node!r}")
        dist.append((d.t_start, d.t_end, d.node - 1, np.asarray(d.force, float)))

    u_applied = np.zeros(m)
    z_pos = np.zeros((k, 2))
    z_vel = np.zeros((k, 2))
    y_meas = np.zeros(m)
    y_dot_meas = np.zeros(m)
    status, message, steps, rec = "completed", "", 0, 0
    wall0 = time.perf_counter()
    t = 0.0
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            for n in range(n_ticks):
                t = n * Tc
                if stop is not None and stop():
                    status, message = "interrupted", f"stopped at t = {t:.6g} s"
                    break
                # --- sensing (sample-and-hold at the sensor rate)
                p_pl = node_positions(plant, theta)
                if n % sens_every == 0:
                    v_pl = node_velocities(plant, theta, theta_dot)
                    z_pos = p_pl[sensed_plant] + sens.position_noise * rng.standard_normal((k, 2)) if sens.position_noise else p_pl[sensed_plant]
                    z_vel = v_pl[sensed_plant] + sens.velocity_noise * rng.standard_normal((k, 2)) if sens.velocity_noise else v_pl[sensed_plant]
                    y_true_now = p_pl[out_plant.node] if not out_model.with_angle else np.append(p_pl[out_plant.node], theta[out_plant.node - 1])
                    if out_sensed.size:
                        y_meas = z_pos[out_sensed[0]].copy()
                        y_dot_meas = z_vel[out_sensed[0]].copy()
                        if out_model.with_angle:
                            y_meas = np.append(y_meas, y_true_now[2])
                            y_dot_meas = np.append(y_dot_meas, theta_dot[out_plant.node - 1])
                    else:
                        y_meas = y_true_now + np.concatenate([sens.position_noise * rng.standard_normal(2), np.zeros(m - 2)]) if sens.position_noise else y_true_now
                        y_dot_meas = out_plant.velocity(theta, theta_dot)
                        if sens.velocity_noise:
                            y_dot_meas = y_dot_meas + np.concatenate([sens.velocity_noise * rng.standard_normal(2), np.zeros(m - 2)])
                y_true = p_pl[out_plant.node] if not out_model.with_angle else np.append(p_pl[out_plant.node], theta[out_plant.node - 1])
                r, r_dot, r_ddot = exp.reference.evaluate(t)
                # --- outer loop on the measured output
                a, s = outer_loop(ctrl.outer, y_meas - r, y_dot_meas - r_dot, r_ddot)
                # --- inner loop: feedback linearization at the estimate (eqs. 12-13)
                ctx = integ.begin(model, est, est_dot, Tc)
                if consistent:
                    ydd0, J = ctx.output_map(out_model)
                else:
                    ydd0, J = kkt_output_map(KKTFactor(model, est), model, est, est_dot, out_model, None, None)
                u_cmd = damped_pseudo_inverse(J, a - ydd0, ctrl.beta)
                if limit is not None:
                    u_cmd = np.clip(u_cmd, -limit, limit)
                # --- record the sample at t_n (u is what acts over [t_n, t_n + Tc))
                p_est = node_positions(model, est)
                if n % exp.log_every == 0:
                    sample = {
                        "/plant": {"theta": theta, "theta_dot": theta_dot, "x": p_pl[:, 0], "y": p_pl[:, 1]},
                        "/estimate": {"theta": est, "theta_dot": est_dot, "x": p_est[:, 0], "y": p_est[:, 1]},
                        "/sensors": {"position": z_pos.ravel(), "velocity": z_vel.ravel()},
                        "/reference": {"r": r, "r_dot": r_dot, "r_ddot": r_ddot},
                        "/output": {"y": y_meas, "y_dot": y_dot_meas, "y_true": y_true, "error": y_true - r},
                        "/control": {"u": u_applied if lag is not None else u_cmd, "u_cmd": u_cmd, "a": a, "s": s,
                                     "ydd0": ydd0, "J": J.ravel()},
                    }
                    times[rec] = t
                    for ch, fields in sample.items():
                        row = store[ch]
                        for f, v in fields.items():
                            row[f][rec] = v
                    rec += 1
                    for snk in sinks:
                        snk.write(t, sample)
                # --- observer: one model step driven by u and the virtual forces (eq. 16)
                v_est = node_velocities(model, est, est_dot)
                g = observer_forces(model.N, sensed_model, p_est, v_est, z_pos, z_vel, obs.Lp, obs.Ld)
                est, est_dot = ctx.advance(u_cmd, g)
                # --- plant: sub steps with u held (ZOH), optional first-order actuator lag
                for j in range(sub):
                    tj = t + j * exp.dt
                    if lag is not None:
                        u_applied = u_cmd + (u_applied - u_cmd) * np.exp(-exp.dt / lag)
                    else:
                        u_applied = u_cmd
                    f_ext = None
                    for t0, t1, node, force in dist:
                        if t0 <= tj < t1:
                            if f_ext is None:
                                f_ext = np.zeros((plant.N, 2))
                            f_ext[node] += force
                    theta, theta_dot = integ.begin(plant, theta, theta_dot, exp.dt).advance(u_applied, f_ext)
                    steps += 1
                # NaN fails every comparison, so one reduction per state catches non-finite values too
                if not (np.abs(theta_dot).max() <= exp.divergence_bound and np.abs(est_dot).max() <= exp.divergence_bound):
                    status = "diverged"
                    message = f"state left the bound |theta_dot| <= {exp.divergence_bound:g} rad/s at t = {t + Tc:.6g} s"
                    t += Tc
                    break
            else:
                t = n_ticks * Tc
    except (FloatingPointError, np.linalg.LinAlgError, ValueError) as err:
        # a ValueError is numerical only when the state went non-finite (LAPACK refuses NaN input);
        # otherwise it is a programming error and must not pass for a diverged run
        finite = all(np.all(np.isfinite(x)) for x in (theta, theta_dot, est, est_dot))
        if type(err) is ValueError and finite:  # (LinAlgError, a ValueError subclass, is numerical)
            raise
        status, message = "diverged", f"numerical failure at t = {t:.6g} s: {err}"
    wall = time.perf_counter() - wall0
    end = RunEnd(status=status, sim_time=t, wall_time=wall, steps=steps, message=message)
    channels = {ch: {"t": times[:rec].copy(), **{f: v[:rec] for f, v in fields.items()}} for ch, fields in store.items()}
    for snk in sinks:
        snk.finish(end)
    return SimResult(info=info, end=end, channels=channels)
