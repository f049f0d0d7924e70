"""The Rerun mapping of spatial (3D) runs: the 3D scene and its time series (RunInfo.kind == "spatial").

:mod:`rodrun.viz` dispatches here for spatial runs (live stream and replay alike: the same
:func:`log_frames`); planar runs keep their 2D scene. Entity paths (world frame of the rod, m;
per frame unless noted):

======================== ============= ==============================================
path                     archetype     content
======================== ============= ==============================================
/world                   ViewCoords    static: right-handed, +z up (the view's up axis)
/world/plant             LineStrips3D  plant rod through nodes p_0..p_N (one strip)
/world/plant/nodes       Points3D      plant nodes p_0..p_N
/world/plant/actuated    LineStrips3D  each actuated plant link (p_{i-1} -> p_i), once per link
/world/plant/frames      Arrows3D      optional (``frames`` > 0): material frame d1 (red), d2 (green),
                                       d3 (blue) of every ``frames``-th plant link (and the tip
                                       link), from /plant.quat, at the link's midpoint
/world/estimate          LineStrips3D  observer's rod (model nodes 0..Nm)
/world/estimate/nodes    Points3D      observer's nodes
/world/sensors           Points3D      measured positions of the sensed nodes (with noise)
/world/reference         Points3D      current reference point r
/world/reference/path    LineStrips3D  reference path: static on replay, the path so far live
/world/tip_trace         LineStrips3D  output point's trace over the last TRACE_SECONDS
/world/tendons           LineStrips3D  tendon runs (routing points x_j = p_j + r_j (cos a_j d1_j + sin a_j d2_j),
                                       the base's frame at point 0, link j's at point j, as the tendon
                                       loads), one strip per tendon, coloured by its tension u_k: blue
                                       (0) to red (the largest upper limit, else the batch's largest
                                       tension), grey when slack (u_k <= 0); runs with tendons only
/world/loads             Arrows3D      forces of the spec's static loads (always) and disturbances
                                       (while active) at their plant nodes, scaled so the largest
                                       is LOAD_ARROW x L long (only for runs that have some)
/plots/tip/<c>, <c>_ref  Scalars       true output y_true and reference r per axis c = x, y, z, m
/plots/error/<c>         Scalars       error y_true - r per axis, m
/plots/error/norm        Scalars       |y_true - r|, m
/plots/inputs/u<j>       Scalars       input u_j (moment N m, or tendon tension N), j = 0..nu-1
/plots/sliding/<c>       Scalars       sliding variable s per axis (eq. 15)
/plots/estimation/tip    Scalars       |p_N(plant) - p_N(estimate)|, m
/plots/estimation/shape  Scalars       RMS distance of the model nodes to the plant rod, m
======================== ============= ==============================================

:func:`blueprint` puts the 3D view beside a column of time-series views. Moments of loads are not
drawn.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Mapping

import numpy as np

from .channels import RunInfo
from .errors import ViewerUsageError
from .viz_common import (ACTUATED_COLOR, ESTIMATE_COLOR, PALETTE, PLANT_COLOR, REFERENCE_COLOR, SENSOR_COLOR,
                         TRACE_COLOR, TraceHistory, _rr, log_sliding_and_estimation, log_traces, output_components,
                         rod_points, senders, strips_column)

FRAME_COLORS = ((225, 45, 45), (45, 175, 65), (45, 95, 225))  # d1, d2, d3
LOAD_COLOR = (235, 120, 0)
SLACK_COLOR = (160, 160, 160)
TENSION_COLORS = ((60, 110, 225), (230, 40, 40))  # zero tension, full scale: linear in between
FRAME_ARROW = 0.8  # material-frame arrows: this fraction of the spacing between drawn links (at most of N/10 links)
LOAD_ARROW = 0.25  # the largest load arrow: this fraction of the plant's length


def check_frames(frames: int, kind: str | None = None) -> int:
    """The material-frames option: 0 (off) or k > 0 (every k-th link), and 0 unless the rod ``kind`` is
    spatial (None: not known yet); anything else is a ViewerUsageError (exit 2)."""
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 0:
        raise ViewerUsageError(f"--frames must be an integer >= 0 (0: off, k: every k-th link), got {frames!r}")
    if frames and kind is not None and kind != "spatial":
        raise ViewerUsageError(f"--frames {frames}: material frames are drawn for spatial runs only (this run's rod "
                               f"is {kind})")
    return int(frames)


def frame_links(n_links: int, every: int) -> np.ndarray:
    """0-based links whose material frame is drawn: every ``every``-th from the base, and the tip link."""
    if every <= 0 or n_links <= 0:
        return np.zeros(0, int)
    return np.unique(np.concatenate([np.arange(every - 1, n_links, every), [n_links - 1]]))


def material_frames(quat: np.ndarray, links: np.ndarray) -> np.ndarray:
    """(T, len(links), 3, 3) rotation matrices of the chosen links (columns d1, d2, d3, world frame)
    from /plant.quat (T, 4N): unit quaternions (w, x, y, z), body to world."""
    from .spatial.model import quat_matrix

    q = np.asarray(quat, float).reshape(quat.shape[0], -1, 4)[:, links]
    return quat_matrix(q)


def _experiment(info: RunInfo):
    from .metrics import experiment_of

    return experiment_of(SimpleNamespace(info=info))


def load_forces(info: RunInfo) -> list[tuple[int, np.ndarray, float, float]]:
    """The spec's forces on the plant: (node 1..Np, force (3,) N world, t_start s, t_end s) for each static
    load (always on: 0, inf) and disturbance ([t_start, t_end)); [] without a spec or forces."""
    from .placement import place

    exp = _experiment(info)
    if exp is None:
        return []
    out = []
    for i, ld in enumerate(getattr(exp, "loads", ())):
        out.append((place(ld.at, info.N_plant, f"loads[{i}].at"), np.asarray(ld.force, float), 0.0, np.inf))
    for i, dist in enumerate(getattr(exp, "disturbances", ())):
        out.append((place(dist.node, info.N_plant, f"disturbances[{i}].node"), np.asarray(dist.force, float),
                    float(dist.t_start), float(dist.t_end)))
    return [(k, f, a, b) for k, f, a, b in out if f.shape == (3,) and np.any(f != 0)]


def tendon_routing(info: RunInfo):
    """(the plant's spatial tendon routing, rodrun.tendons.Routing; its base frame (3, 3)) from the run's
    spec, or None (no valid spec, or no tendons)."""
    exp = _experiment(info)
    routing = exp.resolved.tendons_plant if exp is not None else None
    if routing is None or not routing.spatial:
        return None
    return routing, np.asarray(exp.resolved.plant.base_matrix, float)


def tendon_points(routing, base_matrix: np.ndarray, nodes: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Routing points (T, m, N+1, 3) m of a spatial routing on the plant's frames: x_j = p_j + r_j (cos a_j
    d1_j + sin a_j d2_j) with the base's frame at point 0 and link j's at point j (the frames of the
    tendon loads, rodrun.spatial.statics.routing_frames); NaN outside each tendon's points.

    nodes (T, N+1, 3) m, quat (T, 4N) (w, x, y, z) per link."""
    from .spatial.model import quat_matrix

    T, n1 = nodes.shape[:2]
    frames = np.empty((T, n1, 3, 3))
    frames[:, 0] = base_matrix
    frames[:, 1:] = quat_matrix(np.asarray(quat, float).reshape(T, n1 - 1, 4))
    off, ang = np.asarray(routing.offsets, float), np.asarray(routing.angles, float)  # (m, N+1)
    radial = (np.cos(ang)[None, :, :, None] * frames[:, None, :, :, 0]
              + np.sin(ang)[None, :, :, None] * frames[:, None, :, :, 1])  # (T, m, N+1, 3)
    pts = nodes[:, None] + off[None, :, :, None] * radial
    j = np.arange(n1)
    outside = (j[None, :] < routing.first[:, None]) | (j[None, :] > routing.last[:, None])  # (m, N+1)
    pts[:, outside] = np.nan
    return pts


def tension_colors(tension: np.ndarray, scale: float) -> np.ndarray:
    """(..., 3) uint8 colours of tensions (...,) N: TENSION_COLORS over [0, scale], SLACK_COLOR at or below 0."""
    f = np.clip(np.asarray(tension, float) / max(scale, 1e-300), 0.0, 1.0)[..., None]
    lo, hi = (np.array(c, float) for c in TENSION_COLORS)
    out = np.rint((1.0 - f) * lo + f * hi)
    out[np.asarray(tension) <= 0] = SLACK_COLOR
    return out.astype(np.uint8)


def input_labels(info: RunInfo) -> tuple[list[str], str]:
    """(label of each input u_0..u_{nu-1}, unit) of a spatial run: the tendon number and its termination link
    (N), or the actuated link and its body axis (N m; the axis from the run's spec, else the link alone)."""
    tendons = tendon_routing(info)
    if tendons is not None:
        last = tendons[0].last
        return [f"T{j}" + (f" to link {last[j]}" if j < len(last) else "") for j in range(info.inputs)], "N"
    exp = _experiment(info)
    axes: list[str] = []
    acts = exp.resolved.plant.actuators if exp is not None else ()  # ((link, axis in the link frame), ...)
    for _, axis in acts:
        basis = [k for k in range(3) if np.allclose(axis, np.eye(3)[k])]
        axes.append(f"d{basis[0] + 1}" if basis else "axis (" + ", ".join(f"{a:.3g}" for a in axis) + ")")
    labels = []
    for j in range(info.inputs):
        link = f" link {info.actuators_plant[j]}" if j < len(info.actuators_plant) else ""
        axis = f" {axes[j]}" if j < len(axes) else ""
        labels.append(f"u{j}{link}{axis}")
    return labels, "N m"


def series(info: RunInfo) -> list[tuple[str, str, tuple[int, int, int]]]:
    """(entity path, name, colour) of every time series of a spatial run."""
    comps = output_components(info)
    out = []
    for j, c in enumerate(comps):
        out.append((f"/plots/tip/{c}", f"tip {c}", PALETTE[j % len(PALETTE)]))
        out.append((f"/plots/tip/{c}_ref", f"reference {c}", REFERENCE_COLOR))
    for j, c in enumerate(comps):
        out.append((f"/plots/error/{c}", f"error {c} (m)", PALETTE[j % len(PALETTE)]))
    out.append(("/plots/error/norm", "|y - r| (m)", (60, 60, 60)))
    labels, unit = input_labels(info)
    for j, label in enumerate(labels):
        out.append((f"/plots/inputs/u{j}", f"{label} ({unit})", PALETTE[j % len(PALETTE)]))
    for j, c in enumerate(comps):
        out.append((f"/plots/sliding/{c}", f"s {c}", PALETTE[j % len(PALETTE)]))
    out.append(("/plots/estimation/tip", "tip estimation error (m)", ESTIMATE_COLOR))
    out.append(("/plots/estimation/shape", "shape RMS error (m)", PLANT_COLOR))
    return out


def log_static(rec, info: RunInfo, *, frames: int = 0) -> None:
    """Styles and names that do not change over a spatial run (static, logged once); frames: the material
    frames are drawn (their entity exists only then)."""
    rr = _rr()
    pt = rr.Radius.ui_points
    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    styles = {
        "/world/plant": rr.LineStrips3D.from_fields(colors=PLANT_COLOR, radii=pt(2.5)),
        "/world/plant/nodes": rr.Points3D.from_fields(colors=PLANT_COLOR, radii=pt(3.5)),
        "/world/plant/actuated": rr.LineStrips3D.from_fields(colors=ACTUATED_COLOR, radii=pt(5.0)),
        "/world/estimate": rr.LineStrips3D.from_fields(colors=ESTIMATE_COLOR, radii=pt(1.5)),
        "/world/estimate/nodes": rr.Points3D.from_fields(colors=ESTIMATE_COLOR, radii=pt(2.5)),
        "/world/sensors": rr.Points3D.from_fields(colors=SENSOR_COLOR, radii=pt(4.0)),
        "/world/reference": rr.Points3D.from_fields(colors=REFERENCE_COLOR, radii=pt(5.5)),
        "/world/reference/path": rr.LineStrips3D.from_fields(colors=REFERENCE_COLOR, radii=pt(1.0)),
        "/world/tip_trace": rr.LineStrips3D.from_fields(colors=TRACE_COLOR, radii=pt(1.5)),
    }
    if frames:  # only the runs that draw them get these entities
        styles["/world/plant/frames"] = rr.Arrows3D.from_fields(radii=pt(1.2))
    if load_forces(info):
        styles["/world/loads"] = rr.Arrows3D.from_fields(colors=LOAD_COLOR, radii=pt(2.0))
    if tendon_routing(info) is not None:
        styles["/world/tendons"] = rr.LineStrips3D.from_fields(radii=pt(1.5))
    for path, archetype in styles.items():
        rec.log(path, archetype, static=True)
    for path, name, color in series(info):
        rec.log(path, rr.SeriesLines(names=name, colors=color), static=True)


def log_frames(
    rec,
    info: RunInfo,
    channels: Mapping[str, Mapping[str, np.ndarray]],
    *,
    history: TraceHistory | None = None,
    frames: int = 0,
) -> TraceHistory:
    """:func:`rodrun.viz.log_frames` for a spatial run: T frames column-wise on ``sim_time``.

    frames: draw the material frame of every frames-th plant link (0: none). ``history`` as in
    the planar mapping (None: replay, static reference path). Returns the extended history.
    """
    rr = _rr()
    t = np.asarray(channels["/plant"]["t"], float)
    T = len(t)
    if T == 0:
        return history if history is not None else TraceHistory.empty(3)
    send, scalars = senders(rec, t)

    def points(path: str, pts: np.ndarray, per_frame: int) -> None:
        send(path, rr.Points3D.columns(positions=pts.reshape(-1, 3)).partition(np.full(T, per_frame)))

    pl, es = channels["/plant"], channels["/estimate"]
    plant = rod_points(pl["x"], pl["y"], pl["z"])  # (T, Np+1, 3)
    estimate = rod_points(es["x"], es["y"], es["z"])
    n_p, n_m = plant.shape[1], estimate.shape[1]
    send("/world/plant", [strips_column(plant.reshape(-1, 3), np.full(T, n_p))])
    points("/world/plant/nodes", plant, n_p)
    links = np.unique(np.asarray(info.actuators_plant, int))  # a link with several inputs is drawn once
    if len(links):
        act = np.stack([plant[:, links - 1], plant[:, links]], axis=2)  # (T, a, 2 nodes, 3)
        send("/world/plant/actuated", [strips_column(act.reshape(-1, 3), np.full(T * len(links), 2), len(links))])
    if frames:
        _log_material_frames(send, info, plant, np.asarray(pl["quat"], float), frames)
    send("/world/estimate", [strips_column(estimate.reshape(-1, 3), np.full(T, n_m))])
    points("/world/estimate/nodes", estimate, n_m)
    sensed = np.asarray(channels["/sensors"]["position"], float)
    if sensed.shape[1]:
        points("/world/sensors", sensed, sensed.shape[1] // 3)
    tendons = tendon_routing(info)
    if tendons is not None:
        _log_tendons(send, plant, np.asarray(pl["quat"], float), np.asarray(channels["/control"]["u"], float), *tendons)
    forces = load_forces(info)
    if forces:
        _log_loads(send, info, plant, t, forces)

    r = np.asarray(channels["/reference"]["r"], float)
    y_true = np.asarray(channels["/output"]["y_true"], float)
    send("/world/reference", rr.Points3D.columns(positions=r[:, :3]))
    new = log_traces(send, rec, t, y_true[:, :3], r[:, :3], history)

    comps = output_components(info)
    error = np.asarray(channels["/output"]["error"], float)
    for j, c in enumerate(comps):
        scalars(f"/plots/tip/{c}", y_true[:, j])
        scalars(f"/plots/tip/{c}_ref", r[:, j])
        scalars(f"/plots/error/{c}", error[:, j])
    scalars("/plots/error/norm", np.linalg.norm(error[:, :3], axis=-1))
    u = np.asarray(channels["/control"]["u"], float)
    for j in range(u.shape[1]):
        scalars(f"/plots/inputs/u{j}", u[:, j])
    log_sliding_and_estimation(scalars, info, channels, plant, estimate)
    return new


def _log_material_frames(send, info: RunInfo, plant: np.ndarray, quat: np.ndarray, every: int) -> None:
    rr = _rr()
    T, n_links = plant.shape[0], plant.shape[1] - 1
    links = frame_links(n_links, every)
    R = material_frames(quat, links)  # (T, n, 3, 3), columns d1, d2, d3
    length = min(FRAME_ARROW * every, FRAME_ARROW * n_links / 10) * info.L_plant / max(n_links, 1)
    mid = 0.5 * (plant[:, links] + plant[:, links + 1])  # (T, n, 3)
    vectors = length * np.swapaxes(R, -1, -2)  # rows: d1, d2, d3
    origins = np.repeat(mid[:, :, None, :], 3, axis=2)
    colors = np.tile(np.array(FRAME_COLORS, np.uint8), (T * len(links), 1))
    send("/world/plant/frames", rr.Arrows3D.columns(vectors=vectors.reshape(-1, 3), origins=origins.reshape(-1, 3),
                                                    colors=colors).partition(np.full(T, 3 * len(links))))


def _log_tendons(send, plant: np.ndarray, quat: np.ndarray, u: np.ndarray, routing, base_matrix) -> None:
    rr = _rr()
    T, m = plant.shape[0], routing.m
    pts = tendon_points(routing, base_matrix, plant, quat)  # (T, m, N+1, 3)
    first, last = np.asarray(routing.first), np.asarray(routing.last)
    strips = np.concatenate([pts[:, k, first[k]: last[k] + 1] for k in range(m)], axis=1)  # (T, sum n_k, 3)
    lengths = np.tile(last - first + 1, T)
    upper = np.asarray(routing.limits, float)[:, 1]
    finite = upper[np.isfinite(upper)]
    scale = float(finite.max()) if finite.size else float(np.max(u[:, :m], initial=0.0))
    colors = tension_colors(u[:, :m], scale).reshape(-1, 3)
    send("/world/tendons", [strips_column(strips.reshape(-1, 3), lengths, m),
                            *rr.LineStrips3D.columns(colors=colors).partition(np.full(T, m))])


def _log_loads(send, info: RunInfo, plant: np.ndarray, t: np.ndarray, forces) -> None:
    rr = _rr()
    scale = LOAD_ARROW * info.L_plant / max(float(np.linalg.norm(f)) for _, f, _, _ in forces)
    active = np.array([(t >= a) & (t < b) for _, _, a, b in forces])  # (n, T)
    nodes = np.array([k for k, _, _, _ in forces])
    vec = np.array([f for _, f, _, _ in forces]) * scale
    frame_of = np.nonzero(active.T)  # (frame, load) pairs, frame-major
    origins = plant[frame_of[0], nodes[frame_of[1]]]
    send("/world/loads", rr.Arrows3D.columns(vectors=vec[frame_of[1]], origins=origins)
         .partition(active.sum(axis=0)))


def blueprint(info: RunInfo):
    """The 3D rod view on the left, time-series views stacked on the right."""
    import rerun.blueprint as rrb

    plots = [
        rrb.TimeSeriesView(name="tip x, y, z vs reference", origin="/plots/tip"),
        rrb.TimeSeriesView(name="tracking error x, y, z", origin="/plots/error"),
        rrb.TimeSeriesView(name="inputs", origin="/plots/inputs"),
        rrb.TimeSeriesView(name="sliding variables", origin="/plots/sliding"),
        rrb.TimeSeriesView(name="estimation error", origin="/plots/estimation"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="rod (plant blue, estimate orange)", origin="/world"),
            rrb.Vertical(*plots),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
