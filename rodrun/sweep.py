"""Sweeps and Monte Carlo: a sweep file -> validated points -> an executor -> one normal run per point.

A sweep file names a base spec and axes over any spec field, with the dotted paths and YAML
values of ``rodrun sim --set``::

    name: robustness                 # optional; default: the file's stem
    base: ../circle.yaml             # relative to this file, or absolute
    set: {sim.duration: 1.0}         # fixed overrides for every point (or a list of "PATH=VALUE")
    grid:                            # Cartesian product, first axis outermost
      plant.scale.stiffness: {logspace: [0.1, 10, 9]}    # or a list; also {linspace: [a, b, n]}
      controller.outer.kind: [sliding_mode, pd]
    zip:                             # paired lists of equal length (one axis together)
      controller.rate_hz: [500, 20000]
      sim.dt: [1.0e-4, 5.0e-5]
    random: {n: 0, seed: 0, axes: {plant.scale.density: {uniform: [0.9, 1.3]}}}  # normal: [mu, sigma]; log_uniform
    repeats: 1                       # seeds seed, seed + 1, ... of the base (after `set`) per point

Points are the product grid x zip rows x random samples x repeats (repeats innermost); a
point's overrides apply after ``set``, in that order, then ``name``. Every point is
validated (``rodrun.spec.load_spec``: every check of the experiment) before anything runs.

Each point runs through :func:`rodrun.runner.run_sim`, the code path of ``rodrun sim``,
into its own run directory ``DIR/<index>-<label>/``. The sweep directory ``DIR`` holds

    sweep.yaml        the sweep file as given
    sweep.json        the expanded sweep: absolute base path, axes, every point's overrides
    results.jsonl     one JSON line per finished point (the journal ``--resume`` reads)
    summary.csv       one row per point: index, point, swept values (columns named by the dotted
    summary.parquet   path), status, message, every metric by its metrics.json name, run, host,
                      elapsed (wall s of the point) and cpu_time (CPU s of the thread that ran it)

Statuses: ``completed`` and ``diverged`` (results; skipped by ``--resume``), ``error`` (the point
raised; message says what), ``interrupted`` (stopped by Ctrl-C; both re-run on resume).

Executors: in-process (``workers=1``), a local process pool (forked from this process when it
runs a single thread, else from a forkserver; SIGINT in the workers is ignored and the stop
request reaches a running point through shared memory), or a Dask distributed cluster (``distributed.Client(address)``; a
``distributed.Event`` carries the stop request). Only small results travel back; the MCAP
files are written by whoever runs the point, so a Dask cluster needs ``DIR`` on a filesystem
shared with every worker (or ``logs=False``: only ``spec.resolved.yaml`` and ``metrics.json``).
A point's result depends only on its spec (seeded), so the summary is the same whatever the
executor and the number of workers, except the timing columns (:data:`TIMING_COLUMNS`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import signal
import socket
import sys
import time
import uuid
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import yaml

from .errors import RodrunError, SpecError
from .safeio import write_atomically

__all__ = [
    "SweepError",
    "ClusterError",
    "Sweep",
    "Point",
    "load_sweep",
    "validate_points",
    "run_sweep",
    "read_summary",
    "summary_rows",
    "yaml_value",
    "TIMING_COLUMNS",
]

SWEEPS_ROOT = Path("runs") / "sweeps"
#: Summary columns that legitimately differ between executors (everything else must be equal).
TIMING_COLUMNS = ("wall_time", "realtime_factor", "elapsed", "cpu_time", "run", "host")
#: Statuses that are results: --resume does not run these points again.
FINAL_STATUSES = ("completed", "diverged")
SWEEP_KEYS = ("name", "description", "base", "set", "grid", "zip", "random", "repeats")
DISTRIBUTIONS = ("uniform", "normal", "log_uniform")
DASK_STOP_POLL = 0.25  # s of wall time between two looks at the cluster's stop event
MAX_POINTS = 100_000  # per sweep: validating them takes ~2 ms each; larger studies are split
SUMMARY_EVERY = 2.0  # s between two rewrites of summary.csv/parquet while the sweep runs


class SweepError(SpecError):
    """A malformed sweep file or sweep directory (names the file and the key); exit 2."""


class ClusterError(RodrunError):
    """The Dask scheduler could not be reached or the cluster failed; exit 1."""

    exit_code = 1


# ------------------------------------------------------------- YAML values
def _number_text(v: float) -> str:
    if math.isnan(v) or math.isinf(v):
        return ".nan" if math.isnan(v) else (".inf" if v > 0 else "-.inf")
    text = repr(float(v))
    mantissa, e, exponent = text.partition("e")
    if e:  # PyYAML (YAML 1.1) reads a float only with a dot and a signed exponent: 1e-05 -> 1.0e-05
        if "." not in mantissa:
            mantissa += ".0"
        if exponent[0] not in "+-":
            exponent = "+" + exponent
        text = f"{mantissa}e{exponent}"
    return text


def yaml_value(value: Any) -> str:
    """A value as flow-style YAML text that ``yaml.safe_load`` reads back exactly (for --set)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return _number_text(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a YAML double-quoted scalar
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {yaml_value(v)}" for k, v in value.items()) + "}"
    if hasattr(value, "item"):  # a numpy scalar
        return yaml_value(value.item())
    raise SweepError(f"cannot write {value!r} ({type(value).__name__}) as a spec value")


def _short(value: Any, limit: int = 40) -> str:
    text = yaml_value(value) if not isinstance(value, str) else value
    return text if len(text) <= limit else text[: limit - 3] + "..."


