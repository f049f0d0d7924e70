"""The sample layout shared by the closed loop, the MCAP log, Rerun and metrics.

One *sample* is written per recorded control tick: a mapping
``channel -> field -> 1-D float64 array`` (shapes below). The MCAP log has one
topic per channel with the same field names, so an in-memory
:class:`SimResult` and a log read back by ``rodrun.log.read_run`` expose the
same ``channels[name][field]`` arrays, stacked over time as ``(T, ...)``,
with the times in ``channels[name]["t"]`` (T,) s.

The channels, their fields, sizes and units are declared once, in :data:`TABLE` (the table
below is generated from it; :data:`CHANNELS`, :func:`field_lengths`, :class:`Layout`, the
stepper's record offsets (:class:`RecordOffsets`), the MCAP schemas and the export columns all
derive from it). Sizes are expressions in the run's dimensions (:class:`Dims`: plant and model
links Np, Nm, outputs m, inputs nu, sensed nodes k, node dimension d of the rod kind); a field of
one rod kind only has size 0 in the other's runs.

{table}

``RunInfo`` carries the static description (rod sizes, sensed nodes, ...)
that sinks need once, before the first sample; :func:`field_lengths` gives the
field sizes of the table above from it.

Blocks. The closed loop hands its samples to the sinks in *blocks*: ``t`` (K,) s
and ``data`` (K, W) float64, one row per recorded tick, the fields of every
channel side by side in the order of :data:`CHANNELS` (a channel's fields are
contiguous columns). :class:`Layout` (``layout(info)``) names the columns:
``lay.slices[channel][field]`` is a column slice, ``lay.view(data)`` gives the
``channels[name][field]`` (K, n) views. A sink that only knows one sample at a
time can wrap itself with :func:`per_tick` (or call :func:`write_rows`).
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from typing import Callable, Literal, Mapping, Protocol

import numpy as np

#: chunk compressions of the MCAP log (``log.compression``; :class:`rodrun.log.McapSink`)
LOG_COMPRESSIONS = ("none", "zstd", "lz4")
#: the default: none. The logged float64 states are near incompressible (zstd -1 gives ratio 1.21 on the
#: planar circle, 1.11 on the spatial one), yet compressing costs the MCAP writer thread ~8 us per tick at
#: N = 20, 40 % of the run's CPU and more than the rest of the log path together, on the 2 cores the loop
#: shares with it (`benchmarks/bench_sim.py`; docs/design-notes.md, "Log compression").
DEFAULT_LOG_COMPRESSION = "none"


@dataclass(frozen=True)
class Dims:
    """The sizes a run's fields depend on."""

    N_plant: int
    N_model: int
    m: int  # outputs
    k: int  # sensed nodes
    kind: str = "planar"  # the rod kind: planar (d = 2) or spatial (d = 3)
    n_u: int | None = None  # inputs (actuators); None: as many as the outputs

    @property
    def d(self) -> int:
        """Node coordinates of the rod kind."""
        return 3 if self.kind == "spatial" else 2

    def names(self) -> dict[str, int]:
        """The names a Field's size expression uses."""
        return {"Np": self.N_plant, "Nm": self.N_model, "m": self.m, "k": self.k, "d": self.d,
                "nu": self.m if self.n_u is None else self.n_u}


BOTH, PLANAR, SPATIAL = ("planar", "spatial"), ("planar",), ("spatial",)


@dataclass(frozen=True)
class Field:
    """One field of one channel: its size per tick (an expression in Np, Nm, m outputs, nu inputs, k sensed
    nodes, d node coordinates), unit, meaning, and the rod kinds that have it (size 0 for the others: the
    field is in every schema, empty in the runs of other kinds)."""

    channel: str
    name: str
    size_expr: str
    unit: str
    meaning: str
    kinds: tuple[str, ...] = BOTH

    def size(self, dims: Dims) -> int:
        if dims.kind not in self.kinds:
            return 0
        return int(eval(self.size_expr, {"__builtins__": {}}, dims.names()))  # noqa: S307 (the table's own literals)


