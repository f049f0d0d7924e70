"""Model identification from measured open-loop data: ``rodrun fit``.

The robot's markers are compared with the model rod simulated open-loop from the
data's own torques, and the model's parameters are fitted by least squares
(the step the paper describes as "we identified appropriate physical constants
and model parameters" from preliminary tests, sec. IV).

Measured data (:func:`load_data`)
    * a CSV with a header: ``t`` (s), ``u1..um`` (applied moments, N m, in the order of
      ``model.actuators``), and the measured positions (m) of one or more markers:
      ``x<k>,y<k>`` for model node k (0..N; k = N is the tip), or ``x@<s>,y@<s>`` for
      the point at arc-length fraction s in (0, 1] (linear along the model's polyline
      p_0..p_N, eq. 6). Sample times may be irregular. The torques of row i act over
      [t_i, t_{i+1}) (zero-order hold). Bad data raises :class:`DataError`, one line
      naming the file, the row and the column.
    * a rodrun ``run.mcap``: ``/sensors`` positions of the sensed nodes (at their
      arc-length fractions) and ``/control`` u, on the logged ticks. Repeated sensor
      rows (sample-and-hold at ``sensors.rate_hz``) count once, at the time they were
      taken; the torques stay on every tick.

Spatial rods (``model.kind: spatial``)
    The same, in 3D: markers ``x<k>,y<k>,z<k>`` / ``x@<s>,y@<s>,z@<s>`` (an export's ``plant.z.<k>``, a
    spatial run's /sensors, 3 per node), inputs the moments in the order of ``model.actuators``; the model
    is integrated with rodrun.spatial.integrate.integrate_fixed and its constants re-derived from the
    spec section (GJ, BJ, rhoJ follow fitted EI, BI, rhoI unless given; rodrun.fit.openloop.
    apply_parameters). Parameters: FITTABLE_SPATIAL; one of the other kind is refused by name.

Simulation (:func:`simulate_markers`)
    From the initial state at t_0, each data interval [t_i, t_{i+1}) is integrated with
    the model's integrator in n_i = ceil((t_{i+1} - t_i) / dt) equal steps (dt: the
    spec's ``sim.dt``), the torque gain_j u_ij + offset_j held; marker positions are
    taken at every t_i (eq. 6). A state beyond the divergence bound ends the
    simulation; the markers are then held where they were, so the residual stays
    finite and large and the optimizer backs off.

Least squares (:func:`fit_model`)
    ``scipy.optimize.least_squares`` (trust-region reflective) on the residual
    r = simulated - measured marker coordinates, all samples stacked, in the variables
    x_j = p_j / s_j with s_j the parameter's spec value (or the stated scale of a
    parameter whose spec value is 0). Lower bound 0 for positive parameters (EI, rhoA,
    L, gains; BI and rhoI >= 0). Sensitivities: the marker offsets' columns exactly (r is linear
    in them: no simulation), the others by forward finite differences through the
    integrator, one extra open-loop simulation per parameter and Jacobian, with the step
    FD_STEP = 1e-7 in x (the simulation is a smooth function of the parameters at fixed
    steps; measured against central differences: <= 1e-6 relative error per column at 1e-7
    (benchmarks/bench_fit.py prints it), 2e-6..6e-6 at sqrt(eps) = 1.5e-8, where rounding of
    the ~0.3 m positions dominates);
    ``FitResult`` counts the simulations and simulated seconds this took. Why not analytic
    forward sensitivities: the tangent of one ROS2 step in p parameter directions costs
    p extra KKT solves per stage (plus the derivative of the stage-2 factorization with
    respect to theta), the same order as p finite-difference simulations, which run
    through the compiled step; from Python it would be slower, and the measured
    finite-difference error (~1e-6) is far below what the standard errors need.
    Standard errors: cov = sigma^2 (J^T J)^-1 at the optimum (J in physical units,
    sigma^2 = |r|^2 / (n - p)), computed through the SVD of J, so an unidentifiable
    direction shows as an infinite (JSON null) or huge standard error and a
    correlation near +-1, never as a silently regularized number.

Outputs (:func:`write_outputs`): ``fit.json`` (parameters keyed by dotted path with
value and stderr, correlation, rms_residual, samples, iterations, wall_time, ...),
``fitted.yaml`` (the input spec with the fitted values written in, validated with
``rodrun.spec.parse_spec``) and ``fit.png`` (measured vs simulated before and after,
and the residual).

Modules: :mod:`.data` (measured data: CSV, run logs, markers), :mod:`.openloop` (parameters
and the open-loop simulation), :mod:`.lsq` (least squares, standard errors), :mod:`.report`
(fit.json, fitted.yaml, fit.png, the printed summary), :mod:`.bias` (the discretization bias),
:mod:`.budget` (bounds before a fit starts), :mod:`.static` (``--static``: rows of equilibria),
:mod:`.tendon` (planar tendon robots: tensions as inputs, routing offsets, the sim's open loop),
:mod:`.command` (``rodrun fit``: checks, bounds, signals, outputs).
"""

from __future__ import annotations

from .data import Marker, MeasuredData, check_data, load_data, load_static_data, write_csv
from .openloop import (DIVERGENCE_BOUND, FITTABLE, FITTABLE_SPATIAL, InitialState, ModelState, Parameter, SimCounter,
                       apply_parameters, integrator_for, is_spatial, open_loop_data, parse_parameters,
                       simulate_markers, step_counts)
from .lsq import FD_STEP, FitResult, fit_model
from .report import FitOutcome, fitted_spec_data, plot_fit, report_lines, write_outputs
from . import bias, budget, data, static, tendon
from .tendon import TendonRod, tendon_rod
from .command import INITIAL_CHOICES, initial_from_spec, model_rod, run_fit

__all__ = ["bias", "budget", "data", "static", "tendon", "TendonRod", "tendon_rod", "load_static_data", "DIVERGENCE_BOUND", "FD_STEP", "FITTABLE", "FITTABLE_SPATIAL",
           "INITIAL_CHOICES", "FitOutcome", "FitResult", "InitialState",
           "Marker", "MeasuredData", "ModelState", "Parameter", "SimCounter", "apply_parameters", "check_data",
           "fit_model", "fitted_spec_data", "initial_from_spec", "integrator_for", "is_spatial", "load_data", "model_rod", "open_loop_data",
           "parse_parameters", "plot_fit", "report_lines", "run_fit", "simulate_markers", "step_counts",
           "write_csv", "write_outputs"]
