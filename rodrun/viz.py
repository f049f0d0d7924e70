"""Rerun streaming (live, during ``rodrun sim``) and replay (from a run's MCAP).

Both callers go through ONE mapping, :func:`log_frames`, from stacked samples
(``channels[name][field]`` (T, ...) arrays, the :mod:`rodrun.channels` layout)
to Rerun entities, sent column-wise with ``rr.send_columns`` on the duration
timeline ``sim_time``:

* :class:`RerunSink` (the Sink protocol) decimates to ``fps`` frames per
  simulated second and sends each kept frame as a one-row column batch;
* :func:`replay` reads only the MCAP (``rodrun.log.read_run``), never
  re-simulates, and sends the whole (windowed) run as a few column batches.

Planar runs: the entity paths below (2D scene in the rod's plane, m; logged per frame
unless noted). Spatial runs (``RunInfo.kind == "spatial"``): a 3D scene, mapped by
:mod:`rodrun.viz3d` (its docstring lists its paths); the helpers both share are in
:mod:`rodrun.viz_common`.

======================== ============= ==============================================
path                     archetype     content
======================== ============= ==============================================
/world                   Transform3D   static y-flip, so the 2D view shows +y upward
/world/plant             LineStrips2D  plant rod through nodes p_0..p_N (one strip)
/world/plant/nodes       Points2D      plant nodes p_0..p_N (N+1 points)
/world/plant/actuated    LineStrips2D  actuated plant links i (p_{i-1}->p_i), one strip each
/world/estimate          LineStrips2D  observer's rod (model nodes 0..Nm), eq. (16)
/world/estimate/nodes    Points2D      observer's nodes
/world/sensors           Points2D      measured positions of the sensed nodes (with noise)
/world/reference         Points2D      current reference point r[:2]
/world/reference/path    LineStrips2D  reference path: static whole path on replay,
                                       path so far (per frame) when streaming live
/world/tip_trace         LineStrips2D  output point's trace over the last TRACE_SECONDS
/plots/tip/x, /y         Scalars       true output y_true[0], y_true[1], m
/plots/tip/x_ref, /y_ref Scalars       reference r[0], r[1], m
/plots/tip/angle[_ref]   Scalars       tip angle and its reference (output tip_pose only), rad
/plots/error/norm        Scalars       |y_true[:2] - r[:2]|, m
/plots/torque/link_<i>   Scalars       torque u on actuated plant link i, N m
/plots/sliding/<c>       Scalars       sliding variable s per output component c (eq. 15)
/plots/estimation/tip    Scalars       |p_N(plant) - p_N(estimate)|, m
/plots/estimation/shape  Scalars       RMS over model nodes of the distance to the plant
                                       rod at the same arc-length fraction, m
/run/status              TextLog       static: how the run ended (completed/diverged/...)
======================== ============= ==============================================

"Output point" is the tip (or the chosen node for ``node_position``): the
first two output components are always planar x, y.
:func:`default_blueprint` puts the 2D view beside a column of time-series views.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Mapping

import numpy as np

from .channels import RunEnd, RunInfo, Sample, layout, write_rows
from .errors import LogError, ViewerError, ViewerUsageError
# the shared parts; re-exported names (TIMELINE, TRACE_*, colours, select_window, ...) keep rodrun.viz's API
from .viz_common import (ACTUATED_COLOR, ESTIMATE_COLOR, OUTPUT_COMPONENTS, PALETTE, PATH_POINTS,  # noqa: F401
                         PLANT_COLOR, REFERENCE_COLOR, SENSOR_COLOR, TIMELINE, TRACE_COLOR, TRACE_POINTS,
                         TRACE_SECONDS, TraceHistory, _rr, estimation_errors, log_sliding_and_estimation,
                         log_traces, output_components, path_strip, rod_points, select_window, senders,
                         strips_column, trace_strips)

APPLICATION_ID = "rodrun"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090

Mode = Literal["spawn", "connect", "serve", "save"]
MODES: tuple[str, ...] = ("spawn", "connect", "serve", "save")


# ------------------------------------------------------------------ Rerun mapping
def log_static(rec, info: RunInfo, *, frames: int = 0) -> None:
    """Styles and names that do not change over a run (static, logged once); spatial runs: rodrun.viz3d."""
    if info.kind == "spatial":
        from . import viz3d

        return viz3d.log_static(rec, info, frames=frames)
    rr = _rr()
    pt = rr.Radius.ui_points
    rec.log("/world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    rec.log("/world/plant", rr.LineStrips2D.from_fields(colors=PLANT_COLOR, radii=pt(2.5), draw_order=30.0), static=True)
    rec.log(
        "/world/plant/nodes", rr.Points2D.from_fields(colors=PLANT_COLOR, radii=pt(3.5), draw_order=31.0), static=True
    )
    rec.log(
        "/world/plant/actuated",
        rr.LineStrips2D.from_fields(colors=ACTUATED_COLOR, radii=pt(5.0), draw_order=32.0),
        static=True,
    )
    rec.log(
        "/world/estimate", rr.LineStrips2D.from_fields(colors=ESTIMATE_COLOR, radii=pt(1.5), draw_order=33.0), static=True
    )
    rec.log(
        "/world/estimate/nodes",
        rr.Points2D.from_fields(colors=ESTIMATE_COLOR, radii=pt(2.5), draw_order=34.0),
        static=True,
    )
    rec.log("/world/sensors", rr.Points2D.from_fields(colors=SENSOR_COLOR, radii=pt(4.0), draw_order=37.0), static=True)
    rec.log(
        "/world/reference", rr.Points2D.from_fields(colors=REFERENCE_COLOR, radii=pt(5.5), draw_order=36.0), static=True
    )
    rec.log(
        "/world/reference/path",
        rr.LineStrips2D.from_fields(colors=REFERENCE_COLOR, radii=pt(1.0), draw_order=25.0),
        static=True,
    )
    rec.log("/world/tip_trace", rr.LineStrips2D.from_fields(colors=TRACE_COLOR, radii=pt(1.5), draw_order=20.0), static=True)
    for path, name, color in _series(info):
        rec.log(path, rr.SeriesLines(names=name, colors=color), static=True)


def _series(info: RunInfo) -> list[tuple[str, str, tuple[int, int, int]]]:
    comps = output_components(info)
    out: list[tuple[str, str, tuple[int, int, int]]] = []
    for c in comps:
        out.append((f"/plots/tip/{c}", f"tip {c}", PLANT_COLOR))
        out.append((f"/plots/tip/{c}_ref", f"reference {c}", REFERENCE_COLOR))
    out.append(("/plots/error/norm", "|y - r| (m)", ACTUATED_COLOR))
    palette = PALETTE
    for j, link in enumerate(info.actuators_plant):
        out.append((f"/plots/torque/link_{link}", f"u link {link} (N m)", palette[j % len(palette)]))
    for j, c in enumerate(comps):
        out.append((f"/plots/sliding/{c}", f"s {c}", palette[j % len(palette)]))
    out.append(("/plots/estimation/tip", "tip estimation error (m)", ESTIMATE_COLOR))
    out.append(("/plots/estimation/shape", "shape RMS error (m)", PLANT_COLOR))
    return out


def log_frames(
    rec,
    info: RunInfo,
    channels: Mapping[str, Mapping[str, np.ndarray]],
    *,
    history: TraceHistory | None = None,
    frames: int = 0,
) -> TraceHistory:
    """THE mapping: send T frames of stacked samples column-wise on ``sim_time``.

    channels: the rodrun.channels layout, every field (T, len) and "t" (T,) s,
    all channels sharing the same times. ``history`` (live streaming) holds the
    frames already sent, so traces continue across calls; with ``history=None``
    (replay) the reference path is logged once as a static strip instead of a
    per-frame growing one. Returns the history extended by these frames.
    Spatial runs (``info.kind``) go to :func:`rodrun.viz3d.log_frames`, which also takes
    ``frames`` (material frames of every frames-th link; 0 off; planar runs: 0 only).
    """
    if info.kind == "spatial":
        from . import viz3d

        return viz3d.log_frames(rec, info, channels, history=history, frames=frames)
    from .viz3d import check_frames

    check_frames(frames, info.kind)
    rr = _rr()
    t = np.asarray(channels["/plant"]["t"], float)
    T = len(t)
    if T == 0:
        return history if history is not None else TraceHistory.empty()
    send, scalars = senders(rec, t)

    plant = rod_points(channels["/plant"]["x"], channels["/plant"]["y"])  # (T, Np+1, 2)
    estimate = rod_points(channels["/estimate"]["x"], channels["/estimate"]["y"])
    n_p, n_m = plant.shape[1], estimate.shape[1]
    send("/world/plant", [strips_column(plant.reshape(-1, 2), np.full(T, n_p))])
    send("/world/plant/nodes", rr.Points2D.columns(positions=plant.reshape(-1, 2)).partition(np.full(T, n_p)))
    links = np.asarray(info.actuators_plant, int)
    if len(links):
        act = np.stack([plant[:, links - 1], plant[:, links]], axis=2)  # (T, a, 2 nodes, 2)
        send("/world/plant/actuated", [strips_column(act.reshape(-1, 2), np.full(T * len(links), 2), len(links))])
    send("/world/estimate", [strips_column(estimate.reshape(-1, 2), np.full(T, n_m))])
    send("/world/estimate/nodes", rr.Points2D.columns(positions=estimate.reshape(-1, 2)).partition(np.full(T, n_m)))
    sensed = np.asarray(channels["/sensors"]["position"], float)
    if sensed.shape[1]:
        send(
            "/world/sensors",
            rr.Points2D.columns(positions=sensed.reshape(-1, 2)).partition(np.full(T, sensed.shape[1] // 2)),
        )

    r = np.asarray(channels["/reference"]["r"], float)
    y_true = np.asarray(channels["/output"]["y_true"], float)
    send("/world/reference", rr.Points2D.columns(positions=r[:, :2]))

    new = log_traces(send, rec, t, y_true[:, :2], r[:, :2], history)

    for j, c in enumerate(output_components(info)):
        scalars(f"/plots/tip/{c}", y_true[:, j])
        scalars(f"/plots/tip/{c}_ref", r[:, j])
    error = np.asarray(channels["/output"]["error"], float)
    scalars("/plots/error/norm", np.linalg.norm(error[:, :2], axis=-1))
    u = np.asarray(channels["/control"]["u"], float)
    for j, link in enumerate(info.actuators_plant[: u.shape[1]]):
        scalars(f"/plots/torque/link_{link}", u[:, j])
    log_sliding_and_estimation(scalars, info, channels, plant, estimate)
    return new


def log_end(rec, end: RunEnd) -> None:
    """How the run ended, as a static text entry at /run/status."""
    text = f"{end.status} at t = {end.sim_time:.4f} s ({end.steps} plant steps)"
    if end.message:
        text += f": {end.message}"
    level = "INFO" if end.status == "completed" else "WARN"
    rec.log("/run/status", _rr().TextLog(text, level=level), static=True)


def log_run(rec, info: RunInfo, channels: Mapping[str, Mapping[str, np.ndarray]], end: RunEnd | None, *,
            frames: int = 0) -> None:
    """A whole finished run (replay): every frame column-wise, static reference path, end status."""
    log_frames(rec, info, channels, frames=frames)
    if end is not None:
        log_end(rec, end)
    else:
        rec.log("/run/status", _rr().TextLog("log has no end record (run was cut short)", level="WARN"), static=True)


def default_blueprint(info: RunInfo):
    """2D rod view on the left, time-series views stacked on the right (spatial runs: rodrun.viz3d.blueprint)."""
    if info.kind == "spatial":
        from .viz3d import blueprint

        return blueprint(info)
    import rerun.blueprint as rrb

    L = max(info.L_plant, info.L_model)
    bx, by = float(info.base[0]), float(info.base[1])
    # /world is y-flipped, so the view's y range is the negated plane range
    bounds = rrb.VisualBounds2D(x_range=[bx - 1.1 * L, bx + 1.1 * L], y_range=[-(by + 1.15 * L), -(by - 0.3 * L)])
    comps = output_components(info)
    plots = [
        rrb.TimeSeriesView(
            name=f"tip {c} vs reference", origin="/plots/tip", contents=[f"/plots/tip/{c}", f"/plots/tip/{c}_ref"]
        )
        for c in comps
    ]
    plots += [
        rrb.TimeSeriesView(name="tracking error", origin="/plots/error"),
        rrb.TimeSeriesView(name="torques", origin="/plots/torque"),
        rrb.TimeSeriesView(name="sliding variable", origin="/plots/sliding"),
        rrb.TimeSeriesView(name="estimation error", origin="/plots/estimation"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="rod (plant blue, estimate orange)", origin="/", contents="/world/**", visual_bounds=bounds),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


# ------------------------------------------------------------------ sinks / modes
def display_available() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_executable() -> str | None:
    """Path of the native `rerun` viewer binary (shipped by rerun-sdk), or None."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file() and os.access(exe, os.X_OK):
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def _port_free(port: int, addr: str = "127.0.0.1") -> bool:
    """Nothing listens on ``port`` at ``addr`` (nor on the wildcard address, which covers it)."""
    family = socket.AF_INET6 if ":" in addr else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((addr, port))
        except OSError:
            return False
    return True


