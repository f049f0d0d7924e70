"""Metric spread of one spec over run-to-run and method-to-method variants (how the baseline
tolerances in baselines/*.json were chosen: about twice the dt-halving change, see each "why").

    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6

Prints, per variant (repeat, euler, dt halved, instantaneous linearization), each checked metric
and its change against the base run.
"""

from __future__ import annotations

import argparse

from rodrun.metrics import metrics_from_run
from rodrun.sim import simulate
from rodrun.spec import dump_resolved, load_spec

VARIANTS = {
    "base": [],
    "repeat": [],
    "euler": ["sim.method=euler"],
    "dt_half": ["sim.dt=5e-5"],
    "instantaneous": ["controller.linearization=instantaneous"],
}
METRICS = ("tip_error_rms", "tip_error_max", "settle_time", "torque_rms", "torque_max", "torque_rate_rms",
           "estimation_error_rms", "sliding_rms", "torque_peak")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    results = {}
    for name, extra in VARIANTS.items():
        spec = load_spec(args.spec, args.overrides + extra)
        res = simulate(spec, name=spec.name, spec_yaml=dump_resolved(spec))
        results[name] = metrics_from_run(res)
    base = results["base"]
    print(f"{'metric':<22}" + "".join(f"{v:>16}" for v in VARIANTS))
    for key in METRICS:
        row = f"{key:<22}"
        for name in VARIANTS:
            v, b = results[name].get(key), base.get(key)
            if v is None or b is None:
                row += f"{'-':>16}"
            elif name == "base":
                row += f"{v:16.6g}"
            else:
                row += f"{(v - b) / b * 100 if b else v - b:+15.3g}%"
        print(row)
    print("status: " + ", ".join(f"{n} {r['status']}" for n, r in results.items()))


if __name__ == "__main__":
    main()
