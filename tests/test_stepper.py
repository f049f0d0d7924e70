"""The closed-loop tick (rodrun.stepper), compiled and uncompiled, and the block sinks.

There is one tick: ``engine="python"`` runs the same functions as the compiled engine, uncompiled
(rodrun.kernels._jit.uncompiled), so the two agree bit for bit on any CPU (same IEEE arithmetic,
libm's functions, no BLAS): the comparisons here are exact. The single kernels are checked against
independent oracles in test_kernels.py / test_integrate.py.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rodrun.channels import CHANNELS, Recorder, layout
from rodrun.log import CHUNK_SECONDS, McapSink, read_run, summarize
from rodrun.log.series import read_metric_series
from rodrun.metrics import metrics_from_run
from rodrun.sim import PythonPathWarning, simulate
from rodrun.spec import experiment_from_yaml, load_spec

BASE = "configs/circle.yaml"

CASES = {
    "sliding_consistent": [],
    "sliding_instantaneous": ["controller.linearization=instantaneous"],
    "pd_consistent": ["controller.outer.kind=pd"],
    "pd_instantaneous_euler": ["controller.outer.kind=pd", "controller.linearization=instantaneous", "sim.method=euler"],
    "sliding_euler_tanh": ["sim.method=euler", "controller.outer.smoothing=tanh"],
    "sat_smoothing": ["controller.outer.smoothing=sat"],
    # noise, ZOH rate (2 plant steps per tick), sensor rate, torque limit, lag and a disturbance at once
    "everything": ["sensors.position_noise=1e-4", "sensors.velocity_noise=5e-3", "controller.rate_hz=5000.0",
                   "sensors.rate_hz=2500.0", "controller.torque_limit=0.02", "controller.actuator_lag=0.002",
                   "disturbances=[{node: mid, force: [0.05, -0.02], t_start: 0.005, t_end: 0.03}]"],
    "pd_everything_instantaneous": ["controller.outer.kind=pd", "controller.linearization=instantaneous",
                                    "sensors.position_noise=1e-4", "sensors.velocity_noise=5e-3",
                                    "controller.rate_hz=5000.0", "controller.torque_limit=0.02",
                                    "controller.actuator_lag=0.002",
                                    "disturbances=[{node: tip, force: [0.0, 0.1], t_start: 0.0, t_end: 0.01}]"],
    # tip pose (m = 3: the general damped pseudo-inverse, a linear solve), PD and sliding mode
    "tip_pose": ["controller.output=tip_pose", "model.actuators=[tip, 0.75, mid]", "reference.angle=1.2"],
    "tip_pose_pd_noise": ["controller.output=tip_pose", "model.actuators=[tip, 0.75, mid]", "reference.angle=1.5",
                          "controller.outer.kind=pd", "sensors.position_noise=1e-4", "reference.ramp_in=0.01"],
    # the output node not sensed: its reading gets its own noise draws
    "unsensed_output_noise": ["observer.sensed_nodes=[mid]", "sensors.position_noise=1e-4",
                              "sensors.velocity_noise=5e-3", "log.every=3"],
}


def _exp(overrides, ticks=200):
    exp = load_spec(BASE, [*overrides, f"sim.duration={ticks * 1e-4 * _sub(overrides):.10g}"])
    assert exp.resolved.n_ticks == ticks
    return exp


def _sub(overrides):
    return 2 if any(o.startswith("controller.rate_hz=5000") for o in overrides) else 1


def _assert_identical(a, b):
    assert a.end.status == b.end.status
    assert a.end.steps == b.end.steps and a.end.sim_time == b.end.sim_time and a.end.message == b.end.message
    for ch, fields in CHANNELS.items():
        for f in ("t", *fields):
            x, y = a.channels[ch][f], b.channels[ch][f]
            assert x.shape == y.shape, (ch, f)
            assert np.array_equal(x, y, equal_nan=True), (ch, f, np.nanmax(np.abs(x - y), initial=0.0))


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_equals_python_engine(case):
    """Every option of the tick, 200 ticks: compiled and uncompiled give the same bits."""
    exp = _exp(CASES[case])
    a = simulate(exp, engine="compiled")
    b = simulate(exp, engine="python")
    assert a.end.status == "completed"
    _assert_identical(a, b)


@pytest.mark.parametrize("case", ["sliding_consistent", "pd_consistent"])
def test_compiled_equals_python_engine_2000_ticks(case):
    """2,000 ticks (0.2 s) of sliding mode and of PD from the straight start, where the PD loop amplifies
    round-off ~1e6 per 100 ticks: any difference in arithmetic would show; there is none."""
    exp = _exp(CASES[case], ticks=2000)
    a = simulate(exp, engine="compiled")
    b = simulate(exp, engine="python")
    assert a.end.status == "completed"
    _assert_identical(a, b)


def test_seed_matters():
    over = CASES["everything"]
    a = simulate(_exp(over))
    c = simulate(_exp([*over, "seed=7"]))
    assert not np.array_equal(a.channels["/sensors"]["position"], c.channels["/sensors"]["position"])


def test_user_outer_law_is_called_per_tick_with_one_warning():
    from rodrun.control import PD

    class MyPD(PD):  # a Python-only law: no compiled branch
        def law(self, e, e_dot, r_ddot):
            return r_ddot - self.kd * e_dot - self.kp * e, np.zeros_like(e)

    exp = _exp(["controller.outer.kind=pd"], ticks=50)
    user = exp.model_copy(update={"controller": exp.controller.model_copy(update={"outer": MyPD()})})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = simulate(user)
    assert [w.category for w in caught].count(PythonPathWarning) == 1
    # the same law in numpy (elementwise: the same operations as the compiled PD): the same bits
    _assert_identical(r, simulate(exp, engine="compiled"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PythonPathWarning)
        _assert_identical(r, simulate(user, engine="python"))


def test_divergence_reported_by_both_engines_at_the_same_tick():
    exp = _exp(["sim.divergence_bound=50.0"], ticks=400)
    a, b = simulate(exp, engine="compiled"), simulate(exp, engine="python")
    assert a.end.status == "diverged"
    _assert_identical(a, b)


def test_stop_is_polled_between_blocks():
    """stop() is polled before every block (sim.BLOCK_SECONDS = 0.05 s = 500 ticks here)."""
    from rodrun import sim

    calls = iter(range(10**9))
    res = simulate(_exp([], ticks=2000), stop=lambda: next(calls) >= 3)
    per_block = int(round(sim.BLOCK_SECONDS / 1e-4))
    assert res.end.status == "interrupted"
    assert len(res.channels["/plant"]["t"]) == 3 * per_block
    assert res.end.sim_time == pytest.approx(3 * per_block * 1e-4)


def test_record_false_keeps_nothing_and_blocks_reach_sinks():
    exp = _exp([], ticks=250)
    rec = Recorder()
    res = simulate(exp, [rec], record=False)
    assert res.channels == {}
    chans = rec.channels()
    ref = simulate(exp)
    for ch in CHANNELS:
        for f, v in ref.channels[ch].items():
            assert np.array_equal(chans[ch][f], v)


def test_per_tick_sink_is_adapted():
    class Ticks:
        def __init__(self):
            self.t = []

        def start(self, info):
            self.lay = layout(info)

        def write(self, t, sample):
            self.t.append(t)
            assert set(sample) == set(CHANNELS)

        def finish(self, end):
            self.end = end

    s = Ticks()
    res = simulate(_exp(["log.every=7"], ticks=100), [s])
    assert np.array_equal(np.array(s.t), res.channels["/plant"]["t"]) and len(s.t) == 15


def test_mcap_block_log_reads_back_identically_and_chunks_by_sim_time(tmp_path):
    exp = _exp([], ticks=3500)  # 0.35 s: 4 chunks of <= 0.1 s
    sink = McapSink(tmp_path / "run.mcap")
    res = simulate(exp, [sink])
    sink.close()
    run = read_run(tmp_path / "run.mcap")
    for ch in CHANNELS:
        for f, v in res.channels[ch].items():
            assert np.array_equal(run.channels[ch][f], v), (ch, f)
    assert summarize(tmp_path / "run.mcap")["chunk_count"] == 4
    from mcap.reader import make_reader

    with open(tmp_path / "run.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        spans = [(ci.message_start_time, ci.message_end_time) for ci in reader.get_summary().chunk_indexes]
        assert sum(1 for _ in reader.iter_messages()) == 6 * 3500
    assert all(t1 - t0 < CHUNK_SECONDS * 1e9 for t0, t1 in spans)


def test_metric_series_give_the_full_metrics(tmp_path):
    """Metrics from the chunked reduction (streamed or read back in chunks) equal those of the whole arrays."""
    from rodrun.runner import run_sim

    exp = load_spec(BASE, ["sim.duration=0.45", "observer.sensed_nodes=[tip, mid]"])
    out = run_sim(exp, out=tmp_path / "r")
    full = metrics_from_run(read_run(tmp_path / "r" / "run.mcap"))
    chunked = metrics_from_run(read_metric_series(tmp_path / "r" / "run.mcap"))
    for k, v in full.items():
        if k in ("wall_time", "realtime_factor"):
            continue
        assert out.metrics[k] == v == chunked[k], k
    assert full["estimation_error_rms"] is not None


def test_resolved_spec_round_trip_runs_compiled():
    exp = _exp(["controller.outer.kind=pd"], ticks=20)
    from rodrun.spec import dump_resolved

    again = experiment_from_yaml(dump_resolved(exp))
    a, b = simulate(exp), simulate(again)
    assert np.array_equal(a.channels["/plant"]["theta"], b.channels["/plant"]["theta"])


def _has_open_loop() -> bool:
    from rodrun import experiment

    return any(getattr(c, "model_fields", {}).get("kind") is not None and
               c.model_fields["kind"].default == "open_loop" for c in getattr(experiment, "CONTROLLERS", ()))


@pytest.mark.skipif(not _has_open_loop(), reason="the schema has no controller.kind open_loop yet (issue 14)")
def test_open_loop_tick_equals_python_engine():
    """u from the torque profile on the tick grid, the observer still running, nothing of the feedback law."""
    exp = load_spec(BASE, ["controller.kind=open_loop", "reference=null", "sensors.position_noise=1e-4",
                           "controller.torque={kind: chirp, f0: 1.0, f1: 30.0, duration: 2.0, "
                           "amplitude: [0.03, 0.0], method: linear}", "sim.duration=0.03"])
    a, b = simulate(exp, engine="compiled"), simulate(exp, engine="python")
    assert a.end.status == "completed"
    _assert_identical(a, b)
    t = a.channels["/control"]["t"]
    np.testing.assert_array_equal(a.channels["/control"]["u"], exp.resolved.torque_profile.sample(t))
    assert np.all(np.isnan(a.channels["/output"]["error"]))  # no reference: r and the error are NaN
    assert not np.any(a.channels["/control"]["J"]) and not np.any(a.channels["/control"]["a"])
    # the observer ran: it moved from its own initial arc toward the sensed plant
    assert not np.array_equal(a.channels["/estimate"]["theta"][0], a.channels["/estimate"]["theta"][-1])
