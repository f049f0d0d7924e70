"""Run metrics from logged channels, and regression checks against baselines.

Every metric is declared once, in :data:`rodrun.metrics.definitions.METRICS` (name, unit, window,
reducer, definition, how a baseline treats it); ``rodrun metrics --explain`` and the README's table
are generated from it. "window" = samples with ``t0 <= t <= t1`` (``spec.metrics.window``; ``t1``
None = the end of the run), by default (0.3 s, end), i.e. after the start-up transient.

* :mod:`.definitions` -- the table, and what is derived from it (names, units, explain tables);
* :mod:`.streaming` -- :class:`MetricsAccumulator`, which reduces a run's per-tick series
  (rodrun.log.series) block by block: ``rodrun sim`` while the run streams
  (:class:`MetricsRecorder`), ``rodrun metrics RUN`` one MCAP chunk at a time
  (:func:`metrics_from_log`), :func:`compute_metrics` / :func:`metrics_from_run` whole arrays;
  the numbers are bit-identical across the three (sums over fixed row groups);
* :mod:`.baselines` -- baseline files (pydantic models), their tolerance rules, comparability and
  :func:`check`.

Pure core: arrays of :mod:`rodrun.channels` in, a flat JSON-ready dict out. Every aggregate over
actuators is symmetric (pooled squares, max of absolute values). A metric that cannot be computed
(empty window after a diverged or short run, non-finite samples) is ``None`` and
``reasons[name]`` says why; nothing raises on a bad run. The polyline geometry (mid offsets,
interpolation at arc-length fractions; d = 2 or 3) is rodrun.geometry.

Rod kinds: the run's ``RunInfo.kind`` decides which columns of /output.error are the position
(:func:`error_parts`: x, y planar, x, y, z spatial) and the coordinates of the node distances; the
mid offset and the S-shape branch are planar only (null for spatial runs, reason "planar only").
"""

from __future__ import annotations

from ..geometry import interpolate_points, interpolate_polyline, mid_offsets, points
from .baselines import (CONDITIONS, NEW_BASELINE_RULE, REL_FLOOR, SAFETY, SETTLE_FLOOR_PERIODS, TOLERANCE_RULE,
                        CheckReport, CheckRow, NotComparableError, assert_comparable,
                        baseline_branches, check, conditions_of, derive_baseline, load_baseline, new_baseline,
                        report_table, round_up, tolerance, update_baseline, validate_baseline, write_baseline)
from .definitions import (BRANCHED_METRICS, DEFAULT_WINDOW, METRIC_DOCS, METRICS, NUMERIC_METRICS, REDUCERS,
                          SETTLE_HOLD_FRACTION, SETTLE_THRESHOLD, STRAIGHT_FRACTION, UNCHECKED_METRICS, UNITS,
                          UNREACHABLE_RTOL,
                          INPUT_UNITS, BaselineError, Metric, error_parts, explain_markdown, explain_rows,
                          explain_table, metrics_table, normalize_window, units)
from .streaming import (GROUP_ROWS, NO_BOUNDS, MetricsAccumulator, MetricsRecorder, allocation_of, compute_metrics,
                        estimation_error, experiment_of, input_kind, metric_settings, metrics_from_log, metrics_from_run,
                        metrics_json, reference_period, run_units, settle, settle_time, shape_branch)

__all__ = [
    "BRANCHED_METRICS", "NO_BOUNDS", "UNREACHABLE_RTOL", "allocation_of", "CONDITIONS", "DEFAULT_WINDOW",
    "GROUP_ROWS", "INPUT_UNITS", "METRICS", "METRIC_DOCS", "NEW_BASELINE_RULE",
    "NUMERIC_METRICS", "REDUCERS", "REL_FLOOR", "SAFETY", "SETTLE_FLOOR_PERIODS", "SETTLE_HOLD_FRACTION", "SETTLE_THRESHOLD",
    "STRAIGHT_FRACTION", "TOLERANCE_RULE", "UNCHECKED_METRICS", "UNITS", "BaselineError",
    "CheckReport", "CheckRow", "Metric", "MetricsAccumulator", "MetricsRecorder", "NotComparableError",
    "assert_comparable", "baseline_branches", "check", "compute_metrics", "conditions_of", "derive_baseline",
    "error_parts", "estimation_error", "experiment_of", "explain_markdown", "explain_rows", "explain_table",
    "input_kind", "interpolate_points", "interpolate_polyline", "points", "run_units", "units",
    "load_baseline", "metric_settings", "metrics_from_log", "metrics_from_run", "metrics_json", "metrics_table",
    "mid_offsets", "new_baseline", "normalize_window", "reference_period", "report_table", "round_up", "settle",
    "settle_time", "shape_branch", "tolerance", "update_baseline", "validate_baseline", "write_baseline",
]
