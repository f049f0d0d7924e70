"""MCAP run log: writer sink -> file -> reader round trip, plain-mcap readability,
metadata/attachment, determinism, interrupted/truncated/corrupt files."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import rodrun
from rodrun.channels import CHANNELS, RunEnd, RunInfo
from rodrun.errors import LogError, ParameterError
from rodrun.log import (
    METADATA_END,
    METADATA_RUN,
    METRICS_TOPIC,
    SPEC_ATTACHMENT,
    McapSink,
    format_summary,
    read_run,
    summarize,
)

NP, NM, M, K = 6, 4, 2, 2  # plant links, model links, outputs, sensed nodes
TICKS = 200
DT = 1e-4
SPEC = "name: fake\nseed: 7\nplant:\n  N: 6\nmodel:\n  N: 4\n"


def field_length(topic: str, name: str) -> int:
    n = NP if topic == "/plant" else NM
    if topic in ("/plant", "/estimate"):
        if name in ("z", "quat", "omega"):  # the spatial rod's fields: empty in a planar run
            return 0
        return n + 1 if name in ("x", "y") else n
    if topic == "/sensors":
        return 2 * K
    return M * M if name == "J" else M


def fake_run(seed: int = 3, ticks: int = TICKS) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Times (T,) and channels[topic][field] (T, len) of a small fake run."""
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) * DT
    chans = {
        topic: {name: rng.standard_normal((ticks, field_length(topic, name))) for name in fields}
        for topic, fields in CHANNELS.items()
    }
    return t, chans


def sample_at(chans, k):
    return {topic: {name: arr[k] for name, arr in fields.items()} for topic, fields in chans.items()}


def make_info(spec_yaml: str = SPEC) -> RunInfo:
    return RunInfo(
        name="fake",
        seed=7,
        N_plant=NP,
        N_model=NM,
        L_plant=0.5,
        L_model=0.5,
        base=(0.0, 0.0, -math.pi / 2),
        actuators_plant=(3, 6),
        actuators_model=(2, 4),
        sensed_nodes_plant=(3, 6),
        sensed_nodes_model=(2, 4),
        output="tip_position",
        m=M,
        dt=DT,
        control_dt=DT,
        duration=TICKS * DT,
        method="ros2",
        spec_yaml=spec_yaml,
    )


def write_run(path, t, chans, *, status="completed", ticks=None, metrics=None, **kw) -> McapSink:
    ticks = len(t) if ticks is None else ticks
    sink = McapSink(path, **kw)
    try:
        sink.start(make_info())
        for k in range(ticks):
            sink.write(float(t[k]), sample_at(chans, k))
        sink.finish(RunEnd(status=status, sim_time=float(t[ticks - 1]), wall_time=0.25, steps=ticks, message="m"))
        if metrics is not None:
            sink.write_metrics(metrics)
    finally:
        sink.close()
    return sink


@pytest.fixture
def logged(tmp_path):
    t, chans = fake_run()
    path = tmp_path / "run.mcap"
    metrics = {"rmse": 1.25e-3, "max_error": np.float64(0.01), "per_axis": np.array([1.0, 2.0]), "bad": math.inf}
    write_run(path, t, chans, metrics=metrics, compression="zstd")  # compressed chunks (the default is none)
    return path, t, chans


def test_round_trip_exact(logged):
    path, t, chans = logged
    run = read_run(path)
    assert set(run.channels) == set(CHANNELS)
    for topic, fields in CHANNELS.items():
        got = run.channels[topic]
        assert list(got) == ["t", *fields]
        assert got["t"].dtype == np.float64
        np.testing.assert_array_equal(got["t"], t)
        for name in fields:
            assert got[name].dtype == np.float64 and got[name].flags.writeable
            assert got[name].shape == chans[topic][name].shape
            np.testing.assert_array_equal(got[name], chans[topic][name])
    assert not run.truncated


