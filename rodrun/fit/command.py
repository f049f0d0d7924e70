"""``rodrun fit``: read and check every input, fit, write the outputs (see rodrun.fit)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Callable, Sequence

from ..errors import Interrupted, ParameterError, SpecError
from .budget import check_budget, check_static_budget
from .data import check_data, load_data, load_static_data
from .lsq import fit_model
from .openloop import InitialState, is_spatial, parse_parameters
from .report import FitOutcome, write_outputs
from .static import check_static_parameters, predictor
from .tendon import check_grid, is_tendon, tendon_rod
from .static import validate as validate_static

#: initial-state choices of ``rodrun fit --initial``
INITIAL_CHOICES = ("spec", "straight", "from-data")
#: the file that claims an output directory while a fit runs (removed when it ends)
CLAIM = ".fit.claim"


def model_rod(spec, raw: dict | None = None):
    """The model rod of a validated spec (what the controller and observer believe in): a planar RodParams,
    a spatial SpatialRod, or a planar tendon robot's rodrun.fit.tendon.TendonRod (raw: the spec mapping, the
    template of its open-loop simulation), planar or spatial."""
    if getattr(spec.resolved, "tendons_model", None) is not None:  # the inputs are tensions, not moments
        return tendon_rod(spec, raw)
    return spec.resolved.model


def initial_from_spec(spec, choice: str, rod) -> InitialState:
    """The InitialState of ``--initial`` (spec: the spec's plant.initial, for the model rod)."""
    if choice not in INITIAL_CHOICES:
        raise ParameterError(f"--initial must be one of {', '.join(INITIAL_CHOICES)}, got {choice!r}")
    if choice == "straight":
        return InitialState("straight")
    if choice == "from-data":
        return InitialState("from-data")
    ic = spec.plant.initial
    shape = getattr(ic, "shape", "straight")
    if is_spatial(rod):
        return _spatial_initial(ic, shape, rod)
    rates = getattr(ic, "theta_dot", None)
    if rates is not None and len(rates) != rod.N:
        raise SpecError(f"plant.initial.theta_dot: needs {rod.N} values for the model rod, got {len(rates)}")
    if shape == "arc":
        return InitialState("arc", tip_angle=float(ic.tip_angle), theta_dot=rates)
    if shape == "explicit":
        if len(ic.theta) != rod.N:
            raise SpecError(f"plant.initial.theta: needs {rod.N} values for the model rod, got {len(ic.theta)}")
        return InitialState("explicit", theta=tuple(ic.theta), theta_dot=rates)
    return InitialState("straight")


def _spatial_initial(ic, shape: str, rod) -> InitialState:
    """The spec's plant.initial on the spatial model rod (checked as the sim checks it, naming the field)."""
    from ..experiment import spatial_initial_state

    q, om = spatial_initial_state(rod, ic, "plant.initial")  # the sim's checks (lengths, a zero quaternion)
    if shape == "arc":
        return InitialState("arc", tip_angle=float(ic.tip_angle), axis=None if ic.axis is None else tuple(ic.axis))
    if shape == "explicit":
        return InitialState("explicit", quat=tuple(q), omega=tuple(om))
    return InitialState("straight")


def run_fit(
    spec_path: str | Path,
    data_path: str | Path,
    params: str | Sequence[str],
    *,
    out: str | Path | None = None,
    initial: str = "spec",
    overrides: Sequence[str] = (),
    max_evaluations: int = 100,
    force: bool = False,
    static: bool = False,
    units: str | None = None,
    validate: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> FitOutcome:
    """`rodrun fit`: read and check everything, fit, write DIR/fit.json, fitted.yaml, fit.png.

    Every input check (spec, data, parameter names, --initial, --out, the budget of
    rodrun.fit.budget) runs before the fit; fitted.yaml is written only when the fit converged.
    ``force``: write into a non-empty --out (replacing its fit files) and run beyond the step
    budget. SIGINT/SIGTERM stop the fit between simulations (Interrupted, exit 130): nothing is
    written, the directory claim is withdrawn; a signal while the outputs are written lets them
    finish (each file is replaced atomically). ``static``: each row of the data an equilibrium
    (rodrun.fit.static; ``units`` of its marker columns, ``validate``: held-out rows for the tip RMSE).
    """
    from .. import signals
    from ..runner import check_out_dir, default_run_dir
    from ..spec import apply_overrides, parse_spec, read_spec_data
    from .report import rod_sections

    raw = read_spec_data(spec_path)
    apply_overrides(raw, list(overrides))
    # --static reads the rod sections only, as rodrun statics does (no controller, sim or time-grid checks)
    spec = parse_spec(copy.deepcopy(rod_sections(raw) if static else raw), str(spec_path), rods_only=static)
    rod = model_rod(spec, raw)
    if isinstance(max_evaluations, bool) or not isinstance(max_evaluations, int) or max_evaluations < 1:
        raise ParameterError(f"--max-evaluations must be an integer >= 1, got {max_evaluations!r}")
    if not static and (units is not None or validate is not None):
        raise ParameterError(f"{'--units' if units is not None else '--validate'} needs --static (dynamic data "
                             "are in metres unless a column says [mm])")
    held_out = None
    spatial = is_spatial(rod)
    if static:
        if initial != "spec":
            raise ParameterError("--initial does not apply to --static (each row is an equilibrium, the first "
                                 "one found from the straight rod)")
        pulls = is_tendon(rod) and rod.drive is not None  # displacement-driven: the inputs are lengths
        data = load_static_data(data_path, units, pulls=pulls)
        check_data(data, rod)
        plist = parse_parameters(params, rod, data)
        check_static_parameters(plist, rod)
        if validate is not None:
            held_out = load_static_data(validate, units, pulls=pulls)
            check_data(held_out, rod)
        init = InitialState("straight")
        check_static_budget(data, len(plist), max_evaluations, force=force)
    else:
        if is_tendon(rod) and rod.drive is not None:
            raise ParameterError("fit: displacement-driven tendons (model.tendons[0].drive) are fitted from static rows "
                                 "(--static) only yet")
        data = load_data(data_path)
        check_data(data, rod)
        plist = parse_parameters(params, rod, data)
        init = initial_from_spec(spec, initial, rod)
        if is_tendon(rod):  # the sim's open loop runs it: one control tick per row
            check_grid(data.t, spec.sim.dt)
        check_budget(data, rod, len(plist), spec.sim.dt, max_evaluations, force=force)
    out_dir = check_out_dir(Path(out), force) if out is not None else default_run_dir("fit", root=Path("runs") / spec.name)
    made = [p for p in (out_dir, *out_dir.parents) if not p.exists()]  # what to remove if stopped
    claim = out_dir / CLAIM
    claimed = []

    def withdraw() -> None:
        if claimed:
            claim.unlink(missing_ok=True)
        for p in made:  # only the directories this fit made, and only if still empty
            try:
                p.rmdir()
            except OSError:
                break

    signals.on_immediate_exit(withdraw)  # from the first directory made on
    try:
        out_dir.mkdir(parents=True, exist_ok=out is not None)
        try:  # claim the directory atomically: a concurrent fit into the same DIR fails here
            with open(claim, "x", encoding="utf-8") as f:
                claimed.append(True)
                f.write("rodrun fit\n")
        except FileExistsError:
            raise SpecError(f"--out {out_dir}: another fit has claimed this directory") from None
        with signals.deferred():
            stop = lambda: signals.requested() is not None  # noqa: E731
            try:
                result = fit_model(rod, data, plist, method=spec.sim.method, dt=spec.sim.dt, initial=init,
                                   max_nfev=max_evaluations, progress=progress, stop=stop,
                                   predict=predictor(data.u, stop) if static else None,
                                   section=spec.model if spatial else None)
                checked = (validate_static(rod, plist, result.value, held_out, spec.model if spatial else None)
                           if held_out is not None and result.converged else None)
            except Interrupted:
                raise Interrupted(f"{signals.describe() or 'a signal'} received: the fit stopped, nothing written "
                                  f"to {out_dir}") from None
            files = write_outputs(out_dir, result, data, raw=raw, rod=rod, spec_path=Path(spec_path),
                                  spec_name=str(spec_path), validation=checked, rods_only=static)
    except BaseException:
        withdraw()  # stopped or failed before its outputs: the claim and the directories it made go
        raise
    finally:
        signals.forget_cleanup(withdraw)
    claim.unlink(missing_ok=True)
    return FitOutcome(out_dir=out_dir, result=result, files=files, validation=checked, static=static)
