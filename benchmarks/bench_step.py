"""Time the numerical core per call, optionally against another checkout of rodrun in the same run.

    python benchmarks/bench_step.py [--sizes 20 40 160 640 2560] [--repeats 7] [--duration 0.2]
                                    [--compare-with DIR] [--clock wall|cpu] [--compile]

Prints, for each N, the time per call (wall clock, or process CPU time with --clock cpu) (median and min-max over --repeats) of

  acc      one acceleration solve from Python, rodrun.model.accelerations (eq. 11)
  ros2     one ROS2 step from Python, get_integrator("ros2").begin(...).advance(u)
  euler    one linearly-implicit Euler step from Python, the same for "euler"
  fixed    one ROS2 step inside integrate_fixed (1000 steps per call, divided by 1000)

and (d) the paper's circle closed loop, simulate(paper_experiment("circle", duration)),
wall time per control tick (one untimed warm-up run first).

--compare-with DIR runs the same measurements on the rodrun package found in DIR
(e.g. an older commit: ``git archive <commit> | tar -x -C /tmp/rodrun_old``), in a
subprocess with PYTHONPATH=DIR; the two are measured in alternating rounds, so a change
of the machine's load hits both alike. --compile measures, in fresh subprocesses,
numba's first compile (empty cache directory) and the start-up with the cache filled.
BLAS runs single-threaded unless OPENBLAS_NUM_THREADS is set.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


CLOCK = time.perf_counter  # --clock cpu: time.process_time


def per_call(fn, min_batch_s: float = 0.02) -> float:
    """Time per call (s) of one batch lasting >= min_batch_s."""
    n = 1
    while True:
        t0 = CLOCK()
        for _ in range(n):
            fn()
        dt = CLOCK() - t0
        if dt >= min_batch_s or n >= 1 << 16:
            return dt / n
        n *= 2


def one_round(sizes: list[int], duration: float) -> dict[str, float]:
    """One sample of every figure (s per call), keyed 'N:what' and 'loop'; imports rodrun from sys.path."""
    from rodrun.integrate import get_integrator, integrate_fixed
    from rodrun.model import RodParams, accelerations

    out = {}
    for N in sizes:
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
        for name, fn in calls.items():
            fn()
            out[f"{N}:{name}"] = per_call(fn)
        integrate_fixed(ros2, rod, theta, theta_dot, dt, 10 * dt, u=u)
        t0 = CLOCK()
        integrate_fixed(ros2, rod, theta, theta_dot, dt, 1000 * dt, u=u)
        out[f"{N}:fixed"] = (CLOCK() - t0) / 1000
    try:
        from rodrun.paper import paper_experiment
        from rodrun.sim import simulate

        simulate(paper_experiment("circle", duration=0.01))  # warm-up (compile, caches)
        t0 = CLOCK()
        res = simulate(paper_experiment("circle", duration=duration))
        out["loop"] = (CLOCK() - t0) / int(round(res.end.sim_time / res.info.control_dt))
    except Exception as err:  # another checkout may not have this API
        print(f"closed loop not measured: {type(err).__name__}: {err}", file=sys.stderr)
    return out


def worker_round(path: str | None, sizes, duration, clock: str) -> dict[str, float]:
    """one_round in this process (path None) or in a subprocess importing rodrun from path."""
    if path is None:
        return one_round(sizes, duration)
    env = dict(os.environ, PYTHONPATH=path)
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", "--sizes", *map(str, sizes), "--duration", str(duration),
           "--clock", clock]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if res.returncode != 0:
        raise SystemExit(f"worker for {path} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


_COMPILE_PROBE = r"""
import time
t0 = time.perf_counter()
import numpy as np
from rodrun.experiment import Output
from rodrun.integrate import get_integrator, integrate_fixed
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
    integrate_fixed(get_integrator(name), rod, th, w, 1e-4, 1e-3, u=u)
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


def stats(samples: list[float]) -> str:
    us = np.array(samples) * 1e6
    return f"{np.median(us):8.2f} [{us.min():7.2f}-{us.max():7.2f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 40, 160, 640, 2560])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--duration", type=float, default=0.2, help="closed-loop run length (s)")
    parser.add_argument("--compare-with", metavar="DIR", help="another rodrun checkout to time in the same run")
    parser.add_argument("--compile", action="store_true", help="also time numba's first compile and cached start-up")
    parser.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                        help="cpu: process CPU time, robust on a shared machine")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if args.clock == "wall" else time.process_time
    if args.worker:
        print(json.dumps(one_round(args.sizes, args.duration)))
        return

    if args.compile:
        for label, text in compile_figures():
            print(f"{label:28s} {text}")
        print()

    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    trees = {"this": here}
    if args.compare_with:
        trees["other"] = os.path.abspath(args.compare_with)
    samples: dict[str, dict[str, list[float]]] = {t: {} for t in trees}
    for _ in range(args.repeats):
        for label, path in trees.items():
            for key, value in worker_round(path, args.sizes, args.duration, args.clock).items():
                samples[label].setdefault(key, []).append(value)

    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {args.repeats} rounds, alternating;"
          f" clock={args.clock}")
    for label, path in trees.items():
        print(f"  {label}: {path}")
    print(f"{'CPU' if args.clock == 'cpu' else 'wall'} time per call (us): median [min-max]")
    head = f"{'N':>6} {'what':>6} {'this':>26}"
    if "other" in trees:
        head += f" {'other':>26} {'other/this':>10}"
    print(head)
    for key in samples["this"]:
        N, what = key.split(":") if ":" in key else ("", key)
        line = f"{N:>6} {what:>6} {stats(samples['this'][key]):>26}"
        if "other" in trees and key in samples["other"]:
            ratio = np.median(samples["other"][key]) / np.median(samples["this"][key])
            line += f" {stats(samples['other'][key]):>26} {ratio:>9.2f}x"
        print(line)
    if "loop" in samples["this"]:
        print(f"\nloop = paper circle closed loop, {args.duration:g} s: time per control tick"
              f" (real-time factor {1e-4 / np.median(samples['this']['loop']):.2f} for this)")


if __name__ == "__main__":
    main()
