"""Metric spread of one spec under round-off, per S-shape branch: how baselines/*.json are derived.

    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6
    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6 --write baselines/circle.json

Round-off variants (what may differ between machines, BLAS/numba/numpy versions and solver rewrites
of equal exactness): the base run, a repeat (must be identical), model.base.theta moved by +-1..4 ulp
(2.2e-16 .. 8.9e-16 rad) and RODRUN_NO_JIT=1 (the kernels as plain Python: other operation order).
Each run is put on its S-shape branch (``shape_branch``: the sign of the mid-arc point's offset from
the base-to-tip chord, averaged over the metrics window); the circle task has two steady branches and
the perturbations land on either.

The rule (printed, and written into the baseline's "rule"):
  * per branch, the reference value is the midpoint of the round-off variants' range, and h the half-range;
  * rel_tol = 3 max_branch(h / |ref|), rounded up to one significant digit, at least 1e-3 (10x the
    1e-4 reproduction of the checked-in value on another machine, 2.5x the NO_JIT difference);
    settle_time gets abs_tol = 3 max_branch(h), rounded up, at least 10 control periods (it is where the
    error last crosses the threshold, a single sample time);
  * status, steps, window_samples exact; sim_time 1e-9 s; torque_peak, torque_peak_time (start-up
    transient), wall_time, realtime_factor (machine) not checked.
Method variants (sim.method=euler, sim.dt halved) and the regression probes (controller.outer.alpha=30,
controller.outer.k=60 for sliding mode; kp=1200, kd=60 for PD) are printed against the reference of the branch they land on, not covered.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from rodrun.metrics import NUMERIC_METRICS, UNCHECKED_METRICS, metrics_from_run, validate_baseline
from rodrun.sim import simulate
from rodrun.spec import dump_resolved, load_spec

ULPS = (1, -1, 2, -2, 3, -3, 4, -4)
PROBES = {  # method variants, then regression probes (about -25 % of one gain) per outer-loop kind
    "euler": ["sim.method=euler"],
    "dt_half": ["sim.dt=5e-05"],
}
GAIN_PROBES = {
    "sliding_mode": {"alpha30": ["controller.outer.alpha=30"], "k60": ["controller.outer.k=60"]},
    "pd": {"kp1200": ["controller.outer.kp=1200"], "kd60": ["controller.outer.kd=60"]},
}
REL_FLOOR = 1e-3
SAFETY = 3.0
SETTLE_FLOOR_PERIODS = 10
CONTINUOUS = [m for m in NUMERIC_METRICS if m not in UNCHECKED_METRICS
              and m not in ("sim_time", "steps", "window_samples")]
RULE = ("round-off rule (benchmarks/baseline_variation.py): per S-shape branch the value is the midpoint of the "
        "range over the round-off variants (base, repeat, model.base.theta +-1..4 ulp, RODRUN_NO_JIT=1); rel_tol = "
        f"{SAFETY:g} x the largest relative half-range over the branches, rounded up to one digit, at least "
        f"{REL_FLOOR:g}; settle_time abs_tol = {SAFETY:g} x its largest half-range, at least "
        f"{SETTLE_FLOOR_PERIODS} control periods; status, steps, window_samples exact; sim_time 1e-9 s; "
        "torque_peak(_time), wall_time, realtime_factor not checked (start-up transient, machine)")


def ulp_theta(theta: float, k: int) -> float:
    for _ in range(abs(k)):
        theta = float(np.nextafter(theta, math.inf if k > 0 else -math.inf))
    return theta


def run(spec_path: str, overrides: list[str]) -> dict:
    exp = load_spec(spec_path, overrides)
    return metrics_from_run(simulate(exp, name=exp.name, spec_yaml=dump_resolved(exp)))


def run_no_jit(spec_path: str, overrides: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "rodrun", "sim", spec_path, "--out", str(Path(tmp) / "run"), "-q"]
        for o in overrides:
            cmd += ["--set", o]
        subprocess.run(cmd, check=True, env={**os.environ, "RODRUN_NO_JIT": "1"}, stdout=subprocess.DEVNULL)
        return json.loads((Path(tmp) / "run" / "metrics.json").read_text())


def round_up(x: float) -> float:
    """x rounded up to one significant digit (0 stays 0)."""
    if x <= 0:
        return 0.0
    e = math.floor(math.log10(x))
    return float(f"{math.ceil(x / 10**e - 1e-9) * 10**e:.1g}")


def pct(v: float | None, ref: float | None) -> str:
    if v is None or ref is None:
        return "-" if v is None and ref is None else f"{v!r}"
    if ref == 0:
        return "0" if v == 0 else f"{v:+.3g}"
    return f"{(v - ref) / abs(ref) * 100:+.3g}%"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--write", metavar="BASELINE.json", help="write the baseline with the derived tolerances")
    ap.add_argument("--no-jit", action=argparse.BooleanOptionalAction, default=True,
                    help="include the RODRUN_NO_JIT=1 variant (default on)")
    args = ap.parse_args()
    exp = load_spec(args.spec, args.overrides)
    theta0 = float(exp.model.base.theta)
    variants: dict[str, list[str]] = {"base": [], "repeat": []}
    for k in ULPS:
        variants[f"theta{k:+d}ulp"] = [f"model.base.theta={ulp_theta(theta0, k)!r}"]
    results: dict[str, dict] = {}
    for name, extra in variants.items():
        results[name] = run(args.spec, args.overrides + extra)
        print(f"  ran {name}: {results[name]['shape_branch']}", file=sys.stderr, flush=True)
    if args.no_jit:
        results["no_jit"] = run_no_jit(args.spec, args.overrides)
        print(f"  ran no_jit: {results['no_jit']['shape_branch']}", file=sys.stderr, flush=True)
    probes = {}
    for name, extra in {**PROBES, **GAIN_PROBES.get(exp.controller.outer.kind, {})}.items():
        probes[name] = run(args.spec, args.overrides + extra)
        print(f"  ran {name}: {probes[name]['shape_branch']}", file=sys.stderr, flush=True)

    assert results["repeat"] == {**results["base"], "wall_time": results["repeat"]["wall_time"],
                                 "realtime_factor": results["repeat"]["realtime_factor"]}, "repeat differs"
    branches: dict[str, list[str]] = {}
    for name, m in results.items():
        branches.setdefault(str(m["shape_branch"]), []).append(name)

    ref: dict[str, dict[str, float | None]] = {b: {} for b in branches}
    half: dict[str, dict[str, float]] = {b: {} for b in branches}
    skipped: dict[str, str] = {}
    for key in CONTINUOUS:
        for b, names in branches.items():
            vals = [results[n].get(key) for n in names]
            if all(v is None for v in vals):
                ref[b][key], half[b][key] = None, 0.0
            elif any(v is None for v in vals):
                skipped[key] = f"null in some round-off variants of branch {b}"
            else:
                lo, hi = min(vals), max(vals)
                ref[b][key], half[b][key] = (lo + hi) / 2, (hi - lo) / 2

    # -- table: every variant against the reference of its branch
    names = list(results) + list(probes)
    print(f"branches: " + "; ".join(f"{b}: {', '.join(n)}" for b, n in branches.items()))
    print(f"{'metric':<22}{'branch ref':>14}" + "".join(f"{n[:11]:>12}" for n in names))
    for key in CONTINUOUS:
        for b in branches:
            row = f"{key:<22}{b + ' ' + ('-' if ref[b].get(key) is None else f'{ref[b][key]:.5g}'):>14}"
            for n in names:
                m = results.get(n) or probes[n]
                row += f"{(pct(m.get(key), ref[b].get(key)) if str(m['shape_branch']) == b else ''):>12}"
            print(row)
    print("status: " + ", ".join(f"{n} {(results.get(n) or probes[n])['status']}" for n in names))
    print("branch: " + ", ".join(f"{n} {(results.get(n) or probes[n])['shape_branch']}" for n in names))

    # -- tolerances by the rule
    control_dt = float(exp.resolved.control_dt)
    entries: dict[str, dict] = {"status": {"value": results["base"]["status"],
                                           "why": "must match exactly: every round-off variant " + results["base"]["status"]}}
    print("\nderived tolerances:")
    for key in CONTINUOUS:
        if key in skipped:
            print(f"  {key}: not checked ({skipped[key]})")
            continue
        values = {b: ref[b][key] for b in branches}
        spread = ", ".join(
            f"{b} +-{half[b][key] / abs(ref[b][key]) * 100:.2g} % ({len(branches[b])} runs)" if ref[b][key] else
            f"{b} {'exactly 0' if ref[b][key] == 0 and half[b][key] == 0 else 'null'} ({len(branches[b])} runs)"
            for b in branches)
        probe_txt = ", ".join(f"{n} {pct(p.get(key), ref.get(str(p['shape_branch']), {}).get(key))} on "
                              f"{p['shape_branch']}" for n, p in probes.items() if str(p["shape_branch"]) in ref)
        if all(v is None for v in values.values()):
            entry = {"values": values, "abs_tol": 0.0, "rel_tol": 0.0, "why": f"null in every round-off variant ({spread})"}
        elif key == "settle_time":
            h = max(half[b][key] for b in branches)
            tol = max(round_up(SAFETY * h), SETTLE_FLOOR_PERIODS * control_dt)
            entry = {"values": values, "abs_tol": tol, "rel_tol": 0.0,
                     "why": f"round-off half-range {spread}; abs_tol = max({SAFETY:g} x {h:.3g} s rounded up, "
                            f"{SETTLE_FLOOR_PERIODS} control periods); method variants and probes: {probe_txt}"}
        elif all(v == 0 for v in values.values()) and all(half[b][key] == 0 for b in branches):
            entry = {"values": values, "abs_tol": 0.0, "rel_tol": 0.0,
                     "why": f"exactly 0 in every round-off variant ({spread}), e.g. PD logs s as zeros"}
        else:
            r = max(half[b][key] / abs(ref[b][key]) for b in branches if ref[b][key])
            rel = max(round_up(SAFETY * r), REL_FLOOR)
            entry = {"values": values, "abs_tol": 0.0, "rel_tol": rel,
                     "why": f"round-off half-range {spread}; rel_tol = max({SAFETY:g} x {r:.2g} rounded up, "
                            f"{REL_FLOOR:g}); method variants and probes: {probe_txt}"}
        entries[key] = entry
        print(f"  {key}: abs_tol {entry['abs_tol']:g}, rel_tol {entry['rel_tol']:g}  ({entry['why']})")
    base = results["base"]
    entries["steps"] = {"value": base["steps"], "abs_tol": 0, "rel_tol": 0.0, "why": "exact: sim.duration / sim.dt plant steps"}
    entries["window_samples"] = {"value": base["window_samples"], "abs_tol": 0, "rel_tol": 0.0,
                                 "why": "exact: the logged samples in the metrics window"}
    entries["sim_time"] = {"value": base["sim_time"], "abs_tol": 1e-9, "rel_tol": 0.0,
                           "why": "the run must reach sim.duration; 1e-9 s absorbs the summation of the step"}
    for key in ("tip_error_rms", "torque_max"):
        if key in entries and entries[key]["rel_tol"] >= 0.1:
            print(f"WARNING: {key} rel_tol {entries[key]['rel_tol']} cannot catch a 10 % change", file=sys.stderr)
    if args.write:
        data = {
            "spec": args.spec,
            "set": list(args.overrides),
            "note": (f"{args.spec} with {' '.join(args.overrides) or 'no overrides'}; written by "
                     f"python benchmarks/baseline_variation.py {args.spec} "
                     + " ".join(f"--set {o}" for o in args.overrides) + f" --write {args.write}. "
                     "Branches: " + "; ".join(f"{b} ({', '.join(n)})" for b, n in branches.items())),
            "rule": RULE,
            "branches": {b: f"midpoint of the round-off variants {', '.join(n)}" for b, n in branches.items()},
            "metrics": entries,
        }
        validate_baseline(data, args.write)
        Path(args.write).write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
