"""Rerun mapping: replay/live recordings written to .rrd and read back with rerun's own RrdReader."""

from __future__ import annotations

import math
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

rr = pytest.importorskip("rerun")

from rodrun import viz
from rodrun.channels import CHANNELS, RunEnd, RunInfo
from rodrun.errors import LogError, OutputError, ViewerError

N = 20
L = 0.24


def synthetic_run(n_links: int = N, duration: float = 0.5, dt: float = 1e-3, seed: int = 0):
    """A rod of n_links+1 nodes swaying in the plane, tip near (0, 0.24) m, m = 2, in the channels layout."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration / dt)) + 1) * dt
    T = len(t)
    ell = L / n_links
    s = np.arange(1, n_links + 1) / n_links
    bend = 0.4 * np.sin(2 * np.pi * 1.5 * t)[:, None] * s[None, :]  # (T, N) rad
    theta = np.pi / 2 + bend
    theta_dot = 0.4 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t)[:, None] * s[None, :]
    x = np.concatenate([np.zeros((T, 1)), np.cumsum(ell * np.cos(theta), axis=1)], axis=1)
    y = np.concatenate([np.zeros((T, 1)), np.cumsum(ell * np.sin(theta), axis=1)], axis=1)
    ex, ey = x + 1e-3 * np.cos(5 * t)[:, None], y + 1e-3 * np.sin(5 * t)[:, None]
    sensed = (10, 20)
    pos = np.stack([x[:, sensed], y[:, sensed]], axis=-1).reshape(T, -1) + rng.normal(0, 1e-4, (T, 4))
    r = np.stack([0.02 * np.cos(2 * np.pi * t), 0.22 + 0.02 * np.sin(2 * np.pi * t)], axis=1)
    y_true = np.stack([x[:, -1], y[:, -1]], axis=1)
    u = np.stack([0.01 * np.sin(3 * t), -0.02 * np.cos(3 * t)], axis=1)
    e = y_true - r
    ch = {
        "/plant": {"theta": theta, "theta_dot": theta_dot, "x": x, "y": y},
        "/estimate": {"theta": theta, "theta_dot": theta_dot, "x": ex, "y": ey},
        "/sensors": {"position": pos, "velocity": np.zeros_like(pos)},
        "/reference": {"r": r, "r_dot": np.gradient(r, dt, axis=0), "r_ddot": np.zeros_like(r)},
        "/output": {"y": y_true, "y_dot": np.zeros_like(r), "y_true": y_true, "error": e},
        "/control": {"u": u, "u_cmd": u, "a": np.zeros_like(r), "s": 5 * e, "ydd0": np.zeros_like(r),
                     "J": np.tile(np.eye(2).ravel(), (T, 1)), "active": np.zeros_like(r)},
    }
    for name in ch:
        for f in set(CHANNELS[name]) - set(ch[name]):  # the spatial-only fields: empty in a planar run
            ch[name][f] = np.zeros((T, 0))
        assert set(ch[name]) == set(CHANNELS[name])
        ch[name]["t"] = t
    info = RunInfo(name="synthetic", seed=seed, N_plant=n_links, N_model=n_links, L_plant=L, L_model=L,
                   base=(0.0, 0.0, math.pi / 2), actuators_plant=(10, 20), actuators_model=(10, 20),
                   sensed_nodes_plant=sensed, sensed_nodes_model=sensed, output="tip_position", m=2,
                   dt=dt, control_dt=dt, duration=duration, method="synthetic")
    end = RunEnd(status="completed", sim_time=float(t[-1]), wall_time=0.1, steps=T - 1)
    return info, end, ch


def read_rrd(path: Path) -> dict[str, dict[str, tuple[np.ndarray | None, list]]]:
    """entity -> component -> (sim_time ns (rows,) or None if static, list of per-row python values)."""
    store = rr.chunk.RrdReader(path).stream().collect()
    rows: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in store.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        times = None if chunk.is_static else batch.column(names.index(viz.TIMELINE)).cast(pa.int64()).to_numpy()
        for name in names:
            if name in ("rerun.controls.RowId", viz.TIMELINE):
                continue
            values = batch.column(names.index(name)).to_pylist()
            rows[chunk.entity_path][name].append((times, values))
    out: dict[str, dict[str, tuple]] = {}
    for entity, comps in rows.items():
        out[entity] = {}
        for comp, parts in comps.items():
            if parts[0][0] is None:
                out[entity][comp] = (None, [v for _, vals in parts for v in vals])
                continue
            t = np.concatenate([p[0] for p in parts])
            vals = [v for _, vs in parts for v in vs]
            order = np.argsort(t, kind="stable")
            out[entity][comp] = (t[order], [vals[i] for i in order])
    return out


def channels_to_rrd(tmp_path: Path, info, end, ch, name="direct.rrd") -> Path:
    """The replay path minus the MCAP: log_run on a save-mode recording."""
    out = tmp_path / name
    conn = viz.open_recording(info, "save", str(out))
    viz.log_run(conn.rec, info, ch, end)
    conn.rec.flush()
    conn.rec.disconnect()
    return out


def write_mcap(path: Path, info, end, ch) -> Path:
    """Write the synthetic run with the project's real MCAP writer."""
    from rodrun.log import McapSink

    with McapSink(path) as sink:
        sink.start(info)
        for k, tk in enumerate(ch["/plant"]["t"]):
            sink.write(float(tk), {n: {f: v[k] for f, v in fs.items() if f != "t"} for n, fs in ch.items()})
        sink.finish(end)
    return path


