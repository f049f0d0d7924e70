"""The `rodrun` command line: thin Typer commands over the library.

Every command body runs inside :func:`_run_cli`, the one place that turns
errors into exit codes: a RodrunError exits with its ``exit_code`` after one
line on stderr (``spec error: model.N: ...``); stray pydantic/YAML/OS errors
are converted at this edge; no traceback ever reaches the user (set
RODRUN_DEBUG=1 to see one for an internal error).

Exit codes (the same in the README and in every command's --help):
0 ok; 1 `check` found a regression, or an internal, I/O or viewer error (the
stderr line says which); 2 bad input (spec, --set, option, file, log), nothing
written; 3 the run diverged; 130 interrupted (SIGINT/SIGTERM at any moment,
one line on stderr, the run's log finalized if one was started).

Signals are handled from the first line of :func:`main` (rodrun.signals), before
any heavy import; a closed stdout (``rodrun schema | head -1``) ends quietly with 0 (or
with the verdict `check` had already reached).

Nothing here patches typer or rich, and the module keeps no state: help pages are click's
plain ones (``rich_markup_mode=None``: no type column, so flags show no ``<bool>``), and the
tables go through :func:`_console`, whose closed-pipe hook is rich's documented subclass point.
"""

from __future__ import annotations

import gc
import json
import math
import os
import sys
from pathlib import Path
from typing import Annotated, Callable, Optional, Sequence

import typer

from . import __version__
from .errors import (DataError, Interrupted, LogError, ParameterError, RodrunError, SpecError, ViewerError,
                     ViewerUsageError)

app = typer.Typer(
    name="rodrun",
    help="Task-space control experiments for planar continuum robots on discrete Kirchhoff rod models.",
    no_args_is_help=True,
    epilog="Exit codes of every command: 0 ok; 1 `check` found a regression, or an internal, I/O or viewer "
    "error (the stderr line says which); 2 bad input (spec, --set, option, file, log); 3 the run diverged; "
    "130 interrupted (SIGINT/SIGTERM).",
    add_completion=True,
    rich_markup_mode=None,  # click's plain help: flags show no type column (typer's rich help says <bool>)
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

_PREFIX: dict[type, str] = {SpecError: "spec error", ParameterError: "parameter error", LogError: "log error",
                            ViewerError: "viewer error", DataError: "data error", Interrupted: "interrupted"}


def _prefix(err: RodrunError) -> str:
    return next((_PREFIX[c] for c in type(err).__mro__ if c in _PREFIX), "error")


def _fail(prefix: str, message: str, code: int) -> typer.Exit:
    """One stderr line per problem ('spec error: model.N: ...'); a message lists several on separate lines."""
    for text in str(message).split("\n") or [""]:
        line = " ".join(text.split())  # each problem on one line, always
        if line:
            print(f"{prefix}: {line}", file=sys.stderr)
    return typer.Exit(code)


def _run_cli(fn: Callable[[], int | None]) -> None:
    """Run a command body; map every error to one stderr line and an exit code."""
    import pydantic
    import yaml

    try:
        code = fn() or 0
    except typer.Exit:
        raise
    except RodrunError as err:
        raise _fail(_prefix(err), str(err), err.exit_code) from None
    except pydantic.ValidationError as err:
        from .spec import format_validation_error

        raise _fail("spec error", format_validation_error(err), SpecError.exit_code) from None
    except yaml.YAMLError as err:
        raise _fail("spec error", f"not valid YAML: {err}", SpecError.exit_code) from None
    except KeyboardInterrupt:  # not from rodrun's handlers (they never raise): e.g. a library's own
        raise _fail("interrupted", "KeyboardInterrupt", 130) from None
    except BrokenPipeError:  # the reader of stdout went away (| head -1): a quiet end
        from . import signals

        signals.stdout_closed()
        raise typer.Exit(0) from None
    except MemoryError:
        if os.environ.get("RODRUN_DEBUG"):
            raise
        raise _fail("error", "out of memory (RODRUN_DEBUG=1 shows where)", 1) from None
    except OSError as err:
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        raise _fail("error", f"{where}{err.strerror or err}", 1) from None
    except Exception as err:  # a bug: still one line, unless debugging
        if os.environ.get("RODRUN_DEBUG"):
            raise
        raise _fail("internal error", f"{type(err).__name__}: {err} (RODRUN_DEBUG=1 shows the traceback)", 1) from None
    from . import signals

    if signals.requested() is not None and code != 130:  # recorded while finishing: the work was done
        raise _fail("interrupted", f"{signals.describe()} received; stopped after finishing "
                    "(its output is complete)", 130)
    if code:
        raise typer.Exit(code)


def _console(**kwargs):
    """A rich Console for the tables that raises BrokenPipeError when stdout's reader goes away.

    rich's own ``on_broken_pipe`` ends the process with exit 1; its docstring names a subclass as
    the way to change that. The error then takes the one path every closed pipe takes
    (:func:`_run_cli`, :func:`_shown`).
    """
    from rich.console import Console

    class _PipeConsole(Console):
        def on_broken_pipe(self) -> None:
            raise BrokenPipeError("stdout closed")

    return _PipeConsole(**kwargs)


def _shown(code: int, show: Callable[[], None]) -> int:
    """Print a decided outcome and return its exit code: a closed stdout (``| head -1``) does not
    turn a regression (1) into a quiet 0."""
    try:
        show()
        sys.stdout.flush()
    except BrokenPipeError:
        from . import signals

        signals.stdout_closed()
    return code


def _version(value: bool) -> None:
    if value:
        print(f"rodrun {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Task-space control experiments for planar continuum robots on discrete Kirchhoff rod models."""


SpecArg = Annotated[Path, typer.Argument(help="Experiment spec (YAML), or a run.mcap to re-run its attached spec.")]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", metavar="PATH=VALUE", help="Override a spec field before validation, e.g. "
                 "--set sim.duration=0.5 (VALUE is YAML; repeatable)."),
]


