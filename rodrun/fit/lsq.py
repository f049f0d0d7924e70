"""Least squares of simulated vs measured markers and the standard errors (see rodrun.fit)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import DataError, Interrupted, ParameterError
from ..model import RodParams
from .bias import Discretization, bias_from_shift, bias_warnings, chord_refit, finer_initial, finer_markers, finer_rod
from .data import MeasuredData, check_data
from .tendon import check_grid, is_tendon
from .openloop import (DIVERGENCE_BOUND, MARKER_OFFSET, InitialState, Parameter, SimCounter, apply_parameters,
                       integrator_for, simulate_markers)

#: forward-difference step of the sensitivities in the scaled parameters x = p / s (rodrun.fit docstring)
FD_STEP = 1e-7


@dataclass
class FitResult:
    """Outcome of :func:`fit_model`. Arrays are in the order of ``params``."""

    params: list[Parameter]
    initial: np.ndarray  # (p,) starting values (spec)
    value: np.ndarray  # (p,) fitted values
    stderr: np.ndarray  # (p,) standard errors (inf: not identifiable from the data)
    correlation: np.ndarray  # (p, p) (nan where undefined)
    converged: bool
    status: int  # scipy.optimize.least_squares status
    message: str  # why it stopped (optimizer message, or why it did not converge)
    rms_residual: float  # m, at the optimum
    rms_initial: float  # m, at the starting values
    sigma: float  # m, residual standard deviation sqrt(|r|^2 / (n - p))
    samples: int  # measured time samples
    residuals: int  # residual components (samples x markers x d)
    iterations: int  # Jacobian evaluations (one per trust-region iteration)
    function_evaluations: int
    condition_number: float  # of the scaled Jacobian at the optimum (inf: rank deficient)
    wall_time: float  # s, the whole fit
    jacobian_wall_time: float  # s spent in finite-difference Jacobians
    counter: SimCounter
    diverged_at: float | None  # s: the fitted model's simulation diverged (None: it did not)
    positions_initial: np.ndarray  # (T, k, 2) simulated with the starting values
    positions_fitted: np.ndarray  # (T, k, 2) simulated with the fitted values
    initial_state: str = ""
    warnings: list[str] = field(default_factory=list)
    discretization: Discretization | None = None  # the N-link model's bias estimate (rodrun.fit.bias)

    def as_dict(self) -> dict:
        names = [p.path for p in self.params]
        finite = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731 (JSON has no inf/nan)
        bias = self.discretization.bias if self.discretization is not None else np.full(len(names), np.nan)
        return {
            "parameters": {p.path: {"value": float(v), "stderr": finite(s), "initial": float(v0), "unit": p.unit,
                                    "relative_stderr": finite(s / abs(v)) if v != 0 and np.isfinite(s) else None,
                                    "discretization_bias": finite(b)}
                           for p, v, s, v0, b in zip(self.params, self.value, self.stderr, self.initial, bias)},
            "correlation": {a: {b: finite(self.correlation[i, j]) for j, b in enumerate(names)}
                            for i, a in enumerate(names)},
            "rms_residual": self.rms_residual,
            "rms_residual_initial": self.rms_initial,
            "sigma": self.sigma,
            "samples": self.samples,
            "residuals": self.residuals,
            "iterations": self.iterations,
            "function_evaluations": self.function_evaluations,
            "simulations": self.counter.simulations,
            "simulated_seconds": self.counter.simulated_seconds,
            "integration_steps": self.counter.steps,
            "wall_time": self.wall_time,
            "jacobian": "forward finite differences through the integrator (one simulation per parameter)",
            "jacobian_wall_time": self.jacobian_wall_time,
            "condition_number": finite(self.condition_number),
            "converged": self.converged,
            "status": self.status,
            "message": self.message,
            "diverged_at": self.diverged_at,
            "initial_state": self.initial_state,
            "warnings": list(self.warnings),
            "discretization": None if self.discretization is None else self.discretization.as_dict(names),
        }


def fit_model(
    rod: RodParams,
    data: MeasuredData,
    params: Sequence[Parameter],
    *,
    method: str = "ros2",
    dt: float = 1e-4,
    initial: InitialState = InitialState("straight"),
    max_nfev: int = 100,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    progress: Callable[[str], None] | None = None,
    discretization: bool = True,
    stop: Callable[[], bool] | None = None,
    predict: Callable | None = None,
    section=None,
) -> FitResult:
    """Fit ``params`` of the model ``rod`` to ``data`` (see the module docstring).

    Tolerances are scipy's (relative change of the cost / of x, scaled gradient); the
    defaults are tight because the cost of noise-free data goes to ~0 and Gauss-Newton
    converges fast there. ``progress`` receives one line per Jacobian evaluation.
    ``discretization``: estimate the bias of the N-link model (rodrun.fit.bias) after a
    converged fit, one to six simulations of a 2N-link model. ``stop()`` is asked before every
    simulation and between chunks of long ones: True raises Interrupted (rodrun.errors).
    ``predict(model, markers, initial) -> (positions (T, k, 2), failed_at)`` replaces the open-loop
    simulation (rodrun.fit.static's equilibria of the rows). ``rod`` may be a spatial SpatialRod (markers
    (T, k, 3)); ``section``: its spec section (rodrun.spatial.spec.SpatialModel), from which the fitted
    constants are re-derived (rodrun.fit.openloop.apply_parameters; None: the rod's constants as given).
    """
    from scipy.optimize import least_squares

    check_data(data, rod)
    params = list(params)
    if not params:
        raise ParameterError("fit: no parameters to fit")
    if not (np.isfinite(dt) and dt > 0):
        raise ParameterError(f"sim.dt must be > 0 s, got {dt!r}")
    if is_tendon(rod) and predict is None:  # the sim's open loop: one control tick per row
        check_grid(data.t, dt)
    integrator = integrator_for(rod, method)
    scale = np.array([p.scale for p in params])
    x0 = np.array([p.spec_value for p in params]) / scale
    lower = np.array([p.lower for p in params]) / scale
    if np.any(x0 < lower):
        bad = params[int(np.flatnonzero(x0 < lower)[0])]
        raise ParameterError(f"{bad.path}: the spec value {bad.spec_value!r} is below the bound {bad.lower:g}")
    n_res = data.samples * len(data.markers) * data.d
    if n_res <= len(params):
        raise DataError(f"fit data {data.source!r}: {n_res} residuals cannot determine {len(params)} parameters")
    measured = data.positions[data.measured]
    counter = SimCounter()
    wall0 = time.perf_counter()
    cache: dict[bytes, tuple[np.ndarray, np.ndarray, float | None]] = {}

    def simulate(x: np.ndarray, base: RodParams = rod, markers=data.markers, init: InitialState = initial):
        model = apply_parameters(base, params, x * scale, section)
        if predict is not None:
            counter.simulations += 1
            return predict(model, markers, init)
        th0, om0 = init.state(model, data.u[0])
        return simulate_markers(model, integrator, th0, om0, data.t, data.u, markers, dt, counter, stop=stop)

    def evaluate(x: np.ndarray, **finer) -> tuple[np.ndarray, np.ndarray, float | None]:
        if stop is not None and stop():
            raise Interrupted("the fit was stopped")
        try:
            pos, div = simulate(x, **finer)
        except ParameterError:  # e.g. a trial L or base that makes the rod invalid: treat as far off
            pos, div = np.broadcast_to(data.positions[:1] + 1.0, data.positions.shape).copy(), float(data.t[0])
        return pos, (pos[data.measured] - measured).ravel(), div

    def residual(x: np.ndarray) -> np.ndarray:
        """r(x), remembering the last few points (the optimizer asks for f and J at the same x)."""
        key = x.tobytes()
        if key not in cache:
            if len(cache) >= 4:
                cache.pop(next(iter(cache)))
            cache[key] = evaluate(x)
        return cache[key][1]

    jac_time = [0.0, 0]

    def jacobian(x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        f0 = residual(x)
        J = np.empty((f0.size, x.size))
        for j in range(x.size):
            if params[j].path in MARKER_OFFSET:  # r is linear in the frame's offset: its column is exact
                col = np.zeros((int(data.measured.sum()), len(data.markers), data.d))
                col[:, :, MARKER_OFFSET.index(params[j].path)] = scale[j]
                J[:, j] = col.ravel()
                continue
            h = FD_STEP * max(1.0, abs(x[j]))
            xj = x.copy()
            xj[j] += h  # forward: always inside the lower-bounded box
            J[:, j] = (evaluate(xj)[1] - f0) / (xj[j] - x[j])
        jac_time[0] += time.perf_counter() - t0
        jac_time[1] += 1
        if progress is not None:
            progress(f"iteration {jac_time[1]}: rms residual {math.sqrt(np.mean(f0 * f0)):.4g} m, "
                     + ", ".join(f"{p.path} = {v:.6g}" for p, v in zip(params, x * scale)))
        return J

    r_initial = residual(x0).copy()
    positions_initial = cache[x0.tobytes()][0].copy()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):  # scipy's own arithmetic
        sol = least_squares(residual, x0, jac=jacobian, bounds=(lower, np.full(x0.size, np.inf)), method="trf",
                            x_scale=1.0, ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev)
    r = residual(sol.x)
    positions_fitted, diverged = cache[sol.x.tobytes()][0].copy(), cache[sol.x.tobytes()][2]
    J = jacobian(sol.x) if sol.njev == 0 else sol.jac
    value = sol.x * scale
    stderr, corr, cond = _covariance(np.asarray(J) / scale[None, :], r, len(params))
    converged = bool(sol.status > 0) and diverged is None
    if diverged is not None and data.static:
        message = (f"no static equilibrium found for row {int(diverged) + 1} with the final parameters (the Newton "
                   "continuation failed): no fit")
    elif diverged is not None:
        message = (f"the model's open-loop simulation diverges at t = {diverged:.6g} s with the final parameters "
                   f"(link rates beyond {DIVERGENCE_BOUND:g} rad/s or a failed solve): no fit")
    elif sol.status == 0:
        message = f"the limit of {max_nfev} residual evaluations was reached before the tolerances were met"
    elif sol.status < 0:
        message = sol.message
    else:
        message = sol.message
    warnings = []
    if data.closed_loop:
        warnings.append(f"{data.closed_loop}: its torques were computed from noisy measurements, so they are not "
                        "independent of the noise; the fit takes them as known inputs and the stderr may be optimistic")
    names = [p.path for p in params]
    at_bound = (value - np.array([p.lower for p in params])) <= 1e-6 * scale
    for i in np.flatnonzero(at_bound):
        warnings.append(f"{params[i].path} ended at its lower bound {params[i].lower:g} {params[i].unit}: "
                        f"its stderr is that of the unconstrained problem there")
    for i, p in enumerate(params):
        if not np.isfinite(stderr[i]):
            warnings.append(f"{p.path} is not identifiable from this data (the Jacobian is rank deficient)")
        elif value[i] != 0 and stderr[i] > 0.5 * abs(value[i]):
            ratio = stderr[i] / abs(value[i])
            warnings.append(f"{p.path} is poorly identified: stderr {stderr[i]:.3g} {p.unit} is "
                            + (f"{ratio:.0%} of its value" if ratio < 1 else f"{ratio:.3g} times its value"))
    for i in range(len(params)):
        for j in range(i + 1, len(params)):
            if np.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.99:
                warnings.append(f"{names[i]} and {names[j]} are nearly indistinguishable: "
                                f"correlation {corr[i, j]:+.4f}")
    disc = None
    if discretization and converged:
        fine = {"base": finer_rod(rod), "markers": finer_markers(data.markers, rod.N), "init": finer_initial(initial)}
        ident = np.isfinite(stderr)
        x_fine, sims, settled, note = chord_refit(lambda x: evaluate(x, **fine)[1:], sol.x, np.asarray(J), ident,
                                                 static=data.static)
        shift = np.full(len(params), np.nan) if x_fine is None else np.where(ident, (x_fine - sol.x) * scale, np.nan)
        disc = Discretization(rod.N, fine["base"].N, shift, bias_from_shift(shift), sims, settled, note)
        warnings += bias_warnings(names, [p.unit for p in params], value, stderr, disc)
    return FitResult(
        params=params, initial=x0 * scale, value=value, stderr=stderr, correlation=corr, converged=converged,
        status=int(sol.status), message=message, rms_residual=float(np.sqrt(np.mean(r * r))),
        rms_initial=float(np.sqrt(np.mean(r_initial * r_initial))),
        sigma=float(math.sqrt(r @ r / (r.size - len(params)))), samples=data.samples, residuals=int(r.size),
        iterations=int(sol.njev or 0), function_evaluations=int(sol.nfev), condition_number=cond,
        wall_time=time.perf_counter() - wall0, jacobian_wall_time=jac_time[0], counter=counter,
        diverged_at=diverged, positions_initial=positions_initial, positions_fitted=positions_fitted,
        initial_state=initial.describe(), warnings=warnings, discretization=disc,
    )


def _covariance(J: np.ndarray, r: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(stderr (p,), correlation (p, p), condition number) from cov = sigma^2 (J^T J)^-1.

    Computed through the SVD of J with unit-norm columns (the condition number is then that
    of the problem, not of the units). A singular value at rounding level (rank deficiency)
    makes the parameters its direction touches unidentifiable: stderr inf, correlation nan.
    """
    sigma2 = float(r @ r) / (r.size - p)
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    _, s, vt = np.linalg.svd(J / safe[None, :], full_matrices=False)
    tiny = s <= s[0] * max(J.shape) * np.finfo(float).eps if s[0] > 0 else np.ones(s.shape, dtype=bool)
    cond = float("inf") if np.any(tiny) else float(s[0] / s[-1])
    inv_s2 = np.zeros_like(s)
    inv_s2[~tiny] = 1.0 / s[~tiny] ** 2
    cov = sigma2 * ((vt.T * inv_s2[None, :]) @ vt) / safe[:, None] / safe[None, :]
    cov = 0.5 * (cov + cov.T)  # symmetric to the last bit (the report lists both triangles)
    touched = (np.any(np.abs(vt[tiny]) > 1e-8, axis=0) if np.any(tiny) else np.zeros(p, dtype=bool)) | (norms == 0)
    var = np.where(touched, np.inf, np.diag(cov))
    stderr = np.sqrt(var)
    corr = np.full((p, p), np.nan)
    ok = ~touched
    d = np.sqrt(np.diag(cov)[ok])
    corr[np.ix_(ok, ok)] = cov[np.ix_(ok, ok)] / np.outer(d, d)
    np.fill_diagonal(corr, 1.0)
    return stderr, corr, cond
