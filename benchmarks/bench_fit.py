"""Cost of `rodrun fit`: a 3-parameter fit on 2 s of chirp data sampled at 1 kHz (issue 14).

The paper's rod (N = 20, sim.dt = 1e-4 s, ros2) with a plant at EI 0.12, BI 0.004,
rhoA 0.9 against a model at Table I's 0.14 / 0.003 / 0.8; a linear chirp 1 -> 30 Hz of
0.03 N m on the tip actuator (through the first two modes, 2.6 and 16 Hz), tip marker
with 0.1 mm Gaussian noise. Prints, over --repeats fits (min-max): the wall time, the
number of open-loop simulations and the simulated seconds they covered, the part spent
in finite-difference Jacobians; and, as the baseline measured in the same run, the wall
time of one 2 s open-loop simulation through rodrun.fit.simulate_markers and through a bare
begin/advance loop (the public plant path), so the fit's cost reads as "simulations x cost
of one".

    python benchmarks/bench_fit.py [--repeats 3] [--N 20] [--duration 2.0] [--rate 1000]
    python benchmarks/bench_fit.py --bias [--plant-N 60]   # the discretization bias (rodrun.fit.bias)

``--bias``: data from a finer plant (N = --plant-N) fitted with models of N = 20, 40, 80: the
offsets from the plant's values, the stderr, the bias estimate (against the continuum) and the
offset it predicts for that plant, bias (1 - N / N_plant).

Target: the fit under 30 s on this machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rodrun import fit as F
from rodrun.integrate import get_integrator
from rodrun.model import RodParams
from rodrun.profiles import Chirp


def begin_advance_loop(model, integ, th, w, t, u, dt):
    """The same simulation as rodrun.fit.simulate_markers through integ.begin().advance() directly."""
    rod = model.rod
    n_sub = F.step_counts(t, dt)
    for i in range(len(t) - 1):
        h = (t[i + 1] - t[i]) / n_sub[i]
        for _ in range(n_sub[i]):
            th, w = integ.begin(rod, th, w, h).advance(u[i])
    return th, w


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--N", type=int, default=20)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--method", default="ros2")
    ap.add_argument("--rate", type=float, default=1000.0, help="data sample rate, Hz (10000: a run log's ticks)")
    ap.add_argument("--bias", action="store_true", help="measure the discretization bias instead")
    ap.add_argument("--plant-N", type=int, default=60)
    args = ap.parse_args()
    if args.bias:
        return bias_study(args)
    import os

    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} (2-core machine shared by others)")
    N = args.N
    true = RodParams(EI=0.12, BI=0.004, rhoA=0.9, N=N, actuators=(N, N // 2))
    spec = RodParams(EI=0.14, BI=0.003, rhoA=0.8, N=N, actuators=(N, N // 2))
    t = np.round(np.arange(0.0, args.duration + 1e-12, 1.0 / args.rate), 12)
    chirp = Chirp(f0=1.0, f1=30.0, duration=args.duration, amplitude=[0.03, 0.0])
    data = F.open_loop_data(true, chirp, t, [F.Marker(str(N), node=N)], method=args.method, dt=args.dt,
                            noise=1e-4, rng=np.random.default_rng(0))
    params = F.parse_parameters("model.EI,model.BI,model.rhoA", spec, data)

    integ = get_integrator(args.method)
    model = F.ModelState(spec, np.ones(2), np.zeros(2))
    th0, w0 = np.full(N, spec.base[2]), np.zeros(N)
    F.simulate_markers(model, integ, th0, w0, t[:3], data.u[:3], data.markers, args.dt)  # compile / warm up
    one_fixed, one_loop = [], []
    for _ in range(args.repeats):
        w0_ = time.perf_counter()
        F.simulate_markers(model, integ, th0, w0, t, data.u, data.markers, args.dt)
        one_fixed.append(time.perf_counter() - w0_)
        w0_ = time.perf_counter()
        begin_advance_loop(model, integ, th0, w0, t, data.u, args.dt)
        one_loop.append(time.perf_counter() - w0_)

    walls, jac, results = [], [], []
    for _ in range(args.repeats):
        res = F.fit_model(spec, data, params, method=args.method, dt=args.dt)
        walls.append(res.wall_time)
        jac.append(res.jacobian_wall_time)
        results.append(res)
    res = results[-1]

    def span(v, unit="s"):
        if len(v) == 1:
            return f"{v[0]:.3g} {unit}"
        return f"median {float(np.median(v)):.3g} {unit} (min-max {min(v):.3g}-{max(v):.3g})"

    steps = int(F.step_counts(t, args.dt).sum())
    print(f"data: {args.duration:g} s at {args.rate:g} Hz ({len(t)} samples), tip marker, 0.1 mm noise; model N = {N}, "
          f"{args.method}, dt = {args.dt:g} s ({steps} steps per simulation)")
    print(f"one open-loop simulation ({args.duration:g} s simulated), over {args.repeats} repeats:")
    print(f"  rodrun.fit.simulate_markers:                    {span(one_fixed)}  "
          f"({1e6 * min(one_fixed) / steps:.1f} us/step)")
    print(f"  begin/advance loop:                             {span(one_loop)}  "
          f"({1e6 * min(one_loop) / steps:.1f} us/step)")
    print(f"fit of {', '.join(p.path for p in params)}, over {args.repeats} repeats:")
    print(f"  wall time {span(walls)} (target < 30 s); in Jacobians {span(jac)}")
    print(f"  {res.iterations} iterations, {res.function_evaluations} residual evaluations, "
          f"{res.counter.simulations} simulations, {res.counter.simulated_seconds:.4g} s simulated "
          f"({res.counter.steps} steps)")
    print(f"  wall / simulation {min(walls) / res.counter.simulations:.3g} s "
          f"(one simulation alone: {min(one_fixed):.3g} s)")
    print(f"  converged: {res.converged} ({res.message})")
    # accuracy of the forward-difference sensitivities (what rodrun.fit uses) at the optimum, against
    # central differences with a larger step (truncation ~ h^2 f'''/6, rounding ~ eps f / h)
    scale = np.array([p.scale for p in params])
    x = res.value / scale

    def markers(xv):
        m = F.apply_parameters(spec, params, xv * scale)
        return F.simulate_markers(m, integ, th0, w0, t, data.u, data.markers, args.dt)[0].ravel()

    f0 = markers(x)
    worst = 0.0
    for j in range(len(params)):
        e = np.zeros_like(x)
        e[j] = F.FD_STEP * max(1.0, abs(x[j]))
        fwd = (markers(x + e) - f0) / e[j]
        e[j] = 1e-5 * max(1.0, abs(x[j]))
        cen = (markers(x + e) - markers(x - e)) / (2 * e[j])
        worst = max(worst, float(np.linalg.norm(fwd - cen) / np.linalg.norm(cen)))
    print(f"  forward-difference Jacobian vs central differences (h = 1e-5): largest column error {worst:.2g} "
          f"(relative, 2-norm)")
    for p, v, s in zip(res.params, res.value, res.stderr):
        true_v = {"model.EI": 0.12, "model.BI": 0.004, "model.rhoA": 0.9}[p.path]
        print(f"  {p.path:<11} {v:.6g} +- {s:.2g}  (true {true_v:g}, error {(v - true_v) / s:+.2f} stderr)")


def bias_study(args) -> None:
    n_p = args.plant_N
    truth = np.array([0.12, 0.004, 0.9])
    plant = RodParams(EI=0.12, BI=0.004, rhoA=0.9, N=n_p, actuators=(n_p, n_p // 2))
    t = np.round(np.arange(0.0, args.duration + 1e-12, 1.0 / args.rate), 12)
    chirp = Chirp(f0=1.0, f1=30.0, duration=args.duration, amplitude=[0.03, 0.0])
    data = F.open_loop_data(plant, chirp, t, [F.Marker("@1.0", fraction=1.0)], method=args.method, dt=args.dt,
                            noise=1e-4, rng=np.random.default_rng(1))
    print(f"data: plant N = {n_p}, {args.duration:g} s chirp at {args.rate:g} Hz, tip, 0.1 mm noise; "
          f"values in % of the plant's (EI, BI, rhoA)")
    for N in (20, 40, 80):
        spec = RodParams(EI=0.14, BI=0.003, rhoA=0.8, N=N, actuators=(N, N // 2))
        w0 = time.perf_counter()
        res = F.fit_model(spec, data, F.parse_parameters("model.EI,model.BI,model.rhoA", spec, data),
                          method=args.method, dt=args.dt)
        wall = time.perf_counter() - w0
        d = res.discretization
        pct = lambda v: " ".join(f"{x:+6.2f}" for x in 100 * v / truth)  # noqa: E731
        print(f"  N = {N:3d}: offset {pct(res.value - truth)}  stderr {pct(res.stderr)}  bias {pct(d.bias)}  "
              f"predicted offset {pct(d.bias * (1 - N / n_p))}  ({res.counter.simulations} simulations, "
              f"{d.simulations} at N = {d.finer_N}; {wall:.3g} s)")


if __name__ == "__main__":
    main()