def test_info_end_metrics_spec(logged):
    path, t, _ = logged
    run = read_run(path)
    assert run.info == make_info()
    assert run.spec_yaml == SPEC
    assert run.end == RunEnd(status="completed", sim_time=float(t[-1]), wall_time=0.25, steps=TICKS, message="m")
    assert run.metrics == {"rmse": 1.25e-3, "max_error": 0.01, "per_axis": [1.0, 2.0], "bad": math.inf}
    md = run.metadata[METADATA_RUN]
    assert md["rodrun_version"] == rodrun.__version__
    assert md["spec_sha256"] == hashlib.sha256(SPEC.encode()).hexdigest()
    assert md["seed"] == "7" and md["name"] == "fake"
    assert md["start_time"].endswith("+00:00")
    assert json.loads(md["info.base"]) == [0.0, 0.0, -math.pi / 2]
    assert run.metadata[METADATA_END]["status"] == "completed"


def test_plain_mcap_reader(logged):
    """The file is finalized: the stock reader finds summary, statistics and every message,
    and the stock protobuf decoder decodes our runtime schemas."""
    path, t, chans = logged
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        topics = {ch.id: ch.topic for ch in summary.channels.values()}
        counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert counts == {**{topic: TICKS for topic in CHANNELS}, METRICS_TOPIC: 1}
        schema_names = {summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert schema_names == {"rodrun.Plant", "rodrun.Estimate", "rodrun.Sensors", "rodrun.Reference",
                                "rodrun.Output", "rodrun.Control", "rodrun.Metrics"}
        plant_schema = next(s for s in summary.schemas.values() if s.name == "rodrun.Plant")
        fds = FileDescriptorSet.FromString(plant_schema.data)
        assert [f.name for f in fds.file[0].message_type[0].field] == ["t", *CHANNELS["/plant"]]

        n_plant = 0
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/plant"]):
            assert message.log_time == message.publish_time == round(t[n_plant] * 1e9)
            assert decoded.t == t[n_plant]
            np.testing.assert_array_equal(np.asarray(decoded.theta), chans["/plant"]["theta"][n_plant])
            np.testing.assert_array_equal(np.asarray(decoded.y), chans["/plant"]["y"][n_plant])
            n_plant += 1
        assert n_plant == TICKS
        assert sum(1 for _ in reader.iter_messages()) == 6 * TICKS + 1

        (att,) = list(reader.iter_attachments())
        assert att.name == SPEC_ATTACHMENT and att.media_type == "application/yaml"
        assert att.data.decode() == SPEC
        names = [m.name for m in reader.iter_metadata()]
        assert names == [METADATA_RUN, METADATA_END]
        (metrics_msg,) = [m for _, ch, m in reader.iter_messages(topics=[METRICS_TOPIC])]
        assert json.loads(metrics_msg.data)["bad"] == "Infinity"  # strict JSON for Foxglove


def test_determinism(tmp_path):
    t, chans = fake_run(seed=11)
    payloads = []
    for i in range(2):
        path = tmp_path / f"run{i}.mcap"
        write_run(path, t, chans)
        with open(path, "rb") as f:
            payloads.append([(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()])
    assert len(payloads[0]) == 6 * TICKS
    assert payloads[0] == payloads[1]


def test_interrupted_file_is_valid(tmp_path):
    t, chans = fake_run()
    path = tmp_path / "run.mcap"
    write_run(path, t, chans, status="interrupted", ticks=57)
    run = read_run(path)
    assert run.end is not None and run.end.status == "interrupted" and run.end.steps == 57
    assert not run.truncated
    for topic, fields in CHANNELS.items():
        np.testing.assert_array_equal(run.channels[topic]["t"], t[:57])
        for name in fields:
            np.testing.assert_array_equal(run.channels[topic][name], chans[topic][name][:57])
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count == 6 * 57


def test_close_idempotent_and_in_finally(tmp_path):
    """KeyboardInterrupt mid-run -> CLI path finish(interrupted) + close() in finally."""
    t, chans = fake_run()
    path = tmp_path / "run.mcap"
    sink = McapSink(path)
    with pytest.raises(KeyboardInterrupt):
        try:
            sink.start(make_info())
            for k in range(TICKS):
                if k == 20:
                    raise KeyboardInterrupt
                sink.write(float(t[k]), sample_at(chans, k))
        except KeyboardInterrupt:
            sink.finish(RunEnd(status="interrupted", sim_time=float(t[19]), wall_time=0.1, steps=20))
            raise
        finally:
            sink.close()
    sink.close()  # second close: no-op
    sink.finish(RunEnd(status="completed", sim_time=1.0, wall_time=1.0, steps=1))  # after close: ignored
    assert sink.closed
    run = read_run(path)
    assert run.end.status == "interrupted"
    assert run.channels["/control"]["J"].shape == (20, M * M)
    with pytest.raises(LogError, match="closed"):
        sink.write(0.0, sample_at(chans, 0))


def test_interrupt_inside_write_leaves_valid_file(tmp_path):
    """A KeyboardInterrupt raised while a tick is being encoded loses that tick only."""

    class Interrupting:  # Ctrl-C arrives while the writer looks at this field
        def __len__(self):
            raise KeyboardInterrupt

        def __getattr__(self, name):
            raise KeyboardInterrupt

    t, chans = fake_run(ticks=10)
    path = tmp_path / "run.mcap"
    sink = McapSink(path, chunk_size=1024)  # several chunks already flushed
    try:
        sink.start(make_info())
        for k in range(6):
            sink.write(float(t[k]), sample_at(chans, k))
        bad = sample_at(chans, 6)
        bad["/control"]["J"] = Interrupting()
        with pytest.raises(KeyboardInterrupt):
            sink.write(float(t[6]), bad)
        sink.finish(RunEnd(status="interrupted", sim_time=float(t[5]), wall_time=0.0, steps=6))
    finally:
        sink.close()
    run = read_run(path)
    assert run.end.status == "interrupted" and not run.truncated
    for topic in CHANNELS:
        np.testing.assert_array_equal(run.channels[topic]["t"], t[:6])


def test_first_finish_wins_and_no_finish(tmp_path):
    t, chans = fake_run(ticks=5)
    path = tmp_path / "a.mcap"
    with McapSink(path) as sink:
        sink.start(make_info())
        sink.write(0.0, sample_at(chans, 0))
        sink.finish(RunEnd(status="diverged", sim_time=0.0, wall_time=0.0, steps=1, message="|theta_dot| > 1e3"))
        sink.finish(RunEnd(status="interrupted", sim_time=0.0, wall_time=0.0, steps=1))
    run = read_run(path)
    assert run.end.status == "diverged" and run.end.message == "|theta_dot| > 1e3"

    path = tmp_path / "b.mcap"
    with McapSink(path) as sink:  # an exception escaping simulate: closed without finish
        sink.start(make_info())
        sink.write(0.0, sample_at(chans, 0))
    run = read_run(path)
    assert run.end is None and run.channels["/plant"]["theta"].shape == (1, NP)
    assert "unknown" in format_summary(summarize(path))


def test_run_without_ticks(tmp_path):
    """A run that ends before its first recorded tick still reads as (0, len) arrays."""
    path = tmp_path / "empty.mcap"
    with McapSink(path) as sink:
        sink.start(make_info())
        sink.finish(RunEnd(status="diverged", sim_time=0.0, wall_time=0.0, steps=0, message="NaN at t = 0"))
    run = read_run(path)
    assert run.end.status == "diverged"
    for topic, fields in CHANNELS.items():
        assert run.channels[topic]["t"].shape == (0,)
        for name in fields:
            assert run.channels[topic][name].shape == (0, field_length(topic, name))
    assert summarize(path)["message_count"] == 0


def test_field_lengths_match_contract():
    from rodrun.log import field_lengths

    widths = field_lengths(make_info())
    assert {topic: tuple(w) for topic, w in widths.items()} == CHANNELS
    assert all(widths[topic][name] == field_length(topic, name) for topic, fields in CHANNELS.items() for name in fields)


def test_truncated_file(tmp_path):
    t, chans = fake_run(ticks=2000)
    path = tmp_path / "run.mcap"
    # small chunks so that half of the file holds several complete chunks
    write_run(path, t, chans, chunk_size=16 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match="truncated or corrupt.*allow_truncated=True") as exc:
        read_run(cut)
    assert "\n" not in str(exc.value)
    run = read_run(cut, allow_truncated=True)
    assert run.truncated
    assert run.info == make_info() and run.spec_yaml == SPEC  # written before any chunk
    assert run.end is None and run.metrics is None
    n = len(run.channels["/plant"]["t"])
    assert 0 < n < 2000
    for topic, fields in CHANNELS.items():
        got = run.channels[topic]
        # a tick is committed to a chunk as a whole: every channel has the same ticks
        np.testing.assert_array_equal(got["t"], t[:n])
        for name in fields:
            np.testing.assert_array_equal(got[name], chans[topic][name][:n])
    d = summarize(cut, allow_truncated=True)
    assert d["truncated"] and "TRUNCATED" in format_summary(d)
    with pytest.raises(LogError):
        summarize(cut)


def test_corrupt_chunk(tmp_path):
    t, chans = fake_run()
    path = tmp_path / "run.mcap"
    write_run(path, t, chans, chunk_size=8 * 1024)
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[1]
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid : mid + 64] = bytes(64)  # zero out compressed bytes inside chunk 2
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogError, match="corrupt"):
        read_run(bad)
    run = read_run(bad, allow_truncated=True)
    assert run.truncated and 0 < len(run.channels["/plant"]["t"]) < TICKS