EXPECTED_ENTITIES = {
    "/world/plant", "/world/plant/nodes", "/world/plant/actuated", "/world/estimate", "/world/estimate/nodes",
    "/world/sensors", "/world/reference", "/world/reference/path", "/world/tip_trace",
    "/plots/tip/x", "/plots/tip/x_ref", "/plots/tip/y", "/plots/tip/y_ref", "/plots/error/norm",
    "/plots/torque/link_10", "/plots/torque/link_20", "/plots/sliding/x", "/plots/sliding/y",
    "/plots/estimation/tip", "/plots/estimation/shape",
}


def test_replay_mapping_round_trips_through_rrd(tmp_path):
    info, end, ch = synthetic_run()
    data = read_rrd(channels_to_rrd(tmp_path, info, end, ch))
    assert EXPECTED_ENTITIES <= set(data)
    T = len(ch["/plant"]["t"])
    t_ns, strips = data["/world/plant"]["LineStrips2D:strips"]
    assert len(strips) == T  # one frame per logged sample
    np.testing.assert_array_equal(t_ns, np.rint(ch["/plant"]["t"] * 1e9).astype(np.int64))
    pts = np.array([row[0] for row in strips])  # each frame: exactly one strip
    assert all(len(row) == 1 for row in strips)
    assert pts.shape == (T, N + 1, 2)
    np.testing.assert_allclose(pts[..., 0], ch["/plant"]["x"], rtol=0, atol=1e-7)  # float32 storage
    np.testing.assert_allclose(pts[..., 1], ch["/plant"]["y"], rtol=0, atol=1e-7)
    _, nodes = data["/world/plant/nodes"]["Points2D:positions"]
    assert [len(row) for row in nodes] == [N + 1] * T
    np.testing.assert_allclose(np.array(nodes), pts, atol=0)
    _, est = data["/world/estimate"]["LineStrips2D:strips"]
    np.testing.assert_allclose(np.array([row[0] for row in est])[..., 0], ch["/estimate"]["x"], atol=1e-7)
    _, act = data["/world/plant/actuated"]["LineStrips2D:strips"]
    a = np.array(act)  # (T, 2 links, 2 nodes, 2)
    np.testing.assert_allclose(a[:, 1, 1], pts[:, 20], atol=0)
    np.testing.assert_allclose(a[:, 0, 0], pts[:, 9], atol=0)
    _, sensed = data["/world/sensors"]["Points2D:positions"]
    np.testing.assert_allclose(np.array(sensed).reshape(T, 4), ch["/sensors"]["position"], atol=1e-7)
    _, tip_x = data["/plots/tip/x"]["Scalars:scalars"]
    np.testing.assert_array_equal(np.array(tip_x)[:, 0], ch["/output"]["y_true"][:, 0])  # float64 scalars
    _, torque = data["/plots/torque/link_20"]["Scalars:scalars"]
    np.testing.assert_array_equal(np.array(torque)[:, 0], ch["/control"]["u"][:, 1])
    _, err = data["/plots/error/norm"]["Scalars:scalars"]
    np.testing.assert_allclose(np.array(err)[:, 0], np.linalg.norm(ch["/output"]["error"], axis=1), rtol=1e-12)
    # names/colours of the series are static, logged once
    t_static, names = data["/plots/tip/x_ref"]["SeriesLines:names"]
    assert t_static is None and names == [["reference x"]]
    # reference path is one static strip on replay
    t_static, path = data["/world/reference/path"]["LineStrips2D:strips"]
    assert t_static is None and len(path) == 1 and len(path[0][0]) == T
    # the recording carries a default blueprint
    assert rr.chunk.RrdReader(tmp_path / "direct.rrd").blueprints()


