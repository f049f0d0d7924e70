"""Issue 13, section 3: the failures found by probing, each with a test.

Everything here runs the real `rodrun` process (python -m rodrun) where the failure was seen at the
process level (sockets, signals, concurrent runs, resource limits, pipes) and checks the observable
outcome: the listening addresses in /proc/net/tcp, exit codes, the one stderr line, and the logs
read back by the strict reader.
"""

from __future__ import annotations

import json
import os
import re
import resource
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from conftest import CIRCLE, ENV, ROOT, invoke, one_line, popen, rodrun
from rodrun.errors import LogError, ParameterError, SpecError
from rodrun.log import read_run

SHORT = ["--set", "sim.duration=0.01"]


def synthetic_mcap(tmp_path: Path) -> Path:
    """A small finished run log written by the real writer (no simulation needed)."""
    pytest.importorskip("rerun")
    sys.path.insert(0, str(Path(__file__).parent))
    from test_viz import synthetic_run, write_mcap

    return write_mcap(tmp_path / "run.mcap", *synthetic_run(duration=0.1))


# ------------------------------------------------------------------ security: bind
def listeners(port: int) -> set[str]:
    """Addresses with a TCP socket in LISTEN state on ``port`` (from /proc/net/tcp and tcp6)."""
    found = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hexport = fields[1].split(":")
            if int(hexport, 16) != port or fields[3] != "0A":  # 0A = LISTEN
                continue
            if width == 8:
                found.add(socket.inet_ntop(socket.AF_INET, bytes.fromhex(addr)[::-1]))
            else:
                raw = b"".join(bytes.fromhex(addr[i:i + 8])[::-1] for i in range(0, 32, 8))
                found.add(socket.inet_ntop(socket.AF_INET6, raw))
    return found


def free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def wait_for_line(proc: subprocess.Popen, needle: str, timeout: float = 90) -> str:
    """Read proc's stdout (unbuffered, from its fd) until it holds ``needle``; returns the text read."""
    text, deadline, fd = "", time.monotonic() + timeout, proc.stdout.fileno()
    while needle not in text:
        assert time.monotonic() < deadline, text
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            chunk = os.read(fd, 65536).decode()
            assert chunk or proc.poll() is None, (text, proc.communicate())
            text += chunk
    return text