FramesOpt = Annotated[int, typer.Option("--frames", metavar="K", help="Rerun, spatial runs: draw the material "
                      "frame (d1 red, d2 green, d3 blue) of every K-th plant link and the tip link; 0 = off.")]


# ----------------------------------------------------------------- sim
def _sim(spec_path: Path, overrides: Sequence[str], out: Path | None, quiet: bool, rerun: str | None = None,
         *, force: bool = False, bind: str | None = None, name: str | None = None, frames: int = 0) -> int:
    from .runner import run_name, run_sim, summary_rows
    from .spec import load_spec

    sinks = []
    if rerun is not None:
        from .viz import RerunSink, parse_rerun_option

        mode, target = parse_rerun_option(rerun)  # a bad --rerun value fails before the spec is read
    if bind is not None and (rerun is None or mode != "serve"):
        raise ViewerUsageError("--bind applies to --rerun serve only")
    if frames and rerun is None:
        raise ViewerUsageError("--frames applies to --rerun only")
    spec = load_spec(spec_path, list(overrides))
    named = [o for o in overrides if o.partition("=")[0].strip() == "name"]
    if name is not None or (overrides and not named):  # variants get their own name (plots, rodrun runs)
        spec = spec.replace(name=name if name is not None else run_name(spec.name, list(overrides)))
    if rerun is not None:
        from .viz3d import check_frames

        check_frames(frames, getattr(spec.model, "kind", "planar"))  # before the run: a planar rod has no frames
        sinks.append(RerunSink(mode, target, fps=spec.rerun.fps, bind=bind, material_frames=frames))
    progress = not quiet and sys.stderr.isatty()
    from . import signals

    with signals.deferred(after_start=True):  # once the run started, up to the printed summary: recorded, never fatal
        outcome = run_sim(spec, out=out, force=force, progress=progress, extra_sinks=sinks, record=False)
        print(outcome.run_dir)
        if not quiet:
            width = max(len(k) for k, _ in summary_rows(outcome))
            for key, value in summary_rows(outcome):
                print(f"  {key:<{width}}  {value}")
        sys.stdout.flush()
    end = outcome.result.end
    if end.status == "interrupted":
        name = signals.describe() or "stopped"
        signals.consume()  # reported here, once
        print(f"interrupted: {name} at t = {end.sim_time:.6g} s; the log is finalized with status interrupted",
              file=sys.stderr)
    elif sinks and sinks[0].mode == "serve" and sinks[0].connection is not None:
        from .viz import serve_until_interrupted

        serve_until_interrupted(sinks[0].connection)
    return outcome.exit_code


@app.command()
def sim(
    spec: SpecArg,
    set_: SetOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run directory: new, or an existing empty one "
                                                "(default runs/<name>/<YYYYmmdd-HHMMSS>/).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace the run files in a non-empty --out directory.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the run directory.")] = False,
    rerun: Annotated[Optional[str], typer.Option("--rerun", metavar="MODE", help="Also stream live to Rerun "
                     "(rerun.fps frames per simulated second, default 60): spawn | connect[=URL] | serve | save=PATH.")] = None,
    bind: Annotated[Optional[str], typer.Option("--bind", metavar="ADDR", help="Address the --rerun serve viewer "
                    "listens on (default 127.0.0.1, this machine only; e.g. 0.0.0.0 exposes it to the network).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Run name (runs/<name>/...; labels in plots). "
                    "Default: the spec's name, plus a short digest of the --set overrides when there are any.")] = None,
    frames: FramesOpt = 0,
) -> None:
    """Run one experiment: writes run.mcap, spec.resolved.yaml and metrics.json.

    Exit code 0 completed, 1 internal, I/O or viewer error (e.g. a log write over a full disk or
    ulimit -f, naming the file), 2 bad spec or option, or a run too large for memory/disk (nothing
    written), 3 diverged, 130 interrupted (SIGINT/SIGTERM at any moment: the log, if the run
    started, is finalized with status interrupted).
    """

    _run_cli(lambda: _sim(spec, set_ or [], out, quiet, rerun, force=force, bind=bind, name=name, frames=frames))


# ------------------------------------------------------------ validate
@app.command()
def validate(spec: SpecArg, set_: SetOpt = None) -> None:
    """Validate a spec and print what will run: the resolved spec (every default filled in), then the
    derived values (plant rod, link/node numbers of every placement, control sub-steps), warnings and
    what the --set overrides changed, as YAML comments."""

    def body() -> None:
        import yaml

        from .spec import dump_resolved, load

        exp, notes = load(spec, set_ or [])
        sys.stdout.write(dump_resolved(exp))
        derived = yaml.safe_dump(exp.resolved.summary(), sort_keys=False, default_flow_style=None, width=100)
        sys.stdout.write("# derived (computed once from the fields above):\n")
        sys.stdout.write("".join(f"#   {line}\n" for line in derived.splitlines()))
        for line in notes:
            sys.stdout.write(f"# --set: {line}\n")
        for line in exp.resolved.warnings:
            sys.stdout.write(f"# warning: {line}\n")
            print(f"warning: {line}", file=sys.stderr)

    _run_cli(body)


