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
from .experiment import Experiment
from .integrate import get_integrator, kkt_output_map
from .model import KKTFactor, node_positions, node_velocities
from .outputs import OutputMap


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
    above bound, or a singular solve), or when stop() is true
    (status "interrupted"). Never raises for numerical failure of the run.
    """
    res = exp.resolved  # derived values and every check: computed once, when exp was built
    plant, model = res.plant, res.model
    ctrl, obs, sens = exp.controller, exp.observer, exp.sensors
    integ = get_integrator(exp.sim.method)
    n_ticks, sub, Tc, sens_every = res.n_ticks, res.substeps, res.control_dt, res.sensor_every
    dt, log_every, bound = exp.sim.dt, exp.log.every, exp.sim.divergence_bound
    reference = res.reference
    out_model = OutputMap(model, res.output_node_model, ctrl.output.m == 3)
    m = out_model.m
    out_plant = OutputMap(plant, res.output_node_plant, out_model.with_angle)
    sensed_model = np.array(res.sensed_model, dtype=int)
    sensed_plant = np.array(res.sensed_plant, dtype=int)
    limit = None if res.torque_limit is None else np.asarray(res.torque_limit, float)
    lag = ctrl.actuator_lag
    out_sensed = np.flatnonzero(sensed_model == out_model.node)
    consistent = ctrl.linearization == "consistent"

    theta, theta_dot = np.array(res.plant_theta0), np.array(res.plant_theta_dot0)
    est, est_dot = np.array(res.observer_theta0), np.array(res.observer_theta_dot0)
    rng = np.random.default_rng(exp.seed)
    k = len(sensed_model)

    info = RunInfo(
        name=name, seed=exp.seed, N_plant=plant.N, N_model=model.N, L_plant=plant.L, L_model=model.L,
        base=plant.base, actuators_plant=plant.actuators, actuators_model=model.actuators,
        sensed_nodes_plant=tuple(int(i) for i in sensed_plant), sensed_nodes_model=tuple(int(i) for i in sensed_model),
        output=ctrl.output.kind, m=m, dt=dt, control_dt=Tc, duration=exp.sim.duration, method=exp.sim.method,
        spec_yaml=spec_yaml,
    )
    n_rec = (n_ticks + log_every - 1) // log_every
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
    dist = [(d.t_start, d.t_end, node - 1, np.asarray(d.force, float))
            for d, node in zip(exp.disturbances, res.disturbance_nodes)]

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
                r, r_dot, r_ddot = reference.evaluate(t)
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
                if n % log_every == 0:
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
                    tj = t + j * dt
                    if lag is not None:
                        u_applied = u_cmd + (u_applied - u_cmd) * np.exp(-dt / lag)
                    else:
                        u_applied = u_cmd
                    f_ext = None
                    for t0, t1, node, force in dist:
                        if t0 <= tj < t1:
                            if f_ext is None:
                                f_ext = np.zeros((plant.N, 2))
                            f_ext[node] += force
                    theta, theta_dot = integ.begin(plant, theta, theta_dot, dt).advance(u_applied, f_ext)
                    steps += 1
                # NaN fails every comparison, so one reduction per state catches non-finite values too
                if not (np.abs(theta_dot).max() <= bound and np.abs(est_dot).max() <= bound):
                    status = "diverged"
                    message = f"state left the bound |theta_dot| <= {bound:g} rad/s at t = {t + Tc:.6g} s"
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