def test_replay_from_mcap_equals_direct_mapping(tmp_path):
    info, end, ch = synthetic_run()
    mcap = write_mcap(tmp_path / "run.mcap", info, end, ch)
    out = tmp_path / "replay.rrd"
    viz.replay(mcap, mode="save", target=str(out))
    replayed = read_rrd(out)
    direct = read_rrd(channels_to_rrd(tmp_path, info, end, ch))
    assert EXPECTED_ENTITIES | {"/run/status"} <= set(replayed)
    for entity in EXPECTED_ENTITIES:
        for comp, (t_ns, rows) in direct[entity].items():
            t2, rows2 = replayed[entity][comp]
            assert (t_ns is None) == (t2 is None), (entity, comp)
            if t_ns is not None:
                np.testing.assert_array_equal(t2, t_ns)
            assert rows2 == rows, (entity, comp)
    _, status = replayed["/run/status"]["TextLog:text"]
    assert status[0][0].startswith("completed")


def test_replay_window_selects_frames(tmp_path):
    info, end, ch = synthetic_run()
    mcap = write_mcap(tmp_path / "run.mcap", info, end, ch)
    out = tmp_path / "window.rrd"
    viz.replay(mcap, mode="save", target=str(out), t_from=0.1, t_to=0.25)
    t = ch["/plant"]["t"]
    keep = (t >= 0.1) & (t <= 0.25)
    t_ns, strips = read_rrd(out)["/world/plant"]["LineStrips2D:strips"]
    np.testing.assert_array_equal(t_ns, np.rint(t[keep] * 1e9).astype(np.int64))
    np.testing.assert_allclose(np.array([r[0] for r in strips])[..., 1], ch["/plant"]["y"][keep], atol=1e-7)
    with pytest.raises(LogError, match="no samples in the window"):
        viz.replay(mcap, mode="save", target=str(tmp_path / "empty.rrd"), t_from=5.0)


def test_replay_of_unreadable_mcap_is_a_log_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file")
    with pytest.raises(LogError):
        viz.replay(bad, mode="save", target=str(tmp_path / "x.rrd"))
    with pytest.raises(LogError):
        viz.replay(tmp_path / "missing.mcap", mode="save", target=str(tmp_path / "x.rrd"))