# ------------------------------------------------------------------ points
@dataclass(frozen=True)
class Axis:
    """One swept spec field: its dotted path, how it is combined, and its values in order."""

    path: str
    kind: str  # "grid" | "zip" | "random"
    values: tuple
    distribution: dict | None = None  # random axes: {"uniform": [a, b]} etc.


@dataclass(frozen=True)
class Point:
    """One run of the sweep: index, directory label, swept values and the overrides that make it."""

    index: int
    label: str
    values: dict  # dotted path -> value (axes, plus "repeat" and "seed" when repeats > 1)
    overrides: tuple[str, ...]  # after the sweep's `set`


@dataclass
class Sweep:
    """A parsed sweep file, expanded into points (not yet validated against the spec schema)."""

    name: str
    source: Path
    text: str
    base: Path
    set: tuple[str, ...]
    axes: list[Axis]
    repeats: int
    points: list[Point]
    description: str = ""

    @property
    def columns(self) -> list[str]:
        """The swept-value columns of the summary, in order."""
        cols = [a.path for a in self.axes]
        if self.repeats > 1:
            cols += ["repeat", "seed"]
        return cols

    def to_json(self) -> dict:
        return {
            "format": 1,
            "name": self.name,
            "source": str(self.source),
            "base": str(self.base),
            "set": list(self.set),
            "repeats": self.repeats,
            "axes": [{"path": a.path, "kind": a.kind, "values": list(a.values),
                      **({"distribution": a.distribution} if a.distribution else {})} for a in self.axes],
            "columns": self.columns,
            "points": [{"index": p.index, "label": p.label, "values": p.values, "overrides": list(p.overrides)}
                       for p in self.points],
        }


def _fail(source: Path | str, where: str, message: str) -> SweepError:
    return SweepError(f"sweep {source}: {where}: {message}")


def _values(source: Path, where: str, spec: Any) -> tuple:
    """An axis' value list: a YAML list, or {linspace: [a, b, n]} / {logspace: [a, b, n]} (endpoints, not exponents)."""
    import numpy as np

    if isinstance(spec, list):
        if not spec:
            raise _fail(source, where, "needs at least one value")
        return tuple(spec)
    if isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in ("linspace", "logspace"):
        how, args = next(iter(spec.items()))
        if (not isinstance(args, list) or len(args) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in args)
                or int(args[2]) != args[2] or args[2] < 1):
            raise _fail(source, where, f"{how} needs [start, stop, count] (numbers, count >= 1), got {_short(args)}")
        a, b, n = float(args[0]), float(args[1]), int(args[2])
        if n > MAX_POINTS:
            raise _fail(source, where, f"{how} count {n} is over the limit of {MAX_POINTS} points per sweep")
        if how == "logspace" and not (a > 0 and b > 0):
            raise _fail(source, where, f"logspace needs start and stop > 0, got {_short(args)}")
        values = np.linspace(a, b, n) if how == "linspace" else np.geomspace(a, b, n)
        return tuple(float(v) for v in values)
    raise _fail(source, where, f"expected a list of values or {{linspace|logspace: [start, stop, count]}}, got {_short(spec)}")


def _sample(source: Path, where: str, dist: Any, rng, n: int) -> tuple[tuple, dict]:
    if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
        raise _fail(source, where, f"expected one of {{{', '.join(d + ': [a, b]' for d in DISTRIBUTIONS)}}}, got {_short(dist)}")
    how, args = next(iter(dist.items()))
    if not isinstance(args, list) or len(args) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in args):
        raise _fail(source, where, f"{how} needs two numbers, got {_short(args)}")
    a, b = float(args[0]), float(args[1])
    if how == "uniform":
        if not a < b:
            raise _fail(source, where, f"uniform needs low < high, got {_short(args)}")
        values = rng.uniform(a, b, size=n)
    elif how == "normal":
        if not b >= 0:
            raise _fail(source, where, f"normal needs [mean, std] with std >= 0, got {_short(args)}")
        values = rng.normal(a, b, size=n)
    else:
        if not 0 < a < b:
            raise _fail(source, where, f"log_uniform needs 0 < low < high, got {_short(args)}")
        values = __import__("numpy").exp(rng.uniform(math.log(a), math.log(b), size=n))
    return tuple(float(v) for v in values), {how: [a, b]}


def _label_part(path: str, value: Any, short_names: dict[str, str]) -> str:
    if isinstance(value, dict) and "kind" in value:
        value = value["kind"]
    if isinstance(value, float):
        text = format(value, ".4g")
    elif isinstance(value, (str, int)):
        text = str(value)
    else:
        text = yaml_value(value)
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{short_names[path]}_{text.replace('+', '')}").strip("_")


def _short_names(paths: Sequence[str]) -> dict[str, str]:
    """Last path component per axis, or more components where two axes would share one."""
    out = {}
    for p in paths:
        parts = p.split(".")
        k = 1
        while k < len(parts) and sum(1 for q in paths if q.split(".")[-k:] == parts[-k:]) > 1:
            k += 1
        out[p] = "_".join(parts[-k:])
    return out


