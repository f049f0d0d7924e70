"""Tendon robots in ``rodrun fit`` (issue 20, "Statics and fitting"): rods with ``model.tendons``.

The inputs are the tensions, N, in tendon list order (the CSV's u<k>, an export's control.u.<k-1>), or
the pulls of displacement-driven tendons (m; ``--static`` only: rodrun.fit.static). A tension the model
receives is the plant's: T_k = clamp(g_k u_k + c_k, T_min, T_max) with the gain ``actuators.gain.<k>``
(1), the offset ``actuators.offset.<k>`` (0 N) and the tendon's limits; a tendon never pushes (a pull
d_k becomes g_k d_k + c_k, c_k in m: the servo's zero). Beside the rod's parameters a fit takes the
tendons' own (rodrun.fit.tendon_params: offsets of every routing kind, a table's entries or scale, a
displacement drive's k_t and pretension).

Dynamic fits run the sim's own compiled open loop (rodrun.stepper's tick, the arithmetic of the
``rodrun sim`` plant: the tendons' moment arms at each step's start, rodrun.kernels.tendons.tendon_step)
with the model rod and the fitted routing as the plant, each data row's tensions held for one control
tick. So the rows must lie on a uniform grid whose spacing is a whole number of ``sim.dt`` steps (an
export of a run is); other grids are refused in one line. Planar and spatial rods alike (the stepper's
kernel record of either kind). Static fits (``--static``) solve each row with
rodrun.tendons.tendon_statics (planar) or rodrun.spatial.statics (rodrun.fit.static.inputs_for).
"""

from __future__ import annotations

import copy
import dataclasses
import re
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..errors import DataError, Interrupted, ParameterError
from ..model import RodParams

#: relative tolerance of the data grid (uniform spacing, a whole number of sim.dt steps)
GRID_TOL = 1e-9


@dataclass(frozen=True)
class TendonRod:
    """A model rod with its routed tendons: the fit's rod when the spec has ``model.tendons``.

    rod: the RodParams or spatial SpatialRod (its fields and derived constants are this object's: ``N``,
    ``L``, ``h``, ``base``, ...); tendons: the spec's tendons (rodrun.tendon_spec.Tendon, expanded, list order); starts, ends:
    their first routing points (0 = the base) and termination links on ``rod``; template: the spec
    mapping whose open-loop experiment runs the dynamic fit (:class:`TickLoop`); shorthand: some entry was
    a ``segments`` shorthand. ``m`` is the number of tendons (the inputs)."""

    rod: RodParams
    tendons: tuple
    starts: tuple[int, ...]
    ends: tuple[int, ...]
    template: dict | None = None
    shorthand: bool = False

    def __post_init__(self) -> None:
        from ..tendon_spec import _with_drives
        from ..tendons import planar_routing, routing_drive, spatial_routing

        make = spatial_routing if self.spatial else planar_routing
        routing = _with_drives(make(self.rod.N, self.tendons, self.starts, self.ends), self.tendons,
                               "model.tendons", None)  # the spec's drives (one kind per rod)
        object.__setattr__(self, "routing", routing)
        object.__setattr__(self, "drive", routing_drive(self.rod, routing))  # DisplacementDrive or None

    @property
    def spatial(self) -> bool:
        """The rod is a spatial SpatialRod (offsets >= 0 at their angles), not a planar RodParams."""
        return not isinstance(self.rod, RodParams)

    def __getattr__(self, name: str) -> Any:  # the rod's fields and constants (N, L, h, base, gravity, EI, ...)
        if name.startswith("_") or name in ("rod", "routing", "spatial", "drive"):
            raise AttributeError(name)
        return getattr(self.rod, name)

    @property
    def m(self) -> int:
        return len(self.tendons)

    def replace(self, **changes) -> "TendonRod":
        """The rod with changed fields; a new N moves every start and end to the same arc length
        (factor N' / N, a whole number: rodrun.fit.bias's finer model). ``actuators`` is ignored: the
        tendons are the actuators."""
        changes.pop("actuators", None)
        f = changes.get("N", self.rod.N) / self.rod.N
        if f != int(f):
            raise ParameterError(f"a tendon rod refines by a whole factor, got N {self.rod.N} -> {changes['N']}")
        f = int(f)
        return dataclasses.replace(self, rod=self.rod.replace(**changes), starts=tuple(f * s for s in self.starts),
                                   ends=tuple(f * e for e in self.ends))

    def with_tendon_values(self, values: dict) -> "TendonRod":
        """The rod with tendon parameters written in: values keyed (k 0-based, field, table entry) as
        rodrun.fit.tendon_params.TendonField names them (offsets, end offsets, table entries or scale,
        a displacement drive's k_t and pretension)."""
        from .tendon_params import updated_tendons

        if not values:
            return self
        return dataclasses.replace(self, tendons=updated_tendons(self.tendons, values))

    def tensions(self, u: np.ndarray) -> np.ndarray:
        """The tensions the plant receives for inputs u (..., m): clamped to the limits [T_min, T_max]."""
        lim = self.routing.limits
        return np.clip(u, lim[:, 0], lim[:, 1])