@app.command()
def schema(
    markdown: Annotated[bool, typer.Option("--markdown", help="Print the field reference as Markdown "
                                           "(docs/spec.md) instead of the JSON Schema.")] = False,
) -> None:
    """Print the JSON Schema of experiment specs (or, with --markdown, the readable field reference)."""

    def body() -> None:
        from .schema_doc import markdown_reference
        from .spec import json_schema

        if markdown:
            sys.stdout.write(markdown_reference())
        else:
            print(json.dumps(json_schema(), indent=2))

    _run_cli(body)


# --------------------------------------------------------------- modes
def _finite_or_none(values) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


#: the largest dense eigenproblem `rodrun modes` builds (~4 s at this size; 3000 took 34 s)
MODES_MAX_UNKNOWNS = 1500


@app.command()
def modes(
    spec: Annotated[Optional[Path], typer.Argument(help="Spec (YAML or run.mcap); default: the paper's rod.")] = None,
    set_: SetOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON {frequencies_hz, damping_ratios}.")] = False,
) -> None:
    """Natural frequencies (undamped, ascending) and damping ratios of the spec's PLANT about its static
    equilibrium under gravity; spatial rods: both bending families and torsion. Reads only the rod sections."""

    def body() -> None:
        from .spec import load_rods

        exp = load_rods(spec, set_ or [])
        plant = exp.resolved.plant
        unknowns = plant.N * (1 if exp.resolved.constants is None else 3)  # the dense eigenproblem's size
        if unknowns > MODES_MAX_UNKNOWNS:  # O(n^2) memory, O(n^3) time: refused before it is built
            raise ParameterError(f"plant.N: modes solves a dense eigenproblem of {unknowns} unknowns (N = {plant.N}); "
                                 f"at most {MODES_MAX_UNKNOWNS} (planar N <= {MODES_MAX_UNKNOWNS}, spatial "
                                 f"N <= {MODES_MAX_UNKNOWNS // 3})")
        if exp.resolved.constants is None:
            from .analysis import modal_analysis

            freqs, zetas = modal_analysis(plant)
            about = (f"plant: N = {plant.N}, L = {plant.L:g} m, EI = {plant.EI:g} N m^2, BI = {plant.BI:g} N m^2 s, "
                     f"rhoA = {plant.rhoA:g} kg/m, gravity = {list(plant.gravity)} m/s^2")
        else:
            from .spatial.statics import modal_analysis as spatial_modes

            freqs, zetas = spatial_modes(plant)
            c = exp.resolved.constants["plant"]
            about = (f"plant: spatial, N = {plant.N}, L = {plant.L:g} m, EI = ({c['EI1']:g}, {c['EI2']:g}) N m^2, "
                     f"GJ = {c['GJ']:g} N m^2, rhoA = {c['rhoA']:g} kg/m, rhoJ = {c['rhoJ']:g} kg m, "
                     f"gravity = {list(plant.gravity)} m/s^2")
        if as_json:
            print(json.dumps({"frequencies_hz": _finite_or_none(freqs), "damping_ratios": _finite_or_none(zetas)}))
            return
        print(about)
        print(f"{'mode':>4}  {'frequency (Hz)':>14}  {'damping ratio':>13}")
        for i, (f, z) in enumerate(zip(freqs, zetas), start=1):
            print(f"{i:>4}  {f:>14.6g}  {z:>13.4g}")

    _run_cli(body)


# -------------------------------------------------------------- statics
def _inputs(text: str | None, m: int, tensions: bool, what: str = "one per actuator, in actuator order"):
    """--input U1,U2,... as (m,) floats (None: zero inputs); a bad one fails naming the option (exit 2)."""
    import numpy as np

    if text is None:
        return None
    try:
        u = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ParameterError(f"--input {text!r}: not a comma-separated list of numbers") from None
    if u.shape != (m,) or not np.all(np.isfinite(u)):
        raise ParameterError(f"--input {text!r}: needs {m} finite values ({what})")
    if tensions and np.any(u < 0):
        raise ParameterError(f"--input {text!r}: tendon tensions must be >= 0 N (a tendon never pushes)")
    return u