def load_sweep(path: str | Path, *, text: str | None = None, base: str | Path | None = None) -> Sweep:
    """Parse and expand a sweep file into points (see the module docstring for the format).

    text/base: a stored copy of the sweep file and its absolute base path (``--resume``).
    Raises SweepError naming the file and the key for any malformed part.
    """
    import numpy as np

    from .yamlio import MAX_SPEC_BYTES, parse_yaml

    source = Path(path)
    if text is None:  # regular files only (a FIFO or device is refused, never read), size-capped
        from .safeio import read_user_text

        text = read_user_text(source, "sweep", SweepError, max_bytes=MAX_SPEC_BYTES)
    try:  # the spec's YAML limits (aliases, size), duplicate keys refused, YAML 1.2 floats (1e-4 is a number)
        data = parse_yaml(text, f"sweep {source}")
    except SpecError as err:
        raise SweepError(str(err)) from None
    if not isinstance(data, dict):
        raise SweepError(f"sweep {source}: expected a mapping with keys {', '.join(SWEEP_KEYS)}, got {type(data).__name__}")
    unknown = [k for k in data if k not in SWEEP_KEYS]
    if unknown:
        raise _fail(source, str(unknown[0]), f"not a sweep key (expected one of: {', '.join(SWEEP_KEYS)})")

    name = data.get("name", re.sub(r"[^A-Za-z0-9_.-]", "_", source.stem))
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise _fail(source, "name", f"must be letters, digits, '_', '.', '-' (got {name!r})")
    if base is None:
        if not isinstance(data.get("base"), str):
            raise _fail(source, "base", f"the base spec file is required (a path), got {data.get('base')!r}")
        base_path = Path(data["base"]).expanduser()
        base_path = base_path if base_path.is_absolute() else source.resolve().parent / base_path
    else:
        base_path = Path(base)
    base_path = base_path.resolve()
    if not base_path.is_file():
        raise _fail(source, "base", f"spec file {base_path} not found")

    fixed = data.get("set") or {}
    if isinstance(fixed, dict):
        set_overrides = tuple(f"{k}={yaml_value(v)}" for k, v in fixed.items())
    elif isinstance(fixed, list) and all(isinstance(s, str) and "=" in s for s in fixed):
        set_overrides = tuple(fixed)
    else:
        raise _fail(source, "set", f"expected a mapping {{path: value}} or a list of 'path=value', got {_short(fixed)}")

    axes: list[Axis] = []
    grid = data.get("grid") or {}
    if not isinstance(grid, dict):
        raise _fail(source, "grid", f"expected a mapping {{path: values}}, got {_short(grid)}")
    for p, vals in grid.items():
        axes.append(Axis(str(p), "grid", _values(source, f"grid.{p}", vals)))
    zipped = data.get("zip") or {}
    if not isinstance(zipped, dict):
        raise _fail(source, "zip", f"expected a mapping {{path: values}}, got {_short(zipped)}")
    zip_axes = [Axis(str(p), "zip", _values(source, f"zip.{p}", vals)) for p, vals in zipped.items()]
    if len({len(a.values) for a in zip_axes}) > 1:
        lengths = ", ".join(f"{a.path}: {len(a.values)}" for a in zip_axes)
        raise _fail(source, "zip", f"lists must have equal lengths (got {lengths})")
    axes += zip_axes
    rnd = data.get("random") or {}
    if not isinstance(rnd, dict) or any(k not in ("n", "seed", "axes") for k in rnd):
        raise _fail(source, "random", f"expected {{n: COUNT, seed: SEED, axes: {{path: distribution}}}}, got {_short(rnd)}")
    n_random = rnd.get("n", 0)
    if not isinstance(n_random, int) or isinstance(n_random, bool) or n_random < 0:
        raise _fail(source, "random.n", f"must be an integer >= 0, got {n_random!r}")
    rnd_seed = rnd.get("seed", 0)
    if not isinstance(rnd_seed, int) or isinstance(rnd_seed, bool) or rnd_seed < 0:
        raise _fail(source, "random.seed", f"must be an integer >= 0, got {rnd_seed!r}")
    rnd_axes = rnd.get("axes") or {}
    if not isinstance(rnd_axes, dict):
        raise _fail(source, "random.axes", f"expected a mapping {{path: distribution}}, got {_short(rnd_axes)}")
    if n_random > MAX_POINTS:
        raise _fail(source, "random.n", f"{n_random} samples is over the limit of {MAX_POINTS} points per sweep")
    if rnd_axes and n_random == 0:
        raise _fail(source, "random.n", "random.axes are given but n is 0 (no samples)")
    rng = np.random.default_rng(rnd_seed)
    random_axes = []
    for p, dist in rnd_axes.items():  # drawn in file order: the same file gives the same samples
        values, d = _sample(source, f"random.axes.{p}", dist, rng, n_random)
        random_axes.append(Axis(str(p), "random", values, d))
    axes += random_axes

    seen: dict[str, str] = {o.partition("=")[0].strip(): "set" for o in set_overrides}
    for a in axes:
        if a.path in seen:
            raise _fail(source, f"{a.kind}.{a.path}", f"the field is already set by {seen[a.path]}")
        seen[a.path] = a.kind
    repeats = data.get("repeats", 1)
    if not isinstance(repeats, int) or isinstance(repeats, bool) or not 1 <= repeats <= MAX_POINTS:
        raise _fail(source, "repeats", f"must be an integer in 1..{MAX_POINTS}, got {_short(repeats)}")
    if repeats > 1 and "seed" in seen:
        raise _fail(source, "repeats", f"repeats set the seed, which {seen['seed']} also sets")
    description = data.get("description", "")

    base_seed = 0
    if repeats > 1:
        from .spec import load_spec

        base_seed = _spec_or_fail(lambda: load_spec(base_path, list(set_overrides)), source, "set").seed

    count = math.prod(len(a.values) for a in axes if a.kind == "grid") * repeats
    count *= len(zip_axes[0].values) if zip_axes else 1
    count *= n_random if random_axes else 1
    if count > MAX_POINTS:
        raise _fail(source, "grid", f"{count} points is over the limit of {MAX_POINTS} per sweep (split the study)")
    grid_axes = [a for a in axes if a.kind == "grid"]
    combos: list[list[tuple[str, Any]]] = [[]]
    for a in grid_axes:
        combos = [c + [(a.path, v)] for c in combos for v in a.values]
    if zip_axes:
        combos = [c + [(a.path, a.values[i]) for a in zip_axes] for c in combos for i in range(len(zip_axes[0].values))]
    if random_axes:
        combos = [c + [(a.path, a.values[i]) for a in random_axes] for c in combos for i in range(n_random)]
    names = _short_names([a.path for a in axes] + (["repeat"] if repeats > 1 else []))
    width = max(4, len(str(len(combos) * repeats - 1)))
    points = []
    for combo in combos:
        for r in range(repeats):
            index = len(points)
            values = dict(combo)
            overrides = [f"{p}={yaml_value(v)}" for p, v in combo]
            parts = [_label_part(p, v, names) for p, v in combo]
            if repeats > 1:
                values.update(repeat=r, seed=base_seed + r)
                overrides.append(f"seed={base_seed + r}")
                parts.append(f"r{r}")
            label = "-".join([f"{index:0{width}d}", *parts])[:100].rstrip("-_.")
            overrides.append(f"name={yaml_value(f'{name}.{label}')}")
            points.append(Point(index, label, values, tuple(overrides)))
    return Sweep(name=name, source=source, text=text, base=base_path, set=set_overrides, axes=axes,
                 repeats=repeats, points=points, description=str(description))


