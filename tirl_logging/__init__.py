"""tirl_logging: records runs (Parquet tables, Rerun recording) and reads them back.

Writers: ``make_run_sink(root)`` (what ``tirl run`` uses) composes a run folder (``RunSink``) with a
``ParquetSink`` and a ``RerunSink``. Readers: ``open_store(root)`` returns a ``Store`` whose
``runs()`` lists every run and whose ``steps()`` / ``episodes()`` / ``maps()`` are polars
LazyFrames over complete runs; ``query.connect(root)`` is DuckDB with ready views (``tirl query``).
Sweeps get ``is_complete_in``, ``run_lock`` (``locks.py``) and ``make_trajectory_sink`` (the
steps runs of one trajectory share: ``trajectories.py``) as callables. Runs and sweeps in flight
publish their progress (``live.py``); ``viewer.py`` starts Rerun viewers bound to 127.0.0.1. Layout
and columns: ``docs/schema.md`` (from ``schema.py``).
"""

from __future__ import annotations

from . import query
from .errors import StoreError
from . import live, viewer
from .live import ProgressWriter, SweepPublisher, new_sweep_id, read_progress, read_sweeps, sweep_counts
from .locks import check_writable, launch_lock, launch_running, run_lock
from .parquet_sink import ParquetSink
from .rerun_sink import RerunSink
from .run_sink import RunSink, make_run_sink
from .schema import SCHEMA_VERSION
from .store import Store, is_complete_in, open_store
from .trajectories import make_trajectory_sink

__all__ = ["SCHEMA_VERSION", "ParquetSink", "ProgressWriter", "RerunSink", "RunSink", "Store", "StoreError",
           "SweepPublisher", "check_writable", "is_complete_in", "launch_lock", "launch_running", "make_run_sink",
           "make_trajectory_sink",
           "new_sweep_id", "open_store", "query", "read_progress", "read_sweeps", "run_lock", "sweep_counts",
           "live", "viewer"]
