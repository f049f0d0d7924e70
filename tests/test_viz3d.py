"""Rerun (live stream and replay) and `rodrun plot` on REAL spatial runs: a short run of the shipped 3D circle
task (with a static load and a disturbance) simulated by `rodrun sim`, read back by the real MCAP reader,
its .rrd files read back with rerun's own RrdReader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from typer.testing import CliRunner  # noqa: E402

from rodrun import viz, viz3d  # noqa: E402
from rodrun.cli import app  # noqa: E402
from rodrun.log import read_run  # noqa: E402
from test_viz import read_rrd, synthetic_run, write_mcap  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CIRCLE = ROOT / "configs" / "spatial" / "circle.yaml"
DURATION = 0.05  # s: 500 ticks at dt = 1e-4
LOAD = (0.0, 0.4, 0.0)  # N, static, on the tip node
DIST = (0.8, 0.0, 0.0)  # N, on the mid node over [DIST_T0, DIST_T1)
DIST_T0, DIST_T1 = 0.01, 0.03
FRAMES = 5  # material frames of links 5, 10, 15, 20

SPATIAL_ENTITIES = {
    "/world", "/world/plant", "/world/plant/nodes", "/world/plant/actuated", "/world/plant/frames",
    "/world/estimate", "/world/estimate/nodes", "/world/sensors", "/world/reference", "/world/reference/path",
    "/world/tip_trace", "/world/loads",
    *(f"/plots/tip/{c}{s}" for c in "xyz" for s in ("", "_ref")), *(f"/plots/error/{c}" for c in "xyz"),
    "/plots/error/norm", *(f"/plots/inputs/u{j}" for j in range(4)), *(f"/plots/sliding/{c}" for c in "xyz"),
    "/plots/estimation/tip", "/plots/estimation/shape",
}


@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory):
    """(run directory, live .rrd): `rodrun sim` of the 3D circle task streaming to a file (--rerun save)."""
    tmp = tmp_path_factory.mktemp("spatial")
    live = tmp / "live.rrd"
    res = CliRunner().invoke(app, [
        "sim", str(CIRCLE), "--out", str(tmp / "run"), "-q", "--rerun", f"save={live}", "--frames", str(FRAMES),
        "--set", f"sim.duration={DURATION}",
        "--set", f"loads=[{{at: tip, force: {list(LOAD)}}}]",
        "--set", f"disturbances=[{{node: mid, force: {list(DIST)}, t_start: {DIST_T0}, t_end: {DIST_T1}}}]",
    ])
    assert res.exit_code == 0, res.output
    return tmp / "run", live


@pytest.fixture(scope="module")
def replayed(spatial_run, tmp_path_factory):
    """(the run read back by the real reader, its replay --save --frames read back by RrdReader, .rrd path)."""
    run_dir, _ = spatial_run
    out = tmp_path_factory.mktemp("replay") / "replay.rrd"
    res = CliRunner().invoke(app, ["replay", str(run_dir), "--save", str(out), "--frames", str(FRAMES)])
    assert res.exit_code == 0, res.output
    return read_run(run_dir / "run.mcap"), read_rrd(out), out


def _views(path: Path) -> dict[str, str]:
    """Space origin -> view class ("2D", "3D", "TimeSeries") of a recording's default blueprint."""
    reader = rr.chunk.RrdReader(path)
    store = reader.stream(store=reader.blueprints()[0]).collect()
    views = {}
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "ViewBlueprint:class_identifier" in names:
            kind = batch.column(names.index("ViewBlueprint:class_identifier")).to_pylist()[-1][0]
            origin = batch.column(names.index("ViewBlueprint:space_origin")).to_pylist()[-1][0]
            views[origin] = kind
    return views