@app.command()
def statics(
    spec: Annotated[Optional[Path], typer.Argument(help="Spec (YAML or run.mcap); default: the paper's rod.")] = None,
    set_: SetOpt = None,
    input_: Annotated[Optional[str], typer.Option("--input", metavar="U1,U2,...", help="Constant actuator inputs "
                      "in actuator order: moments N m, or tendon tensions N (>= 0), or the pull displacements m "
                      "of displacement-driven tendons (model.tendons[k].drive); default zero.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print only the JSON {s, nodes, converged, iterations, "
                                          "residual} (displacement drives: and tensions N, slack: the "
                                          "0-based tendons at zero tension).")] = False,
    figure: Annotated[Optional[Path], typer.Option("-o", "--output", help="Write the equilibrium shape to this "
                                                   "figure (PNG, PDF, SVG).")] = None,
) -> None:
    """Static equilibrium of the spec's PLANT under its gravity, the spec's loads and constant inputs.

    Reads only the rod sections (name, model, plant, loads). Exit code 0 converged, 2 bad spec or
    option, 3 the Newton continuation did not converge."""

    def body() -> None:
        import numpy as np

        from .safeio import check_output_target
        from .spec import load_rods
        from .statics import require_converged, solve

        if figure is not None:  # before the solve: a bad target or format is bad input, nothing computed
            if figure.suffix.lower() not in (".png", ".svg", ".pdf"):
                raise ParameterError(f"statics -o: {figure.name!r} is not a .png, .svg or .pdf figure")
            check_output_target(figure, "statics figure")
        exp = load_rods(spec, set_ or [])
        res = exp.resolved
        routing, drive = res.tendons_plant, res.drive_plant
        u = _inputs(input_, res.plant.m if routing is None else routing.m, routing is not None and drive is None,
                    "one per actuator, in actuator order" if drive is None else
                    "pull displacements, m, one per tendon (model.tendons[k].drive)")
        f_ext, l_ext = res.loads
        out = require_converged(solve(res.plant, u, f_ext, l_ext, routing=routing, drive=drive))
        nodes = np.asarray(out["nodes"])
        if figure is not None:
            from .statics_plot import statics_figure

            statics_figure(figure, nodes, f"{exp.name}: static equilibrium of the plant")
        if as_json:
            print(json.dumps({k: (np.asarray(v).tolist() if k in ("s", "nodes") else v) for k, v in out.items()}))
            return
        p = res.plant
        axis = np.array(p.base_direction) if nodes.shape[1] == 3 else np.array([math.cos(p.base[2]), math.sin(p.base[2])])
        straight = nodes[0] + np.outer(out["s"], axis / np.linalg.norm(axis))
        print(f"plant: {'spatial' if nodes.shape[1] == 3 else 'planar'}, N = {res.plant.N}, L = {res.plant.L:g} m")
        print(f"tip position: {np.array2string(nodes[-1], precision=6)} m")
        print(f"max deflection from the straight rod: {np.linalg.norm(nodes - straight, axis=1).max():.6g} m")
        print(f"iterations: {out['iterations']}, residual {out['residual']:.3g} N m")
        if drive is not None:
            print(f"tendon tensions: {np.array2string(np.asarray(out['tensions']), precision=6)} N"
                  + (f" (slack: tendons {out['slack']})" if out["slack"] else ""))
        if figure is not None:
            print(f"figure: {figure}")

    _run_cli(body)


