"""Closed-loop cost and the lowest control rate that still tracks (issue 4).

    python benchmarks/bench_closed_loop.py [--rates 10000 5000 2500 2000 1000]

(1) wall time and real-time factor of the paper's 2 s circle at N = 20
    (continuous-time control, dt = 1e-4, default integrator and linearization);
(2) the circle with zero-order-hold control at each rate: tip error RMS/max
    over [0.3, 2] s against the bounds (RMS <= 0.5 mm, max <= 1 mm);
(3) the paper's instantaneous linearization vs the integrator-consistent one
    for model N = 20 and 40 (--forms), with the torque peak of each.
"""

from __future__ import annotations

import argparse

import numpy as np

from rodrun.paper import paper_experiment
from rodrun.sim import simulate


def errors(res, t0=0.3):
    t = res.channels["/output"]["t"]
    e = np.linalg.norm(res.channels["/output"]["error"], axis=1)[t >= t0]
    if e.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def row(label, res):
    rms, mx = errors(res)
    ok = res.end.status == "completed" and rms <= 0.5e-3 and mx <= 1e-3
    umax = float(np.abs(res.channels["/control"]["u"]).max()) if len(res.channels["/control"]["t"]) else float("nan")
    print(f"{label:<34} {res.end.status:>10} {rms * 1e3:9.3f} {mx * 1e3:9.3f} {umax:9.1f} "
          f"{res.end.wall_time:8.2f} {res.end.sim_time / res.end.wall_time:6.2f}  {'meets' if ok else 'fails'}")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # rates must give a whole number of plant steps (dt = 1e-4 s): 10 kHz / k
    ap.add_argument("--rates", type=float, nargs="+", default=[10000 / k for k in (1, 2, 4, 5, 6, 7, 8, 10)])
    ap.add_argument("--forms", action="store_true", help="also compare the linearization forms at N = 20, 40")
    ap.add_argument("--duration", type=float, default=2.0)
    args = ap.parse_args()
    print(f"{'run':<34} {'status':>10} {'RMS mm':>9} {'max mm':>9} {'|u|max':>9} {'wall s':>8} {'RTF':>6}")
    row("circle N=20 continuous (paper)", simulate(paper_experiment("circle", duration=args.duration)))
    lowest = None
    for rate in sorted(args.rates, reverse=True):
        res = simulate(paper_experiment("circle", duration=args.duration, rate_hz=rate))
        if row(f"circle N=20 ZOH {rate:g} Hz", res):
            lowest = rate
    print(f"lowest ZOH control rate meeting the bounds: {lowest if lowest else 'none'} Hz")
    if args.forms:
        for N in (20, 40):
            for form in ("consistent", "instantaneous"):
                row(f"circle N={N} {form}", simulate(paper_experiment("circle", N=N, duration=args.duration, linearization=form)))


if __name__ == "__main__":
    main()
