"""Statics and linearized modal analysis of the discrete rod.

Both work on the reduced (minimal) coordinates theta: the static equations
are the theta rows of eq. (11) with the constraint forces eliminated,
g(theta) = -Kt_k theta + k theta_0 e_1 + T(theta)^T f + l + B u = 0, where
T^T f sums the node forces distal to each link (virtual work).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import eigh, solve_banded

from .errors import ParameterError
from .model import RodParams, joint_matrix, mass_times


def _static_residual(rod: RodParams, theta, force, moment):
    """g(theta) (N,) N m and its Jacobian dg/dtheta (N, N) for dead loads."""
    c, s = np.cos(theta), np.sin(theta)
    d = np.diff(theta, prepend=rod.base[2])
    g = -rod.k * d
    g[:-1] += rod.k * d[1:]
    distal = np.cumsum(force[::-1], axis=0)[::-1]  # (N, 2): sum of forces on nodes i >= j
    g += rod.h * (-s * distal[:, 0] + c * distal[:, 1]) + moment
    jac = -rod.k * joint_matrix(rod.N) + np.diag(rod.h * (-c * distal[:, 0] - s * distal[:, 1]))
    return g, jac


def static_equilibrium(
    rod: RodParams,
    u=None,
    f_ext=None,
    l_ext=None,
    theta_guess=None,
    tol: float = 1e-12,
    max_iter: int = 50,
    load_steps: int = 1,
    max_rotation: float = 0.3,
    extra=None,
    stats: dict | None = None,
) -> np.ndarray:
    """Equilibrium link angles (N,) rad under gravity, torques u (m,), node forces
    f_ext (N, 2) on nodes 1..N and link moments l_ext (N,), by Newton's method.

    The loads are applied by continuation from the unloaded (or guessed) shape,
    starting with ``load_steps`` equal increments; an increment is accepted
    when Newton converges and no link turns by more than ``max_rotation`` rad
    over it, and halved otherwise. This follows the branch connected to the
    start: a single full-load Newton solve can land on another equilibrium
    (measured: a looped shape at alpha = 10, N = 25). The Jacobian is
    tridiagonal, so each Newton step is an O(N) banded solve.

    ``extra(theta, lam) -> (g (N,), dg/dtheta (N, N))``: configuration-dependent loads at load
    factor lam (e.g. tendons, rodrun.tendons.tendon_statics) added to the residual; the Newton
    steps are then dense solves. ``stats``, when given, receives the number of Newton iterations
    over all increments (``iterations``).
    """
    N = rod.N
    force_full = np.outer(rod.node_mass, rod.gravity) + (0.0 if f_ext is None else np.asarray(f_ext, float))
    moment_full = np.zeros(N)
    if u is not None:
        moment_full += rod.structure.B @ np.asarray(u, float)
    if l_ext is not None:
        moment_full += np.asarray(l_ext, float)
    theta = np.full(N, rod.base[2]) if theta_guess is None else np.array(theta_guess, float)
    scale = rod.k * max(1.0, np.abs(theta).max())

    stats = {} if stats is None else stats
    stats["iterations"] = 0

    def newton(th, lam):
        for _ in range(max_iter):
            stats["iterations"] += 1
            g, jac = _static_residual(rod, th, lam * force_full, lam * moment_full)
            if extra is not None:
                g_x, jac_x = extra(th, lam)
                g, jac = g + g_x, jac + jac_x
                dth = np.linalg.solve(jac, -g)
            else:
                ab = np.zeros((3, N))
                ab[0, 1:] = np.diag(jac, 1)
                ab[1] = np.diag(jac)
                ab[2, :-1] = np.diag(jac, -1)
                dth = solve_banded((1, 1), ab, -g)
            th = th + dth
            if not np.all(np.isfinite(th)):
                return None
            if np.max(np.abs(dth)) < tol * max(1.0, np.max(np.abs(th))) or np.max(np.abs(g)) < tol * scale:
                return th
        return None

    lam, step = 0.0, 1.0 / max(int(load_steps), 1)
    while lam < 1.0:
        target = min(1.0, lam + step)
        th = newton(theta, target)
        if th is not None and np.max(np.abs(th - theta)) <= max_rotation:
            theta, lam = th, target
            step *= 2.0 if step < 0.25 else 1.0
            continue
        step *= 0.5
        if step < 1e-6:
            raise ParameterError("statics: Newton continuation did not converge for the given loads")
    return theta


def reduced_mass_matrix(rod: RodParams, theta) -> np.ndarray:
    """Dense M_eff(theta) = T^T M T (N, N) kg m^2 (analysis only)."""
    return mass_times(rod, np.asarray(theta, float), np.eye(rod.N))


def modal_analysis(rod: RodParams, theta_eq=None) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies (Hz) and damping ratios of the rod linearized about an equilibrium.

    theta_eq defaults to the static equilibrium under the rod's gravity (the
    straight rod when unloaded). The tangent stiffness K_eff = -dg/dtheta
    (elastic + geometric, from the rod's gravity) is exact: the Jacobian of
    the static equations. (At an equilibrium g = 0, so this equals
    -M_eff d(theta_ddot)/d(theta) of the forward dynamics; tests check it.) Frequencies are the undamped ones, K_eff phi = w^2 M_eff phi;
    damping ratios are modal, zeta = phi^T D phi / (2 w) with mass-normalized
    phi and D = b Kt, exact when D is proportional to K_eff (the unloaded
    Kelvin-Voigt rod) and the usual modal approximation otherwise.
    """
    if theta_eq is None:
        theta_eq = static_equilibrium(rod)
    theta_eq = np.asarray(theta_eq, float)
    N = rod.N
    Meff = reduced_mass_matrix(rod, theta_eq)
    # exact tangent stiffness of the static equations (elastic + geometric from the dead loads)
    _, jac = _static_residual(rod, theta_eq, np.outer(rod.node_mass, rod.gravity), np.zeros(N))
    Keff = -0.5 * (jac + jac.T)
    w2, phi = eigh(Keff, Meff)  # phi^T Meff phi = I
    w = np.sqrt(np.clip(w2, 0.0, None))
    D = rod.b * joint_matrix(N)
    with np.errstate(divide="ignore", invalid="ignore"):
        zeta = np.einsum("ij,ik,kj->j", phi, D, phi) / (2 * w)
    order = np.argsort(w)
    return w[order] / (2 * np.pi), zeta[order]