def is_tendon(rod) -> bool:
    return isinstance(rod, TendonRod)


def tendon_rod(spec, raw: dict | None) -> TendonRod:
    """The TendonRod of a validated (planar or spatial) spec with ``model.tendons`` (raw: its mapping, the template of
    the dynamic fit's open-loop experiment)."""
    from ..tendon_spec import TendonSegments, expand

    res = spec.resolved
    routing = res.tendons_model
    entries = spec.model.tendons
    return TendonRod(res.model, expand(entries), tuple(int(s) for s in routing.first),
                     tuple(int(e) for e in routing.last), template=copy.deepcopy(raw),
                     shorthand=any(isinstance(e, TendonSegments) for e in entries))


def check_grid(t: np.ndarray, dt: float) -> int:
    """Control-tick steps s: the data times lie on a uniform grid of spacing s dt (DataError otherwise)."""
    span = np.diff(np.asarray(t, float))
    step = float(t[-1] - t[0]) / len(span)
    s = int(round(step / dt))
    if s < 1 or not np.all(np.abs(span - step) <= GRID_TOL * step) or abs(step - s * dt) > GRID_TOL * step:
        raise DataError(f"fit data: a tendon rod is simulated by the sim's open loop, one control tick per row: the "
                        f"rows must be uniformly spaced by a whole number of sim.dt = {dt:g} s (spacing "
                        f"{span.min():.6g}..{span.max():.6g} s)")
    return s


class _Rows:
    """An open-loop profile of precomputed rows on the tick grid (Engine.advance samples it at n Tc)."""

    def __init__(self, u: np.ndarray, Tc: float) -> None:
        self.u, self.Tc = u, Tc

    def sample(self, tn: np.ndarray) -> np.ndarray:
        return self.u[np.rint(tn / self.Tc).astype(np.int64)]