def test_tip_trace_covers_recent_window(tmp_path):
    info, end, ch = synthetic_run()
    data = read_rrd(channels_to_rrd(tmp_path, info, end, ch))
    t = ch["/plant"]["t"]
    _, trace = data["/world/tip_trace"]["LineStrips2D:strips"]
    tip = ch["/output"]["y_true"]
    for k in (0, 3, len(t) // 2, len(t) - 1):
        strip = np.array(trace[k][0])
        np.testing.assert_allclose(strip[-1], tip[k], atol=1e-7)  # ends at the current tip
        start = np.searchsorted(t, t[k] - viz.TRACE_SECONDS)
        np.testing.assert_allclose(strip[0], tip[start], atol=1e-7)  # starts TRACE_SECONDS back
        assert len(strip) == min(viz.TRACE_POINTS, k - start + 1)


def test_estimation_errors_match_direct_formula():
    rng = np.random.default_rng(1)
    plant = rng.normal(size=(5, 21, 2))
    est = plant + 0.01
    tip, shape = viz.estimation_errors(plant, est)
    np.testing.assert_allclose(tip, np.full(5, math.sqrt(2) * 0.01))
    np.testing.assert_allclose(shape, np.full(5, math.sqrt(2) * 0.01))
    # a coarser model rod compares at equal arc-length fractions: nodes 0, 2, 4, ... of the plant
    coarse = plant[:, ::2]
    _, shape_c = viz.estimation_errors(plant, coarse)
    np.testing.assert_allclose(shape_c, 0, atol=1e-15)
    # the same quantity as the estimation_error_rms metric (nodes 1..Nm; the base node, always exact, is not counted)
    from rodrun.metrics import estimation_error

    est = rng.normal(size=(5, 8, 2))  # Nm = 7 does not divide Np = 20: interpolated
    _, shape = viz.estimation_errors(plant, est)
    channels = {"/plant": {"t": np.arange(5.0), "x": plant[..., 0], "y": plant[..., 1]},
                "/estimate": {"t": np.arange(5.0), "x": est[..., 0], "y": est[..., 1]}}
    np.testing.assert_allclose(shape**2, estimation_error(channels)[1], rtol=1e-12)
    # estimate = plant + 0.01 except at the base: the RMS is over nodes 1..Nm only
    _, shape = viz.estimation_errors(plant, np.concatenate([plant[:, :1], plant[:, 1:] + 0.01], axis=1))
    np.testing.assert_allclose(shape, np.full(5, math.sqrt(2) * 0.01))


@pytest.mark.parametrize("min_interval", [0.0, 1e9], ids=["frame-by-frame", "batched"])
def test_live_sink_in_save_mode_gives_same_layout_decimated(tmp_path, min_interval):
    info, end, ch = synthetic_run(duration=0.5, dt=1e-3)
    replayed = read_rrd(channels_to_rrd(tmp_path, info, end, ch))
    out = tmp_path / "live.rrd"
    sink = viz.RerunSink("save", str(out), fps=60.0, min_interval=min_interval)
    sink.start(info)
    t = ch["/plant"]["t"]
    for k, tk in enumerate(t):
        sink.write(float(tk), {name: {f: v[k] for f, v in fields.items() if f != "t"} for name, fields in ch.items()})
    sink.finish(end)
    live = read_rrd(out)
    assert set(live) == set(replayed)
    for entity in EXPECTED_ENTITIES:
        assert set(live[entity]) == set(replayed[entity]), entity
    t_ns, strips = live["/world/plant"]["LineStrips2D:strips"]
    times = t_ns / 1e9
    # first sample, then one frame each time sim time passes k/60 s, plus the final sample
    expected = [t[0]] + [t[np.searchsorted(t, k / 60 - 1e-12)] for k in range(1, int(t[-1] * 60) + 1)]
    if expected[-1] != t[-1]:
        expected.append(t[-1])
    np.testing.assert_allclose(times, expected, atol=1e-9)
    assert sink.frames_sent == len(expected)
    assert sink.sends == (len(expected) if min_interval == 0.0 else 2)  # batched: first frame, then the rest
    for tk, row in zip(times, strips):
        k = int(np.argmin(np.abs(t - tk)))
        np.testing.assert_allclose(np.array(row[0])[:, 0], ch["/plant"]["x"][k], atol=1e-7)
    # live reference path grows frame by frame
    _, path = live["/world/reference/path"]["LineStrips2D:strips"]
    assert [len(p[0]) for p in path] == list(range(1, len(expected) + 1))


def test_select_window_and_bad_window():
    _, _, ch = synthetic_run()
    w = viz.select_window(ch, 0.1, 0.2)
    assert w["/plant"]["t"][0] >= 0.1 and w["/plant"]["t"][-1] <= 0.2
    assert w["/control"]["u"].shape == (len(w["/control"]["t"]), 2)
    with pytest.raises(LogError, match="before"):
        viz.select_window(ch, 0.3, 0.1)


def test_mode_errors_are_viewer_errors(monkeypatch, tmp_path):
    info, _, _ = synthetic_run(duration=0.01)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerError, match="--save"):
        viz.resolve_mode(None)
    with pytest.raises(ViewerError, match="display"):
        viz.open_recording(info, "spawn", None)
    with pytest.raises(ViewerError, match="display"):
        viz.RerunSink("spawn")  # before the run starts
    with pytest.raises(OutputError, match="does not exist"):
        viz.open_recording(info, "save", str(tmp_path / "nope" / "x.rrd"))
    with pytest.raises(ViewerError, match="rerun"):
        viz.parse_rerun_option("bogus")
    assert viz.parse_rerun_option("save=a.rrd") == ("save", "a.rrd")
    assert viz.parse_rerun_option("connect") == ("connect", None)
    assert viz.parse_rerun_option("connect=rerun+http://127.0.0.1:9877/proxy") == (
        "connect", "rerun+http://127.0.0.1:9877/proxy")