def test_garbage_missing_and_empty(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(LogError, match="not an MCAP file"):
        read_run(garbage)
    with pytest.raises(LogError, match="not an MCAP file"):
        read_run(garbage, allow_truncated=True)
    with pytest.raises(LogError, match="not found"):
        read_run(tmp_path / "nope.mcap")
    with pytest.raises(LogError, match="not a file"):
        read_run(tmp_path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="not an MCAP file"):
        read_run(empty)
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 7)
    with pytest.raises(LogError):
        read_run(magic_only)


def test_summarize(logged):
    path, t, _ = logged
    d = summarize(path)
    json.dumps(d)  # serializable for `rodrun info --json`
    assert not d["truncated"]
    assert d["message_count"] == 6 * TICKS + 1
    counts = {c["topic"]: c["message_count"] for c in d["channels"]}
    assert counts == {**{topic: TICKS for topic in CHANNELS}, METRICS_TOPIC: 1}
    schemas = {c["topic"]: c["schema"] for c in d["channels"]}
    assert schemas["/plant"] == "rodrun.Plant" and schemas[METRICS_TOPIC] == "rodrun.Metrics"
    assert d["start_time"] == 0.0 and d["duration"] == pytest.approx(t[-1], abs=1e-9)
    assert d["compression"] == ["zstd"]
    assert d["attachments"] == [{"name": SPEC_ATTACHMENT, "media_type": "application/yaml", "size_bytes": len(SPEC)}]
    assert d["metadata"][METADATA_END]["status"] == "completed"
    text = format_summary(d)
    assert "rodrun.Plant" in text and "completed" in text and "spec.resolved.yaml" in text