def test_replay_of_a_spatial_run_is_a_3d_scene_of_the_logged_state(replayed):
    run, data, out = replayed
    ch, info = run.channels, run.info
    assert info.kind == "spatial" and info.m == 3 and info.inputs == 4
    assert SPATIAL_ENTITIES | {"/run/status"} <= set(data)
    t = ch["/plant"]["t"]
    T, n = len(t), info.N_plant + 1
    t_ns, strips = data["/world/plant"]["LineStrips3D:strips"]
    np.testing.assert_array_equal(t_ns, np.rint(t * 1e9).astype(np.int64))  # one frame per logged sample
    assert all(len(row) == 1 for row in strips)
    pts = np.array([row[0] for row in strips])
    assert pts.shape == (T, n, 3)
    for c, name in enumerate("xyz"):  # float32 storage: ~1e-8 m at 0.3 m
        np.testing.assert_allclose(pts[..., c], ch["/plant"][name], rtol=0, atol=1e-7)
    _, est = data["/world/estimate"]["LineStrips3D:strips"]
    np.testing.assert_allclose(np.array([row[0] for row in est])[..., 2], ch["/estimate"]["z"], atol=1e-7)
    _, nodes = data["/world/plant/nodes"]["Points3D:positions"]
    np.testing.assert_allclose(np.array(nodes), pts, atol=0)
    _, sensed = data["/world/sensors"]["Points3D:positions"]
    np.testing.assert_allclose(np.array(sensed).reshape(T, 3), ch["/sensors"]["position"], atol=1e-7)
    _, ref = data["/world/reference"]["Points3D:positions"]
    np.testing.assert_allclose(np.array(ref).reshape(T, 3), ch["/reference"]["r"], atol=1e-7)
    # the actuated links (tip and mid, two inputs each) drawn once each: p_{i-1} -> p_i
    _, act = data["/world/plant/actuated"]["LineStrips3D:strips"]
    a = np.array(act)  # (T, 2 links, 2 nodes, 3)
    assert a.shape == (T, 2, 2, 3)
    np.testing.assert_allclose(a[:, 0, 1], pts[:, 10], atol=0)
    np.testing.assert_allclose(a[:, 1, 1], pts[:, 20], atol=0)
    # the reference path: one static strip on replay, the logged r
    t_static, path = data["/world/reference/path"]["LineStrips3D:strips"]
    assert t_static is None and len(path) == 1
    np.testing.assert_allclose(np.array(path[0][0]), ch["/reference"]["r"], atol=1e-7)
    # the tip trace ends at the current true output
    _, trace = data["/world/tip_trace"]["LineStrips3D:strips"]
    np.testing.assert_allclose(np.array([row[0][-1] for row in trace]), ch["/output"]["y_true"], atol=1e-7)
    # time series: float64 scalars, the logged values exactly
    for c, name in enumerate("xyz"):
        for entity, values in ((f"/plots/error/{name}", ch["/output"]["error"]),
                               (f"/plots/tip/{name}", ch["/output"]["y_true"]),
                               (f"/plots/tip/{name}_ref", ch["/reference"]["r"]),
                               (f"/plots/sliding/{name}", ch["/control"]["s"])):
            _, rows = data[entity]["Scalars:scalars"]
            np.testing.assert_array_equal(np.array(rows)[:, 0], values[:, c])
    for j in range(4):
        _, rows = data[f"/plots/inputs/u{j}"]["Scalars:scalars"]
        np.testing.assert_array_equal(np.array(rows)[:, 0], ch["/control"]["u"][:, j])
    _, names = data["/plots/inputs/u1"]["SeriesLines:names"]
    assert names == [["u1 link 20 d2 (N m)"]]  # the spec's default actuators: tip d1, tip d2, mid d1, mid d2
    # estimation error: model and plant both N = 20, so the RMS is over the node distances 1..N directly
    d = np.stack([ch["/plant"][c] - ch["/estimate"][c] for c in "xyz"], axis=-1)[:, 1:]
    _, shape = data["/plots/estimation/shape"]["Scalars:scalars"]
    np.testing.assert_allclose(np.array(shape)[:, 0], np.sqrt(np.mean(np.sum(d**2, axis=-1), axis=1)), rtol=1e-12)
    # a 3D view for the world, time series beside it; +z up
    views = _views(out)
    assert views["/world"] == "3D" and "2D" not in views.values()
    assert {views[o] for o in ("/plots/tip", "/plots/error", "/plots/inputs", "/plots/sliding")} == {"TimeSeries"}
    assert data["/world"]["ViewCoordinates:xyz"][0] is None  # static


