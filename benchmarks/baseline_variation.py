"""Metric spread of one spec under round-off, per S-shape branch: how baselines/*.json are derived.

    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6
    python benchmarks/baseline_variation.py configs/circle.yaml --set sim.duration=0.6 --write baselines/circle.json
    python benchmarks/baseline_variation.py --regenerate      # every baselines/*.json, each from its own spec and set

Round-off variants (what may differ between machines, BLAS/numba/numpy versions and solver rewrites
of equal exactness): the base run, a repeat (must be identical), ``model.base.theta`` (spatial rods:
``model.rhoA``) and ``plant.scale.density`` each moved by -8..+8 ulp (one at a time), and RODRUN_NO_JIT=1
(the kernels as plain Python; ~40x slower, so only at the points --no-jit-points names; none for spatial
rods by default). A spatial run has one branch (``shape_branch`` is planar-only: null). Each run is put on its
S-shape branch (``shape_branch``: the sign of the mid-arc point's offset from the base-to-tip chord,
averaged over the metrics window); the circle task has two steady branches and the perturbations
land on either.

The rule (rodrun.metrics.baselines.TOLERANCE_RULE, printed and written into the baseline's "rule"):
per branch the value is the midpoint of the round-off variants' range and h its half-range; then
rel_tol_b = max(SAFETY h_b / |value_b|, REL_FLOOR) per branch b, rounded up to two significant digits
(settle_time: abs_tol_b = max(SAFETY h_b, 10 control periods)), SAFETY = 3, REL_FLOOR = 1e-3 (a branch
with fewer than 5 variants takes the widest spread of all); status, steps and window_samples
exact, sim_time 1e-9 s; torque_peak(_time), wall_time, realtime_factor not checked.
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

from rodrun.metrics import (NUMERIC_METRICS, TOLERANCE_RULE, UNCHECKED_METRICS, check, conditions_of,
                            derive_baseline, metrics_from_run, write_baseline)
from rodrun.sim import simulate
from rodrun.spec import dump_resolved, load_spec

ROOT = Path(__file__).resolve().parents[1]
ULPS = tuple(k for i in range(1, 9) for k in (i, -i))  # +-1..8 ulp
#: moved alone, by rod kind (a spatial rod has no base angle: its mass per length instead)
PERTURBED = {"planar": ("model.base.theta", "plant.scale.density"), "spatial": ("model.rhoA", "plant.scale.density")}
#: the variants also run uncompiled by default, by rod kind (an uncompiled spatial run of seconds takes hours)
NO_JIT_POINTS = {"planar": "base,theta+1ulp,theta-1ulp,density+1ulp,density-1ulp", "spatial": ""}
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
    """v relative to ref in %; "-" both null, "=v" when ref is null (e.g. a probe on a branch no variant took)."""
    if v is None or ref is None:
        return "-" if v is None and ref is None else "null" if v is None else f"={v:.4g}"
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
    ap.add_argument("--no-jit-points", default=None,
                    help="variants also run with RODRUN_NO_JIT=1 (comma-separated; '' for none; default by rod kind: "
                    f"planar {NO_JIT_POINTS['planar']}, spatial none)")
    ap.add_argument("--dump", metavar="RESULTS.json", help="also save every run's metrics (to re-derive with "
                    "--load); with --regenerate a directory, one file per baseline")
    ap.add_argument("--load", metavar="RESULTS.json", help="derive from saved metrics instead of running")
    args = ap.parse_args()
    if args.regenerate:
        for path in sorted((ROOT / "baselines").glob("*.json")):
            data = json.loads(path.read_text())
            print(f"== {path.name}: {data['spec']} {' '.join(data.get('set', []))}", flush=True)
            dump = Path(args.dump) / path.name if args.dump else None
            derive(data["spec"], list(data.get("set", [])), str(path.relative_to(ROOT)), args, dump)
        return
    if not args.spec:
        ap.error("give a SPEC, or --regenerate")
    derive(args.spec, args.overrides, args.write, args, args.dump)


def measure(spec: str, overrides: list[str], exp, ulps: int, no_jit_points: str) -> tuple[dict, dict]:
    """(round-off variants {name: metrics}, probes {name: metrics})."""
    variants: dict[str, list[str]] = {"base": [], "repeat": []}
    kind = getattr(exp.model, "kind", "planar")
    if no_jit_points is None:
        no_jit_points = NO_JIT_POINTS[kind]
    for dotted in PERTURBED[kind]:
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
    timing = ("wall_time", "realtime_factor")
    assert {k: v for k, v in results["repeat"].items() if k not in timing} == \
        {k: v for k, v in results["base"].items() if k not in timing}, "repeat differs"
    return results, probes


def derive(spec: str, overrides: list[str], write: str | None, args, dump: str | Path | None) -> None:
    exp = load_spec(spec, overrides)
    if args.load:
        saved = json.loads(Path(args.load).read_text())
        results, probes = saved["variants"], saved["probes"]
    else:
        results, probes = measure(spec, overrides, exp, args.ulps, args.no_jit_points)
    if dump:
        Path(dump).write_text(json.dumps({"variants": results, "probes": probes}, indent=1) + "\n")

    branches: dict[str, list[str]] = {}
    for name, m in results.items():
        branches.setdefault(str(m["shape_branch"]), []).append(name)
    ref = {b: {} for b in branches}
    print("branches: " + "; ".join(f"{b} ({len(n)} runs): {', '.join(n)}" for b, n in branches.items()))
    print(f"\n{'metric':<22}" + "".join(f"{b + ' value':>16}{'half-range':>12}" for b in branches)
          + "".join(f"{n:>12}" for n in probes))
    for key in CONTINUOUS:
        row = f"{key:<22}"
        for b, names in branches.items():
            vals = [results[n].get(key) for n in names]
            if any(v is None for v in vals):
                row += f"{'null':>16}{'':>12}"
                ref[b][key] = None
                continue
            mid, half = (min(vals) + max(vals)) / 2, (max(vals) - min(vals)) / 2
            ref[b][key] = mid
            row += f"{mid:>16.6g}{(f'+-{half / abs(mid) * 100:.2g} %' if mid else '0'):>12}"
        for n, m in probes.items():
            row += f"{pct(m.get(key), ref.get(str(m['shape_branch']), {}).get(key)):>12}"
        print(row)
    print("probe branches: " + ", ".join(f"{n} {m['shape_branch']}" for n, m in probes.items()))

    context = {key: "probes (relative to their branch): " + ", ".join(
        f"{n} {pct(p.get(key), ref.get(str(p['shape_branch']), {}).get(key))}" for n, p in probes.items()
        if str(p["shape_branch"]) in ref) for key in CONTINUOUS}
    note = (f"{spec} with {' '.join(overrides) or 'no overrides'}; regenerate: python benchmarks/baseline_variation.py "
            f"{spec} " + " ".join(f"--set {o}" for o in overrides) + f" --write {write or 'FILE'} (or --regenerate). "
            "Branches: " + "; ".join(f"{b} ({', '.join(n)})" for b, n in branches.items()))
    data = derive_baseline(results, control_dt=float(exp.resolved.control_dt), spec=spec, sets=overrides,
                           conditions=conditions_of(exp, results["base"]), note=note, context=context)
    print("\nderived tolerances (" + RULE.split(":")[0] + "):")
    for key, entry in data["metrics"].items():
        if key != "status":
            print(f"  {key}: abs_tol {entry['abs_tol']}, rel_tol {entry['rel_tol']}")
    print("\ncheck of every variant and probe against it:")
    for name, m in {**results, **probes}.items():
        report = check(m, data)
        verdict = "pass" if report.passed else "FAIL " + ", ".join(r.metric for r in report.failures)
        print(f"  {name:<18} {str(m['shape_branch']):<10} {verdict}")
        if name in results and not report.passed:
            print(f"WARNING: round-off variant {name} fails its own baseline", file=sys.stderr)
        if name in GAIN_PROBES.get(exp.controller.outer.kind, {}) and report.passed:
            print(f"WARNING: the check does not catch {name}", file=sys.stderr)
    if write:
        write_baseline(write, data)
        print(f"wrote {write}")


if __name__ == "__main__":
    main()