def test_other_compressions_and_bad_options(tmp_path):
    t, chans = fake_run(ticks=10)
    for comp in ("lz4", "zstd"):
        path = tmp_path / f"{comp}.mcap"
        write_run(path, t, chans, compression=comp)
        np.testing.assert_array_equal(read_run(path).channels["/output"]["error"], chans["/output"]["error"])
    with pytest.raises(ParameterError, match="compression"):
        McapSink(tmp_path / "x.mcap", compression="gzip")
    with pytest.raises(ParameterError, match="chunk_size"):
        McapSink(tmp_path / "x.mcap", chunk_size=0)


def test_bad_sample_names_field(tmp_path):
    t, chans = fake_run(ticks=2)
    sample = sample_at(chans, 0)
    del sample["/control"]["J"]
    with McapSink(tmp_path / "x.mcap") as sink:
        sink.start(make_info())
        with pytest.raises(LogError, match="'J'"):
            sink.write(0.0, sample)
        sink.write(0.0, sample_at(chans, 1))  # nothing half-written: the next tick is fine
    run = read_run(tmp_path / "x.mcap")
    assert run.channels["/plant"]["t"].shape == (1,)


def test_strided_and_non_float64_inputs(tmp_path):
    """The simulator hands column views (p[:, 0]); other dtypes and lists are converted."""
    t, chans = fake_run(ticks=3)
    nodes = np.random.default_rng(5).standard_normal((3, NP + 1, 2))
    path = tmp_path / "x.mcap"
    with McapSink(path) as sink:
        sink.start(make_info())
        for k in range(3):
            sample = sample_at(chans, k)
            sample["/plant"] = {**sample["/plant"], "x": nodes[k][:, 0], "y": nodes[k][:, 1]}
            sample["/reference"] = {**sample["/reference"], "r": [1.0, 2.0], "r_dot": np.array([3, 4])}
            sample["/control"] = {**sample["/control"], "u": sample["/control"]["u"].astype(np.float32)}
            sink.write(float(t[k]), sample)
    run = read_run(path)
    np.testing.assert_array_equal(run.channels["/plant"]["x"], nodes[:, :, 0])
    np.testing.assert_array_equal(run.channels["/plant"]["y"], nodes[:, :, 1])
    np.testing.assert_array_equal(run.channels["/reference"]["r"], [[1.0, 2.0]] * 3)
    np.testing.assert_array_equal(run.channels["/reference"]["r_dot"], [[3.0, 4.0]] * 3)
    np.testing.assert_array_equal(run.channels["/control"]["u"], chans["/control"]["u"].astype(np.float32))


