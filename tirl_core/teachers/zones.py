"""Where a teacher's erroneous zones lie: a zone config resolved against an environment into a cell
mask (its grid, or one row of states for an env without a grid).

Geometry only (no teacher behaviour): the engine's teacher tables (``teachers.build_teachers``) and
the dashboard's zone editor resolve zones with this one function, so both see the same cells.
"""

from __future__ import annotations

import numpy as np

from tirl_core.env.tabular import TabularEnv
from tirl_core.spec.config import ZoneConfig
from tirl_core.spec.text import ConfigError


def zone_mask(zone: ZoneConfig, env: TabularEnv, where: str = "zone") -> tuple[np.ndarray, dict]:
    """Boolean (rows, cols) cell mask of one zone and its resolved geometry (for logging and drawing)."""
    n_rows, n_cols = env.shape
    n = min(n_rows, n_cols)
    grid = env.grid_name
    mask = np.zeros((n_rows, n_cols), dtype=bool)
    if zone.kind == "states":
        for i, s in enumerate(zone.states):
            if not (isinstance(s, int) and not isinstance(s, bool) and 0 <= s < n_rows * n_cols):
                raise ConfigError(f"{where}.states.{i}={s!r}: a state is an index in 0..{n_rows * n_cols - 1}")
            mask.ravel()[s] = True
        geometry = {"kind": "states", "states": sorted({int(s) for s in zone.states})}
    elif not env.has_grid:
        if zone.kind != "square" or zone.row >= 0 or zone.col >= 0:
            raise ConfigError(f"{where}: {env.name} has no grid: give its zone as kind = 'states' "
                              "(or a square placed on the optimal path, row = col = -1)")
        # A square on the path becomes the states within edge // 2 moves of the path state there.
        path = env.path
        centre = path[min(len(path) - 1, int(round(zone.path_fraction * (len(path) - 1))))][1]
        mask[0] = env.neighbourhood(centre, zone.edge // 2)
        geometry = {"kind": "states", "states": np.flatnonzero(mask[0]).tolist(), "centre": int(centre),
                    "radius": zone.edge // 2}
    elif zone.kind == "square":
        edge = zone.edge
        if edge > n:
            raise ConfigError(f"{where}: edge {edge} is larger than the {grid}")
        row, col = zone.row, zone.col
        if row < 0 or col < 0:
            path = env.path
            pr, pc = path[min(len(path) - 1, int(round(zone.path_fraction * (len(path) - 1))))]
            row = int(np.clip(pr - edge // 2, 0, n_rows - edge)) if zone.row < 0 else row
            col = int(np.clip(pc - edge // 2, 0, n_cols - edge)) if zone.col < 0 else col
        if row + edge > n_rows or col + edge > n_cols:
            raise ConfigError(f"{where}: square at row {row}, col {col} with edge {edge} "
                              f"extends outside the {grid}")
        mask[row:row + edge, col:col + edge] = True
        geometry = {"kind": "square", "row": row, "col": col, "edge": edge}
    elif zone.kind == "diagonal":
        rows, cols = np.indices((n_rows, n_cols))
        diff = cols - rows - zone.offset
        mask = (diff >= -(zone.width // 2)) & (diff < zone.width - zone.width // 2)
        geometry = {"kind": "diagonal", "width": zone.width, "offset": zone.offset}
    else:
        for i, cell in enumerate(zone.cells):
            if not (isinstance(cell, (list, tuple)) and len(cell) == 2
                    and all(isinstance(v, int) for v in cell)):
                raise ConfigError(f"{where}.cells.{i}={cell!r}: a cell is [row, col]")
            r, c = cell
            if not (0 <= r < n_rows and 0 <= c < n_cols):
                raise ConfigError(f"{where}.cells.{i}={cell!r} is outside the {grid}")
            mask[r, c] = True
        geometry = {"kind": "mask", "cells": [list(c) for c in zone.cells]}
    if not (mask & ~env.walls).any():
        raise ConfigError(f"{where}: the zone covers only wall cells (or states the agent never acts in)")
    return mask, geometry