# New fields go at the end of their channel: the protobuf field numbers follow this order (old logs stay readable).
TABLE: tuple[Field, ...] = (
    Field("/plant", "theta", "Np", "rad", "plant link angles (links 1..Np)", PLANAR),
    Field("/plant", "theta_dot", "Np", "rad/s", "plant link rates", PLANAR),
    Field("/plant", "x", "Np+1", "m", "plant node positions p_0..p_N, x"),
    Field("/plant", "y", "Np+1", "m", "plant node positions, y"),
    Field("/plant", "z", "Np+1", "m", "plant node positions, z", SPATIAL),
    Field("/plant", "quat", "4*Np", "", "plant link orientations, unit quaternions (w, x, y, z) per link, body to "
          "world", SPATIAL),
    Field("/plant", "omega", "3*Np", "rad/s", "plant link angular velocities, body frame, 3 per link", SPATIAL),
    Field("/estimate", "theta", "Nm", "rad", "observer estimate (model rod) link angles", PLANAR),
    Field("/estimate", "theta_dot", "Nm", "rad/s", "estimated link rates", PLANAR),
    Field("/estimate", "x", "Nm+1", "m", "estimated node positions, x"),
    Field("/estimate", "y", "Nm+1", "m", "estimated node positions, y"),
    Field("/estimate", "z", "Nm+1", "m", "estimated node positions, z", SPATIAL),
    Field("/estimate", "quat", "4*Nm", "", "estimated link orientations (w, x, y, z) per link", SPATIAL),
    Field("/estimate", "omega", "3*Nm", "rad/s", "estimated link angular velocities, body frame", SPATIAL),
    Field("/sensors", "position", "d*k", "m", "measured position ([x, y] or [x, y, z]) of each sensed node "
          "(noise included)"),
    Field("/sensors", "velocity", "d*k", "m/s", "measured velocities of the sensed nodes"),
    Field("/reference", "r", "m", "m", "reference output"),
    Field("/reference", "r_dot", "m", "m/s", "its rate"),
    Field("/reference", "r_ddot", "m", "m/s^2", "its acceleration (feed-forward)"),
    Field("/output", "y", "m", "m", "measured output (from the sensors), used by the outer loop"),
    Field("/output", "y_dot", "m", "m/s", "measured output rate"),
    Field("/output", "y_true", "m", "m", "the plant's true output (no noise)"),
    Field("/output", "error", "m", "m", "y_true - r"),
    Field("/control", "u", "nu", "N m | N", "input applied to the plant (after limit and lag): moments, N m, or "
          "tendon tensions, N (displacement drives: the tensions the drive gives at the plant's state)"),
    Field("/control", "u_cmd", "nu", "N m | N | m", "input the controller commanded (displacement drives: the "
          "pulls, m)"),
    Field("/control", "a", "m", "m/s^2", "commanded output acceleration (eq. 14/15)"),
    Field("/control", "s", "m", "m/s", "sliding variable e_dot + alpha e (zeros for PD)"),
    Field("/control", "ydd0", "m", "m/s^2", "drift output acceleration (eq. 12)"),
    Field("/control", "J", "m*nu", "", "dynamic Jacobian (m outputs x nu inputs), row-major (eq. 12)"),
    Field("/control", "active", "nu", "", "input at a bound: -1 lower, +1 upper, 0 free (tendon limits, "
          "torque limits)"),
)

#: channel -> its fields, in TABLE order
CHANNELS: dict[str, tuple[str, ...]] = {}
for _f in TABLE:
    CHANNELS.setdefault(_f.channel, ())
    CHANNELS[_f.channel] += (_f.name,)
del _f


def _offset_name(channel: str, name: str) -> str:
    return f"{channel.strip('/')}_{name}"


#: the first column of every field in a block row, by ``<channel>_<field>`` (``plant_theta``): the
#: stepper's record offsets (a namedtuple of ints, so compiled code reads them by name)
RecordOffsets = namedtuple("RecordOffsets", [_offset_name(f.channel, f.name) for f in TABLE])


def table_text() -> str:
    """The channel table as text (the module docstring's)."""
    rows = [("Channel", "field", "size", "unit", "kinds", "meaning")]
    last = None
    for f in TABLE:
        kinds = "" if f.kinds == BOTH else " ".join(f.kinds)
        rows.append((f.channel if f.channel != last else "", f.name, f"({f.size_expr},)", f.unit, kinds, f.meaning))
        last = f.channel
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(r[i].ljust(w[i]) for i in range(5)) + "  " + r[5] for r in rows]
    lines.insert(1, "  ".join("-" * w[i] for i in range(5)) + "  " + "-" * 40)
    return "\n".join(line.rstrip() for line in lines)


__doc__ = __doc__.replace("{table}", table_text())

Sample = Mapping[str, Mapping[str, np.ndarray]]
Status = Literal["completed", "diverged", "interrupted"]


@dataclass(frozen=True)
class RunInfo:
    """Static facts about a run, known before the first sample."""

    name: str
    seed: int
    N_plant: int
    N_model: int
    L_plant: float
    L_model: float
    base: tuple[float, float, float]
    actuators_plant: tuple[int, ...]  # 1-based plant links
    actuators_model: tuple[int, ...]  # 1-based model links
    sensed_nodes_plant: tuple[int, ...]  # plant node numbers (0..Np)
    sensed_nodes_model: tuple[int, ...]  # model node numbers (0..Nm)
    output: str  # Output.kind
    m: int
    dt: float  # plant step, s
    control_dt: float  # control period, s
    duration: float  # s
    method: str
    spec_yaml: str = ""  # resolved spec, when the run came from a spec
    kind: str = "planar"  # the rod kind (planar | spatial); spatial runs: base = the base position (x, y, z)
    n_u: int | None = None  # inputs (actuators or tendons); None: m (as many as the outputs)

    @property
    def inputs(self) -> int:
        """Number of inputs (nu)."""
        return self.m if self.n_u is None else self.n_u

    @property
    def d(self) -> int:
        """Node coordinates: 2 planar, 3 spatial."""
        return 3 if self.kind == "spatial" else 2