def test_generic_decoder_path_matches(tmp_path):
    """Messages whose layout varies (t = 0.0 omitted, as protobuf itself serializes) go
    through the per-message decoder and give the same arrays."""
    from mcap.records import Schema

    from rodrun.log import _ChannelEncoder, _decode_channel, _Messages, channel_schema

    t, chans = fake_run(ticks=4)
    fields = CHANNELS["/reference"]
    enc = _ChannelEncoder("/reference", fields)
    datas = [enc.encode(float(t[k]), sample_at(chans, k)["/reference"]) for k in range(4)]
    datas[0] = datas[0][9:]  # drop the explicit t = 0.0 (key + 8 bytes)
    schema = Schema(id=1, name="rodrun.Reference", encoding="protobuf",
                    data=channel_schema("/reference", fields).SerializeToString())
    msgs = _Messages()
    for k in (2, 0, 3, 1):  # out of time order: sorted by log time on read
        msgs.log_ns.append(round(t[k] * 1e9))
        msgs.data.append(datas[k])
    out = _decode_channel("/reference", schema, msgs)
    np.testing.assert_array_equal(out["t"], t[:4])
    for name in fields:
        np.testing.assert_array_equal(out[name], chans["/reference"][name][:4])


def test_real_run_round_trip_and_rerun_from_log(tmp_path):
    """A short closed-loop circle run over three chunks (0.1 s each), written as `rodrun sim`
    writes it (block writer, writer thread, the default compression: none): our reader and the
    streaming series equal SimResult exactly, the stock mcap reader (CRCs validated) decodes
    every message to the same values, and the spec attached to the log alone re-runs it to
    byte-identical messages."""
    from pathlib import Path

    from rodrun.log.series import read_metric_series, series_of
    from rodrun.sim import simulate
    from rodrun.spec import dump_resolved, load_spec, spec_hash

    config = Path(__file__).resolve().parents[1] / "configs" / "circle.yaml"
    spec = load_spec(config, ["sim.duration=0.25"])
    first = tmp_path / "first.mcap"
    with McapSink(first) as sink:
        result = simulate(spec, [sink], name=spec.name, spec_yaml=dump_resolved(spec))
    run = read_run(first)
    assert run.info == result.info and run.end.status == result.end.status == "completed"
    assert run.metadata[METADATA_RUN]["spec_sha256"] == spec_hash(spec)
    for topic, fields in result.channels.items():
        assert list(run.channels[topic]) == list(fields)
        for name, arr in fields.items():
            np.testing.assert_array_equal(run.channels[topic][name], arr, err_msg=f"{topic} {name}")
    streamed = read_metric_series(first).channels
    for topic, fields in series_of(result.channels).items():
        for name, arr in fields.items():
            np.testing.assert_array_equal(streamed[topic][name], arr, err_msg=f"series {topic} {name}")
    with open(first, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        chunk_indexes = reader.get_summary().chunk_indexes
        assert len(chunk_indexes) == 3 and {ci.compression for ci in chunk_indexes} == {""}  # MCAP's "none"
        seen = dict.fromkeys(CHANNELS, 0)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=list(CHANNELS)):
            k = seen[channel.topic]
            got = result.channels[channel.topic]
            assert decoded.t == got["t"][k] and message.log_time == round(got["t"][k] * 1e9)
            for name in CHANNELS[channel.topic]:
                np.testing.assert_array_equal(np.asarray(getattr(decoded, name)), got[name][k].reshape(-1),
                                              err_msg=f"{channel.topic} {name} tick {k}")
            seen[channel.topic] = k + 1
        assert seen == dict.fromkeys(CHANNELS, len(result.channels["/plant"]["t"]))

    again = load_spec(first)  # the attached resolved spec
    second = tmp_path / "second.mcap"
    with McapSink(second) as sink:
        simulate(again, [sink], name=again.name, spec_yaml=dump_resolved(again))

    def payloads(path):
        with open(path, "rb") as f:
            return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]

    assert len(payloads(first)) == 6 * len(result.channels["/plant"]["t"]) > 0
    assert payloads(first) == payloads(second)