# ---------------------------------------------------------------- info
@app.command()
def info(
    run: Annotated[Path, typer.Argument(help="A run log (run.mcap) or its run directory.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    allow_truncated: Annotated[
        bool, typer.Option("--allow-truncated", help="Summarize the readable part of a truncated or unfinished log.")
    ] = False,
) -> None:
    """Summarize a run log: status, metadata, channels, message counts."""

    def body() -> None:
        from .log import format_summary, summarize

        summary = summarize(run, allow_truncated=allow_truncated)
        print(json.dumps(summary, indent=2, default=str) if as_json else format_summary(summary))

    _run_cli(body)


# -------------------------------------------------------------- replay
@app.command()
def replay(
    run: Annotated[Path, typer.Argument(help="A run log (run.mcap) or its run directory; only the log is read, nothing is re-simulated.")],
    save: Annotated[Optional[Path], typer.Option("--save", metavar="OUT.rrd", help="Write a Rerun recording file.")] = None,
    serve: Annotated[bool, typer.Option("--serve", help="Serve the web viewer on localhost until Ctrl-C.")] = False,
    connect: Annotated[Optional[str], typer.Option("--connect", metavar="URL", help="Send to a running viewer, "
                       "e.g. rerun+http://127.0.0.1:9876/proxy.")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Spawn the native viewer (default when a display exists).")] = False,
    t_from: Annotated[Optional[float], typer.Option("--from", metavar="T", help="Start of the time window, s.")] = None,
    t_to: Annotated[Optional[float], typer.Option("--to", metavar="T", help="End of the time window, s.")] = None,
    web_port: Annotated[int, typer.Option("--web-port", help="HTTP port of the web viewer (--serve).")] = 9090,
    grpc_port: Annotated[int, typer.Option("--grpc-port", help="gRPC port (--serve, --spawn).")] = 9876,
    bind: Annotated[Optional[str], typer.Option("--bind", metavar="ADDR", help="Address --serve listens on "
                    "(default 127.0.0.1, this machine only; e.g. 0.0.0.0 exposes it to the network).")] = None,
    allow_truncated: Annotated[bool, typer.Option("--allow-truncated", help="Replay what a killed run's log holds "
                               "(every complete chunk) instead of refusing it.")] = False,
    frames: FramesOpt = 0,
) -> None:
    """Replay a logged run in Rerun: rod shapes, estimate, reference and time series on sim_time
    (spatial runs: a 3D view; --frames K adds material frames).

    Without a mode flag the native viewer is spawned when a display is available;
    otherwise it exits 1 saying to use --save or --serve. Ctrl-C ends --serve (exit 0).
    Exit code 0 ok, 1 internal or viewer error, 2 bad log or option, 130 interrupted.
    """

    def body() -> None:
        from .viz import replay as replay_run

        chosen = [(m, t) for m, t, on in (("save", str(save) if save else None, save is not None),
                                           ("serve", None, serve), ("connect", connect, connect is not None),
                                           ("spawn", None, spawn)) if on]
        if len(chosen) > 1:
            raise ViewerUsageError(f"choose one of --save, --serve, --connect, --spawn (got {', '.join('--' + m for m, _ in chosen)})")
        mode, target = chosen[0] if chosen else (None, None)
        if bind is not None and mode != "serve":
            raise ViewerUsageError("--bind applies to --serve only")
        conn = replay_run(run, mode=mode, target=target, t_from=t_from, t_to=t_to,
                          web_port=web_port, grpc_port=grpc_port, bind=bind, allow_truncated=allow_truncated,
                          material_frames=frames)
        if conn.mode == "save":
            print(conn.path)
        elif conn.mode in ("connect", "spawn"):
            print(f"sent to the Rerun viewer at {conn.url}")

    _run_cli(body)


# ------------------------------------------------- metrics, check, plot
def _run_metrics(target: Path, overrides: Sequence[str], out: Path | None,
                 admit: Callable[[dict], None] = lambda conditions: None) -> tuple[dict, str, dict]:
    """(metrics, source, run conditions) of a run log (recomputed from the MCAP), a run directory, a run's
    metrics.json (taken as written), or of a fresh run of a spec. ``admit(conditions)`` may refuse the run
    before its metrics are computed (a spec: before it runs)."""
    from .metrics import conditions_of, metrics_from_log
    from .runs import run_conditions

    is_run = target.suffix in (".mcap", ".json") or target.is_dir()
    if is_run:
        if overrides or out is not None:
            raise SpecError(f"--{'set' if overrides else 'out'} applies to a SPEC, not to the run {target}")
        if target.suffix == ".json":
            from .runs import load_metrics

            values = load_metrics(target)[1]
            conditions = run_conditions(target, values)
            admit(conditions)
            return values, str(target), conditions
        from .runs import resolve_run

        mcap = resolve_run(target) if target.is_dir() else target
        conditions = run_conditions(mcap)
        admit(conditions)
        values = metrics_from_log(mcap)  # one chunk at a time
        return values, str(mcap), run_conditions(mcap, values)
    from .runner import run_sim
    from .spec import load_spec

    exp = load_spec(target, list(overrides))
    admit(conditions_of(exp))
    outcome = run_sim(exp, out=out)
    print(f"ran {target} -> {outcome.run_dir}", file=sys.stderr)
    return outcome.metrics, str(outcome.run_dir), conditions_of(exp, outcome.metrics)


AllowTruncated = Annotated[bool, typer.Option("--allow-truncated", help="Use the readable part of a truncated "
                                              "or unfinished log (e.g. after SIGKILL).")]


@app.command()
def metrics(
    run: Annotated[Optional[Path], typer.Argument(help="A run log (run.mcap) or run directory.")] = None,
    window: Annotated[Optional[tuple[float, float]], typer.Option(
        "--window", metavar="T0 T1", help="Metrics window in s (T1 = inf: to the end); default: the spec's.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")] = False,
    explain: Annotated[bool, typer.Option("--explain", help="Print the definition, unit and window of every "
                                          "metric (no RUN needed; with --json as JSON).")] = False,
    allow_truncated: AllowTruncated = False,
) -> None:
    """Recompute a run's metrics from its MCAP log (tracking error, torques, estimation error, ...)."""

    def body() -> None:
        from .metrics import explain_rows, explain_table, metrics_from_log, metrics_json, metrics_table, run_units

        if explain:
            if as_json:
                print(json.dumps(explain_rows(), indent=2))
            else:
                _console().print(explain_table())
            if run is None:
                return
        if run is None:
            raise ParameterError("metrics: give a RUN (run.mcap or run directory), or --explain")
        from .runs import resolve_run

        win = None if window is None else (window[0], None if math.isinf(window[1]) else window[1])
        path = resolve_run(run) if run.is_dir() else run
        values = metrics_from_log(path, win, allow_truncated=allow_truncated)  # one chunk at a time
        if as_json:
            sys.stdout.write(metrics_json(values))
        else:
            _console().print(metrics_table(values, title=str(run), unit_of=run_units(path)))

    _run_cli(body)


@app.command()
def check(
    target: Annotated[Path, typer.Argument(help="A run log (run.mcap), run directory or its metrics.json, "
                                           "or a SPEC to run first.")],
    baseline: Annotated[Path, typer.Option("--baseline", "-b", help="Baseline JSON (baselines/NAME.json).")],
    update: Annotated[bool, typer.Option("--update", help="Rewrite the baseline's values from this run (tolerances "
                                         "and whys kept; per-branch values of the run's branch only), or create "
                                         "the file with the new-baseline rule if it does not exist.")] = False,
    set_: SetOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run directory when TARGET is a spec "
                                                "(default runs/<name>/<stamp>/).")] = None,
) -> None:
    """Regression check of a run's metrics against a baseline: exit 0 pass, 1 regression (or an internal error), 2 bad input.

    Given a SPEC, runs it first with the baseline's "set" overrides, then any --set.
    A metric passes if |now - value| <= max(abs_tol, rel_tol |value|); status must match.
    Metrics kept per S-shape branch are compared with the values of the branch the run
    took (its shape_branch, named in the table). A run under other conditions than the
    baseline's (model.kind, sim.duration, sim.dt, model.N, plant.N, metrics.window) is refused with
    exit 2 ("not comparable", naming the field), not reported as a regression.
    """

    def body() -> int:
        from .metrics import assert_comparable, load_baseline, report_table, update_baseline
        from .metrics import check as check_metrics

        creating = update and not baseline.exists() and not baseline.is_symlink()
        base = {} if creating else load_baseline(baseline)  # a bad baseline fails before any simulation
        is_spec = not (target.suffix in (".mcap", ".json") or target.is_dir())
        overrides = [*base.get("set", []), *(set_ or [])] if is_spec else list(set_ or [])
        # another duration, step, N or window: refused (exit 2) before anything runs, not a regression
        values, source, conditions = _run_metrics(
            target, overrides, out, lambda conds: assert_comparable(base, conds, run=str(target), source=str(baseline)))
        console = _console()
        if update:
            new, notes = update_baseline(baseline, values, spec=str(target) if is_spec else None,
                                         sets=overrides if is_spec else [], source=source, conditions=conditions)
            console.print(report_table(check_metrics(values, new), title=f"{'created' if creating else 'updated'} {baseline}"))
            for line in notes:
                print(line)
            return 0
        report = check_metrics(values, base)
        fails = report.failures
        branch = f" (branch {report.branch})" if report.known_branches else ""

        def show() -> None:
            console.print(report_table(report, title=f"{target} vs {baseline}"))
            print(f"PASS{branch}" if report.passed else f"REGRESSION{branch}: {', '.join(r.metric for r in fails)}")

        return _shown(0 if report.passed else 1, show)  # decided before printing: a closed pipe must not hide it

    _run_cli(body)


