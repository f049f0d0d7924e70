"""Cost of `rodrun fit --static` on the realistic case of issue 20: a few thousand rows of servo inputs and
tip positions in millimetres, with a held-out validation file.

Planar (default): a rod of N = 20 links (EI 0.12, L 0.275 m, rhoA 0.9, gravity along -y) pulled by two
displacement-driven tendons at +12 and -12 mm (k_t 2000 and 1500 N/m, pretension 2 N and 1 N), servo pulls a
slow smooth random motion (0..6 mm each, antagonistic: one goes slack as the other pulls); tip and mid markers
in mm with 0.1 mm noise and a mocap frame shift of (2, -1) mm. Fitted: both k_t, tendon 1's pretension and
the frame shift, from k_t 2600 / 1200, pretension 1.5 N, shift 0, EI known (0.12: with tip data a common
factor of EI, k_t and the pretension is seen only through gravity's share of the bending, so fitting EI beside
them is poorly conditioned: measured stderr 6 % at 300 rows); then --validate on other rows.
``--spatial``: a spatial rod of N = 10 (three tension-driven tendons at 90, -30 and 210 deg, the third to the
mid link, tensions 0..4 N), fitted for EI, tendon 1's offset and the 3D frame shift.

The rows are written as CSV files (pulls u<k>[mm] or tensions u<k>, markers x<k>[mm], ...) and fitted by the
`rodrun fit --static` command in this process. The data are the plant's equilibria solved row by row with the
fit's own row solvers at the true values (the tests check those against the library's statics from the
straight rod). Baseline printed beside it, same run: the cost of one equilibrium warm-started from the
previous rows (what the fit does) and solved from the straight rod (without the warm start), on 50 rows.

    python benchmarks/bench_fit_static.py [--rows 3000] [--validate-rows 500] [--spatial] [--N 20]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from rodrun import fit as F

PLANAR = """name: bench_static
model:
  N: {N}
  EI: {EI}
  rhoA: 0.9
  gravity: [0.0, -9.81]
  tendons:
    - {{offset: 0.012, drive: {{kind: displacement, k_t: {k1}, pretension: {p1}}}}}
    - {{offset: -0.012, drive: {{kind: displacement, k_t: {k2}, pretension: 1.0}}}}
"""
SPATIAL = """name: bench_static_spatial
model:
  kind: spatial
  N: {N}
  EI: {EI}
  rhoA: 0.9
  rhoI: 2.0e-5
  gravity: [0.0, -9.81, 0.0]
  tendons:
    - {{offset: {r1}, angle: 1.5707963267948966}}
    - {{offset: 0.010, angle: -0.5235987755982988}}
    - {{offset: 0.010, angle: 3.6651914291880923, end: mid}}
"""


def rod_of(text: str):
    from rodrun.spec import parse_spec

    return F.model_rod(parse_spec(yaml.safe_load(text), "bench", rods_only=True), yaml.safe_load(text))


def smooth_inputs(n: int, m: int, top: float, rng: np.random.Generator) -> np.ndarray:
    """(n, m) a slow smooth random motion in [0, top]: a few sines of random phase per input."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    out = np.zeros((n, m))
    for f in (1.0, 2.0, 3.0):
        out += np.sin(2 * np.pi * (f * s + rng.random(m))) / f
    out = (out - out.min(0)) / np.ptp(out, 0)
    return top * out


