"""What a fit reports: fit.json, fitted.yaml, fit.png and the printed summary (see rodrun.fit)."""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import SpecError
from ..safeio import write_atomically
from .data import MeasuredData
from .lsq import FitResult
from .openloop import Parameter
from .tendon_params import tendon_field, write_back


def fitted_spec_data(raw: dict, params: Sequence[Parameter], values: np.ndarray, rod) -> dict:
    """A copy of the raw spec mapping with the fitted model values written in (actuator gains and
    offsets have no spec field: they are left out and reported in the file's header; a tendon's
    ``model.tendons.<k>.<field>`` goes into the k-th entry of model.tendons, rodrun.fit.tendon_params).
    A spatial rod's model.EI1 / model.EI2 are written as the pair ``model.EI: [EI1, EI2]``."""
    data = copy.deepcopy(raw)
    model = data.setdefault("model", {})
    if not isinstance(model, dict):
        raise SpecError("model: expected a mapping in the spec to write the fitted values into")
    pair = {p.path: float(v) for p, v in zip(params, values) if p.path in ("model.EI1", "model.EI2")}
    if pair:  # a spatial rod's EI pair (about d1, d2): the other one as the model has it
        model["EI"] = [pair.get("model.EI1", float(rod.EI1)), pair.get("model.EI2", float(rod.EI2))]
    for p, v in zip(params, values):
        v = float(v)
        if p.path in pair:
            continue
        if p.path.startswith("model.base."):
            base = model.get("base")
            if not isinstance(base, dict):
                base = model["base"] = {"x": rod.base[0], "y": rod.base[1], "theta": rod.base[2]}
            base[p.path.rsplit(".", 1)[1]] = v
        elif p.path.startswith("model.gravity."):
            g = list(model.get("gravity") or rod.gravity)
            g[("x", "y").index(p.path.rsplit(".", 1)[1])] = v
            model["gravity"] = [float(c) for c in g]
        elif p.path.startswith("model.tendons."):  # the k-th entry's field (rodrun.fit.tendon_params)
            write_back(model.get("tendons"), tendon_field(p.path, rod), v, p.path)
        elif p.path.startswith("model."):
            model[p.path.split(".", 1)[1]] = v
    return data



@dataclass
class FitOutcome:
    """What `rodrun fit` produced."""

    out_dir: Path
    result: FitResult
    files: list[Path]
    validation: dict | None = None  # --static --validate: rodrun.fit.static.validate's report
    static: bool = False  # --static: rows of equilibria

    @property
    def exit_code(self) -> int:
        return 0 if self.result.converged else 3


def rod_sections(raw: dict) -> dict:
    """The rod sections of a raw spec mapping (rodrun.spec.ROD_KEYS: what statics read)."""
    from ..spec import ROD_KEYS

    return {k: v for k, v in raw.items() if k in ROD_KEYS} if isinstance(raw, dict) else raw


def write_outputs(out_dir: Path, result: FitResult, data: MeasuredData, *, raw: dict | None, rod,
                  spec_path: Path | None = None, spec_name: str = "", validation: dict | None = None,
                  rods_only: bool = False) -> list[Path]:
    """Write fit.json, fit.png and (when converged and a raw spec is given) fitted.yaml; ``validation``
    (``--static --validate``) goes into fit.json. ``rods_only``: fitted.yaml is checked as a spec's rod
    sections (a static fit's: what rodrun statics reads), else as a whole spec (ready for rodrun sim)."""
    import yaml

    from ..spec import parse_spec

    out_dir = Path(out_dir)
    files = []
    report = result.as_dict()
    report["data"] = {"source": data.source, "markers": [m.label for m in data.markers],
                      "t0": float(data.t[0]), "duration": data.duration, "notes": list(data.notes),
                      "kind": "static (each row an equilibrium)" if data.static else "dynamic (open-loop)"}
    report["spec"] = spec_name
    if validation is not None:
        report["validation"] = validation
    if raw is not None and result.converged:
        fitted = fitted_spec_data(raw, result.params, result.value, rod)
        parse_spec(copy.deepcopy(rod_sections(fitted) if rods_only else fitted), "fitted spec",
                   rods_only=rods_only)  # the file must be ready for rodrun sim (statics)
        header = [f"# rodrun fit of {spec_name} to {data.source}: fitted values (value +- stderr)"]
        disc = result.discretization
        bias = disc.bias if disc is not None else [float("nan")] * len(result.params)
        for p, v, s, b in zip(result.params, result.value, result.stderr, bias):
            header.append(f"#   {p.path} = {v:.10g} +- {s:.3g} {p.unit}" + (
                f" (discretization bias of N = {disc.model_N}: {b:+.3g})" if np.isfinite(b) else "") + (
                "  (no spec field: apply it to the torques, u = gain u_cmd + offset)"
                if p.path.startswith("actuators.") else
                "  (no spec field: the offset of the data's marker frame)" if p.path.startswith("markers.") else ""))
        text = "\n".join(header) + "\n" + yaml.safe_dump(fitted, sort_keys=False, default_flow_style=None, width=100)
        write_atomically(out_dir / "fitted.yaml", lambda tmp: tmp.write_text(text, encoding="utf-8"))
        files.append(out_dir / "fitted.yaml")
        report["fitted_spec"] = str(out_dir / "fitted.yaml")
    elif (out_dir / "fitted.yaml").is_file():  # a previous fit's (--force): not this fit's result
        (out_dir / "fitted.yaml").unlink()
    body = json.dumps(report, indent=2) + "\n"
    write_atomically(out_dir / "fit.json", lambda tmp: tmp.write_text(body, encoding="utf-8"))
    files.insert(0, out_dir / "fit.json")
    files.append(plot_fit(out_dir / "fit.png", result, data))
    return files


