"""simulate()'s sink thread (rodrun.sim.SinkThread): the sinks run one block behind the loop on a worker
thread; they see the same blocks in the same order as on the caller's thread, a sink's exception ends the
run and is raised from simulate, and a sink's drain() runs before the wall clock stops."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from rodrun import sim
from rodrun.channels import CHANNELS, Recorder
from rodrun.log import McapSink, read_run
from rodrun.sim import simulate
from rodrun.spec import load_spec


def _exp(ticks: int, *sets: str):
    exp = load_spec("configs/circle.yaml", [*sets, f"sim.duration={ticks * 1e-4:.10g}"])
    assert exp.resolved.n_ticks == ticks
    return exp


class _Blocks:
    """Keeps a copy of every block and the threads its methods ran on."""

    def __init__(self):
        self.t, self.data, self.threads, self.calls = [], [], {}, []

    def start(self, info):
        self.threads["start"] = threading.get_ident()
        self.calls.append("start")

    def write_block(self, t, data):
        self.threads.setdefault("write_block", set()).add(threading.get_ident())
        self.t.append(np.array(t))
        self.data.append(np.array(data))
        self.calls.append("write_block")

    def drain(self):
        self.calls.append("drain")

    def finish(self, end):
        self.threads["finish"] = threading.get_ident()
        self.calls.append("finish")
        self.end = end


def test_sink_thread_gives_the_same_blocks_as_the_callers_thread():
    exp = _exp(1700, "log.every=3")  # 3.4 blocks of 500 ticks, rows not aligned with the blocks
    a, b = _Blocks(), _Blocks()
    simulate(exp, [a], record=False, sink_thread=True)
    simulate(exp, [b], record=False, sink_thread=False)
    assert len(a.t) == len(b.t) == 4
    for x, y in zip(a.t + a.data, b.t + b.data):  # block by block, bit for bit
        assert np.array_equal(x, y)
    assert np.array_equal(np.concatenate(a.t), np.arange(0, 1700, 3) * 1e-4)


def test_sinks_run_on_one_worker_thread_start_and_finish_on_the_callers():
    s = _Blocks()
    res = simulate(_exp(1200), [s], record=True)
    me = threading.get_ident()
    assert s.threads["start"] == me and s.threads["finish"] == me
    assert len(s.threads["write_block"]) == 1 and me not in s.threads["write_block"]
    assert s.calls == ["start", "write_block", "write_block", "write_block", "drain", "finish"]
    # the recorder (also on the worker thread) kept the same samples the sink saw
    assert np.array_equal(res.channels["/plant"]["t"], np.concatenate(s.t))


@pytest.mark.parametrize("on_thread", [True, False])
def test_a_sink_exception_ends_the_run_and_is_raised(on_thread):
    class Boom(_Blocks):
        def write_block(self, t, data):
            super().write_block(t, data)
            if len(self.t) == 2:
                raise OSError("disk gone")

    s = Boom()
    with pytest.raises(OSError, match="disk gone"):
        simulate(_exp(5000), [s], record=False, sink_thread=on_thread)
    assert len(s.t) == 2  # no block after the failing one reached the sink
    assert "finish" not in s.calls
    assert not any(t.name == "rodrun-sinks" and t.is_alive() for t in threading.enumerate())


def test_log_written_on_the_sink_thread_reads_back_as_recorded(tmp_path):
    exp = _exp(1500)
    sink = McapSink(tmp_path / "run.mcap")
    res = simulate(exp, [sink])
    sink.close()
    run = read_run(tmp_path / "run.mcap")
    for ch in CHANNELS:
        for f, v in res.channels[ch].items():
            assert np.array_equal(run.channels[ch][f], v), (ch, f)
    assert run.end.wall_time == res.end.wall_time


def test_interrupted_run_hands_every_block_before_it_stops():
    calls = iter(range(10**9))
    rec = Recorder()
    res = simulate(_exp(3000), [rec], record=False, stop=lambda: next(calls) >= 2)
    per_block = int(round(sim.BLOCK_SECONDS / 1e-4))
    assert res.end.status == "interrupted"
    assert len(rec.channels()["/plant"]["t"]) == 2 * per_block
