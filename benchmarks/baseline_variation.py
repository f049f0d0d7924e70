"""Metric spread of one spec under round-off, per S-shape branch: how baselines/*.json are derived.

    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6
    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6 --write baselines/circle.json
    python benchmarks/baseline_variation.py --regenerate      # every baselines/*.json, each from its own spec and set

Round-off variants (what may differ between machines, BLAS/numba/numpy versions and solver rewrites
of equal exactness): the base run, a repeat (must be identical), ``model.base.theta`` and
``plant.scale.density`` each moved by -8..+8 ulp (one at a time), and RODRUN_NO_JIT=1 (the kernels
as plain Python; ~40x slower, so only at the points --no-jit-points names). Each run is put on its
S-shape branch (``shape_branch``: the sign of the mid-arc point's offset from the base-to-tip chord,
averaged over the metrics window); the circle task has two steady branches and the perturbations
land on either.

The rule (rodrun.metrics.baselines.TOLERANCE_RULE, printed and written into the baseline's "rule"):
per branch the value is the midpoint of the round-off variants' range and h its half-range; then
rel_tol = max(SAFETY x max over branches of h / |value|, REL_FLOOR), rounded up to one digit
(settle_time: abs_tol = max(SAFETY x max h, 10 control periods), rounded up); status, steps and
window_samples exact, sim_time 1e-9 s; torque_peak(_time), wall_time, realtime_factor not checked.
The regression probes (controller.outer.k=70, controller.outer.alpha=30, plant.scale.stiffness=0.855
for sliding mode; kp, kd -25 % for PD) and method variants (euler, dt/2) are then checked against
the derived baseline and the table says which metrics catch them.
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

from rodrun.metrics import (NUMERIC_METRICS, REL_FLOOR, SAFETY, SETTLE_FLOOR_PERIODS, TOLERANCE_RULE,
                            UNCHECKED_METRICS, check, comparability_of, metrics_from_run, round_up,
                            validate_baseline)
from rodrun.safeio import write_atomically
from rodrun.sim import simulate
from rodrun.spec import dump_resolved, load_spec

ROOT = Path(__file__).resolve().parents[1]
ULPS = tuple(k for i in range(1, 9) for k in (i, -i))  # +-1..8 ulp
PERTURBED = ("model.base.theta", "plant.scale.density")  # each moved alone
PROBES = {  # method variants (not round-off: printed, not covered)
    "euler": ["sim.method=euler"],
    "dt_half": ["sim.dt=5e-05"],
}
GAIN_PROBES = {  # what a user would call a change: the check must catch each
    "sliding_mode": {"k70": ["controller.outer.k=70"], "alpha30": ["controller.outer.alpha=30"],
                     "stiff0.855": ["plant.scale.stiffness=0.855"]},
    "pd": {"kp1200": ["controller.outer.kp=1200"], "kd60": ["controller.outer.kd=60"],
           "stiff0.855": ["plant.scale.stiffness=0.855"]},
}
CONTINUOUS = [m for m in NUMERIC_METRICS if m not in UNCHECKED_METRICS
              and m not in ("sim_time", "steps", "window_samples")]
RULE = TOLERANCE_RULE


def ulp_step(x: float, k: int) -> float:
    """x moved by k units in the last place (k < 0: down)."""
    for _ in range(abs(k)):
        x = float(np.nextafter(x, math.inf if k > 0 else -math.inf))
    return x


def field_value(exp, dotted: str) -> float:
    obj = exp
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return float(obj)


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


def pct(v: float | None, ref: float | None) -> str:
    if v is None or ref is None:
        return "-" if v is None and ref is None else f"{v!r}"
    if ref == 0:
        return "0" if v == 0 else f"{v:+.3g}"
    return f"{(v - ref) / abs(ref) * 100:+.3g}%"


def short_name(dotted: str) -> str:
    return dotted.rsplit(".", 1)[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--write", metavar="BASELINE.json", help="write the baseline with the derived tolerances")
    ap.add_argument("--regenerate", action="store_true", help="re-derive every baselines/*.json from the spec "
                    "and set it names (run from the repository root)")
    ap.add_argument("--ulps", type=int, default=8, help="perturb by -ULPS..+ULPS ulp (default 8)")
    ap.add_argument("--no-jit-points", default="base,theta+1ulp,theta-1ulp,density+1ulp,density-1ulp",
                    help="variants also run with RODRUN_NO_JIT=1 (comma-separated; '' for none)")
    args = ap.parse_args()
    if args.regenerate:
        for path in sorted((ROOT / "baselines").glob("*.json")):
            data = json.loads(path.read_text())
            print(f"== {path.name}: {data['spec']} {' '.join(data.get('set', []))}", flush=True)
            derive(data["spec"], list(data.get("set", [])), str(path.relative_to(ROOT)), args.ulps, args.no_jit_points)
        return
    if not spec:
        ap.error("give a SPEC, or --regenerate")
    derive(spec, overrides, write, args.ulps, args.no_jit_points)


def derive(spec: str, overrides: list[str], write: str | None, ulps: int, no_jit_points: str) -> None:
    exp = load_spec(spec, overrides)
    variants: dict[str, list[str]] = {"base": [], "repeat": []}
    for dotted in PERTURBED:
        x0 = field_value(exp, dotted)
        for k in (k for k in ULPS if abs(k) <= ulps):
            variants[f"{short_name(dotted)}{k:+d}ulp"] = [f"{dotted}={ulp_step(x0, k)!r}"]
    results: dict[str, dict] = {}
    for name, extra in variants.items():
        results[name] = run(spec, overrides + extra)
        print(f"  ran {name}: {results[name]['shape_branch']}", file=sys.stderr, flush=True)
    for name in filter(None, no_jit_points.split(",")):
        results[f"nojit:{name}"] = run_no_jit(spec, overrides + variants[name])
        print(f"  ran nojit:{name}: {results[f'nojit:{name}']['shape_branch']}", file=sys.stderr, flush=True)
    probes = {}
    for name, extra in {**PROBES, **GAIN_PROBES.get(exp.controller.outer.kind, {})}.items():
        probes[name] = run(spec, overrides + extra)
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
    if write:
        data = {
            "spec": spec,
            "set": list(overrides),
            "note": (f"{spec} with {' '.join(overrides) or 'no overrides'}; written by "
                     f"python benchmarks/baseline_variation.py {spec} "
                     + " ".join(f"--set {o}" for o in overrides) + f" --write {write}. "
                     "Branches: " + "; ".join(f"{b} ({', '.join(n)})" for b, n in branches.items())),
            "rule": RULE,
            "branches": {b: f"midpoint of the round-off variants {', '.join(n)}" for b, n in branches.items()},
            "metrics": entries,
        }
        validate_baseline(data, write)
        Path(write).write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        print(f"wrote {write}")


if __name__ == "__main__":
    main()
