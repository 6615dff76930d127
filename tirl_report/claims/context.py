"""The store, its runs and per-run metrics, and the frames several claims (and the figures) share."""

from __future__ import annotations

import numpy as np
import polars as pl

from tirl_core.spec.records import PLACEMENT_EXPERIMENT

from .. import stats
from ..metrics import (ROUTE_SCHEMA, ZONE_FACTS_SCHEMA, MazeCache, RunEnd, episode_table, load_runs, route_rows,
                       run_ends, run_metrics, trajectory_cells, trajectory_summary, zone_facts)

ROUTE_EXPERIMENTS = ("exp1", "exp3", PLACEMENT_EXPERIMENT)   # E3.avoids, its control, the zone placements


class Context:
    def __init__(self, store, metrics: pl.DataFrame | None = None) -> None:
        self.store = store
        self.runs = load_runs(store)
        self.metrics = run_metrics(store, self.runs) if metrics is None else metrics
        self.n_teachers = int(self.runs["n_teachers"].max() or 0) if self.runs.height else 0
        ids = self.runs["run_id"].to_list()
        self.episodes = episode_table(store, ids, 0) if ids else pl.DataFrame()
        self.mazes = MazeCache(store, self.runs)
        self._exp2 = None
        self._ends = None
        self._zone_frames: dict[tuple, tuple[pl.DataFrame, pl.DataFrame]] = {}

    def optimal_moves(self, run_id: str) -> int:
        return len(self.mazes(run_id)["optimal_path"]) - 1

    def length_matrices(self, m: pl.DataFrame, episode_range: tuple[int, int] | None,
                        positive: bool = False) -> dict[float, np.ndarray]:
        """sparsity -> runs x episodes matrix of episode lengths (a run that ended early keeps its last-10
        mean, as in the figures: stats.run_matrix pad='last'); episode_range is [lo, hi)."""
        out = {}
        for s in sorted(m["sparsity"].drop_nulls().unique().to_list()):
            if positive and s <= 0:
                continue
            ids = m.filter(pl.col("sparsity") == s)["run_id"].to_list()
            sub = self.episodes.filter(pl.col("run_id").is_in(ids))
            if sub.height == 0:
                continue
            rng = None if episode_range is None else (episode_range[0], episode_range[1] - 1)
            mat, _, _ = stats.run_matrix(sub, "length", stats.PAD_LAST, 1, rng)
            out[s] = mat
        return out

    def run_ends(self) -> dict[str, RunEnd]:
        """run_id -> how the run ends (``metrics.RunEnd``) for every Exp 1 / Exp 3 run whose teacher
        speaks (sparsity > 0): E3.avoids, its Exp 1 control and the zone placements measure them."""
        if self._ends is None:
            runs = self.runs.filter(pl.col("experiment").is_in(ROUTE_EXPERIMENTS) & (pl.col("n_teachers") > 0)
                                    & (pl.col("sparsity") > 0))
            eps = self.episodes.filter(pl.col("run_id").is_in(runs["run_id"].implode()))
            self._ends = run_ends(self.store, runs, eps, self.mazes)
        return self._ends

    def zone_frames(self, run_ids: list[str], zone: np.ndarray) -> tuple[pl.DataFrame, pl.DataFrame]:
        """(``ROUTE_SCHEMA`` rows, ``ZONE_FACTS_SCHEMA`` rows) of the given runs measured on ``zone``
        (runs without a ``RunEnd``, e.g. sparsity 0, are left out); made once per runs and zone
        (E3.trust, E3.avoids, its strict reading and the placements measure the same groups)."""
        zone = np.asarray(zone, dtype=bool)
        key = (tuple(run_ids), zone.shape, zone.tobytes())
        if key not in self._zone_frames:
            ends = self.run_ends()
            routes, facts = [], []
            for rid in run_ids:
                if rid in ends:
                    routes += route_rows(ends[rid], zone)
                    facts.append(zone_facts(ends[rid], zone))
            self._zone_frames[key] = (pl.DataFrame(routes, schema=ROUTE_SCHEMA),
                                      pl.DataFrame(facts, schema=ZONE_FACTS_SCHEMA))
        return self._zone_frames[key]

    def exp2_trajectories(self) -> pl.DataFrame:
        """Per Exp 2 run, the episodes just before and at its swap and its last one (``which``: before,
        after, last): the trajectory summary (+ traj_all_t0, the mean trust over every trajectory cell)."""
        if self._exp2 is None:
            e2 = self.metrics.filter((pl.col("experiment") == "exp2") & (pl.col("n_teachers") > 0)
                                     & pl.col("swap_episode").is_not_null())
            pairs = pl.concat([
                e2.select("run_id", (pl.col("swap_episode") - 1).cast(pl.Int32).alias("episode"),
                          pl.lit("before").alias("which")),
                e2.select("run_id", pl.col("swap_episode").cast(pl.Int32).alias("episode"),
                          pl.lit("after").alias("which")),
                e2.select("run_id", pl.col("last_episode").cast(pl.Int32).alias("episode"),
                          pl.lit("last").alias("which")),
            ])
            cells = trajectory_cells(self.store, pairs.select("run_id", "episode"), self.n_teachers)
            summ = trajectory_summary(cells, e2.select("run_id", "n_teachers"), self.n_teachers)
            if "trust_t0" in cells.columns:
                allm = cells.group_by("run_id", "episode").agg(pl.col("trust_t0").mean().alias("traj_all_t0"))
            else:
                allm = pl.DataFrame(schema={"run_id": pl.String, "episode": pl.Int32})
            self._exp2 = pairs.join(summ, on=["run_id", "episode"], how="left").join(
                allm, on=["run_id", "episode"], how="left")
        return self._exp2
