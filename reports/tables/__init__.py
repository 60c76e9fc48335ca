"""Statistics of a dpp dataset as pandas tables and small records: what the report shows.

Every function takes DataFrames with the dataset's column names (ingest/tables.py, and
the derived tables ``states``, ``impacts_reestimated``, ``relabel`` and ``invocations``)
and returns new values; nothing here opens files or draws. Sizes of the outputs do not
grow with the number of samples (histograms, quantiles, binned curves), so a report of a
million episodes stays as small as one of a thousand; only the per-episode table grows,
and ``episode_table`` caps it. One module per subject:

  common.py       key and state columns, histograms, quantiles, row order
  runs.py         overview, kinds of run, workspace obstacles, per-episode table
  modes.py        mode switches and the relabel audit
  errors.py       estimation error against the truth
  fits.py         success rate against each threshold, invocations per behaviour
  deployments.py  closed-loop results compared
  place.py        the place task: cups, toss starts, landing points, arcs, time to placed
  search.py       the deployment search: progress, best candidates
"""

from .common import KEYS, STATE, VEL, histogram, integer_histogram, pick, quantiles, task_done
from .deployments import deployments_from_json
from .errors import AFTER_IMPACT_S, ErrorAccumulator, ErrorStats, estimate_errors
from .fits import THRESHOLD_FEATURE, THRESHOLD_KEYS, fit_curves, invocation_summary, wilson_band
from .modes import RELABEL_COLS, RelabelAudit, SwitchStats, mode_segments, relabel_audit, switch_stats
from .runs import (Overview, episode_obstacles, episode_table, failures_by_cause, obstacle_spans, outcome_order, overview,
                   primary_runs, run_kind, success_by_cell, workspace_boxes)

__all__ = [
    "AFTER_IMPACT_S", "ErrorAccumulator", "ErrorStats", "KEYS", "Overview", "RELABEL_COLS", "RelabelAudit", "STATE", "SwitchStats",
    "THRESHOLD_FEATURE", "THRESHOLD_KEYS", "VEL", "deployments_from_json", "episode_obstacles", "episode_table",
    "estimate_errors", "failures_by_cause", "fit_curves", "histogram", "integer_histogram", "invocation_summary",
    "mode_segments", "outcome_order", "overview", "pick", "primary_runs", "quantiles", "relabel_audit", "run_kind",
    "obstacle_spans", "success_by_cell", "switch_stats", "task_done", "wilson_band", "workspace_boxes",
]