def test_run_sim_writes_the_spec_compression(tmp_path):
    """`log.compression` reaches the run's log: `rodrun sim`'s path with zstd and with the default
    (none) writes chunks of that compression holding the same channel messages."""
    from pathlib import Path

    from rodrun.runner import run_sim
    from rodrun.spec import load_spec

    config = Path(__file__).resolve().parents[1] / "configs" / "circle.yaml"
    logs = {}
    for comp in ("zstd", "none"):
        spec = load_spec(config, ["sim.duration=0.02", f"log.compression={comp}"])
        logs[comp] = run_sim(spec, out=tmp_path / comp, record=False).run_dir / "run.mcap"
        with open(logs[comp], "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert {ci.compression for ci in reader.get_summary().chunk_indexes} == {"" if comp == "none" else comp}
            logs[comp] = [(ch.topic, m.log_time, m.data) for _, ch, m in reader.iter_messages(topics=list(CHANNELS))]
    assert len(logs["none"]) == 6 * 200 and logs["zstd"] == logs["none"]  # /metrics differs: its wall time


@pytest.mark.parametrize("repeat_in_summary", [True, False])
def test_reads_file_from_stock_mcap_writer(tmp_path, repeat_in_summary):
    """A file written by mcap.writer.Writer (schemas/channels inside chunks, optionally not
    repeated in the summary) with protobuf's own serializer reads to the same arrays."""
    from google.protobuf.descriptor_pool import DescriptorPool
    from google.protobuf.message_factory import GetMessageClass
    from mcap.writer import Writer

    from rodrun.log import channel_schema, message_name, run_metadata

    t, chans = fake_run(ticks=30)
    path = tmp_path / "stock.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, repeat_channels=repeat_in_summary, repeat_schemas=repeat_in_summary)
        w.start()
        classes = {}
        for topic, fields in CHANNELS.items():
            fds = channel_schema(topic, fields)
            pool = DescriptorPool()
            pool.Add(fds.file[0])
            classes[topic] = GetMessageClass(pool.FindMessageTypeByName(f"rodrun.{message_name(topic)}"))
            sid = w.register_schema(f"rodrun.{message_name(topic)}", "protobuf", fds.SerializeToString())
            classes[topic].cid = w.register_channel(topic, "protobuf", sid)
        w.add_metadata(METADATA_RUN, run_metadata(make_info(), "2024-01-01T00:00:00+00:00"))
        for k in range(30):
            for topic, fields in CHANNELS.items():
                msg = classes[topic](t=t[k], **{name: chans[topic][name][k] for name in fields})
                ns = round(t[k] * 1e9)
                w.add_message(classes[topic].cid, ns, msg.SerializeToString(), ns)  # t = 0.0 omitted at k = 0
        w.finish()
    run = read_run(path)
    assert run.spec_yaml == "" and run.info == make_info("")
    for topic, fields in CHANNELS.items():
        np.testing.assert_array_equal(run.channels[topic]["t"], t)
        for name in fields:
            np.testing.assert_array_equal(run.channels[topic][name], chans[topic][name])


class _ReferenceSink(McapSink):
    """The previous writer, message by message: each channel's payload encoded by
    rodrun.log._ChannelEncoder and framed by _ChunkedWriter.add_tick (struct-packed
    Message headers), i.e. no fixed tick layout."""

    def write(self, t, sample):
        from rodrun.log import _ChannelEncoder

        encoders = getattr(self, "_reference_encoders", None)
        if encoders is None:
            encoders = self._reference_encoders = [
                (self._channel_ids[topic], _ChannelEncoder(topic, fields)) for topic, fields in CHANNELS.items()
            ]
        messages = [(cid, enc.encode(t, sample[enc.topic])) for cid, enc in encoders]
        ns = round(t * 1e9)
        self._writer.add_tick(ns, self._seq, messages)
        self._seq += 1
        self._last_ns = ns


@pytest.mark.parametrize("compression,chunk_size", [("zstd", 4 << 20), ("zstd", 5000), ("none", 1), ("lz4", 3000)])
def test_fixed_layout_is_byte_identical_to_message_by_message(tmp_path, monkeypatch, compression, chunk_size):
    """The tick-block writer writes the very bytes of the per-message encoder (whole
    file, chunk boundaries included), with strided / float32 / int / list / (m, m)
    inputs and a /metrics message in the middle of a chunk; the file reads back exactly."""
    import datetime as dt

    import rodrun.log

    class FixedClock(dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return dt.datetime(2024, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)

    monkeypatch.setattr(rodrun.log.writer, "datetime", FixedClock)
    ticks = 300 if chunk_size > 1 else 40
    t, chans = fake_run(seed=21, ticks=ticks)
    nodes = np.random.default_rng(8).standard_normal((ticks, NP + 1, 2))
    expect = {topic: {name: arr.copy() for name, arr in fields.items()} for topic, fields in chans.items()}
    expect["/plant"]["x"] = nodes[:, :, 0]

    def sample(k):
        s = sample_at(chans, k)
        s["/plant"] = {**s["/plant"], "x": nodes[k][:, 0]}  # a column view, as the simulator hands
        if k % 5 == 1:
            s["/control"] = {**s["/control"], "J": s["/control"]["J"].reshape(M, M)}
        if k % 5 == 2:
            s["/reference"] = {**s["/reference"], "r": list(s["/reference"]["r"])}
        if k % 5 == 3:
            s["/output"] = {**s["/output"], "error": s["/output"]["error"].astype(">f8")}
        return s

    files = []
    for cls in (McapSink, _ReferenceSink):
        path = tmp_path / f"{cls.__name__}.mcap"
        with cls(path, compression=compression, chunk_size=chunk_size) as sink:
            sink.start(make_info())
            for k in range(ticks):
                sink.write(float(t[k]), sample(k))
                if k == ticks // 2:
                    sink.write_metrics({"partial": 1.0})
            sink.finish(RunEnd(status="completed", sim_time=float(t[-1]), wall_time=0.5, steps=ticks))
            sink.write_metrics({"rmse": 0.5})
        files.append(path.read_bytes())
    assert files[0] == files[1]

    path = tmp_path / "McapSink.mcap"
    run = read_run(path)
    for topic, fields in CHANNELS.items():
        np.testing.assert_array_equal(run.channels[topic]["t"], t)
        for name in fields:
            np.testing.assert_array_equal(run.channels[topic][name], expect[topic][name], err_msg=f"{topic} {name}")
    assert run.metrics == {"rmse": 0.5}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        n = 0
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/control"]):
            assert message.sequence == n and message.log_time == message.publish_time == round(t[n] * 1e9)
            assert decoded.t == t[n]
            np.testing.assert_array_equal(np.asarray(decoded.J), chans["/control"]["J"][n])
            n += 1
        assert n == ticks
        assert sum(1 for _ in reader.iter_messages()) == 6 * ticks + 2


def test_wrong_field_length_names_field_and_keeps_nothing(tmp_path):
    t, chans = fake_run(ticks=3)
    path = tmp_path / "x.mcap"
    with McapSink(path) as sink:
        sink.start(make_info())
        sink.write(float(t[0]), sample_at(chans, 0))
        for bad in (np.zeros(NP + 1), np.zeros(NP - 1), 0.5, np.zeros((2, NP)), np.zeros((NM, 2)), np.zeros((NM, 2))[:, 0:2]):
            sample = sample_at(chans, 1)
            sample["/estimate"] = {**sample["/estimate"], "theta_dot": bad}
            with pytest.raises(LogError, match=r"/estimate field 'theta_dot' has \d+ values, expected 4"):
                sink.write(float(t[1]), sample)
        nodes = np.zeros((NP + 1, 2))
        for k in (1, 2):  # with column views (the writer then copies those fields first)
            sample = sample_at(chans, 1)
            sample["/plant"] = {**sample["/plant"], "x": nodes[:, 0], "y": nodes[:, 1]}
            if k == 2:
                sample["/control"] = {**sample["/control"], "s": np.zeros((M, 2))}
                with pytest.raises(LogError, match=r"/control field 's' has 4 values, expected 2"):
                    sink.write(float(t[1]), sample)
            else:
                sink.write(float(t[1]), sample)
        # compensating errors: one field too long, the next one too short
        sample = sample_at(chans, 1)
        sample["/plant"] = {**sample["/plant"], "theta": np.zeros(NP + 1), "theta_dot": np.zeros(NP - 1)}
        with pytest.raises(LogError, match=r"/plant field 'theta' has 7 values, expected 6"):
            sink.write(float(t[1]), sample)
        sample = sample_at(chans, 1)
        sample["/sensors"] = {**sample["/sensors"], "position": np.array(["a", "b", "c", "d"])}
        with pytest.raises(LogError, match=r"/sensors field 'position' is not numeric"):
            sink.write(float(t[1]), sample)
        sink.write(float(t[1]), sample_at(chans, 1))
    run = read_run(path)
    np.testing.assert_array_equal(run.channels["/estimate"]["t"], [t[0], t[1], t[1]])
    np.testing.assert_array_equal(run.channels["/estimate"]["theta_dot"], chans["/estimate"]["theta_dot"][[0, 1, 1]])
    np.testing.assert_array_equal(run.channels["/plant"]["x"], [chans["/plant"]["x"][0], nodes[:, 0], chans["/plant"]["x"][1]])


def test_block_log_of_a_killed_run_keeps_every_completed_chunk(tmp_path):
    """Issue 13: chunks hold <= 0.1 s of simulated time and reach the file when written, so a run
    killed before close() keeps every tick of the chunks before the open one."""
    import numpy as np

    from rodrun.channels import layout
    from rodrun.log import CHUNK_SECONDS

    info = make_info()
    lay = layout(info)
    dt = 1e-3
    t = np.arange(350) * dt  # 0 .. 0.349 s
    data = np.random.default_rng(1).standard_normal((t.size, lay.width))
    for threaded in (False, True):
        path = tmp_path / f"killed{threaded}.mcap"
        sink = McapSink(path, threaded=threaded)
        sink.start(info)
        for i in range(0, t.size, 25):  # blocks that straddle the chunk boundaries
            sink.write_block(t[i : i + 25], data[i : i + 25])
        sink._writer.drain()  # the writer thread's chunk in flight reaches the file (ms after the write)
        run = read_run(path, allow_truncated=True)  # no close(): as if SIGKILLed here
        kept = run.channels["/plant"]["t"]
        assert run.truncated
        np.testing.assert_array_equal(kept, t[t < 3 * CHUNK_SECONDS - 1e-12])  # the open chunk (0.3 .. 0.349) is lost
        lay_view = lay.view(data[: kept.size])
        for ch in lay.slices:
            for f, v in lay_view[ch].items():
                np.testing.assert_array_equal(run.channels[ch][f], v)
        sink.close()