def test_without_frames_or_tendons_their_entities_are_absent(spatial_run, tmp_path):
    run_dir, _ = spatial_run
    out = tmp_path / "plain.rrd"
    viz.replay(run_dir / "run.mcap", mode="save", target=str(out))
    entities = set(read_rrd(out))
    assert SPATIAL_ENTITIES - {"/world/plant/frames"} <= entities
    assert "/world/plant/frames" not in entities and "/world/tendons" not in entities


def test_material_frames_are_the_logged_quaternions(replayed):
    """d3 of each drawn link is its tangent (p_i - p_{i-1}) / h; d1, d2, d3 orthonormal; at the link's midpoint."""
    run, data, _ = replayed
    ch, info = run.channels, run.info
    pts = np.stack([ch["/plant"][c] for c in "xyz"], axis=-1)  # (T, N+1, 3)
    T, N = pts.shape[0], info.N_plant
    links = viz3d.frame_links(N, FRAMES)
    np.testing.assert_array_equal(links, [4, 9, 14, 19])  # 0-based links 5, 10, 15, 20
    _, vec = data["/world/plant/frames"]["Arrows3D:vectors"]
    _, org = data["/world/plant/frames"]["Arrows3D:origins"]
    v = np.array(vec).reshape(T, len(links), 3, 3)  # (frame, link, d1 d2 d3, xyz)
    o = np.array(org).reshape(T, len(links), 3, 3)
    length = np.linalg.norm(v, axis=-1)
    np.testing.assert_allclose(length, length[0, 0, 0], rtol=1e-6)
    u = v / length[..., None]
    np.testing.assert_allclose(np.einsum("tlai,tlbi->tlab", u, u), np.broadcast_to(np.eye(3), (T, len(links), 3, 3)),
                               atol=1e-6)  # float32 arrows
    h = info.L_plant / N
    tangent = (pts[:, links + 1] - pts[:, links]) / h  # the node recursion p_i = p_{i-1} + h d3_i
    np.testing.assert_allclose(u[:, :, 2], tangent, atol=1e-5)
    np.testing.assert_allclose(o[:, :, 0], 0.5 * (pts[:, links] + pts[:, links + 1]), atol=1e-7)
    _, colors = data["/world/plant/frames"]["Arrows3D:colors"]
    assert len(colors[0]) == 3 * len(links)


def test_load_arrows_follow_the_loaded_nodes_while_the_loads_act(replayed):
    run, data, _ = replayed
    ch, info = run.channels, run.info
    t = ch["/plant"]["t"]
    pts = np.stack([ch["/plant"][c] for c in "xyz"], axis=-1)
    _, vec = data["/world/loads"]["Arrows3D:vectors"]
    _, org = data["/world/loads"]["Arrows3D:origins"]
    scale = viz3d.LOAD_ARROW * info.L_plant / max(np.linalg.norm(LOAD), np.linalg.norm(DIST))
    mid = round(info.N_plant / 2)
    for k in range(len(t)):
        on = DIST_T0 <= t[k] < DIST_T1
        assert len(vec[k]) == (2 if on else 1), t[k]
        np.testing.assert_allclose(vec[k][0], np.multiply(LOAD, scale), rtol=1e-6)  # the static load: always
        np.testing.assert_allclose(org[k][0], pts[k, info.N_plant], atol=1e-7)
        if on:
            np.testing.assert_allclose(vec[k][1], np.multiply(DIST, scale), rtol=1e-6)
            np.testing.assert_allclose(org[k][1], pts[k, mid], atol=1e-7)