class TickLoop:
    """The sim's compiled open loop (rodrun.stepper.prepare / Engine) as the fit's integrator of a
    TendonRod: the plant's kernel record replaced by the model's with the fitted routing, one control
    tick of s sim.dt steps per data row, no sensor noise, loads or disturbances (as the point-moment fit)."""

    def __init__(self, method: str, bound: float, chunk_steps: int) -> None:
        self.method = method
        self.bound, self.chunk_steps = bound, chunk_steps  # rodrun.fit.openloop's DIVERGENCE_BOUND, CHUNK_STEPS
        self._plans: dict[tuple[int, int], Any] = {}

    def _plan(self, rod: TendonRod, substeps: int, dt: float):
        from ..spec import parse_spec
        from ..stepper import prepare

        key = (rod.N, substeps)
        if key not in self._plans:
            if rod.template is None:
                raise ParameterError("tendon fit: the TendonRod has no spec template (rodrun.fit.tendon.tendon_rod)")
            raw = copy.deepcopy(rod.template)
            for section in ("controller", "reference", "disturbances", "loads", "sensors", "log", "plant"):
                raw.pop(section, None)
            raw["model"] = {**raw.get("model", {}), "N": rod.N}
            raw["plant"] = {"N": rod.N}
            raw["controller"] = {"kind": "open_loop", "rate_hz": 1.0 / (substeps * dt),
                                 "torque": {"kind": "constant", "level": [0.0] * rod.m}}
            raw["sim"] = {**raw.get("sim", {}), "dt": dt, "method": self.method, "duration": substeps * dt,
                          "divergence_bound": self.bound}
            plan = prepare(parse_spec(raw, "tendon fit"))
            if plan.nu != rod.m or plan.params.sub != substeps:
                raise ParameterError(f"tendon fit: the open-loop plan has {plan.nu} inputs and {plan.params.sub} "
                                     f"steps per tick, expected {rod.m} and {substeps}")
            self._plans[key] = plan
        return self._plans[key]

    def simulate(self, model, theta0, theta_dot0, t: np.ndarray, u: np.ndarray, dt: float, counter=None, stop=None):
        """(states at the data times: link angles (T, N) or quaternions (T, N, 4), t_diverged or None); from a
        diverged or failed tick on the last good state is held. u (T, m): the data's tensions (ZOH per row)."""
        from ..tendons import kernel_record

        rod = model.rod
        s = check_grid(t, dt)
        plan = self._plan(rod, s, dt)
        T = len(t)
        applied = np.ascontiguousarray(u * model.gain[None, :] + model.offset[None, :], dtype=np.float64)
        plan = dataclasses.replace(plan, params=plan.params._replace(plant=kernel_record(rod.rod, rod.routing)),
                                   profile=_Rows(applied, plan.Tc))
        from ..stepper import Engine

        eng = Engine(plan)
        S = eng.state
        q0, v0 = np.ravel(theta0), np.ravel(theta_dot0)  # spatial: quaternions (4N,), body rates (3N,)
        S.theta[:], S.theta_dot[:] = q0, v0
        S.est[:], S.est_dot[:] = q0, v0
        sl = plan.layout.slices["/plant"]["quat" if rod.spatial else "theta"]
        thetas = np.empty((T, sl.stop - sl.start))
        per = max(1, self.chunk_steps // s)  # ticks per compiled call: a stop request is seen between them
        n = 0
        diverged, good = None, T - 1
        while n < T:
            n1 = min(T, n + per)
            out = np.empty((n1 - n, plan.layout.width))
            adv = eng.advance(n, n1, np.empty(n1 - n), out)
            thetas[n:n + adv.rows] = out[:adv.rows, sl]
            if adv.status != "running":
                good = n + adv.rows - 1
                thetas[good + 1:] = thetas[good]
                diverged = float(t[min(good + 1, T - 1)])
                break
            n = n1
            if stop is not None and stop():
                raise Interrupted("the fit was stopped")
        if counter is not None:
            counter.simulations += 1
            counter.simulated_seconds += float(t[good] - t[0])
            counter.steps += s * good
        if rod.spatial:  # quaternions (T, N, 4)
            return thetas.reshape(T, rod.N, 4), diverged
        return thetas, diverged


def initial_equilibrium(model, u0: np.ndarray) -> np.ndarray:
    """--initial from-data on a tendon rod: the equilibrium under the first row's tensions: link angles (N,)
    rad, or a spatial rod's quaternions (N, 4)."""
    from ..tendons import tendon_statics

    rod = model.rod
    T = rod.tensions(model.gain * u0 + model.offset)
    if not rod.spatial:
        return tendon_statics(rod.rod, rod.routing, tensions=T)
    from ..spatial.statics import static_equilibrium

    eq = static_equilibrium(rod.rod, routing=rod.routing, tensions=T)
    if not eq.converged:
        raise ParameterError(f"--initial from-data: no static equilibrium of the model under the first row's "
                             f"tensions (the Newton continuation reached {eq.load:.0%} of the load)")
    return eq.q


@dataclass(frozen=True)
class TendonInputs:
    """A static row's inputs as tensions (N) of the model's tendons, through the fitted gains and offsets,
    clamped to the limits (rodrun.tendons.tendon_statics)."""

    describe: str = "tendon tensions u<k> (N), or pulls (m) of displacement-driven tendons, in model.tendons order"

    def equilibrium(self, model, u_row: np.ndarray, theta_guess: np.ndarray | None) -> np.ndarray:
        from ..tendons import tendon_statics

        rod = model.rod
        if rod.drive is not None:  # pulls (m) of displacement-driven tendons
            return tendon_statics(rod.rod, rod.routing, displacements=model.gain * u_row + model.offset,
                                  drive=rod.drive, theta_guess=theta_guess)
        return tendon_statics(rod.rod, rod.routing, tensions=rod.tensions(model.gain * u_row + model.offset),
                              theta_guess=theta_guess)

    def spatial_loads(self, model, u_row: np.ndarray) -> dict:
        """A spatial row's loads as rodrun.spatial.statics.static_equilibrium's keywords: the routing with the
        tensions, or with the pulls and the drive."""
        rod = model.rod
        if rod.drive is not None:  # pulls (m) through the drive
            return {"routing": rod.routing, "displacements": model.gain * u_row + model.offset, "drive": rod.drive}
        return {"routing": rod.routing, "tensions": rod.tensions(model.gain * u_row + model.offset)}


__all__: Sequence[str] = ("TendonRod", "TickLoop", "TendonInputs", "check_grid", "is_tendon", "tendon_rod",
                          "initial_equilibrium")
