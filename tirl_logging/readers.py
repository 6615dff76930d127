"""Helpers of the store's readers: the flattened config of a manifest, a map's change rows made dense
again, a running run's progress columns. Pure functions of what the store holds (``store.Store``
calls them)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from . import layout as L


def flatten_config(data: Any, prefix: str = "") -> dict:
    """{'maze': {'size': 12}, 'teachers': [{'name': 'a'}]} -> {'maze.size': 12, 'teachers.0.name': 'a'}.

    Lists of tables are flattened by index; other lists become JSON text (filterable as strings).
    """
    out: dict = {}
    if isinstance(data, dict):
        for key, value in data.items():
            out.update(flatten_config(value, f"{prefix}{key}."))
    elif isinstance(data, list) and data and all(isinstance(v, dict) for v in data):
        for i, value in enumerate(data):
            out.update(flatten_config(value, f"{prefix}{i}."))
    elif isinstance(data, list):
        out[prefix[:-1]] = json.dumps(data)
    else:
        out[prefix[:-1]] = data
    return out


def fill_forward(df: pl.DataFrame, shape: tuple[int, int], width: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense tables from one map's change rows (sorted by episode): (episodes it was taken at, (E, rows,
    cols) or (E, rows, cols, width) float32). A map was taken at the episodes with a cell-0 row; the
    first of them holds every value."""
    total = shape[0] * shape[1] * width
    episode = df["episode"].to_numpy()
    pos = df["cell"].to_numpy().astype(np.int64) * width
    if width > 1:
        pos += df["action"].fill_null(0).to_numpy()
    values = df["value"].to_numpy().astype(np.float32)
    taken = np.unique(episode[pos == 0])
    if not len(taken) or np.unique(pos[episode == taken[0]]).size != total or pos.min() < 0 or pos.max() >= total:
        raise ValueError(f"the map rows do not hold {total} values at their first episode")
    bounds = np.searchsorted(episode, taken, side="left")
    ends = np.append(bounds[1:], len(episode))
    frames = np.empty((len(taken), total), np.float32)
    current = np.zeros(total, np.float32)
    for i, (a, b) in enumerate(zip(bounds, ends)):
        current[pos[a:b]] = values[a:b]
        frames[i] = current
    return taken, frames.reshape((len(taken), *shape) + ((width,) if width > 1 else ()))


def progress_columns(root: Path, run_dir: Path) -> dict:
    """A running run's episodes, steps and wall time so far, from its progress file (empty if none)."""
    from .live import read_progress
    doc = read_progress(root, run_dir)
    return {} if doc is None else {c: doc.get(c) for c in ("episodes", "total_steps", "wall_time_s")}


def is_regular_file(path: Path) -> bool:
    """A regular file at ``path`` itself (a symlink is not followed)."""
    try:
        return os.lstat(path).st_mode & 0o170000 == 0o100000
    except OSError:
        return False


def why_not_result(manifest: dict, error: str | None) -> str | None:
    """Why a run is not a plain result, on one capped line: the failure, the check that failed, or
    what diverged."""
    text = manifest.get("error") or error or (f"diverged: {manifest['diverged']}" if manifest.get("diverged") else None)
    return None if text is None else L.one_line(text)
