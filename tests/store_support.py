"""Comparing whole stores: every table of every run, order fixed, timing columns left out."""

from __future__ import annotations

from pathlib import Path

import polars as pl

import tirl_logging

# Columns that measure time, not behaviour: they differ between two runs of the same config.
TIMING_COLUMNS = {"wall_time_s", "started", "finished"}


def store_tables(root: Path) -> dict[str, pl.DataFrame]:
    """steps, episodes, maps and the complete runs of a store, sorted, without timing columns."""
    store = tirl_logging.open_store(root)
    out = {}
    for table in ("steps", "episodes", "maps"):
        frame = getattr(store, table)().collect()
        out[table] = frame.drop([c for c in frame.columns if c in TIMING_COLUMNS]).sort(
            [c for c in ("run_id", "episode", "step", "map", "teacher") if c in frame.columns])
    runs = store.runs().filter(pl.col("status") == "complete")  # results only; attempts are checked apart
    out["runs"] = runs.select("run_id", "status", "episodes", "total_steps", "converged").sort("run_id")
    return out