def plot_fit(path: Path, result: FitResult, data: MeasuredData, max_markers: int = 3) -> Path:
    """fit.png: per marker x(t), y(t) (, z(t)) measured vs simulated before/after; the residual after (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k, d = min(len(data.markers), max_markers), data.d
    coords = "xyz"[:d]
    fig, axes = plt.subplots(d * k + 1, 1, figsize=(9, 2.0 * (d * k + 1) + 0.5), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t = data.t
    sel = data.measured
    for j in range(k):
        for a, axis in enumerate(coords):
            ax = axes[d * j + a]
            ax.plot(t[sel], 1e3 * data.positions[sel, j, a], ".", ms=2, color="0.5", label="measured")
            ax.plot(t, 1e3 * result.positions_initial[:, j, a], "--", lw=1, color="tab:orange", label="before (spec)")
            ax.plot(t, 1e3 * result.positions_fitted[:, j, a], "-", lw=1, color="tab:blue", label="after (fitted)")
            ax.set_ylabel(f"{axis}{data.markers[j].label} (mm)")
            if j == 0 and a == 0:
                ax.legend(loc="upper right", fontsize=8, ncol=3)
    ax = axes[-1]
    for j in range(k):
        for a, axis in enumerate(coords):
            ax.plot(t[sel], 1e3 * (result.positions_fitted[sel, j, a] - data.positions[sel, j, a]), lw=0.8,
                    label=f"{axis}{data.markers[j].label}")
    ax.set_ylabel("residual (mm)")
    ax.set_xlabel("row (an equilibrium each)" if data.static else "t (s)")
    ax.legend(loc="upper right", fontsize=8, ncol=d * k)
    status = "converged" if result.converged else "NOT converged"
    fig.suptitle(f"rodrun fit ({status}): rms residual {1e3 * result.rms_initial:.3g} -> "
                 f"{1e3 * result.rms_residual:.3g} mm; "
                 + ", ".join(f"{p.path.split('.', 1)[1]} = {v:.4g}" for p, v in zip(result.params, result.value)),
                 fontsize=9)
    fig.tight_layout()
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix[1:] or None))
    plt.close(fig)
    return Path(path)


def report_lines(outcome: FitOutcome) -> list[str]:
    """The human summary `rodrun fit` prints."""
    r = outcome.result
    disc = r.discretization
    bias = disc.bias if disc is not None else np.full(len(r.params), np.nan)
    head = f"{'parameter':<20} {'initial':>12} {'fitted':>14} {'stderr':>11} {'rel':>8}"
    lines = [head + (f" {f'bias N={disc.model_N}':>11} {'rel':>8}" if disc is not None else "")]
    rel = lambda e, v: f"{e / abs(v):+.2%}" if v != 0 and np.isfinite(e) else "-"  # noqa: E731
    for p, v0, v, s, b in zip(r.params, r.initial, r.value, r.stderr, bias):
        tail = f" {b:>+11.3g} {rel(b, v):>8}" if disc is not None else ""
        lines.append(f"{p.path:<20} {v0:>12.6g} {v:>14.8g} {s:>11.3g} {rel(s, v).lstrip('+'):>8}{tail}  {p.unit}")
    if disc is not None:
        lines.append(f"bias: the N = {disc.model_N} model's values minus the rod's (N -> inf), from a re-fit at "
                     f"N = {disc.finer_N} ({disc.simulations} simulations)" + (f"; {disc.note}" if disc.note else ""))
    cost = (f"{r.counter.simulations} evaluations of every row's equilibrium" if outcome.static else
            f"{r.counter.simulations} simulations ({r.counter.simulated_seconds:.3g} s simulated)")
    lines.append(f"rms residual {1e3 * r.rms_initial:.4g} -> {1e3 * r.rms_residual:.4g} mm over {r.samples} "
                 f"{'rows' if outcome.static else 'samples'} x {len(r.positions_fitted[0])} marker(s); "
                 f"{r.iterations} iterations, {cost} in {r.wall_time:.3g} s")
    if len(r.params) > 1:
        names = [p.path for p in r.params]
        pairs = [(abs(r.correlation[i, j]), names[i], names[j], r.correlation[i, j])
                 for i in range(len(names)) for j in range(i + 1, len(names)) if np.isfinite(r.correlation[i, j])]
        if pairs:
            _, a, b, c = max(pairs)
            lines.append(f"largest correlation {a} / {b}: {c:+.4f}")
    lines += [f"warning: {w}" for w in r.warnings]
    v = outcome.validation
    if v is not None:
        lines.append(f"validation on {v['source']} ({v['rows']} rows): tip RMSE "
                     + (f"{1e3 * v['tip_rmse']:.4g} mm (max {1e3 * v['tip_max']:.4g} mm, marker {v['tip_marker']}); "
                        f"all markers {1e3 * v['rmse_all_markers']:.4g} mm" if v["tip_rmse"] is not None else "-")
                     + (f"; no equilibrium from row {v['failed_row']} on" if v["failed_row"] else ""))
    lines.append(("converged: " if r.converged else "NOT CONVERGED: ") + r.message)
    return lines