def pull_recording(grpc_port: int, out: Path, seconds: float = 4.0) -> None:
    """What a viewer gets from the served gRPC proxy, saved by the bundled `rerun` CLI as an .rrd."""
    from rodrun.viz import viewer_executable

    puller = subprocess.Popen([viewer_executable(), "--connect", f"rerun+http://127.0.0.1:{grpc_port}/proxy",
                               "--save", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(seconds)
    finally:
        puller.terminate()
        puller.wait(30)


def serve_and_stop(proc: subprocess.Popen, ports: list[int], pull: Path | None = None
                   ) -> tuple[dict[int, set[str]], str, str]:
    """Wait until serving, record who listens on ``ports`` (then, optionally, pull the recording
    from the gRPC port ``ports[1]`` into ``pull``), Ctrl-C; returns (listeners, stdout, stderr)."""
    try:
        out = wait_for_line(proc, "Rerun web viewer:")
        seen = {p: listeners(p) for p in ports}
        if pull is not None:
            pull_recording(ports[1], pull)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return seen, out + rest, err


def test_replay_serve_listens_on_loopback_only_and_stops_cleanly(tmp_path):
    mcap = synthetic_mcap(tmp_path)
    web, grpc = free_ports(2)
    proc = popen("replay", mcap, "--serve", "--web-port", web, "--grpc-port", grpc, cwd=tmp_path)
    seen, out, err = serve_and_stop(proc, [web, grpc], pull=tmp_path / "pulled.rrd")
    assert seen == {web: {"127.0.0.1"}, grpc: {"127.0.0.1"}}  # nothing on 0.0.0.0 or ::
    from test_viz import read_rrd  # (path set by synthetic_mcap)

    served = read_rrd(tmp_path / "pulled.rrd")  # the whole run reached the proxy a viewer connects to
    times, strips = served["/world/plant"]["LineStrips2D:strips"]
    assert len(strips) == 101 and "/plots/torque/link_20" in served and "/run/status" in served
    assert proc.returncode == 0, err
    assert "stopped serving" in out and f"http://127.0.0.1:{web}/" in out
    assert err.strip() == ""  # no RecordingStream.__del__ traceback, no warning
    deadline = time.monotonic() + 10
    while (listeners(web) or listeners(grpc)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not listeners(web) and not listeners(grpc)  # the viewer process went with it


def test_bind_exposes_on_purpose_with_a_warning(tmp_path):
    mcap = synthetic_mcap(tmp_path)
    web, grpc = free_ports(2)
    proc = popen("replay", mcap, "--serve", "--bind", "0.0.0.0", "--web-port", web, "--grpc-port", grpc, cwd=tmp_path)
    seen, _, err = serve_and_stop(proc, [web, grpc])
    assert seen == {web: {"0.0.0.0"}, grpc: {"0.0.0.0"}}
    assert proc.returncode == 0
    one_line(err, "warning: the Rerun viewer listens on 0.0.0.0")

    bad = rodrun("replay", mcap, "--serve", "--bind", "all", cwd=tmp_path)
    assert bad.returncode == 2
    one_line(bad.stderr, "--bind 'all'")
    misplaced = rodrun("replay", mcap, "--save", tmp_path / "x.rrd", "--bind", "0.0.0.0", cwd=tmp_path)
    assert misplaced.returncode == 2
    one_line(misplaced.stderr, "--bind applies to --serve only")


def test_the_viewer_process_goes_with_a_killed_rodrun(tmp_path):
    if shutil.which("setpriv") is None:
        pytest.skip("util-linux setpriv (parent-death signal) not installed")
    mcap = synthetic_mcap(tmp_path)
    web, grpc = free_ports(2)
    proc = popen("replay", mcap, "--serve", "--web-port", web, "--grpc-port", grpc, cwd=tmp_path)
    try:
        wait_for_line(proc, "Rerun web viewer:")
        assert listeners(grpc) == {"127.0.0.1"}
    finally:
        proc.kill()  # SIGKILL: no handler, no atexit
        proc.communicate()
    deadline = time.monotonic() + 10
    while (listeners(web) or listeners(grpc)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not listeners(web) and not listeners(grpc)


def test_sim_rerun_serve_listens_on_loopback_only(tmp_path):
    pytest.importorskip("rerun")
    from rodrun import viz

    web, grpc = viz.DEFAULT_WEB_PORT, viz.DEFAULT_GRPC_PORT  # `sim --rerun serve` serves on the defaults
    if listeners(web) or listeners(grpc):
        pytest.skip(f"ports {web}/{grpc} are in use on this machine")
    proc = popen("sim", CIRCLE, *SHORT, "--rerun", "serve", "--out", tmp_path / "run", "-q", cwd=tmp_path)
    seen, out, err = serve_and_stop(proc, [web, grpc])
    assert seen == {web: {"127.0.0.1"}, grpc: {"127.0.0.1"}}, err
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "stopped serving" in out
    assert read_run(tmp_path / "run" / "run.mcap").end.status == "completed"


# ------------------------------------------------------------ reading arbitrary files
def csv_spec(tmp_path: Path, path: str) -> Path:
    spec = tmp_path / "hostile.yaml"
    spec.write_text(f"name: hostile\nreference: {{kind: csv, path: {json.dumps(path)}}}\n")
    return spec


@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "pipe.csv"
    os.mkfifo(path)
    return path


def test_csv_reference_reads_regular_files_only_and_never_echoes_them(tmp_path, fifo, monkeypatch):
    secret = "RODRUN_TEST_SECRET=hunter2-token-0123456789"
    monkeypatch.setenv("RODRUN_TEST_SECRET", secret.split("=", 1)[1])
    secret_file = tmp_path / "secret.txt"
    secret_file.write_text(secret + "\n")  # one line, no commas: the 'header' branch
    two_columns = tmp_path / "two.csv"
    two_columns.write_text("0,0,0\nab12cd34ef56,gh78\n")  # a bad data line that is not numeric text
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(17 << 20)  # sparse: over the 16 MiB cap without writing it
    cases = [
        ("/proc/self/environ", "not a text file"),
        ("/dev/zero", "a character device"),
        (str(fifo), "a FIFO"),
        (str(big), "larger than the 16 MiB limit"),
        (str(secret_file), "not shown"),
        (str(two_columns), "line 2: expected 3 columns t, x, y, got 2: <17 characters, not shown>"),
        (str(tmp_path), "a directory"),
    ]
    if os.access("/etc/shadow", os.R_OK):
        cases.append(("/etc/shadow", "not shown"))
    for path, needle in cases:
        res = invoke("validate", csv_spec(tmp_path, path))  # (a FIFO is opened non-blocking: no hang)
        assert res.exit_code == 2, (path, res.stderr)
        line = one_line(res.stderr, "spec error:", path, needle)
        assert len(line) < 300
        for leak in ("hunter2", "PATH=", "HOME=", "root:", "ab12cd34"):
            assert leak not in line, line
    proc = rodrun("validate", csv_spec(tmp_path, str(fifo)), cwd=tmp_path, timeout=60)  # and as a real process
    assert proc.returncode == 2
    one_line(proc.stderr, "spec error:", "a FIFO")


def test_csv_excerpt_quotes_numeric_lines():
    from rodrun.safeio import excerpt

    assert excerpt("0.1,abc,0") == "<9 characters, not shown>"
    assert excerpt(" 0.1, 1e-3 ,nan ") == "'0.1, 1e-3 ,nan'"
    assert excerpt("1," * 40) == "<80 characters, not shown>"  # long: not quoted either


def test_baselines_and_logs_are_read_as_regular_files_only(tmp_path, fifo):
    from rodrun.metrics import BaselineError, load_baseline

    for path, needle in ((fifo, "a FIFO"), (Path("/dev/zero"), "a character device")):
        with pytest.raises(BaselineError, match=needle):
            load_baseline(path)
        with pytest.raises(LogError, match="not a file|a FIFO|a character device"):
            read_run(path)
    big = tmp_path / "big.json"
    with open(big, "wb") as f:
        f.truncate(2 << 20)
    with pytest.raises(BaselineError, match="larger than the 1 MiB limit"):
        load_baseline(big)
    env = tmp_path / "environ.json"
    env.write_text('{"SECRET": "hunter2"')  # invalid JSON: the message must not quote it
    with pytest.raises(BaselineError) as err:
        load_baseline(env)
    assert "hunter2" not in str(err.value)

    for args in (["info", fifo], ["plot", fifo], ["replay", fifo, "--save", tmp_path / "x.rrd"],
                 ["check", fifo, "--baseline", ROOT / "baselines" / "circle.json"], ["sim", fifo],
                 ["sweep", fifo]):
        res = invoke(*args)
        assert res.exit_code == 2, (args, res.stderr)
        one_line(res.stderr, str(fifo))


def test_read_user_file_refuses_a_fifo_without_opening_it_blocking(fifo):
    from rodrun.safeio import read_user_file

    started = time.monotonic()
    with pytest.raises(ParameterError, match="FIFO"):
        read_user_file(fifo, "x", ParameterError, max_bytes=10)
    assert time.monotonic() - started < 5  # no writer ever opens it: a blocking open would hang


# ------------------------------------------------------------------ concurrent runs
def sims_at_once(tmp_path: Path, n: int, *extra: str) -> list[subprocess.CompletedProcess]:
    procs = [popen("sim", CIRCLE, *SHORT, "-q", *extra, cwd=tmp_path) for _ in range(n)]
    done = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        done.append(subprocess.CompletedProcess(p.args, p.returncode, out, err))
    return done


def test_six_concurrent_runs_into_one_out_dir(tmp_path):
    results = sims_at_once(tmp_path, 6, "--out", "m")
    winners = [r for r in results if r.returncode == 0]
    assert len(winners) == 1, [(r.returncode, r.stderr) for r in results]
    for r in results:
        if r.returncode != 0:
            assert r.returncode == 2
            one_line(r.stderr, "--out m:")
            assert r.stdout == ""
    run = read_run(tmp_path / "m" / "run.mcap")  # strict: summary and footer present, one writer
    assert run.end.status == "completed" and len(run.channels["/plant"]["t"]) == 100
    assert json.loads((tmp_path / "m" / "metrics.json").read_text()) == run.metrics
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["metrics.json", "run.mcap", "spec.resolved.yaml"]


def test_six_concurrent_runs_get_six_directories(tmp_path):
    results = sims_at_once(tmp_path, 6)
    assert [r.returncode for r in results] == [0] * 6, [r.stderr for r in results]
    dirs = [tmp_path / r.stdout.strip() for r in results]
    assert len(set(dirs)) == 6
    for d in dirs:
        assert read_run(d / "run.mcap").end.status == "completed"
        assert (d / "metrics.json").is_file()


def test_run_dir_claims_are_atomic(tmp_path):
    """The claim itself (not the early emptiness check): racing threads, a claimed dir, --force."""
    from rodrun.runner import RunDirSink

    def race(make) -> list[object]:
        results: list[object] = [None] * 8
        barrier = threading.Barrier(8)

        def one(i: int) -> None:
            sink = make()
            barrier.wait()
            try:
                sink.start(None)
                results[i] = sink.run_dir
            except SpecError as err:
                results[i] = err

        threads = [threading.Thread(target=one, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return results

    out = tmp_path / "out"
    results = race(lambda: RunDirSink(out, "name: x\n", may_exist=True))
    assert sum(isinstance(r, Path) for r in results) == 1
    assert all("--out" in str(r) for r in results if isinstance(r, SpecError))

    auto = race(lambda: RunDirSink(tmp_path / "runs" / "x" / "20260101-000000", "name: x\n"))
    assert len({str(r) for r in auto}) == 8 and all(isinstance(r, Path) and r.is_dir() for r in auto)

    with pytest.raises(SpecError, match="already claimed by another run"):
        RunDirSink(out, "name: y\n", may_exist=True).start(None)
    (out / "run.mcap").write_text("old")
    with pytest.raises(SpecError, match="not an empty directory"):
        RunDirSink(out, "name: y\n", may_exist=True).start(None)
    RunDirSink(out, "name: y\n", may_exist=True, force=True).start(None)
    assert (out / "spec.resolved.yaml").read_text() == "name: y\n" and not (out / "run.mcap").exists()


# ---------------------------------------------------------------------- signals
def wait_for_handlers(proc: subprocess.Popen, timeout: float = 30) -> None:
    """Until rodrun's handlers are installed: SIGTERM caught (SigCgt in /proc/PID/status; Python
    itself catches only SIGINT), so a signal sent now tests rodrun, not the interpreter's start-up."""
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        status = Path(f"/proc/{proc.pid}/status").read_text()
        caught = int(next(l for l in status.splitlines() if l.startswith("SigCgt:")).split()[1], 16)
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.002)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_at_any_moment_exits_130_with_one_line(tmp_path, signum):
    """Signals from start-up (imports, spec validation) through the run and its finalization."""
    outcomes = []
    for k, delay in enumerate((0.0, 0.2, 0.5, 0.8, 1.1, 1.5, 2.0, 2.6)):  # s after the handlers are installed
        out = tmp_path / f"run{k}"
        proc = popen("sim", CIRCLE, "--set", "sim.duration=0.5", "--out", out, "-q", cwd=tmp_path)
        wait_for_handlers(proc)
        time.sleep(delay)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
        if proc.returncode == 0:  # finished before the signal: nothing to check but a clean end
            assert stderr == ""
            outcomes.append("done")
            continue
        assert proc.returncode == 130, (delay, stderr)
        line = one_line(stderr, "interrupted:", signal.Signals(signum).name)
        assert "second signal" not in line
        if (out / "run.mcap").exists():
            run = read_run(out / "run.mcap")  # strict: finalized
            assert run.end.status in ("interrupted", "completed")
            assert json.loads((out / "metrics.json").read_text())["status"] == run.end.status
            outcomes.append("log")
        else:
            assert not out.exists() and "before any run log" in line
            outcomes.append("early")
    assert "early" in outcomes, outcomes  # the start-up phase was hit


def test_a_signal_during_startup_imports_of_other_commands(tmp_path):
    for delay in (0.0, 0.05, 0.15, 0.3):
        proc = popen("modes", CIRCLE, cwd=tmp_path)
        wait_for_handlers(proc)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
        if proc.returncode == 0:
            continue
        assert proc.returncode == 130, stderr
        one_line(stderr, "interrupted: SIGINT")


# --------------------------------------------------------------- resource limits
def test_absurd_duration_is_bad_input_naming_the_field(tmp_path):
    proc = rodrun("sim", CIRCLE, "--set", "sim.duration=1.0e12", "--out", tmp_path / "huge", cwd=tmp_path, timeout=60)
    assert proc.returncode == 2
    one_line(proc.stderr, "spec error: sim.duration = 1000000000000.0 s", "logged ticks")
    assert not (tmp_path / "huge").exists()


@pytest.mark.parametrize("config", ["circle.yaml", "spatial/circle.yaml"])
def test_run_bytes_estimate_bounds_the_log_tightly(tmp_path, config):
    """The resource checks' estimate comes from the run's own block layout (the spatial fields too: it
    was the planar field list, half the spatial circle's log) and bounds the uncompressed log within 3 %
    (a 0.1 s run: ~2-4 MB of ticks beside ~20 kB of schemas, spec and summary)."""
    from rodrun import runner
    from rodrun.spec import load_spec

    exp = load_spec(ROOT / "configs" / config, ["sim.duration=0.1"])
    ticks, per_tick = runner.estimate_run_bytes(exp)
    size = (runner.run_sim(exp, out=tmp_path / "r", record=False).run_dir / "run.mcap").stat().st_size
    assert ticks == 1000 and 0.97 * ticks * per_tick <= size <= ticks * per_tick


def test_check_resources_against_free_disk(tmp_path, monkeypatch):
    from rodrun import runner
    from rodrun.spec import load_spec

    exp = load_spec(CIRCLE, ["sim.duration=2.0"])
    ticks, per_tick = runner.estimate_run_bytes(exp)
    assert ticks == 20000 and per_tick > 8 * (4 * 21 + 4 * 21)  # at least the plant and model node fields
    runner.check_resources(exp, tmp_path)  # fits
    monkeypatch.setattr(runner.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(1, 1, 1000))
    with pytest.raises(SpecError, match=r"sim.duration = 2.0 s: .* more than the 1e\+03 B free"):
        runner.check_resources(exp, tmp_path)
    runner.check_resources(exp, tmp_path, log=False)  # no log: only memory counts


def test_file_size_limit_names_the_file_and_finalizes_the_log(tmp_path):
    limit = 6 << 20  # room for the first chunks (0.1 s, ~1.6 MB each, uncompressed) but not the whole run (~16 MB)
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "rodrun", "sim", str(CIRCLE), "--set", "sim.duration=1.0",
                           "--out", str(out), "-q"], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env=ENV, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    assert proc.returncode == 1, proc.stderr
    line = one_line(proc.stderr, "log error: cannot write MCAP log", str(out / "run.mcap"), "File too large")
    assert "finalized with the data up to t =" in line
    assert (out / "run.mcap").stat().st_size <= limit
    run = read_run(out / "run.mcap")  # strict read: a valid summary and footer
    assert run.end.status == "interrupted" and "file size limit" in run.end.message
    t = run.channels["/plant"]["t"]
    assert len(t) > 1000 and t[-1] < 1.0
    for channel in run.channels.values():
        assert len(channel["t"]) == len(t)  # whole ticks only
    assert float(re.search(r"up to t = ([0-9.]+) s", line).group(1)) == pytest.approx(t[-1], abs=1e-6)
    metrics = json.loads((out / "metrics.json").read_text())  # small: written despite the limit on the log
    assert metrics["status"] == "interrupted" and "metrics.json holds the metrics of that part" in line

    # a limit below the first chunk: what is left to finalize is the header, schemas and the spec
    tiny = 64 << 10
    proc = subprocess.run([sys.executable, "-m", "rodrun", "sim", str(CIRCLE), "--set", "sim.duration=0.3",
                           "--out", str(tmp_path / "tiny"), "-q"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env=ENV, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (tiny, tiny)))
    assert proc.returncode == 1
    one_line(proc.stderr, str(tmp_path / "tiny" / "run.mcap"), "File too large", "up to t = 0 s")
    run = read_run(tmp_path / "tiny" / "run.mcap")
    assert run.end.status == "interrupted" and len(run.channels["/plant"]["t"]) == 0
    assert run.spec_yaml == (tmp_path / "tiny" / "spec.resolved.yaml").read_text()


# ------------------------------------------------------------------ small ones
def test_closed_stdout_is_a_quiet_end(tmp_path):
    for args in (["schema"], ["--help"], ["validate", CIRCLE]):
        proc = popen(*args, cwd=tmp_path)
        assert proc.stdout.readline()
        proc.stdout.close()  # like `| head -1`
        stderr = proc.stderr.read()
        proc.wait(60)
        assert proc.returncode == 0, stderr
        assert stderr == "", stderr


def test_a_closed_stdout_does_not_hide_a_regression(tmp_path):
    """`rodrun check ... | head -1` must still fail a regressed run (its verdict is decided before printing)."""
    base, worse = tmp_path / "base", tmp_path / "worse"
    for out, extra in ((base, []), (worse, ["--set", "controller.outer.alpha=30"])):
        assert rodrun("sim", CIRCLE, "--set", "sim.duration=0.05", "--set", "metrics.window=[0.0, null]", *extra,
                      "--out", out, "-q", cwd=tmp_path).returncode == 0
    assert rodrun("check", base, "--baseline", tmp_path / "b.json", "--update", cwd=tmp_path).returncode == 0
    for run, expected in ((base, 0), (worse, 1)):
        proc = subprocess.Popen([sys.executable, "-m", "rodrun", "check", str(run), "--baseline", str(tmp_path / "b.json")],
                                cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        proc.stdout.close()  # the reader is gone before anything is printed
        stderr = proc.stderr.read()
        assert proc.wait(120) == expected, stderr
        assert "Traceback" not in stderr


def test_info_on_a_foreign_mcap_says_not_a_rodrun_log(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, log_time=0, data=b"{}", publish_time=0)
        w.finish()
    for command in ("info", "metrics", "plot"):
        proc = rodrun(command, path, cwd=tmp_path)
        assert proc.returncode == 2
        one_line(proc.stderr, "not a rodrun log")


def test_a_killed_run_gives_a_clear_log_error(tmp_path):
    # 30 s simulated: seconds of wall time even at the compiled loop's speed, so it is killed mid-run
    proc = popen("sim", CIRCLE, "--set", "sim.duration=30.0", "--out", tmp_path / "run", "-q", cwd=tmp_path)
    log = tmp_path / "run" / "run.mcap"
    deadline = time.monotonic() + 120
    while not (log.exists() and log.stat().st_size > (1 << 20)):  # a chunk or more was written
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    for command in ("plot", "metrics", "info"):
        res = rodrun(command, log, cwd=tmp_path)
        assert res.returncode == 2
        line = one_line(res.stderr, "log error:", str(log), "killed", "--allow-truncated")
        assert "RecordLengthLimitExceeded" not in line and "opcode" not in line


def test_sample_times_are_printed_without_float_noise(tmp_path):
    from rodrun.fmt import seconds

    assert seconds(0.19990000000000002) == "0.1999 s" and seconds(2.0) == "2 s" and seconds(1234.5678) == "1234.5678 s"
    proc = rodrun("sim", CIRCLE, "--set", "sim.duration=0.02", "--out", tmp_path / "r", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "(last sample 0.0199 s" in proc.stdout
    assert not re.search(r"\d\.\d{10,}", proc.stdout), proc.stdout


def commands():
    from typer.main import get_command

    from rodrun.cli import app

    group = get_command(app)
    return group, sorted(group.commands)


def test_help_is_consistent_and_flags_take_no_metavar(tmp_path):
    group, names = commands()
    top = rodrun("--help", cwd=tmp_path, env={**ENV, "COLUMNS": "200"})
    assert top.returncode == 0
    codes = "1 `check` found a regression, or an internal, I/O or viewer error"
    assert codes in " ".join(top.stdout.split())
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert codes in readme and "2 bad input" in readme and "130 interrupted" in readme
    from rodrun import cli

    assert codes in " ".join(cli.__doc__.split())
    for name in names:
        res = invoke(name, "--help", env={"COLUMNS": "200"})
        assert res.exit_code == 0, (name, res.stderr)
        assert "<bool>" not in res.stdout, name
        text = " ".join(res.stdout.split())
        if "exit" in text.lower() and " 1 " in text:  # a command that lists exit codes must not contradict them
            assert not re.search(r"\b1 check regressed\b", text), name
    assert "<bool>" not in top.stdout
    sim_help = " ".join(invoke("sim", "--help", env={"COLUMNS": "200"}).stdout.split())
    assert "1 internal, I/O or viewer error" in sim_help and "130 interrupted" in sim_help


def test_shell_completion_is_offered_and_works(tmp_path):
    # typer detects the shell from the parent process (shellingham): ask from bash, as a user does, so the
    # test does not depend on what launched pytest (a detached runner has no shell among its ancestors;
    # "; exit $?" keeps bash from exec-ing the command in its own place)
    shown = subprocess.run(["bash", "-c", f'"{sys.executable}" -m rodrun --show-completion; exit $?'], cwd=tmp_path,
                           capture_output=True, text=True, env=ENV, timeout=120)
    assert shown.returncode == 0 and "complete" in shown.stdout, shown.stderr
    exe = shutil.which("rodrun")
    if exe is None:
        pytest.skip("no rodrun console script on PATH")
    env = {**ENV, "_RODRUN_COMPLETE": "complete_bash", "COMP_WORDS": "rodrun si", "COMP_CWORD": "1"}
    res = subprocess.run([exe], capture_output=True, text=True, env=env, timeout=60)
    assert res.returncode == 0 and res.stdout.split() == ["sim"], (res.stdout, res.stderr)
    # and a normal command is unaffected
    version = rodrun("--version", cwd=tmp_path)
    assert version.returncode == 0 and version.stdout.startswith("rodrun ")


# ============================================================ issue 18: user-named outputs (item 1)
def run_dir_of(tmp_path: Path) -> Path:
    """A finished run directory (synthetic log, spec and metrics) whose files the tests must keep."""
    run = tmp_path / "RUN"
    run.mkdir()
    synthetic_mcap(run)
    (run / "spec.resolved.yaml").write_text("name: synthetic\n")
    (run / "metrics.json").write_text('{"tip_error_rms": 0.001}\n')
    return run


def kinds_and_bytes(paths) -> dict:
    out = {}
    for p in paths:
        st = os.lstat(p)
        out[str(p)] = (st.st_mode, st.st_rdev, os.readlink(p) if Path(p).is_symlink() else
                       Path(p).read_bytes() if Path(p).is_file() else None)
    return out


def refused_targets(tmp_path: Path, run: Path) -> list[Path]:
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    link = tmp_path / "link.csv"
    link.symlink_to(run / "run.mcap")  # a symlink: to the run's own log, to a plain file, or dangling
    other = tmp_path / "other.csv"
    other.write_text("keep me\n")
    (tmp_path / "link2.csv").symlink_to(other)
    (tmp_path / "dangling.csv").symlink_to(tmp_path / "nowhere.csv")
    (tmp_path / "adir").mkdir()
    (tmp_path / "linked_run").symlink_to(run, target_is_directory=True)
    targets = [Path("/dev/null"), fifo, run / "run.mcap", run / "metrics.json", run / "spec.resolved.yaml",
               link, tmp_path / "link2.csv", tmp_path / "dangling.csv", tmp_path / "adir" / ".." / "RUN" / "metrics.json",
               tmp_path / "linked_run" / "run.mcap"]
    if Path("/dev/full").exists():
        targets.append(Path("/dev/full"))
    return targets


def test_write_atomically_refuses_devices_fifos_directories_and_run_files(tmp_path):
    """The one writer of user outputs: every caller gets the rule; nothing is created or replaced."""
    from rodrun.errors import OutputError, OutputWriteError
    from rodrun.safeio import write_atomically

    run = run_dir_of(tmp_path)
    targets = refused_targets(tmp_path, run) + [tmp_path / "adir", tmp_path / "nodir" / "x.csv"]
    before = kinds_and_bytes([t for t in targets if os.path.lexists(t)])
    listing = sorted(p.name for p in tmp_path.rglob("*"))
    for target in targets:
        with pytest.raises(OutputError, match=re.escape(str(target))) as err:
            write_atomically(target, lambda tmp: tmp.write_text("x,y\n1,2\n"), "-o")
        assert "\n" not in str(err.value) and err.value.exit_code == 2
    assert kinds_and_bytes([t for t in targets if os.path.lexists(t)]) == before
    assert sorted(p.name for p in tmp_path.rglob("*")) == listing  # no temporary file left anywhere

    # a regular file: replaced atomically (its permissions kept); a new one is written
    existing = tmp_path / "old.csv"
    existing.write_text("old\n")
    existing.chmod(0o640)
    write_atomically(existing, lambda tmp: tmp.write_text("new\n"))
    assert existing.read_text() == "new\n" and stat_mode(existing) == 0o640
    old_umask = os.umask(0o027)
    try:
        write_atomically(tmp_path / "new.csv", lambda tmp: tmp.write_text("1\n"))
    finally:
        os.umask(old_umask)
    assert (tmp_path / "new.csv").read_text() == "1\n" and stat_mode(tmp_path / "new.csv") == 0o640  # the umask's

    # a write that fails names the file (exit 1) and leaves the old content, no temporary file
    def fails(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(27, "File too large")

    with pytest.raises(OutputWriteError, match=f"cannot write {re.escape(str(existing))}: File too large"):
        write_atomically(existing, fails)
    assert existing.read_text() == "new\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def stat_mode(path: Path) -> int:
    import stat as _stat

    return _stat.S_IMODE(path.stat().st_mode)


def test_export_refuses_targets_that_are_not_regular_files_or_are_the_runs_own(tmp_path):
    """Issue 18 item 1: `export -o /dev/null` made the device node a 77 MB regular file; `-o RUN/run.mcap`
    replaced the run's log with CSV. Each is exit 2 with one line naming the target; nothing changes."""
    run = run_dir_of(tmp_path)
    targets = refused_targets(tmp_path, run)
    before = kinds_and_bytes(targets)
    for target in targets:
        res = invoke("export", run, "-o", target)
        assert res.exit_code == 2, (target, res.stderr)
        one_line(res.stderr, "error:", str(target))
    assert kinds_and_bytes(targets) == before
    res = invoke("export", run, "-o", tmp_path / "adir")  # a directory: run.csv inside it, as documented
    assert res.exit_code == 0, res.stderr
    header = (tmp_path / "adir" / "run.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "t" and "control.u.0" in header and "control.u.1" in header
    # the documented numbering (README, export --help): K is the 0-based index of the logged array
    import numpy as np

    table = np.loadtxt(tmp_path / "adir" / "run.csv", delimiter=",", skiprows=1)
    logged = read_run(run / "run.mcap").channels
    for column, (channel, field, k) in (("control.u.1", ("/control", "u", 1)), ("plant.x.0", ("/plant", "x", 0)),
                                        ("plant.theta.2", ("/plant", "theta", 2))):
        np.testing.assert_array_equal(table[:, header.index(column)], np.asarray(logged[channel][field])[:, k])
    help_text = " ".join(invoke("export", "--help").stdout.split())
    assert "control.u.K the input of actuator K+1" in help_text and "control.u.K" in (ROOT / "README.md").read_text()
    proc = rodrun("export", run, "-o", "/dev/null", cwd=tmp_path, timeout=120)  # and as a real process
    assert proc.returncode == 2
    one_line(proc.stderr, "/dev/null", "character device")
    assert Path("/dev/null").is_char_device()


def test_replay_save_and_plot_refuse_the_same_targets(tmp_path):
    run = run_dir_of(tmp_path)
    targets = refused_targets(tmp_path, run)
    before = kinds_and_bytes(targets)
    for target in targets:
        res = invoke("replay", run / "run.mcap", "--save", target)
        assert res.exit_code == 2, (target, res.stderr)
        one_line(res.stderr, str(target))
    assert kinds_and_bytes(targets) == before
    # Rerun streams into its file: an existing one is replaced by a new file, not truncated in place
    # (a hard link of the run's log keeps the log)
    hard = tmp_path / "hard.rrd"
    os.link(run / "run.mcap", hard)
    log = (run / "run.mcap").read_bytes()
    res = invoke("replay", run / "run.mcap", "--save", hard)
    assert res.exit_code == 0, res.stderr
    assert (run / "run.mcap").read_bytes() == log and hard.read_bytes() != log and hard.stat().st_nlink == 1
    out = tmp_path / "figs"
    out.mkdir()
    os.mkfifo(out / "torques.png")  # the last of the three: refused before the first is drawn
    res = invoke("plot", run, "-o", out)
    assert res.exit_code == 2, res.stderr
    one_line(res.stderr, str(out / "torques.png"), "FIFO")
    assert sorted(p.name for p in out.iterdir()) == ["torques.png"]


# ============================================================ issue 18: spec errors never echo a file (item 2)
SHADOW = "".join(f"user{i}:$6$salt{i}$hunter2hash{i}:20228:0:99999:7:::\n" for i in range(21))
KUBECONFIG = """apiVersion: v1
clusters:
- cluster: {server: "https://10.0.0.1"}
  name: prod
current-context: prod
kind: Config
users:
- name: admin
  user: {token: AKIAIOSFODNN7EXAMPLEhunter2}
"""


def test_a_file_that_is_not_a_spec_is_named_never_quoted(tmp_path):
    """`rodrun sim /etc/shadow` printed 21 lines of it; a kubeconfig its token. Now: one line naming the file."""
    files = {"shadow": SHADOW, "kubeconfig.yaml": KUBECONFIG, "ci.yaml": "on: push\njobs: {build: {token: hunter2}}\n"}
    paths = []
    for name, text in files.items():
        (tmp_path / name).write_text(text)
        paths.append(tmp_path / name)
    if os.access("/etc/shadow", os.R_OK):
        paths.append(Path("/etc/shadow"))
    sweep = tmp_path / "sweep.yaml"
    for path in paths:
        sweep.write_text(f"base: {path}\ngrid: {{model.N: [4]}}\n")
        for args in (["validate", path], ["sim", path], ["sim", path, "--set", "model.N=4"],
                     ["sweep", sweep, "--out", tmp_path / "never"]):
            res = invoke(*args)
            assert res.exit_code == 2, (args, res.stderr)
            line = one_line(res.stderr, "spec error:", str(path), "not a rodrun spec", "not shown")
            for leak in ("hunter2", "AKIA", "user0", "root:", "apiVersion", "$6$"):
                assert leak not in line, line
    assert not (tmp_path / "never").exists() and not (tmp_path / "runs").exists()


def test_a_spec_with_a_typo_is_still_a_spec_and_quotes_a_short_preview(tmp_path):
    typo = tmp_path / "typo.yaml"
    typo.write_text("modle: {N: 10}\n")  # a misspelt section: a spec, told which field is wrong
    res = invoke("validate", typo)
    assert res.exit_code == 2
    one_line(res.stderr, "modle: unknown field", "expected one of: name, seed, model")
    secret = "AKIAIOSFODNN7EXAMPLE" + "x" * 200
    token = tmp_path / "token.yaml"
    token.write_text(f'model: {{N: 10}}\ntoken: {secret}\ncontroller: {{beta: "\\u0007{secret}"}}\n')
    res = invoke("validate", token)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 2 and all(len(ln) < 250 for ln in lines), lines
    assert any("token: unknown field" in ln for ln in lines) and any("controller.beta" in ln for ln in lines)
    from rodrun.yamlio import PREVIEW_CHARS

    for ln in lines:
        assert secret[:PREVIEW_CHARS] not in ln and "\x07" not in ln  # short and printable
        assert "AKIA" in ln  # but a preview of what the user wrote in a spec is still shown


# ============================================================ issue 18: the one safe reader (item 6)
def test_json_and_journal_readers_are_bounded_and_never_hang(tmp_path, fifo):
    """metrics.json, baselines, sweep.json (read_user_json) and results.jsonl (iter_user_lines): a FIFO
    or /dev/zero (directly or through a symlink) is refused at once by its kind, a big file by its size,
    deep nesting and bad bytes with one line naming the file."""
    from rodrun.safeio import iter_user_lines, read_user_json

    zero_link = tmp_path / "results.jsonl"
    zero_link.symlink_to("/dev/zero")
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b'{"a": "\xff"}')
    bad = tmp_path / "bad.json"
    bad.write_text('{"token": "hunter2"')
    started = time.monotonic()
    for path, needle in ((fifo, "a FIFO"), (zero_link, "a character device"), (deep, "nested too deeply"),
                         (binary, "not UTF-8"), (bad, "not valid JSON"), (tmp_path / "none.json", "not found")):
        with pytest.raises(SpecError, match=needle) as err:
            read_user_json(path, "metrics", SpecError)
        assert str(path) in str(err.value) and "hunter2" not in str(err.value) and "\n" not in str(err.value)
        if needle in ("a FIFO", "a character device"):
            with pytest.raises(SpecError, match=needle):
                list(iter_user_lines(path, "journal", SpecError, max_bytes=1 << 20))
    assert time.monotonic() - started < 10  # (a blocking open of the FIFO or reading /dev/zero never ends)
    journal = tmp_path / "journal.jsonl"
    journal.write_text('{"point": 0}\n{"point": 1}\n{"poi')  # a torn last line is the caller's to judge
    assert list(iter_user_lines(journal, "journal", SpecError, max_bytes=100)) == [
        (1, '{"point": 0}\n'), (2, '{"point": 1}\n'), (3, '{"poi')]
    with pytest.raises(SpecError, match="larger than the 20 bytes limit"):
        list(iter_user_lines(journal, "journal", SpecError, max_bytes=20))
    with pytest.raises(SpecError, match="line 1 is longer than the 5 bytes limit"):
        list(iter_user_lines(journal, "journal", SpecError, max_bytes=100, max_line=5))
    ok = tmp_path / "ok.json"
    ok.write_text('{"a": [1, 2.5]}')
    assert read_user_json(ok, "metrics", SpecError) == {"a": [1, 2.5]}


# ============================================================ issue 18: messages (items 10, 12)
@pytest.mark.parametrize("override", ["sim.duration=1e308", "sim.dt=1e-300", "controller.rate_hz=1e-300"])
def test_absurd_step_counts_are_bad_input_not_internal_errors(tmp_path, override):
    """`--set sim.duration=1e308` exited 1 'internal error: OverflowError' (duration / dt = inf)."""
    field = "controller.rate_hz" if override.startswith("controller") else "sim.duration"
    for args in (["validate", CIRCLE, "--set", override], ["sim", CIRCLE, "--set", override, "--out", tmp_path / "run"]):
        res = invoke(*args)
        assert res.exit_code == 2, res.stderr
        one_line(res.stderr, "spec error:", field)
    assert not (tmp_path / "run").exists()


def test_readme_list_element_overrides_name_the_run(tmp_path):
    """The README's `--set 'observer.sensed_nodes[0]=mid'` made `sim` exit 2 blaming `name` (brackets in
    the automatic run name)."""
    from rodrun.runner import run_name
    from rodrun.spec import parse_spec

    assert "observer.sensed_nodes[0]=mid" in (ROOT / "README.md").read_text()
    names = {o: run_name("circle", [o]) for o in ("observer.sensed_nodes[0]=mid", "model.actuators[1]=0.25",
                                                   "model.actuators.1=0.25", "disturbances.0.node=3")}
    assert names == {"observer.sensed_nodes[0]=mid": "circle_sensed_nodes0-mid",
                     "model.actuators[1]=0.25": "circle_actuators1-0.25",
                     "model.actuators.1=0.25": "circle_actuators1-0.25", "disturbances.0.node=3": "circle_node3"}
    for name in names.values():
        parse_spec({"name": name})
    proc = rodrun("sim", CIRCLE, *SHORT, "-q", "--set", "observer.sensed_nodes[0]=mid", cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "runs" / "circle_duration0.01_sensed_nodes0-mid").is_dir(), list((tmp_path / "runs").iterdir())


# ============================================================ issue 18: the silent first run (item 17)
def test_compile_notice_speaks_once_when_numba_compiles_a_rodrun_function():
    """The first run sat at t = 0 for 30-50 s, silent. numba's compile event (a cache miss only) makes
    rodrun say why, once; a function already compiled (or loaded from the cache) says nothing."""
    numba = pytest.importorskip("numba")
    from rodrun import kernels
    from rodrun.runner import CompileNotice

    if not kernels.ENABLED:
        pytest.skip("RODRUN_NO_JIT")

    def probe(x):
        return x + 1.0

    def foreign(x):
        return x * 2.0

    probe.__module__ = "rodrun._compile_probe"  # as numba sees one of rodrun's kernels
    jprobe, jforeign = numba.njit(probe), numba.njit(foreign)
    said: list[str] = []
    with CompileNotice(said.append):
        assert jforeign(1.0) == 2.0  # another package's function: not rodrun's to announce
        assert said == []
        assert jprobe(1.0) == 2.0 and jprobe(2.0) == 3.0 and jprobe(3) == 4.0  # (a second signature too)
    assert len(said) == 1 and said[0].startswith("compiling rodrun's numba kernels") and kernels.CACHE_DIR in said[0]
    with CompileNotice(said.append):
        jprobe(4.0)  # compiled already: silent
    jprobe2 = numba.njit(probe)
    jprobe2(1.0)  # compiled after the notice ended: not told
    assert len(said) == 1


@pytest.mark.slow
def test_first_run_on_a_terminal_says_it_is_compiling(tmp_path):
    """`rodrun sim` on a terminal with empty kernel caches prints the notice, once, and runs."""
    import pty

    env = {**ENV, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "XDG_CACHE_HOME": str(tmp_path / "xdg"),
           "RODRUN_PREBUILT_DIR": str(tmp_path / "none")}  # nor the kernels built at install
    parent, child = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "rodrun", "sim", CIRCLE, "--set", "sim.duration=0.05", "--out",
                             tmp_path / "run"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=child, env=env)
    os.close(child)
    text = b""
    while True:
        try:
            chunk = os.read(parent, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        text += chunk
    proc.wait(timeout=600)
    os.close(parent)
    assert proc.returncode == 0, text
    assert text.decode(errors="replace").count("compiling rodrun's numba kernels") == 1, text
