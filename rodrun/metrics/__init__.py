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
interpolation at arc-length fractions) is rodrun.geometry.
"""

from __future__ import annotations

from ..geometry import interpolate_polyline, mid_offsets
from .baselines import (CONDITIONS, NEW_BASELINE_RULE, REL_FLOOR, SAFETY, SETTLE_FLOOR_PERIODS, TOLERANCE_RULE,
                        CheckReport, CheckRow, NotComparableError, assert_comparable,
                        baseline_branches, check, conditions_of, derive_baseline, load_baseline, new_baseline,
                        report_table, round_up, tolerance, update_baseline, validate_baseline, write_baseline)
from .definitions import (BRANCHED_METRICS, DEFAULT_WINDOW, METRIC_DOCS, METRICS, NUMERIC_METRICS, REDUCERS,
                          SETTLE_HOLD_FRACTION, SETTLE_THRESHOLD, STRAIGHT_FRACTION, UNCHECKED_METRICS, UNITS,
                          BaselineError, Metric, explain_markdown, explain_rows, explain_table, metrics_table,
                          normalize_window)
from .streaming import (GROUP_ROWS, MetricsAccumulator, MetricsRecorder, compute_metrics, estimation_error,
                        experiment_of, metric_settings, metrics_from_log, metrics_from_run, metrics_json,
                        reference_period, settle, settle_time, shape_branch)

__all__ = [
    "BRANCHED_METRICS", "CONDITIONS", "DEFAULT_WINDOW", "GROUP_ROWS", "METRICS", "METRIC_DOCS", "NEW_BASELINE_RULE",
    "NUMERIC_METRICS", "REDUCERS", "REL_FLOOR", "SAFETY", "SETTLE_FLOOR_PERIODS", "SETTLE_HOLD_FRACTION", "SETTLE_THRESHOLD",
    "STRAIGHT_FRACTION", "TOLERANCE_RULE", "UNCHECKED_METRICS", "UNITS", "BaselineError",
    "CheckReport", "CheckRow", "Metric", "MetricsAccumulator", "MetricsRecorder", "NotComparableError",
    "assert_comparable", "baseline_branches", "check", "compute_metrics", "conditions_of", "derive_baseline",
    "estimation_error", "experiment_of", "explain_markdown", "explain_rows", "explain_table", "interpolate_polyline",
    "load_baseline", "metric_settings", "metrics_from_log", "metrics_from_run", "metrics_json", "metrics_table",
    "mid_offsets", "new_baseline", "normalize_window", "reference_period", "report_table", "round_up", "settle",
    "settle_time", "shape_branch", "tolerance", "update_baseline", "validate_baseline", "write_baseline",
]