def _spec_or_fail(make: Callable[[], Any], source: Path, where: str):
    import pydantic

    from .spec import format_validation_error

    try:
        return make()
    except pydantic.ValidationError as err:
        raise _fail(source, where, format_validation_error(err)) from None
    except RodrunError as err:
        raise _fail(source, where, "; ".join(" ".join(ln.split()) for ln in str(err).splitlines() if ln.strip())) from None


def validate_points(sweep: Sweep) -> list:
    """The validated ExperimentSpec of every point, in order; nothing runs.

    Raises SweepError naming the first invalid point (index, its overrides, the spec error)
    and how many others are invalid.
    """
    import pydantic

    from .spec import format_validation_error, load_spec

    specs, bad = [], []
    for p in sweep.points:
        try:  # load_spec validates and resolves everything a run needs (every cross-field check)
            specs.append(load_spec(sweep.base, [*sweep.set, *p.overrides]))
        except pydantic.ValidationError as err:
            bad.append((p, format_validation_error(err)))
        except RodrunError as err:
            bad.append((p, str(err)))
    if bad:
        p, why = bad[0]
        why = "; ".join(" ".join(line.split()) for line in why.splitlines() if line.strip())
        swept = ", ".join(f"{k}={_short(v)}" for k, v in p.values.items()) or "no swept values"
        more = f" ({len(bad) - 1} more invalid point{'s' if len(bad) > 2 else ''})" if len(bad) > 1 else ""
        raise SweepError(f"sweep {sweep.source}: point {p.index} ({swept}): {why}{more}; nothing was run")
    return specs


# ------------------------------------------------------------- one point
@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point (small, picklable)."""

    index: int
    label: str
    spec_yaml: str  # the resolved spec (rodrun.spec.dump_resolved): what a worker rebuilds the point from
    run_dir: str  # absolute
    logs: bool
    spec: Any = None  # the validated Experiment itself, in-process only (never shipped to a worker)

    def remote(self) -> "PointTask":
        """The task as sent to another process: text only (a few kB), no live objects."""
        return replace(self, spec=None)


def _rebuild(spec_yaml: str):
    """The Experiment of a resolved spec, checked to resolve to the same text (the validated point)."""
    from . import spec as spec_mod

    if hasattr(spec_mod, "experiment_from_yaml"):
        exp = spec_mod.experiment_from_yaml(spec_yaml, "sweep point")
    else:  # pragma: no cover - older spec module
        exp = spec_mod.parse_spec(yaml.safe_load(spec_yaml), "sweep point")
    if spec_mod.dump_resolved(exp) != spec_yaml:
        raise SweepError("the point's resolved spec does not read back to itself in the worker "
                         "(different rodrun versions on the workers?)")
    return exp


def run_point(task: PointTask, stop: Callable[[], bool] | None = None) -> dict:
    """Run one point through runner.run_sim; never raises for a failing point (status "error").

    Returns {index, status, message, metrics, host, elapsed}; status "skipped" if stop() was
    already true before the run started (nothing is created then).
    """
    from .runner import run_sim

    t0, c0 = time.perf_counter(), time.thread_time()
    out = {"index": task.index, "host": socket.gethostname()}
    if stop is not None and stop():
        return {**out, "status": "skipped", "message": "", "metrics": None, "elapsed": 0.0, "cpu_time": 0.0}
    try:
        spec = task.spec if task.spec is not None else _rebuild(task.spec_yaml)
        outcome = run_sim(spec, out=Path(task.run_dir), stop=stop, log=task.logs, record=False)
        end = outcome.result.end
        out.update(status=end.status, message=end.message, metrics=outcome.metrics)
    except KeyboardInterrupt:  # a second signal while a point was stopping (its log is closed by run_sim)
        out.update(status="interrupted", message="stopped by a second signal", metrics=None)
    except Exception as err:  # noqa: BLE001 - a raising point is a result, not a crash of the sweep
        text = " ".join(str(err).split())
        out.update(status="error", message=text if isinstance(err, RodrunError) else f"{type(err).__name__}: {text}",
                   metrics=None)
    out["elapsed"] = time.perf_counter() - t0
    out["cpu_time"] = time.thread_time() - c0  # this thread's CPU: what the point cost, whatever else runs
    return out


# Local pool workers: a shared byte the parent sets to ask running points to stop.
_WORKER_STOP = None


def _init_pool_worker(flag) -> None:
    global _WORKER_STOP
    _WORKER_STOP = flag
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the parent, which decides
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's (forked) deferred handler
    try:  # a forked worker is not the `rodrun` command: its stop request comes through `flag` only
        from . import signals

        signals.consume()
    except (ImportError, AttributeError):  # pragma: no cover
        pass


def _pool_stop() -> bool:
    return bool(_WORKER_STOP is not None and _WORKER_STOP.value)


def _run_point_pool(task: PointTask) -> dict:
    return run_point(task, _pool_stop)


class _DaskStop:
    """The cluster-wide stop request (a distributed.Event), looked at most every DASK_STOP_POLL s."""

    def __init__(self, name: str) -> None:
        self.name, self._event, self._next, self._set = name, None, 0.0, False

    def __call__(self) -> bool:
        now = time.monotonic()
        if self._set or now < self._next:
            return self._set
        self._next = now + DASK_STOP_POLL
        try:
            if self._event is None:
                from distributed import Event

                self._event = Event(self.name)
            self._set = bool(self._event.is_set())
        except Exception:  # noqa: BLE001 - a scheduler hiccup must not cost the run
            pass
        return self._set


def _run_point_dask(task: PointTask, stop_event: str) -> dict:
    return run_point(task, _DaskStop(stop_event))


# --------------------------------------------------------------- executors
def _cpu_count() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class _Interrupt:
    """SIGINT/SIGTERM in the sweep's process: set a flag; a second one raises KeyboardInterrupt."""

    def __init__(self, also: Callable[[], bool] | None = None) -> None:
        from .runner import StopFlag

        self.flag = StopFlag()
        self.also = also

    def __call__(self) -> bool:
        return self.flag() or bool(self.also and self.also())

    def __enter__(self) -> "_Interrupt":
        self.flag.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.flag.__exit__(*exc)


