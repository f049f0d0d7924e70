"""Figures of synthetic runs written to MCAP and read back by the real reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib import image as mpimg

from rodrun.channels import CHANNELS, RunEnd, RunInfo
from rodrun.log import McapSink, read_run
import rodrun.plot as plot
from rodrun.plot import PlotError, plot_runs, reference_period

SPEC = """name: synthetic
reference:
  kind: circle
  center: [0.0, 0.24]
  radius: 0.03
  frequency: 5.0
"""


def write_synthetic_run(path, *, N=6, sign=1.0, duration=0.5, dt=2e-3, spec_yaml=SPEC, spike=0.0):
    """A rod swinging so its tip circles (0, 0.24) at 5 Hz with a decaying error; logged to MCAP."""
    L = 0.275
    path.parent.mkdir(parents=True, exist_ok=True)
    info = RunInfo(name=path.stem, seed=0, N_plant=N, N_model=N, L_plant=L, L_model=L,
                   base=(0.0, 0.0, np.pi / 2), actuators_plant=(N, N // 2), actuators_model=(N, N // 2),
                   sensed_nodes_plant=(N,), sensed_nodes_model=(N,), output="tip_position", m=2,
                   dt=1e-4, control_dt=dt, duration=duration, method="ros2", spec_yaml=spec_yaml)
    sink = McapSink(path)
    sink.start(info)
    t_all = np.arange(int(round(duration / dt)) + 1) * dt
    for t in t_all:
        w = 2 * np.pi * 5.0 * t
        bend = sign * 0.4 * np.sin(w)
        theta = np.pi / 2 + bend * np.arange(1, N + 1) / N
        x = np.concatenate([[0.0], L / N * np.cumsum(np.cos(theta))])
        y = np.concatenate([[0.0], L / N * np.cumsum(np.sin(theta))])
        r = np.array([0.03 * np.cos(w), 0.24 + 0.03 * np.sin(w)])
        e = 0.02 * np.exp(-t / 0.05) * np.array([1.0, -0.5]) + 1e-5
        u = sign * np.array([0.05 * np.sin(w), 0.1 * np.cos(w)])
        if abs(t - 0.01) < dt / 2:
            u = u + spike  # a start-up transient
        zeros = np.zeros(2)
        sample = {
            "/plant": {"theta": theta, "theta_dot": np.zeros(N), "x": x, "y": y},
            "/estimate": {"theta": theta, "theta_dot": np.zeros(N), "x": x + 1e-3, "y": y},
            "/sensors": {"position": np.array([x[-1], y[-1]]), "velocity": zeros},
            "/reference": {"r": r, "r_dot": zeros, "r_ddot": zeros},
            "/output": {"y": r + e, "y_dot": zeros, "y_true": r + e, "error": e},
            "/control": {"u": u, "u_cmd": u, "a": zeros, "s": zeros, "ydd0": zeros, "J": np.zeros(4),
                         "active": zeros},
        }
        for name, fields in CHANNELS.items():  # the spatial-only fields: empty in a planar run
            sample[name].update({f: np.zeros(0) for f in fields if f not in sample[name]})
        sink.write(float(t), sample)
    sink.finish(RunEnd("completed", float(t_all[-1]), 0.1, t_all.size * 20))
    sink.close()
    return path


def assert_png(path, min_pixels=(500, 900)):
    assert path.exists() and path.stat().st_size > 10_000
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    if path.name.startswith("shapes"):  # equal-aspect panels of a tall rod: as wide as they need, >= 3 in
        min_pixels = (min_pixels[0], 400)
    assert img.shape[0] >= min_pixels[0] and img.shape[1] >= min_pixels[1]  # 7 in x 150 dpi = 1050 px
    assert img[..., :3].std() > 0.01  # not a blank canvas


def test_reference_period_from_spec():
    from rodrun.spec import experiment_from_yaml, parse_spec

    assert reference_period(experiment_from_yaml(SPEC)) == pytest.approx(0.2)
    assert reference_period(parse_spec({"reference": {"kind": "lissajous", "frequency": [2.0, 4.0]}})) == pytest.approx(0.5)
    assert reference_period(parse_spec({"reference": {"kind": "setpoint", "point": [0, 0.2]}})) is None
    assert reference_period(None) is None


def test_single_run_figures(tmp_path):
    run = read_run(write_synthetic_run(tmp_path / "smc.mcap"))
    paths = plot_runs([run], None, tmp_path / "fig")
    assert [p.name for p in paths] == ["shapes.png", "tracking.png", "torques.png"]
    for p in paths:
        assert_png(p)


def test_overlaid_runs_axes_and_legends(tmp_path, monkeypatch):
    """Two runs: shapes get one panel each; tracking 3 axes and torques m = 2 axes, both overlaid."""
    figures = []
    real = plot._new_figure

    def spy(height, dpi=plot.DPI):
        fig = real(height, dpi)
        figures.append(fig)
        return fig

    monkeypatch.setattr(plot, "_new_figure", spy)
    a = read_run(write_synthetic_run(tmp_path / "a.mcap"))
    b = read_run(write_synthetic_run(tmp_path / "b.mcap", sign=-1.0, N=9))
    paths = plot_runs([a, b], ["SMC", "PD"], tmp_path / "fig")
    for p in paths:
        assert_png(p)
    shapes, tracking, torques = figures
    panels = [ax for ax in shapes.axes if ax.get_title()]
    assert len(panels) == 2
    assert all(ax.get_aspect() == 1.0 for ax in panels)
    assert [ax.get_title().split(":")[0] for ax in panels] == ["SMC", "PD"]
    assert len(tracking.axes) == 3 and tracking.axes[2].get_yscale() == "log"
    assert tracking.axes[2].get_xlabel() == "time (s)" and "(m)" in tracking.axes[0].get_ylabel()
    assert len(torques.axes) == 2 and "(N m)" in torques.axes[0].get_ylabel()
    # each run's own actuator link (N = 6 and 9) in its colour; not one y-label taken from the last run
    legend = [t.get_text() for t in torques.axes[0].get_legend().get_texts()]
    assert legend == ["link 6", "link 9"]
    assert "link" not in torques.axes[0].get_ylabel()
    assert [t.get_text() for t in torques.axes[1].get_legend().get_texts()] == ["link 3", "link 4"]
    assert [t.get_text() for t in torques.legends[0].get_texts()] == ["SMC", "PD"]  # the runs' colours
    assert [t.get_text() for t in tracking.legends[0].get_texts()] == ["reference", "SMC", "PD"]
    assert [t.get_text() for t in tracking.axes[2].get_legend().get_texts()] == ["settle threshold 1 mm"]
    # snapshots over the last reference period (0.2 s at 5 Hz): 8 plant shapes per panel
    assert sum(1 for ln in panels[0].get_lines() if ln.get_label() == "plant") == 1
    plant_lines = [ln for ln in panels[0].get_lines() if ln.get_linestyle() == "-" and len(ln.get_xdata()) == 7]
    assert len(plant_lines) == 8
    # shaded light (early) to dark (late), with a colour bar of the time
    lum = [sum(ln.get_color()[:3]) for ln in plant_lines]
    assert lum == sorted(lum, reverse=True) and lum[0] > lum[-1]
    bars = [ax for ax in shapes.axes if "time of the plant shape" in ax.get_ylabel()]
    assert len(bars) == 1
    # sensed node (the tip) marked on every snapshot
    sensed = [ln for ln in panels[0].get_lines() if ln.get_marker() == "D"]
    assert len(sensed) == 8 and sensed[0].get_label() == "sensed node"


def test_snapshot_instants_span_the_last_period():
    t = np.arange(501) * 2e-3
    idx = plot._snapshot_indices(t, 0.2)
    assert idx.size == plot.SNAPSHOTS
    assert t[idx].min() > t[-1] - 0.2 and t[idx].max() == t[-1]
    np.testing.assert_allclose(np.diff(t[idx]), 0.2 / plot.SNAPSHOTS, atol=2e-3)


def test_fallback_period_and_bad_labels(tmp_path):
    run = read_run(write_synthetic_run(tmp_path / "r.mcap", spec_yaml="name: nofreq\n"))
    assert len(plot_runs([run], ["r"], tmp_path / "f")) == 3
    with pytest.raises(PlotError, match="2 labels for 1 runs"):
        plot_runs([run], ["a", "b"], tmp_path / "g")
    with pytest.raises(PlotError):
        plot_runs([], None, tmp_path / "g")
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "afile", tmp_path / "afile" / "sub"):  # bad input (exit 2), not an OSError
        with pytest.raises(PlotError, match=f"cannot be created: {tmp_path / 'afile'} is a file"):
            plot_runs([run], ["r"], out)


def test_cli_plot_writes_three_pngs(tmp_path):
    from typer.testing import CliRunner

    from rodrun.cli import app

    a = write_synthetic_run(tmp_path / "a.mcap")
    b = write_synthetic_run(tmp_path / "b.mcap", sign=-1.0)
    res = CliRunner().invoke(app, ["plot", str(a), str(b), "-o", str(tmp_path / "figs"),
                                   "--label", "SMC", "--label", "PD"])
    assert res.exit_code == 0, res.output
    printed = [line for line in res.stdout.splitlines() if line.endswith(".png")]
    assert len(printed) == 3
    for p in printed:
        assert_png(Path(p))
    res = CliRunner().invoke(app, ["plot", str(a), "--label", "x", "--label", "y"])
    assert res.exit_code == 2 and "2 labels for 1 runs" in res.stderr


def test_torque_axes_clip_a_start_up_spike(tmp_path, monkeypatch):
    figures = []
    real = plot._new_figure
    monkeypatch.setattr(plot, "_new_figure", lambda h, d=plot.DPI: figures.append(real(h, d)) or figures[-1])
    run = read_run(write_synthetic_run(tmp_path / "s.mcap", spike=50.0))
    plot_runs([run], ["spiky"], tmp_path / "fig")
    torques = figures[2]
    for ax, amplitude in zip(torques.axes, (0.05, 0.1)):
        lo, hi = ax.get_ylim()
        assert hi < 2 * amplitude and lo > -2 * amplitude  # scaled to the steady torques, not the 50 N m spike
        assert any("start-up peak 50" in t.get_text() for t in ax.texts)


def spy_figures(monkeypatch):
    figures = []
    real = plot._new_figure
    monkeypatch.setattr(plot, "_new_figure", lambda h, d=plot.DPI: figures.append(real(h, d)) or figures[-1])
    return figures


def spec_with(**fields):
    """SPEC with extra top-level YAML text blocks."""
    return SPEC + "".join(f"{k}:\n{v}" for k, v in fields.items())


def test_default_labels_name_and_differing_overrides(tmp_path):
    """Issue 13: runs of one spec with different overrides were all labelled 'circle'."""
    from rodrun.spec import dump_resolved, load_spec

    specs = [dump_resolved(load_spec(None, ["name=circle", *o])) for o in
             ([], ["controller.outer.alpha=30.0"], ["controller.outer.alpha=30.0", "sim.dt=5.0e-05"])]
    runs = [read_run(write_synthetic_run(tmp_path / f"r{i}" / "circle.mcap", spec_yaml=s)) for i, s in enumerate(specs)]
    labels = plot.run_labels(runs)
    assert [r.info.name for r in runs] == ["circle"] * 3
    assert labels[0] == "circle controller.outer.alpha=40.0 sim.dt=0.0001"
    assert labels[1] == "circle controller.outer.alpha=30.0 sim.dt=0.0001"
    assert labels[2] == "circle controller.outer.alpha=30.0 sim.dt=5.0e-05"
    assert plot.run_labels(runs[:1]) == ["circle"]
    same = [runs[0], runs[0]]
    assert plot.run_labels(same) == ["circle #1", "circle #2"]
    # a field only some specs have (a log from an older rodrun) is not a difference
    import yaml

    old = yaml.safe_load(specs[0])
    del old["metrics"]["settle_threshold"]
    older = read_run(write_synthetic_run(tmp_path / "old" / "circle.mcap", spec_yaml=yaml.safe_dump(old)))
    assert plot.run_labels([older, runs[1]]) == ["circle controller.outer.alpha=40.0",
                                                 "circle controller.outer.alpha=30.0"]


def test_label_option_is_split_on_commas():
    assert plot.split_labels(["a,b", "c"]) == ["a", "b", "c"]
    assert plot.split_labels(None) is None and plot.split_labels([]) is None


def test_cli_label_a_b_and_formats(tmp_path):
    from typer.testing import CliRunner

    from rodrun.cli import app

    a = write_synthetic_run(tmp_path / "a.mcap")
    b = write_synthetic_run(tmp_path / "b.mcap", sign=-1.0)
    for fmt, magic in (("svg", b"<?xml"), ("pdf", b"%PDF")):
        res = CliRunner().invoke(app, ["plot", str(a), str(b), "-o", str(tmp_path / fmt), "--label", "SMC,PD",
                                       "--format", fmt])
        assert res.exit_code == 0, res.output
        printed = res.stdout.split()
        assert [Path(p).name for p in printed] == [f"shapes.{fmt}", f"tracking.{fmt}", f"torques.{fmt}"]
        for p in printed:
            assert Path(p).read_bytes().startswith(magic)
    svg = (tmp_path / "svg" / "torques.svg").read_text()
    assert "SMC" in svg and "PD" in svg  # the split labels, not one "SMC,PD"
    res = CliRunner().invoke(app, ["plot", str(a), "-o", str(tmp_path / "lo"), "--dpi", "50"])
    hi = CliRunner().invoke(app, ["plot", str(a), "-o", str(tmp_path / "hi"), "--dpi", "100"])
    assert res.exit_code == 0 and hi.exit_code == 0, res.output + hi.output
    w_lo = mpimg.imread(tmp_path / "lo" / "tracking.png").shape[1]
    w_hi = mpimg.imread(tmp_path / "hi" / "tracking.png").shape[1]
    assert w_lo == pytest.approx(WIDTH_IN * 50, abs=2) and w_hi == pytest.approx(WIDTH_IN * 100, abs=2)
    for args, words in ((["--format", "gif"], "--format must be one of png, svg, pdf"), (["--dpi", "0"], "--dpi")):
        res = CliRunner().invoke(app, ["plot", str(a), "-o", str(tmp_path / "bad"), *args])
        assert res.exit_code == 2 and words in res.stderr and "Traceback" not in res.output


WIDTH_IN = plot.WIDTH


def test_run_directory_and_allow_truncated(tmp_path):
    from typer.testing import CliRunner

    from rodrun.cli import app

    d = tmp_path / "run1"
    d.mkdir()
    write_synthetic_run(d / "run.mcap")
    res = CliRunner().invoke(app, ["plot", str(d), "-o", str(tmp_path / "f")])
    assert res.exit_code == 0, res.output
    cut = tmp_path / "cut.mcap"
    data = (d / "run.mcap").read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    res = CliRunner().invoke(app, ["plot", str(cut), "-o", str(tmp_path / "g")])
    assert res.exit_code == 2 and "--allow-truncated" in res.stderr
    res = CliRunner().invoke(app, ["plot", str(cut), "-o", str(tmp_path / "g"), "--allow-truncated"])
    assert res.exit_code == 0, res.output


def test_disturbance_windows_marked(tmp_path, monkeypatch):
    figures = spy_figures(monkeypatch)
    spec = spec_with(disturbances="  - {node: tip, force: [0.1, 0.0], t_start: 0.1, t_end: 0.15}\n")
    run = read_run(write_synthetic_run(tmp_path / "d.mcap", spec_yaml=spec))
    assert plot.disturbance_windows(run) == [(0.1, 0.15)]
    plot_runs([run], ["d"], tmp_path / "fig")
    _, tracking, torques = figures
    for fig in (tracking, torques):
        for ax in fig.axes:
            spans = [p for p in ax.patches if p.get_label() == "disturbance"]
            assert len(spans) == 1, ax
            x0, x1 = spans[0].get_x(), spans[0].get_x() + spans[0].get_width()
            assert (x0, x1) == (pytest.approx(0.1), pytest.approx(0.15))


def test_shapes_framed_on_the_rod(tmp_path, monkeypatch):
    """Limits around the rod and the path (with a small margin), not a fixed box."""
    figures = spy_figures(monkeypatch)
    run = read_run(write_synthetic_run(tmp_path / "s.mcap"))
    plot_runs([run], ["s"], tmp_path / "fig")
    ax = next(a for a in figures[0].axes if a.get_title())
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    px, py = run.channels["/plant"]["x"], run.channels["/plant"]["y"]
    assert y0 < 0.0 and y1 >= py.max() and y1 < py.max() + 0.05  # base at 0, tip about 0.27 m
    assert x0 <= px.min() and x1 >= px.max() and (x1 - x0) < 0.5
    assert ax.get_aspect() == 1.0


def test_tip_angle_panel_for_tip_pose_runs(tmp_path, monkeypatch):
    figures = spy_figures(monkeypatch)
    path = write_synthetic_run(tmp_path / "pose.mcap")
    run = read_run(path)
    # make it a 3-output run: append an angle column to the output and reference
    ch = run.channels
    n = ch["/output"]["t"].size
    ang = 0.1 * np.sin(np.arange(n) * 0.05)
    for fld in ("y", "y_true"):
        ch["/output"][fld] = np.column_stack([ch["/output"][fld], np.pi / 2 + ang])
    ch["/output"]["error"] = np.column_stack([ch["/output"]["error"], ang])
    ch["/reference"]["r"] = np.column_stack([ch["/reference"]["r"], np.full(n, np.pi / 2)])
    plot_runs([run], ["pose"], tmp_path / "fig")
    tracking = figures[1]
    assert len(tracking.axes) == 4 and tracking.axes[3].get_ylabel() == "tip angle (rad)"
    plain = read_run(write_synthetic_run(tmp_path / "plain.mcap"))
    plot_runs([plain], ["p"], tmp_path / "fig2")
    assert len(figures[4].axes) == 3


def test_single_run_shapes_fill_the_figure_and_the_legend_leaves_the_base_free(tmp_path, monkeypatch):
    """Issue 18 item 16: a tall rod in a 7 in wide figure left the left half empty and the in-axes legend
    covered the base. The figure is as wide as its equal-aspect panel needs; the legend sits below it."""
    figures = spy_figures(monkeypatch)
    run = read_run(write_synthetic_run(tmp_path / "s.mcap"))
    plot_runs([run], ["s"], tmp_path / "fig")
    fig = figures[0]
    ax = next(a for a in fig.axes if a.get_title())
    fig.canvas.draw()
    box = ax.get_position()  # the drawn panel, in figure fractions, after the layout
    bar = next(a for a in fig.axes if "time of the plant shape" in a.get_ylabel()).get_position()
    assert fig.get_figwidth() < plot.WIDTH  # narrower than the 7 in default: the panel is tall
    assert box.x0 < 0.35 and bar.x1 > 0.8  # the panel starts at the left, the colour bar ends at the right
    assert ax.get_legend() is None and len(fig.legends) == 1  # no legend inside the panel
    legend = fig.legends[0].get_window_extent()
    base = ax.transData.transform(run.info.base[:2])
    assert legend.y1 < ax.get_window_extent().y0 and not legend.contains(*base)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["plant", "sensed node", "estimate", "reference"]