@app.command()
def plot(
    runs: Annotated[list[Path], typer.Argument(help="One or more run logs (run.mcap) or run directories, "
                                               "overlaid; or one sweep directory.")],
    out: Annotated[Optional[Path], typer.Option("-o", "--out", help="Output directory "
                                                "(default: figures/ next to the first run).")] = None,
    label: Annotated[Optional[list[str]], typer.Option("--label", help="Legend label per run, in order: "
                                                       "repeat it or give a,b,... (default: the run name and "
                                                       "the spec fields that differ between the runs).")] = None,
    metric: Annotated[str, typer.Option("--metric", help="Sweep directory only: the metric to plot.")] = "tip_error_rms",
    fmt: Annotated[Optional[str], typer.Option("--format", metavar="png|svg|pdf", help="Figure format "
                                               "(default png).")] = None,
    dpi: Annotated[Optional[float], typer.Option("--dpi", help="Raster resolution of PNG figures, dots per inch "
                                                 "(default 150).")] = None,
    allow_truncated: AllowTruncated = False,
) -> None:
    """Paper-style figures: shapes (snapshots), tracking (x, y, error, tip angle), torques; spatial runs:
    shapes (3D snapshots with x-y, x-z, y-z projections), tracking (x, y, z, error), inputs.

    Given one sweep directory: heatmaps (two numeric axes), lines (one axis) or box plots
    (repeats, random samples) of --metric over the swept values, in DIR/figures/.
    """

    def body() -> None:
        if len(runs) == 1 and (runs[0] / "sweep.json").is_file():
            from .sweep_plot import plot_sweep

            for path in plot_sweep(runs[0], metric=metric, out=out, fmt=fmt or "png", dpi=dpi):
                print(path)
            return
        from .log import read_run
        from .plot import plot_runs, split_labels
        from .runs import resolve_run

        paths = [resolve_run(p) if p.is_dir() else p for p in runs]
        logged = [read_run(p, allow_truncated=allow_truncated) for p in paths]
        for path in plot_runs(logged, split_labels(label), out or paths[0].parent / "figures",
                              fmt=fmt or "png", dpi=dpi):
            print(path)

    _run_cli(body)


# ------------------------------------------------- sweeps and the runs they leave
def _sweep(sweep_file: Path | None, out: Path | None, workers: int | None, scheduler: str | None,
           resume: Path | None, logs: bool, quiet: bool, perturb: list[str]) -> int:
    from .sweep import SweepError, SweepProgress, load_sweep, resume_sweep, run_sweep

    if resume is not None and out is not None:
        raise SweepError("--out and --resume: --resume DIR continues the sweep in DIR; give one of them")
    if resume is None and sweep_file is None:
        raise SweepError("give a SWEEP file, or --resume DIR")
    if resume is not None and perturb:
        raise SweepError("--perturb and --resume: a resumed sweep keeps its own perturbations")
    bar = SweepProgress() if not quiet and sys.stderr.isatty() else None
    kwargs = dict(workers=workers, scheduler=scheduler or None, logs=logs,
                  on_start=bar.start if bar else None, on_result=bar.result if bar else None,
                  say=None if quiet else lambda line: print(f"sweep: {line}", file=sys.stderr))
    try:
        if resume is not None:
            outcome = resume_sweep(resume, sweep_file, **kwargs)
        else:
            outcome = run_sweep(load_sweep(sweep_file, perturb={"fields": perturb} if perturb else None), out,
                                **kwargs)
    finally:
        if bar is not None:
            bar.stop()
    print(outcome.out_dir)
    if not quiet:
        for line in outcome.report():
            print(f"  {line}")
    if outcome.note():
        print(outcome.note(), file=sys.stderr)
    return outcome.exit_code


