"""Time the numerical core: compiled kernels (rodrun.kernels) vs the numpy/LAPACK reference path.

    python benchmarks/bench_step.py [--sizes 20 40 160 640 2560] [--repeats 7] [--duration 0.2] [--compile]

Prints the median wall time per call of

  (a) acc     one acceleration solve, rodrun.model.accelerations (rhs + assembly + LU + solve)
  (b) ros2    one ROS2 step, integrate.Ros2().begin(...).advance(u) (two factorizations)
  (c) euler   one linearly-implicit Euler step, begin(...).advance(u) (one factorization)

for each N, on both paths (kernels.ENABLED toggled in-process), and

  (d) the paper's circle closed loop, simulate(paper_experiment("circle", duration)),
      wall time per control tick on both paths (one untimed warm-up run first).

--compile also measures, in fresh subprocesses, numba's first compile of every kernel
(empty cache directory) and the same start-up with the cache filled.
BLAS runs single-threaded unless OPENBLAS_NUM_THREADS is set.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from rodrun import kernels  # noqa: E402
from rodrun.integrate import get_integrator  # noqa: E402
from rodrun.model import RodParams, accelerations  # noqa: E402


def median_time(fn, repeats: int, min_batch_s: float = 0.02) -> float:
    """Median over `repeats` batches of the per-call wall time (s); batch size adapts to >= min_batch_s."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 >= min_batch_s or n >= 1 << 16:
            break
        n *= 2
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        samples.append((time.perf_counter() - t0) / n)
    return float(np.median(samples))


def on_path(jit: bool, fn):
    saved = kernels.ENABLED
    kernels.ENABLED = jit
    try:
        return fn()
    finally:
        kernels.ENABLED = saved


def step_figures(N: int, repeats: int) -> dict[str, dict[bool, float]]:
    rod = RodParams(N=N, actuators=(N, max(N // 2, 1)))
    theta = rod.base[2] + 0.5 * np.arange(N) / max(N - 1, 1)
    theta_dot = np.linspace(-1.0, 1.0, N)
    u = np.array([0.02, -0.03])
    ros2, euler = get_integrator("ros2"), get_integrator("euler")
    dt = 1e-4
    calls = {
        "acc": lambda: accelerations(rod, theta, theta_dot, u),
        "ros2": lambda: ros2.begin(rod, theta, theta_dot, dt).advance(u),
        "euler": lambda: euler.begin(rod, theta, theta_dot, dt).advance(u),
    }
    return {name: {jit: on_path(jit, lambda: median_time(fn, repeats)) for jit in (True, False)}
            for name, fn in calls.items()}


def closed_loop(duration: float) -> dict[bool, tuple[float, int, str]]:
    from rodrun.paper import paper_experiment
    from rodrun.sim import simulate

    out = {}
    for jit in (True, False):
        def run():
            simulate(paper_experiment("circle", duration=min(duration, 0.01)))  # warm-up (compile, caches)
            t0 = time.perf_counter()
            res = simulate(paper_experiment("circle", duration=duration))
            ticks = int(round(res.end.sim_time / res.info.control_dt))
            return (time.perf_counter() - t0) / ticks, ticks, res.end.status

        out[jit] = on_path(jit, run)
    return out


_COMPILE_PROBE = r"""
import time
t0 = time.perf_counter()
import numpy as np
from rodrun.experiment import Output
from rodrun.integrate import get_integrator
from rodrun.model import RodParams, KKTFactor, accelerations, kkt_rhs, mass_times, stiffness_times, node_positions, node_velocities
from rodrun.outputs import OutputMap
t1 = time.perf_counter()
rod = RodParams()
th = rod.base[2] + 0.5 * np.arange(rod.N) / (rod.N - 1); w = np.ones(rod.N); u = np.array([0.01, 0.02])
fac = KKTFactor(rod, th, 1e-4); fac.solve(np.ones(5 * rod.N)); fac.solve(np.ones((5 * rod.N, 3)))
accelerations(rod, th, w, u); kkt_rhs(rod, th, w, u); mass_times(rod, th, w); stiffness_times(rod, w, 2.0)
node_positions(rod, th); node_velocities(rod, th, w)
om = OutputMap.build(rod, Output(kind="tip_position"))
for name in ("ros2", "euler"):
    ctx = get_integrator(name).begin(rod, th, w, 1e-4); ctx.output_map(om); ctx.advance(u)
t2 = time.perf_counter()
print(f"{t1 - t0:.2f} {t2 - t1:.2f} {time.process_time():.2f}")
"""


def compile_figures() -> list[tuple[str, str]]:
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("first compile (empty cache)", "cached"):
            res = subprocess.run([sys.executable, "-c", _COMPILE_PROBE], env=env, capture_output=True, text=True)
            if res.returncode != 0:
                raise SystemExit(res.stderr)
            imp, first_calls, cpu = res.stdout.split()
            rows.append((label, f"import {imp} s, first calls of every kernel {first_calls} s (process CPU {cpu} s)"))
    return rows


def fmt_us(seconds: float) -> str:
    return f"{seconds * 1e6:10.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 160, 640, 2560])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--duration", type=float, default=0.2, help="closed-loop run length (s)")
    parser.add_argument("--compile", action="store_true", help="also time numba's first compile and cached start-up")
    args = parser.parse_args()
    if not kernels.ENABLED:
        raise SystemExit("rodrun.kernels is disabled (numba missing or RODRUN_NO_JIT set): nothing to compare")

    if args.compile:
        for label, text in compile_figures():
            print(f"{label:28s} {text}")
        print()

    print("median wall time per call (us); speed-up = reference / jit")
    print(f"{'N':>6} {'what':>6} {'jit':>10} {'reference':>10} {'speed-up':>9}")
    for N in args.sizes:
        figs = step_figures(N, args.repeats)
        for name, t in figs.items():
            print(f"{N:>6} {name:>6} {fmt_us(t[True])} {fmt_us(t[False])} {t[False] / t[True]:>8.1f}x")

    loop = closed_loop(args.duration)
    print(f"\npaper circle closed loop, {args.duration:g} s ({loop[True][1]} ticks): wall time per tick (us)")
    for jit, label in ((True, "jit"), (False, "reference")):
        per_tick, ticks, status = loop[jit]
        print(f"{label:>10} {fmt_us(per_tick)}   ({status})")
    print(f"{'speed-up':>10} {loop[False][0] / loop[True][0]:10.1f}x")


if __name__ == "__main__":
    main()