def resolve_mode(mode: str | None) -> str:
    """None -> 'spawn' when a display and the viewer exist; otherwise a ViewerError saying how to view."""
    if mode is not None:
        if mode not in MODES:
            raise ViewerUsageError(f"rerun mode {mode!r} is not one of {', '.join(MODES)}")
        return mode
    if not display_available():
        raise ViewerError("no display (DISPLAY/WAYLAND_DISPLAY unset): use --save out.rrd or --serve (web viewer)")
    if viewer_executable() is None:
        raise ViewerError("Rerun viewer binary not found: use --save out.rrd or --serve (web viewer)")
    return "spawn"


@dataclass
class Connection:
    """An open recording and what the user needs to know to see it."""

    rec: object  # rerun.RecordingStream
    mode: str
    url: str | None = None  # web viewer URL (serve) or gRPC URL (connect)
    path: str | None = None  # .rrd file (save)
    server: "ViewerServer | None" = None  # serve: the process that listens

    def close(self) -> None:
        """Flush and drop the recording, then stop the serving process (idempotent)."""
        rec, self.rec = self.rec, None
        if rec is not None:
            try:
                rec.flush()
                rec.disconnect()
            except Exception:  # noqa: BLE001 - the viewer may already be gone; nothing left to tell
                pass
        if self.server is not None:
            self.server.stop()


