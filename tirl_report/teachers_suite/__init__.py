"""The teachers suite's analysis (``tirl reproduce --suite teachers``): per-run detection, calibration
and benefit (``metrics``), its charts (``figures``, shared with the dashboard) and the report
(``report.build_teachers_report``). Reads the store only; no engine, no Streamlit."""

from __future__ import annotations

from typing import Any

__all__ = ["build_teachers_report"]


def __getattr__(name: str) -> Any:  # the report imports altair; metrics users need not
    if name == "build_teachers_report":
        from .report import build_teachers_report
        return build_teachers_report
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
