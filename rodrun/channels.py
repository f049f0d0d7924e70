"""The sample layout shared by the closed loop, the MCAP log, Rerun and metrics.

One *sample* is written per recorded control tick: a mapping
``channel -> field -> 1-D float64 array`` (shapes below). The MCAP log has one
topic per channel with the same field names, so an in-memory
:class:`SimResult` and a log read back by ``rodrun.log.read_run`` expose the
same ``channels[name][field]`` arrays, stacked over time as ``(T, ...)``,
with the times in ``channels[name]["t"]`` (T,) s.

Channel     field       shape     meaning
----------  ----------  --------  ----------------------------------------------
/plant      theta       (Np,)     plant link angles, rad (links 1..Np)
            theta_dot   (Np,)     rad/s
            x, y        (Np+1,)   plant node positions p_0..p_N, m
/estimate   theta       (Nm,)     observer estimate (model rod), rad
            theta_dot   (Nm,)     rad/s
            x, y        (Nm+1,)   estimated node positions, m
/sensors    position    (2k,)     measured [x, y] of each sensed node, m (noise included)
            velocity    (2k,)     measured velocities, m/s
/reference  r           (m,)      reference output
            r_dot       (m,)
            r_ddot      (m,)
/output     y           (m,)      measured output (from the sensors), used by the outer loop
            y_dot       (m,)
            y_true      (m,)      the plant's true output (no noise)
            error       (m,)      y_true - r
/control    u           (m,)      torque applied to the plant, N m (after limit and lag)
            u_cmd       (m,)      torque the controller commanded, N m
            a           (m,)      commanded output acceleration (eq. 14/15)
            s           (m,)      sliding variable e_dot + alpha e (zeros for PD)
            ydd0        (m,)      drift output acceleration (eq. 12)
            J           (m*m,)    dynamic Jacobian, row-major (eq. 12)

``RunInfo`` carries the static description (rod sizes, sensed nodes, ...)
that sinks need once, before the first sample; :func:`field_lengths` gives the
field sizes of the table above from it (the one place they are stated).

Blocks. The closed loop hands its samples to the sinks in *blocks*: ``t`` (K,) s
and ``data`` (K, W) float64, one row per recorded tick, the fields of every
channel side by side in the order of :data:`CHANNELS` (a channel's fields are
contiguous columns). :class:`Layout` (``layout(info)``) names the columns:
``lay.slices[channel][field]`` is a column slice, ``lay.view(data)`` gives the
``channels[name][field]`` (K, n) views. A sink that only knows one sample at a
time can wrap itself with :func:`per_tick` (or call :func:`write_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Mapping, Protocol

import numpy as np

CHANNELS: dict[str, tuple[str, ...]] = {
    "/plant": ("theta", "theta_dot", "x", "y"),
    "/estimate": ("theta", "theta_dot", "x", "y"),
    "/sensors": ("position", "velocity"),
    "/reference": ("r", "r_dot", "r_ddot"),
    "/output": ("y", "y_dot", "y_true", "error"),
    "/control": ("u", "u_cmd", "a", "s", "ydd0", "J"),
}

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
    (the simulator reuses the buffers): copy what you keep.
    """

    def start(self, info: RunInfo) -> None: ...

    def write_block(self, t: np.ndarray, data: np.ndarray) -> None: ...

    def finish(self, end: RunEnd) -> None: ...


def field_lengths(info: RunInfo) -> dict[str, dict[str, int]]:
    """Per-tick length of every field of CHANNELS for a run (the table in the module docstring)."""
    k, m = len(info.sensed_nodes_model), info.m
    rod = lambda n: {"theta": n, "theta_dot": n, "x": n + 1, "y": n + 1}  # noqa: E731
    return {
        "/plant": rod(info.N_plant),
        "/estimate": rod(info.N_model),
        "/sensors": {"position": 2 * k, "velocity": 2 * k},
        "/reference": {"r": m, "r_dot": m, "r_ddot": m},
        "/output": {"y": m, "y_dot": m, "y_true": m, "error": m},
        "/control": {"u": m, "u_cmd": m, "a": m, "s": m, "ydd0": m, "J": m * m},
    }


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