LOOPBACK = "127.0.0.1"


def _is_loopback(addr: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return addr == "localhost"


def check_bind(bind: str | None) -> str:
    """The listen address for serve: default 127.0.0.1; anything else is an IP literal (ViewerUsageError)."""
    if bind is None:
        return LOOPBACK
    import ipaddress

    try:
        ipaddress.ip_address(bind)
    except ValueError:
        raise ViewerUsageError(f"--bind {bind!r}: expected an IP address such as 127.0.0.1 or 0.0.0.0") from None
    return bind


class ViewerServer:
    """The bundled ``rerun`` CLI as a gRPC proxy plus web viewer, listening on ``bind`` only.

    rerun-sdk's own ``serve_grpc``/``serve_web_viewer`` listen on every interface (0.0.0.0) and
    take no address; the ``rerun`` binary has ``--bind``, so serve mode runs
    ``rerun --serve-web --bind ADDR --port GRPC --web-viewer-port WEB`` and the recording connects
    to it like to any viewer. The process is in its own session (a terminal's Ctrl-C reaches
    rodrun, which decides) and is stopped by :meth:`stop` -- called when serving ends, at exit
    (atexit), before an immediate exit on a signal (rodrun.signals), and, through util-linux's
    ``setpriv --pdeathsig`` where it exists, by the kernel if rodrun itself is killed.
    """

    def __init__(self, bind: str, grpc_port: int, web_port: int, *, timeout: float = 20.0):
        import atexit
        import subprocess
        import tempfile

        exe = viewer_executable()
        if exe is None:
            raise ViewerError("Rerun viewer binary (rerun CLI) not found: use --save out.rrd")
        self.bind, self.grpc_port, self.web_port = bind, int(grpc_port), int(web_port)
        self._log = tempfile.TemporaryFile()
        args = [exe, "--serve-web", "--bind", bind, "--port", str(self.grpc_port),
                "--web-viewer-port", str(self.web_port), "--server-memory-limit", "1GiB"]
        env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}
        setpriv = shutil.which("setpriv") if sys.platform.startswith("linux") else None
        if setpriv:  # no preexec_fn (unsafe once threads exist): the kernel's parent-death signal via setpriv
            args = [setpriv, "--pdeathsig", "TERM", "--", *args]
        from . import signals

        self.process = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=self._log, stderr=self._log,
                                        env=env, start_new_session=True)
        atexit.register(self.stop)
        signals.on_immediate_exit(self.stop)
        host = LOOPBACK if bind in ("0.0.0.0", "::") else bind
        deadline = time.monotonic() + timeout
        while True:
            if self.process.poll() is not None:
                raise ViewerError(f"Rerun web viewer did not start on {bind}:{self.grpc_port}/{self.web_port}: "
                                  f"{self._last_line() or f'exit code {self.process.returncode}'}")
            if _listening(host, self.grpc_port) and _listening(host, self.web_port):
                break
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerError(f"Rerun web viewer did not listen on {bind}:{self.grpc_port} within {timeout:g} s")
            time.sleep(0.05)
        netloc = f"[{host}]" if ":" in host else host  # an IPv6 literal in a URL
        self.grpc_url = f"rerun+http://{netloc}:{self.grpc_port}/proxy"
        self.web_url = f"http://{netloc}:{self.web_port}/?url={self.grpc_url}"

    def _last_line(self) -> str:
        import re

        self._log.seek(0)
        text = re.sub(r"\x1b\[[0-9;]*m", "", self._log.read().decode(errors="replace"))
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        return lines[-1][:200] if lines else ""

    def stop(self) -> None:
        from . import signals

        signals.forget_cleanup(self.stop)
        proc = self.process
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(5)
            except Exception:  # noqa: BLE001 - TimeoutExpired: it must go anyway
                proc.kill()
                proc.wait()
        self._log.close()