@app.command()
def sweep(
    sweep_file: Annotated[Optional[Path], typer.Argument(metavar="SWEEP", help="Sweep file (YAML): base spec, "
                          "set, grid, zip, random, repeats, perturb. Leave out with --resume.")] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Sweep directory to create (new or empty; "
                   "default runs/sweeps/<name>/<YYYYmmdd-HHMMSS>/).")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", "-j", min=1, help="Local worker processes "
                       "(default: the CPU count; 1 runs in-process).")] = None,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", envvar="DASK_SCHEDULER_ADDRESS", metavar="ADDRESS",
                         help="Run on a Dask distributed cluster, e.g. tcp://host:8786 (its workers need rodrun and "
                         "the sweep directory on a shared filesystem).")] = None,
    resume: Annotated[Optional[Path], typer.Option("--resume", metavar="DIR", help="Continue the sweep in DIR: "
                      "completed and diverged points are kept, the others run.")] = None,
    no_logs: Annotated[bool, typer.Option("--no-logs", help="Keep only spec.resolved.yaml and metrics.json per "
                       "point (no run.mcap), for very large studies.")] = False,
    perturb: Annotated[Optional[list[str]], typer.Option("--perturb", metavar="FIELD", help="Run every point again "
                       "with FIELD (a float spec field, e.g. observer.initial.tip_angle) 1 ulp down and 1 ulp up, "
                       "and mark the cells whose outcome or shape branch changes (repeatable; replaces the "
                       "sweep file's perturb).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the sweep directory.")] = False,
) -> None:
    """Run every point of a sweep (grid x zip x random samples x repeats), each a normal run.

    Every point is validated before anything runs, and the disk the logs take is estimated.
    Writes DIR/summary.csv and DIR/summary.parquet (swept values, status, message, every
    metric) and one run directory per point. Exit code 0 every point ran (completed or
    diverged), 1 some point raised (status error), the cluster was lost, or internal error,
    2 bad sweep or point (nothing run), 130 interrupted (the summary holds the points that
    finished; --resume DIR runs the rest).
    """

    _run_cli(lambda: _sweep(sweep_file, out, workers, scheduler, resume, not no_logs, quiet, perturb or []))