@dataclass
class RunEnd:
    """How a run ended."""

    status: Status
    sim_time: float  # s simulated
    wall_time: float  # s
    steps: int  # plant steps taken
    message: str = ""  # e.g. why it diverged


class Sink(Protocol):
    """Receives a run's samples as they are produced (MCAP writer, Rerun stream, progress).

    ``write_block(t, data)``: t (K,) s and data (K, W) float64 in the layout of
    ``layout(info)`` (module docstring); both are only valid during the call
    (the simulator reuses the buffers): copy what you keep. ``simulate`` calls ``write_block`` from one
    worker thread (rodrun.sim: in order, one call at a time), ``start`` and ``finish`` from its caller's
    thread; an optional ``drain()`` (finish pending work, e.g. the log's last chunks) before the run's
    wall clock stops.
    """

    def start(self, info: RunInfo) -> None: ...

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None: ...

    def finish(self, end: RunEnd) -> None: ...


def dims(info: RunInfo) -> Dims:
    return Dims(N_plant=info.N_plant, N_model=info.N_model, m=info.m, k=len(info.sensed_nodes_model), kind=info.kind,
                n_u=info.n_u)


def field_lengths(info: RunInfo) -> dict[str, dict[str, int]]:
    """Per-tick length of every field of CHANNELS for a run (from TABLE)."""
    d = dims(info)
    out: dict[str, dict[str, int]] = {}
    for f in TABLE:
        out.setdefault(f.channel, {})[f.name] = int(f.size(d))
    return out


class Layout:
    """Columns of a block (module docstring): ``slices[channel][field]``, ``spans[channel]`` (its
    contiguous column range), ``width`` W, and ``lengths`` (:func:`field_lengths`)."""

    def __init__(self, lengths: Mapping[str, Mapping[str, int]]):
        self.lengths = {ch: {f: int(lengths[ch][f]) for f in fields} for ch, fields in CHANNELS.items()}
        self.slices: dict[str, dict[str, slice]] = {}
        self.spans: dict[str, slice] = {}
        col = 0
        for ch, fields in CHANNELS.items():
            start = col
            self.slices[ch] = {}
            for f in fields:
                n = self.lengths[ch][f]
                self.slices[ch][f] = slice(col, col + n)
                col += n
            self.spans[ch] = slice(start, col)
        self.width = col

    def offsets(self) -> RecordOffsets:
        """The first column of every field (the stepper's record offsets)."""
        return RecordOffsets(*(self.slices[f.channel][f.name].start for f in TABLE))

    def view(self, data: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """``channels[name][field]`` views (K, n) of a block's data (K, W)."""
        return {ch: {f: data[:, sl] for f, sl in fields.items()} for ch, fields in self.slices.items()}

    def sample(self, row: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The per-tick Sample (views) of one row (W,)."""
        return {ch: {f: row[sl] for f, sl in fields.items()} for ch, fields in self.slices.items()}


def layout(info: RunInfo) -> Layout:
    return Layout(field_lengths(info))


def write_rows(sink, lay: Layout, t: np.ndarray, data: np.ndarray) -> None:
    """Feed a block to a per-tick ``sink.write(t, sample)`` (sample: views of the row)."""
    for i in range(t.shape[0]):
        sink.write(float(t[i]), lay.sample(data[i]))


class PerTick:
    """Adapter: a sink with the per-tick ``write(t, sample)`` method as a block sink."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self._layout: Layout | None = None

    def start(self, info: RunInfo) -> None:
        self._layout = layout(info)
        self.sink.start(info)

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None:
        write_rows(self.sink, self._layout, t, data)

    def finish(self, end: RunEnd) -> None:
        self.sink.finish(end)

    def __getattr__(self, name: str):
        return getattr(self.sink, name)


def per_tick(sink):
    """``sink`` itself if it takes blocks, else wrapped in :class:`PerTick`."""
    return sink if hasattr(sink, "write_block") else PerTick(sink)


class Recorder:
    """The in-memory recorder (``simulate(..., record=True)``): keeps a copy of every block."""

    def __init__(self) -> None:
        self._layout: Layout | None = None
        self._t: list[np.ndarray] = []
        self._data: list[np.ndarray] = []

    def start(self, info: RunInfo) -> None:
        self._layout = layout(info)

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None:
        self._t.append(np.array(t))
        self._data.append(np.array(data))

    def finish(self, end: RunEnd) -> None:
        pass

    def channels(self) -> dict[str, dict[str, np.ndarray]]:
        """``channels[name][field]`` (T, n) arrays (contiguous copies) and ``channels[name]["t"]`` (T,)."""
        lay = self._layout
        t = np.concatenate(self._t) if self._t else np.empty(0)
        data = np.concatenate(self._data) if self._data else np.empty((0, lay.width))
        self._t, self._data = [], []
        return {ch: {"t": t.copy(), **{f: np.ascontiguousarray(data[:, sl]) for f, sl in fields.items()}}
                for ch, fields in lay.slices.items()}


@dataclass
class SimResult:
    """Everything a run produced: channels[name][field] -> (T, ...) arrays, plus 't'."""

    info: RunInfo
    end: RunEnd
    channels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
