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
that sinks need once, before the first sample.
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
    """Receives a run's samples as they are produced (MCAP writer, Rerun stream, progress)."""

    def start(self, info: RunInfo) -> None: ...

    def write(self, t: float, sample: Sample) -> None: ...

    def finish(self, end: RunEnd) -> None: ...


@dataclass
class SimResult:
    """Everything a run produced: channels[name][field] -> (T, ...) arrays, plus 't'."""

    info: RunInfo
    end: RunEnd
    channels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
