"""tirl_report: analyses what the run store holds — statistics, per-run metrics, the paper's claims,
figures and the markdown report. Reads through ``tirl_logging`` only; never runs the engine and
never imports Streamlit (the dashboard imports this package, not the other way round).

- ``stats``: one bootstrap family (``N_BOOT`` resamples of runs) for bands and CIs;
- ``metrics``: the computations of every per-run number the claims use (one row per run);
- ``registry``: each of those numbers named once (id, label, definition, unit, format), the table
  run_metrics.csv, the SQL view and the dashboard show, and the per-group summary;
- ``claims``: one module per experiment plus the baselines, each claim written once;
- ``figures``: the chart definitions the dashboard and the report share; ``curves``: the curves chart
  (Fig 4, the dashboard's Compare);
- ``markdown`` (+ ``templates/``): report.md's sections; ``build``: ``build_report``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_report"]


def __getattr__(name: str) -> Any:  # build imports altair; the dashboard's stats users need not
    if name == "build_report":
        from .build import build_report
        return build_report
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
