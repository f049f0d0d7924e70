"""The `rodrun` CLI through a real subprocess (python -m rodrun) and typer's CliRunner.

Bad input: exit 2, one stderr line naming the field and the value, no traceback,
nothing written. Runs: the three files, exit 0 / 3 / 130, logs read back by the
real reader (rodrun.log.read_run).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CIRCLE, ENV, ROOT, invoke, rodrun
from conftest import one_line as assert_one_line_error
from rodrun.log import read_run
from rodrun.metrics import metrics_from_run
from rodrun.spec import dump_resolved, load_spec, spec_hash

CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
SHORT = ["--set", "sim.duration=0.02", "--set", "metrics.window=[0.0, null]"]


# ----------------------------------------------------------- bad input: subprocess
def test_subprocess_bad_inputs_exit_2_and_leave_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nmodel:\n  N: 0\n")
    notyaml = tmp_path / "notyaml.yaml"
    notyaml.write_text("model: {N: [20\n")
    cases = [
        (["sim", bad], ["spec error: model.N: Input should be greater than or equal to 1 (got 0)"]),
        (["sim", CIRCLE, "--set", "model.actuators=[25, 10]"], ["spec error: model.actuators[0]: 25 is not in 1..N = 1..20"]),
        (["sim", notyaml], ["spec error:", str(notyaml), "not valid YAML"]),
        (["sim", CIRCLE, "--set", "controller.gain=3"], ["spec error: --set controller.gain:", "not a spec field"]),
    ]
    for args, needles in cases:
        for with_out in (True, False):
            out = tmp_path / "out"
            extra = ["--out", out] if with_out else []
            proc = rodrun(*args, *extra, cwd=tmp_path)
            assert proc.returncode == 2, (args, proc.stderr)
            assert proc.stdout == ""
            assert_one_line_error(proc.stderr, *needles)
            assert not out.exists() and not (tmp_path / "runs").exists()
            if not with_out:
                break  # the default run directory: checked once per case is enough


# ----------------------------------------------------------- bad input: in-process
@pytest.mark.parametrize(
    "yaml_text, sets, needles",
    [
        ("model: {EI: 0.14, stiffness: 2}\n", [], ["model.stiffness: unknown field", "(got 2)"]),
        ("controller: {beta: high}\n", [], ["controller.beta: Input should be a valid number", "(got 'high')"]),
        ("sim: {dt: -1.0e-4}\n", [], ["sim.dt: Input should be greater than 0", "(got -0.0001)"]),
        ("", ["observer.sensed_nodes=[25]"], ["observer.sensed_nodes[0]: 25 is not in 1..N = 1..20"]),
        ("", ["plant.N=abc"], ["plant.N: Input should be a valid integer", "(got 'abc')"]),
        ("", ["plant.initial.tip_angle=0.1"], ["--set plant.initial.tip_angle:", "tip_angle is a field of plant.initial.shape arc, not of straight"]),
        ("- just\n- a list\n", [], ["not a rodrun spec: expected a mapping of fields"]),
    ],
)
def test_bad_inputs_through_the_cli(tmp_path, yaml_text, sets, needles):
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml_text)
    out = tmp_path / "out"
    args = ["sim", spec, "--out", out]
    for s in sets:
        args += ["--set", s]
    for command in (args, ["validate", spec, *args[4:]]):
        result = invoke(*command)
        assert result.exit_code == 2, result.output
        assert_one_line_error(result.stderr, "spec error:", *needles)
        assert result.stdout == ""
        assert not out.exists()


def test_unreadable_spec_and_directory(tmp_path):
    for path, needle in ((tmp_path / "missing.yaml", "file not found"), (tmp_path, "a directory")):
        result = invoke("sim", path, "--out", tmp_path / "out")
        assert result.exit_code == 2
        assert_one_line_error(result.stderr, "spec error: spec", str(path), "cannot read", needle)
        assert not (tmp_path / "out").exists()


def test_out_dir_holding_a_run_is_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.mcap").write_text("old")
    result = invoke("sim", CIRCLE, "--out", out)
    assert result.exit_code == 2
    assert_one_line_error(result.stderr, f"--out {out}: exists and is not an empty directory")
    assert (out / "run.mcap").read_text() == "old"


def test_out_dir_under_a_file_is_bad_input(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = afile / "run"
    result = invoke("sim", CIRCLE, *SHORT, "--out", out)
    assert result.exit_code == 2, result.stderr
    assert_one_line_error(result.stderr, f"spec error: --out {out}: cannot create a directory under {afile}")
    assert afile.read_text() == "x"


def test_info_on_a_non_mcap_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap")
    result = invoke("info", junk)
    assert result.exit_code == 2
    assert_one_line_error(result.stderr, "log error:", str(junk))


# ----------------------------------------------------------- validate / schema / modes
@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_every_config_validates(config, tmp_path):
    result = invoke("validate", config)
    assert result.exit_code == 0, result.stderr
    resolved = tmp_path / "resolved.yaml"
    resolved.write_text(result.stdout)
    assert load_spec(resolved) == load_spec(config)
    assert result.stdout.startswith(dump_resolved(load_spec(config)))  # then the derived values, as comments
    assert "#   plant:" in result.stdout and "#   sensed_model:" in result.stdout


def test_validate_applies_sets():
    result = invoke("validate", CIRCLE, "--set", "model.N=30", "--set", "reference.radius=0.02")
    assert result.exit_code == 0
    data = yaml.safe_load(result.stdout)
    assert data["model"]["N"] == 30 and data["reference"]["radius"] == 0.02


def test_schema_is_json_schema_of_the_spec():
    result = invoke("schema")
    assert result.exit_code == 0
    schema = json.loads(result.stdout)
    assert schema["title"] == "Experiment" and schema["additionalProperties"] is False
    assert set(schema["properties"]) >= {"model", "plant", "observer", "controller", "reference", "sim"}


def test_modes_of_the_plant_not_the_model():
    model = json.loads(invoke("modes", "--json").stdout)  # the paper's rod, RodParams()
    plant = json.loads(invoke("modes", CIRCLE, "--json").stdout)  # density x1.1, stiffness and damping x0.9
    f_m, f_p = np.array(model["frequencies_hz"]), np.array(plant["frequencies_hz"])
    z_m, z_p = np.array(model["damping_ratios"]), np.array(plant["damping_ratios"])
    assert f_m.shape == f_p.shape == z_p.shape == (20,)
    assert np.all(np.diff(f_m) > 0)
    # rhoI = 0: every frequency scales with sqrt(EI / rhoA), every ratio with BI / sqrt(EI rhoA)
    np.testing.assert_allclose(f_p / f_m, math.sqrt(0.9 / 1.1), rtol=1e-6)
    np.testing.assert_allclose(z_p / z_m, 0.9 / math.sqrt(0.9 * 1.1), rtol=1e-6)
    fine = json.loads(invoke("modes", CIRCLE, "--set", "plant.N=30", "--json").stdout)
    assert len(fine["frequencies_hz"]) == 30


def test_modes_table_and_version():
    result = invoke("modes")
    assert result.exit_code == 0 and "frequency (Hz)" in result.stdout and len(result.stdout.splitlines()) == 22
    version = invoke("--version")
    assert version.exit_code == 0 and version.stdout.startswith("rodrun ")


# ----------------------------------------------------------- runs
def test_sim_end_to_end_subprocess(tmp_path):
    out = tmp_path / "run1"
    proc = rodrun("sim", CIRCLE, *SHORT, "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == str(out)
    assert "completed" in proc.stdout and "tip_error_rms" in proc.stdout
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "run.mcap", "spec.resolved.yaml"]

    run = read_run(out / "run.mcap")
    from rodrun.runner import run_name

    spec = load_spec(CIRCLE, SHORT[1::2])
    spec = spec.replace(name=run_name(spec.name, SHORT[1::2]))  # a variant is named after its overrides
    assert run.end.status == "completed" and run.end.sim_time == pytest.approx(0.02)
    assert run.spec_yaml == (out / "spec.resolved.yaml").read_text() == dump_resolved(spec)
    assert run.metadata["rodrun"]["spec_sha256"] == spec_hash(spec)
    assert run.channels["/plant"]["theta"].shape == (200, 20)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics == run.metrics  # the same record in the log
    assert metrics == json.loads(json.dumps(metrics_from_run(run)))  # and recomputable from the log alone
    assert metrics["status"] == "completed" and metrics["tip_error_rms"] > 0

    # re-run from the log's attached spec: same spec, same (deterministic) samples
    again = invoke("sim", out / "run.mcap", "--out", tmp_path / "run2", "--quiet")
    assert again.exit_code == 0, again.stderr
    assert again.stdout.strip() == str(tmp_path / "run2")
    rerun = read_run(tmp_path / "run2" / "run.mcap")
    assert rerun.spec_yaml == run.spec_yaml
    for channel, fields in run.channels.items():
        for name, values in fields.items():
            np.testing.assert_array_equal(rerun.channels[channel][name], values, err_msg=f"{channel}.{name}")

    info = invoke("info", out / "run.mcap")
    assert info.exit_code == 0 and "completed" in info.stdout and "/plant" in info.stdout


def test_summary_says_why_a_metric_is_missing(tmp_path):
    """A run shorter than the metrics window prints '-' with the reason, once, not a bare '-'."""
    result = invoke("sim", CIRCLE, "--set", "sim.duration=0.02", "--out", tmp_path / "run")  # window [0.3, end]
    assert result.exit_code == 0, result.stderr
    rows = {line.split()[0]: line.split(None, 1)[1] for line in result.stdout.splitlines()[1:]}
    assert rows["tip_error_rms"].startswith("- (no samples in window [0.3, end] s")
    assert rows["tip_error_max"] == rows["torque_rms"] == "- (same as tip_error_rms)"
    assert rows["torque_peak"].endswith(" N m") and rows["torque_peak"][0].isdigit()


def test_default_run_directory_is_unique(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first = invoke("sim", CIRCLE, *SHORT, "--set", "sim.duration=0.001", "-q")
    second = invoke("sim", CIRCLE, *SHORT, "--set", "sim.duration=0.001", "-q")
    assert first.exit_code == second.exit_code == 0
    a, b = Path(first.stdout.strip()), Path(second.stdout.strip())
    assert a != b and a.parent == b.parent == Path("runs") / "circle_duration0.001_window0.0-null"  # the variant's name
    assert (tmp_path / a / "run.mcap").is_file() and (tmp_path / b / "run.mcap").is_file()


def test_diverged_run_exits_3_with_a_valid_log(tmp_path):
    out = tmp_path / "boom"
    result = invoke("sim", CIRCLE, *SHORT, "--set", "controller.outer.k=1.0e4", "--out", out)  # absurd switching gain
    assert result.exit_code == 3, result.stderr
    assert "diverged" in result.stdout
    run = read_run(out / "run.mcap")
    assert run.end.status == "diverged" and "theta_dot" in run.end.message
    assert 0 < run.end.sim_time < 0.02
    n = run.channels["/control"]["u"].shape[0]
    assert n >= 1 and n == run.channels["/plant"]["theta"].shape[0]  # every tick up to the divergence
    assert json.loads((out / "metrics.json").read_text())["status"] == "diverged"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_interrupts_with_a_finalized_log(tmp_path, signum):
    out = tmp_path / "run"
    # 60 s simulated (several seconds of wall time even at the compiled loop's speed): the run is surely
    # still going 0.3 s after its log appeared
    proc = subprocess.Popen([sys.executable, "-m", "rodrun", "sim", str(CIRCLE), "--set", "sim.duration=60",
                             "--out", str(out)],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.monotonic() + 120
        while not (out / "run.mcap").exists():  # the loop has started once the log exists
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.3)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted" in stdout
    run = read_run(out / "run.mcap")  # strict read: summary and footer present
    assert run.end.status == "interrupted" and 0 < run.end.sim_time < 60.0
    n = run.channels["/plant"]["t"].shape[0]
    assert n >= 1 and run.channels["/plant"]["t"][-1] < run.end.sim_time + 1e-12
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "interrupted" and metrics == run.metrics


# ---------------------------------------------------------------- --rerun
def test_rerun_save_to_a_bad_path_fails_before_the_run(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = tmp_path / "run"
    result = invoke("sim", CIRCLE, *SHORT, "--rerun", f"save={afile / 'x.rrd'}", "--out", out)
    assert result.exit_code == 2, result.stderr  # a path rodrun cannot write: bad input (issue 18)
    assert_one_line_error(result.stderr, "error:", str(afile / "x.rrd"), f"{afile} is not a directory")
    assert not out.exists()  # no half-written run directory


def test_rerun_connect_without_a_viewer_fails_before_the_run(tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on once the socket is closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    result = invoke("sim", CIRCLE, *SHORT, "--rerun", f"connect=rerun+http://127.0.0.1:{port}/proxy", "--out", out)
    assert result.exit_code == 1, result.stderr
    assert_one_line_error(result.stderr, "viewer error: no Rerun viewer listening at", str(port))
    assert not out.exists()


def test_replay_with_two_modes_is_bad_input(tmp_path):
    result = invoke("replay", tmp_path / "any.mcap", "--save", tmp_path / "x.rrd", "--serve")
    assert result.exit_code == 2
    assert_one_line_error(result.stderr, "choose one of --save, --serve, --connect, --spawn (got --save, --serve)")


def test_rerun_stream_uses_the_specs_frame_rate(tmp_path):
    import rerun as rr

    from rodrun import viz

    rrd = tmp_path / "live.rrd"
    result = invoke("sim", CIRCLE, *SHORT, "--set", "rerun.fps=500", "--rerun", f"save={rrd}", "--out", tmp_path / "run")
    assert result.exit_code == 0, result.stderr
    t = read_run(tmp_path / "run" / "run.mcap").channels["/plant"]["t"]
    store = rr.chunk.RrdReader(rrd).stream().collect()
    frames = set()
    for chunk in store.stream():
        if chunk.entity_path == "/world/plant" and not chunk.is_static:
            batch = chunk.to_record_batch()
            frames.update(batch.column(batch.schema.names.index(viz.TIMELINE)).cast("int64").to_pylist())
    # the first sample, one frame each time sim time passes k/500 s, and the last sample
    expected = {t[0]} | {t[np.searchsorted(t, k / 500 - 1e-12)] for k in range(1, int(t[-1] * 500) + 1)} | {t[-1]}
    assert sorted(frames) == sorted(round(v * 1e9) for v in expected)


def test_info_on_a_truncated_log_points_to_and_honours_allow_truncated(tmp_path):
    out = tmp_path / "run"
    assert invoke("sim", CIRCLE, *SHORT, "--out", out, "-q").exit_code == 0
    data = (out / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    result = invoke("info", cut)
    assert result.exit_code == 2
    assert_one_line_error(result.stderr, "log error: truncated or corrupt MCAP log", "--allow-truncated")
    result = invoke("info", cut, "--allow-truncated", "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)


def test_end_record_follows_every_tick(tmp_path):
    """The end metadata is written after the chunk holding the last tick, so a log cut anywhere after
    its end record still holds the whole run (only the /metrics record may follow it)."""
    from mcap.reader import make_reader

    out = tmp_path / "run"
    assert invoke("sim", CIRCLE, *SHORT, "--out", out, "-q").exit_code == 0
    with open(out / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    plant = next(c.id for c in summary.channels.values() if c.topic == "/plant")
    last_tick_chunk = max(ci.chunk_start_offset for ci in summary.chunk_indexes if plant in ci.message_index_offsets)
    (end_meta,) = [m for m in summary.metadata_indexes if m.name == "rodrun.end"]
    assert end_meta.offset > last_tick_chunk
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((out / "run.mcap").read_bytes()[: end_meta.offset + end_meta.length])
    part = read_run(cut, allow_truncated=True)
    assert part.end is not None and part.end.status == "completed"
    assert len(part.channels["/plant"]["t"]) == len(read_run(out / "run.mcap").channels["/plant"]["t"])


def test_a_failing_optional_sink_does_not_cost_the_run(tmp_path, capsys):
    """A Rerun stream that dies mid-run: one warning line, the run completes, log and metrics written."""
    from rodrun.runner import run_sim

    class Flaky:
        def __init__(self):
            self.n = 0

        def start(self, info):
            pass

        def write(self, t, sample):
            self.n += 1
            if self.n == 5:
                raise RuntimeError("viewer went away")

        def finish(self, end):
            raise AssertionError("not called after the failure")

    flaky = Flaky()
    outcome = run_sim(load_spec(CIRCLE, SHORT[1::2]), out=tmp_path / "run", extra_sinks=[flaky])
    assert outcome.exit_code == 0 and flaky.n == 5
    assert "warning: Flaky stopped: viewer went away" in capsys.readouterr().err
    assert read_run(tmp_path / "run" / "run.mcap").end.status == "completed"
    assert (tmp_path / "run" / "metrics.json").exists()


def test_every_run_argument_takes_the_run_directory_or_its_log(tmp_path):
    """CLARIFICATIONS: RUN arguments accept a run directory or its run.mcap; the same log is read either way."""
    run_dir = tmp_path / "run"
    res = invoke("sim", CIRCLE, *SHORT, "--out", run_dir, "-q")
    assert res.exit_code == 0, res.stderr
    log = run_dir / "run.mcap"
    for target in (run_dir, log):
        info = invoke("info", target, "--json")
        assert info.exit_code == 0, info.stderr
        assert json.loads(info.stdout)["path"] == str(log)
        rrd = tmp_path / f"{target.name}.rrd"
        saved = invoke("replay", target, "--save", rrd)
        assert saved.exit_code == 0, saved.stderr
        assert rrd.stat().st_size > 0
        csv = tmp_path / f"{target.name}.csv"
        assert invoke("export", target, "--to", "csv", "-o", csv).exit_code == 0
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "run.mcap.csv").read_bytes()
    assert read_run(run_dir).channels["/output"]["error"].shape == read_run(log).channels["/output"]["error"].shape