def test_bad_save_path_fails_before_any_recording(tmp_path):
    """A .rrd path under a file, or a directory as the path, fails on construction, naming the path."""
    info, _, _ = synthetic_run(duration=0.01)
    afile = tmp_path / "afile"
    afile.write_text("x")
    for target, needle in ((afile / "x.rrd", "is not a directory"), (tmp_path, "is a directory")):
        with pytest.raises(OutputError, match=needle):  # exit 2: a save path rodrun must not write
            viz.RerunSink("save", str(target))  # before the run starts: no half-written run directory
        with pytest.raises(OutputError, match=needle):
            viz.open_recording(info, "save", str(target))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_unusable_targets_fail_before_any_recording():
    """No viewer at a connect URL, or a port out of range: raised on RerunSink construction."""
    import socket

    from rodrun.errors import ViewerUsageError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        listening = s.getsockname()[1]
        viz.check_target("connect", f"rerun+http://127.0.0.1:{listening}/proxy")  # something listens: fine
    closed = f"rerun+http://127.0.0.1:{listening}/proxy"  # the socket is closed now
    with pytest.raises(ViewerError, match=re.escape(f"no Rerun viewer listening at {closed} (")):
        viz.RerunSink("connect", closed)
    with pytest.raises(ViewerUsageError, match="Port out of range"):
        viz.RerunSink("connect", "rerun+http://127.0.0.1:99999/proxy")
    for kwargs, needle in (({"web_port": 99999}, "web viewer port"), ({"grpc_port": 0}, "gRPC port")):
        with pytest.raises(ViewerUsageError, match=f"{needle} must be an integer in 1..65535"):
            viz.RerunSink("serve", **kwargs)
    with pytest.raises(ViewerUsageError, match="spawn port"):
        viz.check_target("spawn", "abc")


def test_serve_on_busy_port_is_a_viewer_error():
    import socket

    info, _, _ = synthetic_run(duration=0.01)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        with pytest.raises(ViewerError, match=f"port {busy} is in use"):
            viz.open_recording(info, "serve", None, grpc_port=busy, web_port=busy)


def test_cli_replay_save_window_and_errors(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from rodrun.cli import app

    info, end, ch = synthetic_run(duration=0.2)
    mcap = write_mcap(tmp_path / "run.mcap", info, end, ch)
    out = tmp_path / "cli.rrd"
    runner = CliRunner()
    res = runner.invoke(app, ["replay", str(mcap), "--save", str(out), "--from", "0.05", "--to", "0.1"])
    assert res.exit_code == 0, res.output
    t_ns, _ = read_rrd(out)["/world/plant"]["LineStrips2D:strips"]
    t = ch["/plant"]["t"]
    np.testing.assert_array_equal(t_ns, np.rint(t[(t >= 0.05) & (t <= 0.1)] * 1e9).astype(np.int64))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    res = runner.invoke(app, ["replay", str(mcap)])
    assert res.exit_code == 1 and "--save" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["replay", str(tmp_path / "missing.mcap"), "--save", str(out)])
    assert res.exit_code == 2 and "log error" in res.output
    res = runner.invoke(app, ["replay", str(mcap), "--save", str(out), "--serve"])
    assert res.exit_code == 2 and "choose one of" in res.output  # bad input, like any malformed option


def test_replay_of_a_killed_runs_log_with_allow_truncated(tmp_path):
    """`rodrun replay --allow-truncated` shows what a SIGKILLed run kept (like `rodrun info`)."""
    from typer.testing import CliRunner

    from rodrun.cli import app

    from rodrun.log import McapSink, read_run
    from rodrun.paper import paper_experiment
    from rodrun.sim import simulate

    mcap = tmp_path / "run.mcap"
    with McapSink(mcap) as sink:  # 0.35 s: chunks of at most 0.1 s of simulated time
        res = simulate(paper_experiment("circle", N=8, duration=0.35), [sink], record=True)
    ch = res.channels
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])  # as if SIGKILLed: no summary, the last chunk cut
    assert len(read_run(cut, allow_truncated=True).channels["/plant"]["t"]) >= 2000
    with pytest.raises(LogError, match="allow"):
        viz.replay(cut, mode="save", target=str(tmp_path / "refused.rrd"))
    result = CliRunner().invoke(app, ["replay", str(cut), "--save", str(tmp_path / "kept.rrd"), "--allow-truncated"])
    assert result.exit_code == 0, result.output
    t_ns, strips = read_rrd(tmp_path / "kept.rrd")["/world/plant"]["LineStrips2D:strips"]
    assert 0 < len(t_ns) <= len(ch["/plant"]["t"])
    np.testing.assert_allclose(t_ns, ch["/plant"]["t"][: len(t_ns)] * 1e9, rtol=0, atol=1)  # ns, as logged