def _run_inprocess(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: _Interrupt) -> None:
    for task in tasks:
        if stopping():
            return
        # stop=None: run_sim's own SIGINT handler ends the running point cleanly (status interrupted)
        result = run_point(task, stopping.also)
        on_result(result)
        if result["status"] == "interrupted":
            return


def warm_up() -> None:
    """Load the compiled kernels and everything a point uses with a 10-step run in a scratch directory.

    Only an optimization (measured: a worker's first point 1.2-1.5 s -> 0.2 s under load 6):
    any failure here is left to show in the points themselves.
    """
    import tempfile

    try:  # the whole path of a point: spec, simulate, the MCAP writer, metrics (in a scratch directory)
        from .runner import run_sim
        from .spec import load_spec

        with tempfile.TemporaryDirectory(prefix="rodrun-warm-") as scratch:
            run_sim(load_spec(None, ["sim.duration=0.001", "metrics.window=[0.0, null]"]), out=Path(scratch) / "run",
                    stop=lambda: False)
    except Exception:  # noqa: BLE001 - an exception here would take the forkserver down with it
        pass


def _pool_context():
    """How the local workers are started: ``(multiprocessing context, name)``.

    * ``fork`` (Linux, and this process runs a single thread, as ``rodrun sweep`` does before its
      progress bar starts): the workers are copies of this process, with rodrun imported and the
      kernels loaded by :func:`warm_up` first, so they start in milliseconds;
    * ``forkserver`` otherwise (a process with other threads, e.g. a notebook or a Dask client, must
      not fork): a fresh server process imports rodrun and loads the kernels once
      (``rodrun._sweep_warmup``) and the workers are forked from it (~1.5-3 s to start).
    """
    import multiprocessing as mp
    import threading

    if sys.platform.startswith("linux") and threading.active_count() == 1:
        warm_up()
        return mp.get_context("fork"), "fork"
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["rodrun.sweep", "rodrun.runner", "rodrun.sim", "rodrun.log", "rodrun._sweep_warmup"])
    return ctx, "forkserver"


def _run_pool(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: _Interrupt,
              workers: int, started: Callable[[], None]) -> None:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # one BLAS thread per worker: the workers are the parallelism
    ctx, _ = _pool_context()
    flag = ctx.RawValue("b", 0)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker, initargs=(flag,))
    try:
        pending = {pool.submit(_run_point_pool, t.remote()): t for t in tasks}
        started()  # the workers exist now (a fork context starts them all at the first submit)
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                if fut.cancelled():
                    continue
                err = fut.exception()
                if err is not None:  # the worker process died (BrokenProcessPool): a result too
                    on_result({"index": task.index, "status": "error", "host": socket.gethostname(),
                               "message": f"worker failed: {type(err).__name__}: {' '.join(str(err).split())}",
                               "metrics": None, "elapsed": 0.0})
                else:
                    on_result(fut.result())
            if stopping() and not flag.value:
                flag.value = 1  # running points stop at their next tick; queued ones return "skipped"
                for fut in pending:
                    fut.cancel()
    finally:
        flag.value = 1
        pool.shutdown(wait=True, cancel_futures=True)