def _listening(host: str, port: int) -> bool:
    try:
        socket.create_connection((host, port), timeout=0.5).close()
    except OSError:
        return False
    return True


def open_recording(
    info: RunInfo,
    mode: str,
    target: str | None,
    *,
    web_port: int = DEFAULT_WEB_PORT,
    grpc_port: int = DEFAULT_GRPC_PORT,
    open_browser: bool = False,
    bind: str | None = None,
    material_frames: int = 0,
) -> Connection:
    """Create a RecordingStream, attach the sink for ``mode`` and send the blueprint + statics.

    mode: spawn (native viewer; target = gRPC port, optional), connect (target
    = gRPC URL, default rerun+http://127.0.0.1:9876/proxy), serve (web viewer
    on ``web_port`` plus gRPC on ``grpc_port``, both listening on ``bind``, default
    127.0.0.1 only: :class:`ViewerServer`; another address prints a warning), save
    (target = .rrd path). material_frames: the spatial runs' frames option (rodrun.viz3d).
    """
    # before any RecordingStream exists (a failed one warns on stderr when dropped)
    check_target(mode, target, web_port=web_port, grpc_port=grpc_port, bind=bind)
    rr = _rr()
    import uuid

    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
    blueprint = default_blueprint(info)
    conn = Connection(rec, mode)
    try:
        if mode == "save":
            from .safeio import prepare_stream_target

            out = prepare_stream_target(target, "Rerun recording")  # checked again; a new file, not a truncated one
            rec.save(str(out), default_blueprint=blueprint)
            conn.path = str(out)
        elif mode == "connect":
            url = target or f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
            rec.connect_grpc(url, default_blueprint=blueprint)
            conn.url = url
        elif mode == "spawn":
            exe = viewer_executable()
            if exe is None:
                raise ViewerError("Rerun viewer binary not found: use --save out.rrd or --serve")
            if not display_available():
                raise ViewerError("no display (DISPLAY/WAYLAND_DISPLAY unset) to spawn the viewer: use --save or --serve")
            port = int(target) if target else grpc_port
            rec.spawn(port=port, executable_path=exe, default_blueprint=blueprint)
            conn.url = f"rerun+http://127.0.0.1:{port}/proxy"
        elif mode == "serve":
            addr = check_bind(bind)
            if not _is_loopback(addr):
                print(f"warning: the Rerun viewer listens on {addr} (ports {web_port}, {grpc_port}): anyone who "
                      "can reach this machine can watch the run and send data to the viewer", file=sys.stderr)
            conn.server = ViewerServer(addr, grpc_port, web_port)
            rec.connect_grpc(conn.server.grpc_url, default_blueprint=blueprint)
            conn.url = conn.server.web_url
            if open_browser:
                import webbrowser

                webbrowser.open(conn.url)
        else:
            raise ViewerUsageError(f"rerun mode {mode!r} is not one of {', '.join(MODES)}")
    except ViewerError:
        conn.close()
        raise
    except (RuntimeError, ValueError, OSError) as exc:  # rerun_bindings raise these
        conn.close()
        raise ViewerError(f"Rerun {mode} failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from exc
    rec.send_recording_name(info.name)
    log_static(rec, info, frames=material_frames)
    return conn


def check_target(
    mode: str, target: str | None, *, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT,
    bind: str | None = None,
) -> None:
    """The checks of a mode's target that need no RecordingStream, so a bad one fails before a run starts.

    save: the .rrd path is given, may be written (:func:`rodrun.safeio.check_output_target`); connect: the
    URL's scheme, and something listens at its host:port; spawn: the port;
    serve: both ports in range and free.
    Raises ViewerUsageError (malformed), OutputError (a save path refused) or ViewerError (cannot be used).
    """
    if mode == "save":
        if not target:
            raise ViewerUsageError("save mode needs an output path (save=PATH or --save PATH)")
        from .safeio import check_output_target

        # Rerun streams into the file: the same rule as every atomic output (a regular file or
        # none, never a device, FIFO, directory or a run's own files; OutputError, exit 2)
        check_output_target(target, "Rerun recording")
    elif mode == "connect":  # the SDK connects lazily: without a viewer a run would fail only at its end
        url = target or f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
        if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ViewerUsageError(f"connect URL {url!r} must look like rerun+http://HOST:PORT/proxy")
        from urllib.parse import urlsplit

        try:
            parts = urlsplit(url)
            host, port = parts.hostname or "127.0.0.1", parts.port or DEFAULT_GRPC_PORT
        except ValueError as err:
            raise ViewerUsageError(f"connect URL {url!r}: {err}") from None
        try:
            socket.create_connection((host, port), timeout=2.0).close()
        except OSError as err:
            raise ViewerError(f"no Rerun viewer listening at {url} ({err.strerror or err}): start one with "
                              "`rerun`, or use save/serve") from None
    elif mode == "spawn":
        _check_port(target if target else grpc_port, "spawn port")
    elif mode == "serve":
        addr = check_bind(bind)
        for port, what in ((grpc_port, "gRPC"), (web_port, "web viewer")):
            _check_port(port, f"{what} port")
            if not _port_free(int(port), addr):
                raise ViewerError(f"cannot serve the Rerun {what}: port {port} is in use")
        if int(grpc_port) == int(web_port):
            raise ViewerUsageError(f"the gRPC and web viewer ports must differ, both are {grpc_port}")


def _check_port(port: int | str, what: str) -> None:
    try:
        ok = 1 <= int(port) <= 65535
    except ValueError:
        ok = False
    if not ok:
        raise ViewerUsageError(f"{what} must be an integer in 1..65535, got {port!r}")


def parse_rerun_option(value: str) -> tuple[str, str | None]:
    """``--rerun`` value -> (mode, target): spawn | connect[=URL] | serve | save=PATH."""
    mode, _, target = value.partition("=")
    mode = mode.strip()
    if mode not in MODES:
        raise ViewerUsageError(f"--rerun {value!r}: expected spawn, connect[=URL], serve or save=PATH")
    if mode == "save" and not target:
        raise ViewerUsageError(f"--rerun {value!r}: save needs a path, e.g. save=run.rrd")
    if mode in ("serve",) and target:
        raise ViewerUsageError(f"--rerun {value!r}: serve takes no value")
    return mode, (target or None)


class RerunSink:
    """Sink (rodrun.channels.Sink) that streams a running simulation to Rerun.

    Frames are decimated to ``fps`` per simulated second: a sample becomes a
    frame only when its sim time reaches the next frame time (the first and
    the last sample always do). Frames go out through :func:`log_frames`, in
    one column batch per ``min_interval`` of wall time (default 0.1 s): the
    cost of a send barely depends on its row count, so this bounds the
    overhead on fast runs while a slow run still sends every frame at once.

    mode/target: as :func:`open_recording`. Construction fails (ViewerError)
    before the run when spawn cannot work (no display or no viewer binary) or
    the target is unusable (see :func:`check_target`). material_frames: spatial runs,
    draw the material frame of every k-th plant link (0: off; see rodrun.viz3d).
    """

    def __init__(
        self,
        mode: str = "spawn",
        target: str | None = None,
        fps: float = 60.0,
        *,
        min_interval: float = 0.1,
        web_port: int = DEFAULT_WEB_PORT,
        grpc_port: int = DEFAULT_GRPC_PORT,
        bind: str | None = None,
        material_frames: int = 0,
    ):
        from .viz3d import check_frames

        if mode not in MODES:
            raise ViewerUsageError(f"rerun mode {mode!r} is not one of {', '.join(MODES)}")
        self.material_frames = check_frames(material_frames)
        if not (fps > 0 and np.isfinite(fps)):
            raise ViewerUsageError(f"rerun fps must be a positive number, got {fps}")
        if mode == "spawn":  # fail before the run starts, not at its first sample
            if not display_available():
                raise ViewerError(
                    "no display (DISPLAY/WAYLAND_DISPLAY unset) to spawn the viewer: use --rerun save=PATH or --rerun serve"
                )
            if viewer_executable() is None:
                raise ViewerError("Rerun viewer binary not found: use --rerun save=PATH or --rerun serve")
        # likewise a bad path, URL or port: it must not leave a half-written run directory
        check_target(mode, target, web_port=web_port, grpc_port=grpc_port, bind=bind)
        self.bind = bind
        self.mode, self.target, self.fps = mode, target, float(fps)
        self.min_interval = float(min_interval)
        self.web_port, self.grpc_port = web_port, grpc_port
        self.connection: Connection | None = None
        self._info: RunInfo | None = None
        self._history = TraceHistory.empty()
        self._next_t = -np.inf
        self._last_sample: tuple[float, Sample] | None = None  # newest sample, if it is not a frame
        self._frames: list[tuple[float, Sample]] = []  # frames not sent yet
        self._last_send = -np.inf  # wall clock
        self.frames_sent = 0
        self.sends = 0

    def start(self, info: RunInfo) -> None:
        from .viz3d import check_frames

        check_frames(self.material_frames, info.kind)
        self._info = info
        self._layout = layout(info)
        self._history = TraceHistory.empty(info.d)
        self.connection = open_recording(info, self.mode, self.target, web_port=self.web_port, grpc_port=self.grpc_port,
                                         bind=self.bind, material_frames=self.material_frames)
        if self.connection.url and self.mode == "serve":
            print(f"Rerun web viewer: {self.connection.url}", file=sys.stderr, flush=True)

    def write(self, t: float, sample: Sample) -> None:
        if t + 1e-12 < self._next_t:
            self._last_sample = (t, sample)
            return
        self._last_sample = None
        self._frames.append((t, {name: {f: np.array(v, float) for f, v in fields.items()} for name, fields in sample.items()}))
        period = 1.0 / self.fps
        self._next_t = (np.floor(t / period + 1e-9) + 1.0) * period
        if time.perf_counter() - self._last_send >= self.min_interval:
            self._flush()

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None:
        """A block of the simulator (rodrun.channels), row by row through write()."""
        write_rows(self, self._layout, t, data)

    def _flush(self) -> None:
        if not self._frames:
            return
        assert self.connection is not None and self._info is not None, "RerunSink.write before start"
        first = self._frames[0][1]
        stacked = {
            name: {
                "t": np.array([t for t, _ in self._frames]),
                **{f: np.stack([np.atleast_1d(s[name][f]) for _, s in self._frames]) for f in fields},
            }
            for name, fields in first.items()
        }
        self._history = log_frames(self.connection.rec, self._info, stacked, history=self._history,
                                   frames=self.material_frames)
        self.frames_sent += len(self._frames)
        self.sends += 1
        self._frames = []
        self._last_send = time.perf_counter()

    def finish(self, end: RunEnd) -> None:
        if self.connection is None:
            return
        if self._last_sample is not None:  # the final state is always shown
            t, sample = self._last_sample
            self._frames.append((t, sample))
            self._last_sample = None
        self._flush()
        rec = self.connection.rec
        log_end(rec, end)
        rec.flush()
        if self.mode == "save":
            rec.disconnect()

    def close(self) -> None:
        """Drop the recording and stop a serve-mode viewer process (after serving)."""
        if self.connection is not None:
            self.connection.close()


# ------------------------------------------------------------------ replay
def replay(
    path: str | Path,
    *,
    mode: str | None = None,
    target: str | None = None,
    t_from: float | None = None,
    t_to: float | None = None,
    web_port: int = DEFAULT_WEB_PORT,
    grpc_port: int = DEFAULT_GRPC_PORT,
    block: bool = True,
    bind: str | None = None,
    allow_truncated: bool = False,
    material_frames: int = 0,
) -> Connection:
    """Log a finished run to Rerun from its MCAP alone (never re-simulates).

    allow_truncated: replay what a killed run's log holds (every complete chunk), as `rodrun info`.
    material_frames: spatial runs, the material frame of every k-th plant link (0: off).
    mode None = spawn when a display and the viewer exist, else ViewerError.
    t_from/t_to (s) select a window of sim time. In serve mode with ``block``
    the call serves until Ctrl-C. Raises LogError (MCAP) / ViewerError (Rerun).
    """
    from .log import read_run
    from .viz3d import check_frames

    check_frames(material_frames)
    mode = resolve_mode(mode)
    run = read_run(path, allow_truncated=allow_truncated)
    check_frames(material_frames, run.info.kind)
    missing = [name for name in _REQUIRED if name not in run.channels]
    if missing:
        raise LogError(f"{path}: MCAP log has no {', '.join(missing)} channel(s); cannot replay")
    lengths = {name: len(run.channels[name]["t"]) for name in _REQUIRED}
    if len(set(lengths.values())) != 1:
        raise LogError(f"{path}: channels have different sample counts {lengths}; cannot replay")
    channels = select_window(run.channels, t_from, t_to)
    if len(channels["/plant"]["t"]) == 0:
        raise LogError(f"{path}: no samples in the window [{t_from}, {t_to}] s (run covers {_span(run.channels)})")
    conn = open_recording(run.info, mode, target, web_port=web_port, grpc_port=grpc_port, bind=bind,
                          material_frames=material_frames)
    try:
        log_run(conn.rec, run.info, channels, run.end, frames=material_frames)
        conn.rec.flush()
    except BaseException:
        conn.close()
        raise
    if mode == "save":
        conn.rec.disconnect()
    elif mode == "serve" and block:
        serve_until_interrupted(conn)
    return conn


def serve_until_interrupted(conn: Connection) -> None:
    """Keep the viewer process serving until Ctrl-C/SIGTERM (or until it exits), then stop it.

    In the ``rodrun`` command the signal is taken from :mod:`rodrun.signals` (polled: nothing is
    raised inside Rerun's objects, so no ``RecordingStream.__del__`` traceback); for library use
    a KeyboardInterrupt ends it the same way.
    """
    from . import signals

    proc = conn.server.process if conn.server is not None else None
    try:
        with signals.deferred():  # from before the URL is shown: the Ctrl-C it invites ends serving
            print(f"Rerun web viewer: {conn.url}  (Ctrl-C to stop)", flush=True)
            while signals.requested() is None and (proc is None or proc.poll() is None):
                time.sleep(0.1)
            signals.consume()  # the signal that ends serving is the normal end, not an interruption
    except KeyboardInterrupt:
        pass
    finally:
        conn.close()
    if proc is not None and proc.returncode not in (None, 0, -15):
        raise ViewerError(f"the Rerun viewer process exited with code {proc.returncode}")
    print("stopped serving", flush=True)


_REQUIRED = ("/plant", "/estimate", "/sensors", "/reference", "/output", "/control")


def _span(channels: Mapping[str, Mapping[str, np.ndarray]]) -> str:
    t = np.asarray(channels["/plant"]["t"])
    return f"{t[0]:.4g}..{t[-1]:.4g} s" if len(t) else "no samples"