@app.command("runs")
def runs_command(
    directory: Annotated[Path, typer.Argument(metavar="DIR", help="Where to look (default runs/).")] = Path("runs"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the rows as JSON.")] = False,
) -> None:
    """List the runs under DIR: name, start, status, what differs, tip error, wall time."""

    def body() -> None:
        from .runs import list_runs, runs_json, runs_table

        rows = list_runs(directory)
        if as_json:
            sys.stdout.write(runs_json(rows))
        else:
            _console(width=200).print(runs_table(rows, title=f"{len(rows)} runs under {directory}"))

    _run_cli(body)


@app.command()
def compare(
    targets: Annotated[list[Path], typer.Argument(metavar="RUN_OR_METRICS...", help="Run directories, "
                       "run.mcap files or metrics.json files.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the comparison as JSON.")] = False,
) -> None:
    """Metrics of several runs side by side, with relative differences to the first."""

    def body() -> None:
        from .runs import compare as compare_runs
        from .runs import compare_table

        result = compare_runs(targets)
        if as_json:
            print(json.dumps(result, indent=2))
        else:
            _console(width=200).print(compare_table(result))

    _run_cli(body)


@app.command()
def export(
    run: Annotated[Path, typer.Argument(help="A run directory or its run.mcap.")],
    to: Annotated[str, typer.Option("--to", metavar="csv|parquet", help="Table format.")] = "csv",
    out: Annotated[Optional[Path], typer.Option("-o", "--out", help="Output file or directory "
                   "(default: run.csv / run.parquet beside the run.mcap).")] = None,
) -> None:
    """Every channel of a run as one wide table: a row per logged tick, t, then plant.theta.0, ...

    Columns are CHANNEL.FIELD.K, K the 0-based index into the logged array:
    plant.theta.K is link K+1, plant.x.K / plant.y.K node K (0 = the base),
    control.u.K the input of actuator K+1 (entry K+1 of model.actuators;
    a fit CSV's u1..um count from 1, and `rodrun fit` reads control.u.K too:
    an exported run is a fit input as it is). A target that is not a regular
    file (/dev/null, a FIFO) or is a run's own file is refused (exit 2).
    """

    def body() -> None:
        from .runs import export_run

        print(export_run(run, to, out))

    _run_cli(body)


# ----------------------------------------------------------------- fit
@app.command()
def fit(
    spec: Annotated[Path, typer.Argument(help="Experiment spec (YAML): its model is fitted, its sim.method and "
                                         "sim.dt simulate it.")],
    data: Annotated[Path, typer.Argument(help="Measured data: CSV with header t,u1..um,x<k>,y<k> (node k) or "
                                         "x@<s>,y@<s> (arc-length fraction s), markers in m unless a column says "
                                         "x<k>[mm]; a spatial rod's markers x<k>,y<k>,z<k>; an exported run's control.u.<i>, "
                                         "plant.x|y(|z).<k> (numbered from 0) as they are; or a rodrun run.mcap.")],
    params: Annotated[str, typer.Option("--params", metavar="P1,P2,...", help="Parameters to fit, e.g. "
                      "model.EI,model.BI,model.rhoA (also model.rhoI, model.L, model.gravity.x|y, "
                      "model.base.x|y|theta, actuators.gain.<k>, actuators.offset.<k>, markers.offset.x|y; spatial rods: "
                      "model.EI or model.EI1|EI2, model.GJ, model.BI, model.BJ, model.rhoA, model.rhoI, model.rhoJ, "
                      "model.L, actuators.gain|offset.<k>, markers.offset.x|y|z; a rod with model.tendons: its inputs u<k> are "
                      "tensions, N (pulls, m, if displacement-driven), and model.tendons.<k>.offset, .routing.end_offset, "
                      ".routing.offset.<j>, .routing.offset_scale, .drive.k_t, .drive.pretension fit the tendons: "
                      "rodrun.fit.tendon_params).")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Output directory, new or empty "
                                                "(default runs/<name>/fit/<YYYYmmdd-HHMMSS>/).")] = None,
    initial: Annotated[str, typer.Option("--initial", metavar="spec|straight|from-data", help="State at the first "
                       "sample: the spec's plant.initial, straight at rest, or at rest in the static equilibrium "
                       "under the first torque row.")] = "spec",
    set_: SetOpt = None,
    max_evaluations: Annotated[int, typer.Option("--max-evaluations", help="Limit on the optimizer's residual "
                               "evaluations (open-loop simulations besides the Jacobians'); reaching it exits 3.")] = 100,
    force: Annotated[bool, typer.Option("--force", help="Write into a non-empty --out (replacing its fit.json, "
                     "fitted.yaml, fit.png) and run a fit beyond the step budget.")] = False,
    static: Annotated[bool, typer.Option("--static", help="Quasi-static data: each row (inputs u1..um, markers; "
                      "no t) is an equilibrium of the model, warm-started from the previous row.")] = False,
    units: Annotated[Optional[str], typer.Option("--units", metavar="m|mm", help="Unit of the marker columns (and "
                     "displacement-driven tendons' pulls u<k>) of --static data that do not say it in the header "
                     "(x20[mm], u1[mm]); never guessed.")] = None,
    validate: Annotated[Optional[Path], typer.Option("--validate", metavar="VAL.csv", help="Held-out --static "
                        "rows: the fitted model's tip RMSE on them.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="Print only the output directory.")] = False,
) -> None:
    """Fit model parameters to measured open-loop data: writes fit.json, fitted.yaml and fit.png.

    Least squares of simulated vs measured marker positions (scipy trust-region reflective,
    parameters scaled by their spec values; forward-difference sensitivities through the
    model's integrator). Exit code 0 converged, 2 bad input (spec, data, --params, --out;
    nothing written; also a fit beyond the step budget without --force), 3 the optimizer did
    not converge (fit.json and fit.png say why; no fitted.yaml), 130 interrupted (nothing
    written), 1 internal or I/O error.
    """

    def body() -> int:
        from .fit import report_lines, run_fit

        progress = None if quiet or not sys.stderr.isatty() else (lambda line: print(line, file=sys.stderr))
        outcome = run_fit(spec, data, params, out=out, initial=initial, overrides=set_ or [],
                          max_evaluations=max_evaluations, force=force, static=static, units=units,
                          validate=validate, progress=progress)
        print(outcome.out_dir)
        if not quiet:
            for line in report_lines(outcome):
                print(f"  {line}")
        return outcome.exit_code

    _run_cli(body)


def main() -> None:
    """Console-script entry point: signal handlers first, then the command; a closed stdout ends quietly."""
    from . import signals

    signals.install()
    try:
        try:
            app()
        finally:
            signals.block_at_exit()  # a signal from here on is reported below or dropped, never fatal
            # the interpreter's exit would otherwise walk every object the imports made (numba's types and
            # templates, pydantic's schemas) in its final garbage collections: ~0.4 s of a 1.8 s warm run
            # (docs/design-notes.md, "First run and warm start-up, continued"); its files are closed by now
            gc.freeze()
    except BrokenPipeError:
        signals.stdout_closed()
        sys.exit(0)
    except SystemExit as done:
        # click turns a BrokenPipeError (EPIPE) in its own output (--help, usage) into exit 1 and
        # wraps the streams in PacifyFlushWrapper: that marks a reader that went away, a quiet end
        if type(sys.stdout).__name__ == "PacifyFlushWrapper":
            signals.stdout_closed()
            sys.exit(0)
        if sys.stdout is not None:  # a pipe closed during the final flush is a quiet end too
            try:
                sys.stdout.flush()
            except BrokenPipeError:
                signals.stdout_closed()
                sys.exit(done.code)
        if signals.requested() is not None and done.code in (0, None):  # arrived after the last check
            print(f"interrupted: {signals.describe()} received after the command finished (its output is "
                  "complete)", file=sys.stderr)
            sys.exit(130)
        raise done


if __name__ == "__main__":  # pragma: no cover
    main()