def _connect(scheduler: str):
    """A distributed.Client of the scheduler, before anything is written (ClusterError if unreachable)."""
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError('--scheduler needs Dask distributed: pip install "rodrun[dask]"') from None
    match = re.fullmatch(r"(?:(tcp|tls|ws|wss)://)?(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9_.-]+)(?::(\d{1,5}))?/?", scheduler.strip())
    if match is None or (match.group(3) is not None and not 1 <= int(match.group(3)) <= 65535):
        raise SweepError(f"--scheduler {scheduler!r}: expected a Dask scheduler address like tcp://host:8786")
    try:
        return Client(scheduler.strip(), timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        raise ClusterError(f"--scheduler {scheduler}: cannot connect ({' '.join(str(err).split())})") from None


def _run_dask(tasks: Sequence[PointTask], on_result: Callable[[dict], None], stopping: _Interrupt,
              client) -> None:
    from distributed import Event, as_completed

    stop_name = f"rodrun-sweep-stop-{uuid.uuid4().hex}"
    try:
        event = Event(stop_name, client=client)
        futures = {}
        for t in tasks:
            fut = client.submit(_run_point_dask, t.remote(), stop_name, key=f"rodrun-point-{stop_name[-32:]}-{t.index}",
                                pure=False, priority=-t.index)
            futures[fut] = t
        arrivals = as_completed(list(futures), loop=client.loop, raise_errors=False)
        asked = False
        while not arrivals.is_empty():
            done = arrivals.next_batch(block=False) if arrivals.has_ready() else []
            if not done:
                time.sleep(0.05)
            for fut in done:
                task = futures[fut]
                if fut.status == "finished":
                    on_result(fut.result())
                elif fut.status != "cancelled":
                    err = fut.exception()
                    on_result({"index": task.index, "status": "error", "host": "", "metrics": None, "elapsed": 0.0,
                               "message": f"task failed on the cluster: {type(err).__name__}: {' '.join(str(err).split())}"})
            if stopping() and not asked:
                asked = True
                event.set()  # running points stop within DASK_STOP_POLL s; queued ones return "skipped"
    finally:
        try:
            Event(stop_name, client=client).set()  # stragglers (e.g. after a lost connection) stop too
        except Exception:  # noqa: BLE001 - a lost connection must not hide the real error
            pass


# --------------------------------------------------------------- the sweep
@dataclass
class SweepOutcome:
    """What a sweep left: its directory, every point's result (by index) and how it ended."""

    out_dir: Path
    sweep: Sweep
    results: dict[int, dict]
    ran: int  # points run by this call
    skipped: int  # points already final (resume)
    interrupted: bool
    wall_time: float
    executor: str

    def counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for r in self.results.values():
            c[r["status"]] = c.get(r["status"], 0) + 1
        return c

    def report(self) -> list[str]:
        """A few lines for the terminal: counts per status, speed, how to go on."""
        counts = ", ".join(f"{n} {s}" for s, n in sorted(self.counts().items())) or "none finished"
        lines = [f"{len(self.sweep.points)} points: {counts}" + (f" ({self.skipped} from before)" if self.skipped else "")]
        rate = f", {60 * self.ran / self.wall_time:.3g} points/min" if self.ran and self.wall_time > 0 else ""
        lines.append(f"ran {self.ran} in {self.wall_time:.3g} s on {self.executor}{rate}")
        if self.exit_code == 130:
            lines.append(f"interrupted: rodrun sweep --resume {self.out_dir} runs the rest")
        return lines

    @property
    def exit_code(self) -> int:
        if self.interrupted or len(self.results) < len(self.sweep.points):
            return 130
        return 1 if any(r["status"] == "error" for r in self.results.values()) else 0


def default_sweep_dir(name: str, root: Path = SWEEPS_ROOT) -> Path:
    from .runner import default_run_dir

    return default_run_dir(name, root)


def _claim(out_dir: Path, explicit: bool) -> None:
    """Create/claim the sweep directory: a new or empty one (never a used one)."""
    if explicit:
        if out_dir.exists() and not out_dir.is_dir():
            raise SweepError(f"--out {out_dir}: exists and is not a directory")
        if out_dir.is_dir() and any(out_dir.iterdir()):
            raise SweepError(f"--out {out_dir}: exists and is not empty (a sweep never writes into a used "
                             "directory; --resume DIR continues a sweep)")
        blocker = next((q for q in out_dir.parents if q.exists()), None)
        if not out_dir.exists() and blocker is not None and not blocker.is_dir():
            raise SweepError(f"--out {out_dir}: cannot create a directory under {blocker}, which is a file")
        out_dir.mkdir(parents=True, exist_ok=True)
    else:
        out_dir.mkdir(parents=True, exist_ok=False)
    try:  # exclusive creation: two sweeps racing for one empty directory cannot both win
        with open(out_dir / "sweep.json", "x", encoding="utf-8"):
            pass
    except FileExistsError:
        raise SweepError(f"--out {out_dir}: claimed by another sweep") from None


class _Lock:
    """An advisory lock on DIR/.lock while a sweep runs in it (a second `--resume DIR` is refused)."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / ".lock"
        self.fd: int | None = None

    def __enter__(self) -> "_Lock":
        try:
            import fcntl
        except ImportError:  # no advisory locks on this platform
            return self
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise SweepError(f"{self.path.parent}: another rodrun sweep is running in this directory") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing releases the lock


def _read_journal(out_dir: Path) -> dict[int, dict]:
    """The last result per point index in results.jsonl (a torn last line is ignored)."""
    results: dict[int, dict] = {}
    path = out_dir / "results.jsonl"
    if not path.exists():
        return results
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill mid-write: that point simply runs again
        if isinstance(rec, dict) and isinstance(rec.get("index"), int):
            results[rec["index"]] = rec
    return results


def run_sweep(
    sweep: Sweep,
    out_dir: Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    logs: bool = True,
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> SweepOutcome:
    """Validate every point, then run the points not yet final; write the summary on every exit path.

    out_dir: the sweep directory (new or empty; None = runs/sweeps/<name>/<stamp>/); with
    resume=True an existing sweep directory whose final points are skipped. workers: local
    processes (None = the CPU count, 1 = in-process); scheduler: a Dask scheduler address
    (overrides workers). logs=False: no run.mcap per point. on_start(total, already_done) and
    on_result(result) report progress. stop: polled between points (and, in-process, during
    them); SIGINT/SIGTERM also stop the sweep (the running points end as "interrupted").
    """
    specs = validate_points(sweep)  # every point, before anything is created
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    explicit = out_dir is not None
    out_dir = Path(out_dir) if explicit else default_sweep_dir(sweep.name)
    if resume and not (out_dir / "sweep.json").is_file():
        raise SweepError(f"--resume {out_dir}: not a sweep directory (no sweep.json)")
    client = _connect(scheduler) if scheduler else None  # an unreachable cluster fails before any file
    try:
        with _Interrupt(stop) as stopping:  # from the first file on, a signal stops the sweep cleanly
            return _run_claimed(sweep, specs, out_dir, explicit, stopping, workers=workers, scheduler=scheduler,
                                client=client, resume=resume, logs=logs, on_start=on_start, on_result=on_result)
    finally:
        if client is not None:
            try:
                client.close()
            except Exception:  # noqa: BLE001 - closing a lost connection must not hide the real error
                pass


def _run_claimed(sweep: Sweep, specs: Sequence, out_dir: Path, explicit: bool, stopping: _Interrupt, *,
                 workers: int | None, scheduler: str | None, client, resume: bool, logs: bool,
                 on_start: Callable[[int, int], None] | None, on_result: Callable[[dict], None] | None) -> SweepOutcome:
    if not resume:
        _claim(out_dir, explicit)
    with _Lock(out_dir):  # one sweep process per directory (a second --resume DIR is refused)
        done: dict[int, dict] = {}
        if resume:
            done = _resumable(out_dir, sweep, specs)
        else:
            (out_dir / "sweep.yaml").write_text(sweep.text, encoding="utf-8")
            (out_dir / "sweep.json").write_text(json.dumps(sweep.to_json(), indent=1) + "\n", encoding="utf-8")
        return _run_locked(sweep, specs, out_dir.resolve(), done, stopping, workers=workers, scheduler=scheduler,
                           client=client, logs=logs, on_start=on_start, on_result=on_result)


def _run_locked(sweep: Sweep, specs: Sequence, out_dir: Path, done: dict[int, dict], stopping: _Interrupt, *,
                workers: int | None, scheduler: str | None, client, logs: bool,
                on_start: Callable[[int, int], None] | None, on_result: Callable[[dict], None] | None) -> SweepOutcome:
    from .spec import dump_resolved

    results = dict(done)
    todo = []
    for p, spec in zip(sweep.points, specs):
        if p.index in done:
            continue
        run_dir = out_dir / p.label
        if run_dir.exists():  # a partial directory of an earlier, unfinished attempt of this point
            shutil.rmtree(run_dir)
        todo.append(PointTask(p.index, p.label, dump_resolved(spec), str(run_dir), logs, spec))
    n_workers = 1 if scheduler else min(workers or _cpu_count(), max(1, len(todo)))
    executor = f"dask {scheduler}" if scheduler else "in-process" if n_workers == 1 else f"{n_workers} local processes"

    def started() -> None:
        if on_start is not None:
            on_start(len(sweep.points), len(done))

    journal = open(out_dir / "results.jsonl", "a", encoding="utf-8")
    last_write = [time.monotonic()]
    ran = [0]
    by_index = {p.index: p for p in sweep.points}

    def record(result: dict) -> None:
        if result["status"] == "skipped":
            return
        p = by_index[result["index"]]
        rec = {"index": p.index, "point": p.label, "values": p.values, "status": result["status"],
               "message": result.get("message") or "", "metrics": result.get("metrics"),
               "run": p.label, "host": result.get("host", ""), "elapsed": result.get("elapsed", 0.0),
               "cpu_time": result.get("cpu_time")}
        journal.write(json.dumps(rec, allow_nan=False) + "\n")
        journal.flush()
        results[p.index] = rec
        ran[0] += 1
        if time.monotonic() - last_write[0] > SUMMARY_EVERY:
            write_summary(out_dir, sweep, results)
            last_write[0] = time.monotonic()
        if on_result is not None:
            on_result(rec)

    t0 = time.perf_counter()
    interrupted = False
    try:
        if not todo:
            started()
        elif scheduler:
            started()
            _run_dask(todo, record, stopping, client)
        elif n_workers == 1:
            started()
            _run_inprocess(todo, record, stopping)
        else:  # the progress bar (a thread) starts once the workers exist: they may be forked
            _run_pool(todo, record, stopping, n_workers, started)
    except KeyboardInterrupt:  # a second signal (library use): the summary below still holds what finished
        interrupted = True
    finally:
        journal.close()
        write_summary(out_dir, sweep, results)
    interrupted = interrupted or stopping() or any(r["status"] == "interrupted" for r in results.values())
    return SweepOutcome(out_dir=out_dir, sweep=sweep, results=results, ran=ran[0], skipped=len(done),
                        interrupted=interrupted, wall_time=time.perf_counter() - t0, executor=executor)


def _resumable(out_dir: Path, sweep: Sweep, specs: Sequence) -> dict[int, dict]:
    """Final results of an earlier run of this sweep in out_dir (each checked against its spec)."""
    from .spec import dump_resolved

    done = {}
    for index, rec in _read_journal(out_dir).items():
        if index >= len(sweep.points) or rec.get("status") not in FINAL_STATUSES:
            continue
        p = sweep.points[index]
        run_dir = out_dir / p.label
        if rec.get("point") != p.label or not (run_dir / "metrics.json").is_file():
            continue  # gone or renamed: run it again
        stored = run_dir / "spec.resolved.yaml"
        if not stored.is_file() or stored.read_text(encoding="utf-8") != dump_resolved(specs[index]):
            raise SweepError(f"--resume {out_dir}: point {index} ({p.label}) was run from a different spec "
                             f"(was {sweep.base} edited?); start a new sweep")
        done[index] = rec
    return done


def open_sweep_dir(out_dir: Path) -> Sweep:
    """The sweep stored in a sweep directory (sweep.yaml + sweep.json's absolute base)."""
    out_dir = Path(out_dir)
    meta_path, copy = out_dir / "sweep.json", out_dir / "sweep.yaml"
    if not out_dir.is_dir():
        raise SweepError(f"{out_dir}: not a sweep directory (not found)")
    if not meta_path.is_file() or not copy.is_file():
        raise SweepError(f"{out_dir}: not a sweep directory (no sweep.json and sweep.yaml)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SweepError(f"{meta_path}: unreadable ({err})") from None
    if not isinstance(meta, dict) or "base" not in meta:
        raise SweepError(f"{meta_path}: unreadable (no base)")
    return load_sweep(Path(meta.get("source") or copy), text=copy.read_text(encoding="utf-8"), base=meta["base"])


def resume_sweep(out_dir: Path, sweep_file: Path | None = None, **kwargs: Any) -> SweepOutcome:
    """Run the points of the sweep in out_dir that are not final yet (completed/diverged are kept)."""
    sweep = open_sweep_dir(out_dir)
    if sweep_file is not None:
        given = Path(sweep_file).read_text(encoding="utf-8") if Path(sweep_file).is_file() else None
        if given != sweep.text:
            raise SweepError(f"--resume {out_dir}: {sweep_file} differs from the sweep.yaml stored there "
                             "(resume runs the stored sweep; leave out the SWEEP argument)")
    return run_sweep(sweep, out_dir, resume=True, **kwargs)


# ----------------------------------------------------------------- summary
def _flat_metrics(metrics: dict | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in (metrics or {}).items():
        if k in ("status", "message", "reasons"):
            continue  # the status/message columns; reasons stay in metrics.json
        if isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                out[f"{k}.{i}"] = x
        elif not isinstance(v, dict):
            out[k] = v
    return out


def _cell(v: Any) -> Any:
    return v if v is None or isinstance(v, (bool, int, float, str)) else yaml_value(v)


def summary_rows(sweep: Sweep, results: dict[int, dict]) -> tuple[list[str], list[dict]]:
    """(columns, rows) of the summary: one row per finished point, by index."""
    from .metrics import NUMERIC_METRICS

    rows, metric_cols = [], []
    for index in sorted(results):
        rec = results[index]
        flat = _flat_metrics(rec.get("metrics"))
        for k in flat:
            if k not in metric_cols:
                metric_cols.append(k)
        row = {"index": index, "point": rec["point"]}
        for c in sweep.columns:
            row[c] = _cell(rec["values"].get(c))
        row.update(status=rec["status"], message=rec.get("message") or "")
        row.update(flat)
        row.update(run=rec["run"], host=rec.get("host", ""), elapsed=rec.get("elapsed"), cpu_time=rec.get("cpu_time"))
        rows.append(row)
    order = {m: i for i, m in enumerate(NUMERIC_METRICS)}
    metric_cols.sort(key=lambda m: (order.get(m.split(".")[0], len(order)), m))
    columns = ["index", "point", *sweep.columns, "status", "message", *metric_cols, "run", "host", "elapsed", "cpu_time"]
    return columns, [{c: r.get(c) for c in columns} for r in rows]


def _csv_text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _arrow_column(values: list):
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else _csv_text(v)) for v in values],
                    type=pa.string())


def write_summary(out_dir: Path, sweep: Sweep, results: dict[int, dict]) -> tuple[Path, Path]:
    """Write summary.csv and summary.parquet (atomically: a reader never sees half a file)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns, rows = summary_rows(sweep, results)

    def write_csv(tmp: Path) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_text(r[c]) for c in columns])
        tmp.write_text(buf.getvalue(), encoding="utf-8")

    def write_parquet(tmp: Path) -> None:
        table = pa.table({c: _arrow_column([r[c] for r in rows]) for c in columns})
        pq.write_table(table, tmp)

    csv_path, pq_path = out_dir / "summary.csv", out_dir / "summary.parquet"
    write_atomically(csv_path, write_csv)
    write_atomically(pq_path, write_parquet)
    return csv_path, pq_path


def read_summary(out_dir: Path) -> list[dict]:
    """The rows of a sweep directory's summary.parquet (typed), in point order."""
    import pyarrow.parquet as pq

    path = Path(out_dir) / "summary.parquet"
    if not path.is_file():
        raise SweepError(f"{out_dir}: no summary.parquet (not a sweep directory, or no point finished)")
    try:
        return pq.read_table(path).to_pylist()
    except Exception as err:  # noqa: BLE001 - any unreadable file is bad input
        raise SweepError(f"{path}: unreadable parquet ({' '.join(str(err).split())})") from None


# ---------------------------------------------------------------- progress
class SweepProgress:
    """A rich progress bar over points with ETA and status counts (stderr, for a TTY)."""

    def __init__(self, stream=None) -> None:
        import sys

        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[counts]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(file=stream or sys.stderr), transient=True,
        )
        self.counts: dict[str, int] = {}
        self._task = None

    def start(self, total: int, already: int) -> None:
        self.progress.start()
        self._task = self.progress.add_task("sweep", total=total, completed=already,
                                            counts=f"({already} from before)" if already else "")

    def result(self, rec: dict) -> None:
        self.counts[rec["status"]] = self.counts.get(rec["status"], 0) + 1
        text = ", ".join(f"{v} {k}" for k, v in sorted(self.counts.items()))
        self.progress.update(self._task, advance=1, counts=text)

    def stop(self) -> None:
        self.progress.stop()