def write(path: Path, u: np.ndarray, pos: np.ndarray, markers, u_unit: str, u_scale: float) -> None:
    d = pos.shape[2]
    names = [f"u{k + 1}{u_unit}" for k in range(u.shape[1])] + [f"{a}{m.label}[mm]" for m in markers
                                                                  for a in "xyz"[:d]]
    table = np.concatenate([u * u_scale, 1e3 * pos.reshape(len(u), -1)], axis=1)
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=3000)
    ap.add_argument("--validate-rows", type=int, default=500)
    ap.add_argument("--spatial", action="store_true")
    ap.add_argument("--N", type=int, default=None)
    args = ap.parse_args()
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} (2-core machine shared by others)")
    rng = np.random.default_rng(20)
    if args.spatial:
        N = args.N or 10
        plant, model = SPATIAL.format(N=N, EI=0.12, r1=0.012), SPATIAL.format(N=N, EI=0.14, r1=0.010)
        names = "model.EI,model.tendons.1.offset,markers.offset.x,markers.offset.y,markers.offset.z"
        truth = [0.12, 0.012, 2e-3, -1e-3, 3e-3]
        m, top, u_unit, u_scale, shift = 3, 4.0, "", 1.0, np.array([2e-3, -1e-3, 3e-3])
    else:
        N = args.N or 20
        plant = PLANAR.format(N=N, EI=0.12, k1=2000.0, k2=1500.0, p1=2.0)
        model = PLANAR.format(N=N, EI=0.12, k1=2600.0, k2=1200.0, p1=1.5)
        names = ("model.tendons.1.drive.k_t,model.tendons.2.drive.k_t,model.tendons.1.drive.pretension,"
                 "markers.offset.x,markers.offset.y")
        truth = [2000.0, 1500.0, 2.0, 2e-3, -1e-3]
        m, top, u_unit, u_scale, shift = 2, 6e-3, "[mm]", 1e3, np.array([2e-3, -1e-3])
    rod = rod_of(plant)
    markers = (F.Marker(str(N), node=N), F.Marker(str(N // 2), node=N // 2))
    truth_model = F.ModelState(rod, np.ones(m), np.zeros(m))
    tmp = Path(tempfile.mkdtemp(prefix="bench_fit_static_"))
    t0 = time.perf_counter()
    for name, n in (("rows.csv", args.rows), ("val.csv", args.validate_rows)):
        u = smooth_inputs(n, m, top, rng)
        pos, failed = F.static.static_markers(truth_model, u, markers)
        assert failed is None, f"the plant has no equilibrium at row {failed}"
        write(tmp / name, u, pos + shift + 1e-4 * rng.standard_normal(pos.shape), markers, u_unit, u_scale)
    print(f"data: {args.rows} rows + {args.validate_rows} held out, {'spatial' if args.spatial else 'planar'} "
          f"N = {N}, tip and mid markers in mm, 0.1 mm noise ({time.perf_counter() - t0:.3g} s to make)")

    # baseline: one equilibrium warm-started from the previous row vs from the straight rod (50 rows)
    u = smooth_inputs(args.rows, m, top, np.random.default_rng(1))[:51]
    t0 = time.perf_counter()
    for row in u[1:]:
        F.static.static_markers(truth_model, row[None, :], markers)
    cold = (time.perf_counter() - t0) / 50
    t0 = time.perf_counter()
    F.static.static_markers(truth_model, u[:1], markers)
    t1 = time.perf_counter()
    F.static.static_markers(truth_model, u, markers)
    warm = (time.perf_counter() - t1 - (t1 - t0)) / 50  # rows 2..51 (the first one is a cold one)
    print(f"one equilibrium: warm-started from the previous row {1e3 * warm:.3g} ms, from the straight rod "
          f"{1e3 * cold:.3g} ms")

    (tmp / "model.yaml").write_text(model)
    from rodrun.fit.command import run_fit

    t0 = time.perf_counter()
    outcome = run_fit(tmp / "model.yaml", tmp / "rows.csv", names, out=tmp / "fit", static=True,
                      validate=tmp / "val.csv")
    wall = time.perf_counter() - t0
    report = json.loads((tmp / "fit" / "fit.json").read_text())
    res = outcome.result
    equilibria = res.counter.simulations * args.rows
    print(f"rodrun fit --static --validate: wall {wall:.3g} s; {res.iterations} iterations, "
          f"{res.counter.simulations} evaluations of all rows (incl. the 2N bias re-fit), "
          f"{1e3 * res.wall_time / equilibria:.3g} ms per row equilibrium; converged {res.converged}")
    for p, v, s, t in zip(res.params, res.value, res.stderr, truth):
        b = report["parameters"][p.path]["discretization_bias"]
        print(f"  {p.path:<36} {v:.6g} +- {s:.2g} {p.unit}  (true {t:g}, {(v - t) / s:+.2f} stderr; "
              f"bias {b if b is None else f'{b:+.3g}'})")
    v = report["validation"]
    print(f"  rms residual {1e3 * res.rms_residual:.4g} mm; validation ({v['rows']} rows): tip RMSE "
          f"{1e3 * v['tip_rmse']:.4g} mm (noise alone: {1e3 * np.sqrt(len(shift)) * 1e-4:.4g} mm)")


if __name__ == "__main__":
    main()