def test_live_stream_of_a_spatial_run_has_the_replay_layout(spatial_run, replayed):
    run_dir, live_path = spatial_run
    run, replay_data, _ = replayed
    live = read_rrd(live_path)
    assert set(live) == set(replay_data)
    t = run.channels["/plant"]["t"]
    t_ns, strips = live["/world/plant"]["LineStrips3D:strips"]
    times = t_ns / 1e9
    expected = [t[0]] + [t[np.searchsorted(t, k / 60 - 1e-12)] for k in range(1, int(t[-1] * 60) + 1)] + [t[-1]]
    np.testing.assert_allclose(times, expected, atol=1e-9)  # 60 frames per simulated second, plus the last
    for tk, row in zip(times, strips):
        k = int(np.argmin(np.abs(t - tk)))
        np.testing.assert_allclose(np.array(row[0])[:, 2], run.channels["/plant"]["z"][k], atol=1e-7)
    _, path = live["/world/reference/path"]["LineStrips3D:strips"]  # grows frame by frame when live
    assert [len(p[0]) for p in path] == list(range(1, len(times) + 1))
    _, frames = live["/world/plant/frames"]["Arrows3D:vectors"]
    assert [len(f) for f in frames] == [3 * 4] * len(times)
    assert _views(live_path)["/world"] == "3D"


