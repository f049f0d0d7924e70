"""Task-space outputs y = C q (paper section III): tip position, any node position, tip pose.

Each output knows its rows of C in the interleaved KKT ordering (for C q_ddot,
eq. 12) and its velocity Jacobians in the minimal coordinates, y_dot =
Cv(theta) theta_dot, used by the integrator-consistent linearization.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ParameterError
from .model import RodParams, node_positions, node_velocities


@dataclass(frozen=True)
class OutputMap:
    """Output of one rod: position of node `node` (1..N), optionally with the angle of link `node`."""

    rod: RodParams
    node: int
    with_angle: bool

    @classmethod
    def build(cls, rod: RodParams, output: Any) -> "OutputMap":
        """output: the spec's controller.output section (rodrun.experiment.Output; not imported here:
        rodrun.experiment imports this module)."""
        if output.kind == "tip_position":
            node, angle = rod.N, False
        elif output.kind == "tip_pose":
            node, angle = rod.N, True
        elif output.kind == "node_position":
            node, angle = output.node_on(rod.N), False  # a placement: tip, mid, fraction or number
        else:  # pragma: no cover - guarded by the Literal type
            raise ParameterError(f"controller.output.kind: unknown output {output.kind!r}")
        m = 3 if angle else 2
        if m != rod.m:
            raise ParameterError(
                f"controller.output: {output.kind!r} has {m} outputs but the model has {rod.m} actuators"
            )
        return cls(rod, node, angle)

    @property
    def m(self) -> int:
        return 3 if self.with_angle else 2

    @property
    def kkt_rows(self) -> np.ndarray:
        """Indices of y in the interleaved KKT unknowns (C of eq. 12)."""
        st = self.rod.structure
        rows = list(st.p[self.node - 1])
        if self.with_angle:
            rows.append(st.th[self.node - 1])
        return np.array(rows)

    def value(self, theta: np.ndarray) -> np.ndarray:
        p = node_positions(self.rod, theta)[self.node]
        return np.append(p, theta[self.node - 1]) if self.with_angle else p

    def velocity(self, theta: np.ndarray, theta_dot: np.ndarray) -> np.ndarray:
        v = node_velocities(self.rod, theta, theta_dot)[self.node]
        return np.append(v, theta_dot[self.node - 1]) if self.with_angle else v

    def velocity_jacobians(self, theta: np.ndarray, theta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cv = d y_dot / d theta_dot and Ct = d y_dot / d theta, each (m, N)."""
        N, h, n = self.rod.N, self.rod.h, self.node
        c, s = np.cos(theta), np.sin(theta)
        Cv = np.zeros((self.m, N))
        Ct = np.zeros((self.m, N))
        Cv[0, :n], Cv[1, :n] = -h * s[:n], h * c[:n]
        Ct[0, :n], Ct[1, :n] = -h * c[:n] * theta_dot[:n], -h * s[:n] * theta_dot[:n]
        if self.with_angle:
            Cv[2, n - 1] = 1.0
        return Cv, Ct