def test_plot_of_a_spatial_run_writes_3d_shapes_tracking_per_axis_and_inputs(spatial_run, tmp_path, monkeypatch):
    from matplotlib import image as mpimg

    import rodrun.plot3d as plot3d

    drawn = []
    real = plot3d.rod_axes
    monkeypatch.setattr(plot3d, "rod_axes", lambda fig, **kw: drawn.append(real(fig, **kw)) or drawn[-1])
    run_dir, _ = spatial_run
    res = CliRunner().invoke(app, ["plot", str(run_dir), "-o", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output
    paths = [Path(p) for p in res.output.split()]
    assert [p.name for p in paths] == ["shapes.png", "tracking.png", "inputs.png"]
    for p in paths:
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(p)
        assert img.shape[1] >= 1000 and img[..., :3].std() > 0.01  # 7 in at 150 dpi, not blank
    run = read_run(run_dir / "run.mcap")
    pl = run.channels["/plant"]
    (ax3, proj), = drawn
    assert [(a.get_xlabel(), a.get_ylabel()) for a in proj] == [("x (m)", "y (m)"), ("x (m)", "z (m)"),
                                                                ("y (m)", "z (m)")]
    # the latest snapshot is the last sample, seen in each projection
    for ax, (i, j) in zip(proj, ("xy", "xz", "yz")):
        rods = [ln for ln in ax.get_lines()
                if ln.get_linestyle() == "-" and len(ln.get_xdata()) == run.info.N_plant + 1]
        assert len(rods) == plot3d.SNAPSHOTS
        np.testing.assert_array_equal(rods[-1].get_xdata(), pl[i][-1])
        np.testing.assert_array_equal(rods[-1].get_ydata(), pl[j][-1])
    assert len([ln for ln in ax3.get_lines() if ln.get_linestyle() == "--"]) == plot3d.SNAPSHOTS  # the estimates


def test_plot_refuses_to_overlay_planar_and_spatial_runs(spatial_run, tmp_path):
    info, end, ch = synthetic_run(duration=0.02)
    planar = write_mcap(tmp_path / "planar.mcap", info, end, ch)
    run_dir, _ = spatial_run
    res = CliRunner().invoke(app, ["plot", str(planar), str(run_dir), "-o", str(tmp_path / "fig")])
    assert res.exit_code == 2 and "cannot overlay planar and spatial runs" in res.output
    assert not (tmp_path / "fig" / "shapes.png").exists()


def test_material_frames_are_refused_for_planar_runs_before_anything_is_written(tmp_path):
    info, end, ch = synthetic_run(duration=0.02)
    planar = write_mcap(tmp_path / "planar.mcap", info, end, ch)
    out = tmp_path / "x.rrd"
    runner = CliRunner()
    res = runner.invoke(app, ["replay", str(planar), "--save", str(out), "--frames", "2"])
    assert res.exit_code == 2 and "spatial runs only" in res.output and not out.exists()
    res = runner.invoke(app, ["replay", str(planar), "--save", str(out), "--frames", "-1"])
    assert res.exit_code == 2 and "--frames must be an integer >= 0" in res.output
    paper = ROOT / "configs" / "circle.yaml"
    res = runner.invoke(app, ["sim", str(paper), "--out", str(tmp_path / "run"), "--rerun", f"save={out}",
                              "--frames", "2"])
    assert res.exit_code == 2 and "spatial runs only" in res.output
    assert not (tmp_path / "run").exists() and not out.exists()
    res = runner.invoke(app, ["sim", str(paper), "--out", str(tmp_path / "run"), "--frames", "2"])
    assert res.exit_code == 2 and "--frames applies to --rerun only" in res.output
    # planar replay without frames: still the 2D scene
    viz.replay(planar, mode="save", target=str(out))
    assert set(_views(out).values()) == {"2D", "TimeSeries"}


def test_frame_links_and_output_components():
    np.testing.assert_array_equal(viz3d.frame_links(20, 1), np.arange(20))
    np.testing.assert_array_equal(viz3d.frame_links(20, 6), [5, 11, 17, 19])  # and the tip link
    assert viz3d.frame_links(20, 0).size == 0
    assert viz3d.frame_links(3, 10).tolist() == [2]
    info, _, _ = synthetic_run(duration=0.01)
    assert viz.output_components(info) == ("x", "y")
    from dataclasses import replace

    assert viz.output_components(replace(info, kind="spatial", m=3)) == ("x", "y", "z")


def test_tendons_of_a_real_tendon_run_follow_the_logged_state(tmp_path):
    """`rodrun sim` of the shipped tendon robot task, replayed: each frame's tendon polylines have the path
    lengths the tendon-load kernel (rodrun.tendons.spatial_loads, from its own routing points) gives for
    the logged plant state, and their colours follow the logged tensions (all within [0.5, 20] N here)."""
    from rodrun.spatial.statics import routing_frames
    from rodrun.spec import load_spec
    from rodrun.tendons import spatial_loads

    spec = ROOT / "configs" / "spatial" / "tdcr_circle.yaml"
    runner = CliRunner()
    res = runner.invoke(app, ["sim", str(spec), "--out", str(tmp_path / "run"), "-q", "--set", "sim.duration=0.01"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["replay", str(tmp_path / "run"), "--save", str(tmp_path / "r.rrd")])
    assert res.exit_code == 0, res.output
    run, data = read_run(tmp_path / "run" / "run.mcap"), read_rrd(tmp_path / "r.rrd")
    exp = load_spec(spec, [])
    rod, routing = exp.resolved.plant, exp.resolved.tendons_plant
    ch = run.channels
    T, N = len(ch["/plant"]["t"]), rod.N
    nodes = np.stack([ch["/plant"][c] for c in "xyz"], axis=-1)
    q = ch["/plant"]["quat"].reshape(T, N, 4)
    u = ch["/control"]["u"]
    _, strips = data["/world/tendons"]["LineStrips3D:strips"]
    _, colors = data["/world/tendons"]["LineStrips3D:colors"]
    assert len(strips) == T
    for k in range(0, T, 7):
        assert [len(s) for s in strips[k]] == [11, 11, 11, 21, 21, 21]
        _, _, lengths = spatial_loads(routing, nodes[k], routing_frames(rod, q[k]), u[k])
        drawn = [np.sum(np.linalg.norm(np.diff(np.array(s, float), axis=0), axis=1)) for s in strips[k]]
        np.testing.assert_allclose(drawn, lengths, rtol=1e-6)  # float32 points
        red = np.array([(c >> 24) & 255 for c in colors[k]])
        f = np.clip(u[k] / 20.0, 0, 1)  # the upper limit is the full scale
        np.testing.assert_allclose(red, (1 - f) * viz3d.TENSION_COLORS[0][0] + f * viz3d.TENSION_COLORS[1][0], atol=0.5)
    _, names = data["/plots/inputs/u3"]["SeriesLines:names"]
    assert names == [["T3 to link 20 (N)"]]


def test_tendon_colours_and_routing_of_given_shapes(tmp_path):
    """The two-segment robot's shapes (constant-curvature arcs, the rod's own node recursion) with given
    tensions (slack ones included, which a run within its limits never has), mapped like a replay: the
    polylines' lengths are the tendon-load kernel's, colours full scale at the upper limit, grey when slack."""
    from rodrun.channels import CHANNELS, RunEnd, RunInfo
    from rodrun.spatial import model as sm
    from rodrun.spatial.statics import routing_frames
    from rodrun.spec import dump_resolved, load_spec
    from rodrun.tendons import spatial_loads
    from test_viz import channels_to_rrd

    exp = load_spec(ROOT / "configs" / "tendon" / "two_segment.yaml", [])
    rod, routing = exp.resolved.plant, exp.resolved.tendons_plant
    T, N, m = 6, rod.N, routing.m
    t = np.arange(T) * 1e-3
    qs = [sm.arc_state(rod, (np.cos(a), np.sin(a), 0.0), 0.2 + 0.5 * k / T)[0]
          for k, a in enumerate(np.linspace(0, 3, T))]
    nodes = np.array([sm.node_positions(rod, q) for q in qs])
    u = np.tile(np.array([20.0, 0.5, 0.0, 10.0, -1.0, 5.0]), (T, 1))
    ch = {name: {f: np.zeros((T, 0)) for f in fs} for name, fs in CHANNELS.items()}
    ch["/plant"].update(x=nodes[..., 0], y=nodes[..., 1], z=nodes[..., 2], quat=np.array(qs).reshape(T, -1),
                        omega=np.zeros((T, 3 * N)))
    ch["/estimate"].update(ch["/plant"])
    tip = nodes[:, -1]
    ch["/sensors"].update(position=tip, velocity=np.zeros_like(tip))
    for f in ("r", "r_dot", "r_ddot"):
        ch["/reference"][f] = tip if f == "r" else np.zeros_like(tip)
    ch["/output"].update(y=tip, y_dot=np.zeros_like(tip), y_true=tip, error=np.zeros_like(tip))
    ch["/control"].update(u=u, u_cmd=u, active=np.zeros_like(u), a=np.zeros((T, 3)), s=np.zeros((T, 3)),
                          ydd0=np.zeros((T, 3)), J=np.zeros((T, 3 * m)))
    for name in ch:
        ch[name]["t"] = t
    info = RunInfo(name="tendons", seed=0, N_plant=N, N_model=N, L_plant=rod.L, L_model=rod.L, base=(0.0, 0.0, 0.0),
                   actuators_plant=(), actuators_model=(), sensed_nodes_plant=(N,), sensed_nodes_model=(N,),
                   output="tip_position", m=3, dt=1e-4, control_dt=1e-3, duration=float(t[-1]), method="ros2",
                   spec_yaml=dump_resolved(exp), kind="spatial", n_u=m)
    data = read_rrd(channels_to_rrd(tmp_path, info, RunEnd("completed", float(t[-1]), 0.0, T), ch))
    _, strips = data["/world/tendons"]["LineStrips3D:strips"]
    _, colors = data["/world/tendons"]["LineStrips3D:colors"]
    for k in range(T):
        assert [len(s) for s in strips[k]] == [11, 11, 11, 21, 21, 21]  # segment 1 to link 10, segment 2 to the tip
        _, _, lengths = spatial_loads(routing, nodes[k], routing_frames(rod, qs[k]), u[k])
        drawn = [np.sum(np.linalg.norm(np.diff(np.array(s, float), axis=0), axis=1)) for s in strips[k]]
        np.testing.assert_allclose(drawn, lengths, rtol=1e-6)  # float32 points
        # the first point of each tendon: at the base on its routing radius, at its angle from d1 toward d2
        np.testing.assert_allclose(strips[k][0][0], [0.0, 0.01, 0.0], atol=1e-8)  # 90 deg: +y
    rgba = np.array([[(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255] for c in colors[0]])
    np.testing.assert_array_equal(rgba[0], viz3d.TENSION_COLORS[1])  # 20 N: the upper limit, full scale
    np.testing.assert_array_equal(rgba[2], viz3d.SLACK_COLOR)  # 0 N and -1 N: slack
    np.testing.assert_array_equal(rgba[4], viz3d.SLACK_COLOR)
    np.testing.assert_array_equal(rgba[3], np.rint(np.add(viz3d.TENSION_COLORS[0], viz3d.TENSION_COLORS[1]) / 2))
    _, names = data["/plots/inputs/u5"]["SeriesLines:names"]
    assert names == [["T5 to link 20 (N)"]]
