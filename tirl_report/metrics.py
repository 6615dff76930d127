"""Per-run metrics read back from the store: one row per complete run with every number the claims use.

Everything comes from ``tirl_logging``'s readers (manifests, episodes, steps, maps, maze documents)
with polars and numpy; the engine is never run. A run's reading label is ``records.variant_of`` of
its reading options; its swap episode (Exp 2) comes from its own stored schedule.
"""

from __future__ import annotations

import json
import re
import zlib
from dataclasses import dataclass

import numpy as np
import polars as pl

import tirl_logging
from tirl_core.spec.config import HUMAN
from tirl_core.spec.records import ACTION_DELTAS, variant_of
from tirl_core.experiments.teacher_suite import PRESET as TEACHERS_SUITE

AREA_EPISODES = 100          # every run has >= 100 episodes (100 successes in a row end training)
EARLY = (0, 10)              # "the beginning of training": episodes [0, 10)
SWAP_WINDOW = 10             # Exp 2: the 10 episodes before the swap and the 10 from it
FINAL_WINDOW = 10            # a run's final level: mean length (and success rate) of its last 10 episodes
FIXED_EPISODES = "fixed_episodes"   # the outcome of a run that plays train.episodes, whatever it learns
NEVER = np.iinfo(np.int32).max      # first-visit episode of a cell never visited


def greedy_actions(values: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """The greedy action along the last axis where one action beats every other by more than ``tol``,
    -1 where the best are tied: H = [0, 0, -1.6, 0] (one disapproval, nothing favoured) has no greedy
    action, although argmax would say the first zero ("up")."""
    top2 = np.sort(values, axis=-1)[..., -2:]
    return np.where(top2[..., 1] - top2[..., 0] > tol, np.argmax(values, axis=-1), -1)


def open_store(store_or_root):
    return store_or_root if hasattr(store_or_root, "episodes") else tirl_logging.open_store(store_or_root)


def swap_episode(runs: pl.DataFrame) -> pl.Expr:
    """Per run, the first episode where a teacher's behaviour changes (a schedule phase starting
    after episode 0, from the run's stored config); null for a run without one."""
    starts = [c for c in runs.columns if re.fullmatch(r"teachers\.\d+\.schedule\.\d+\.start_episode", c)]
    later = [pl.when(pl.col(c) > 0).then(pl.col(c)).cast(pl.Int64) for c in starts]
    return (pl.min_horizontal(later) if later else pl.lit(None, pl.Int64)).alias("swap_episode")


# The runs' order: the claims resample them in this order; the per-run table breaks its ties by run id.
RUN_KEYS = ("experiment", "variant", "sparsity", "seed")
RUN_ORDER = (*RUN_KEYS, "run_id")


def load_runs(store) -> pl.DataFrame:
    """Complete runs, one row each, with ``variant``, the trust threshold ``tthr`` and ``swap_episode``.

    The teachers suite's runs (experiment ``teachers``, its own smaller maze) are not the paper's: a
    store holding both reports each apart (its no-teacher runs would otherwise join the baseline)."""
    runs = store.runs(status="complete")
    if runs.height and "experiment" in runs.columns:
        runs = runs.filter(pl.col("experiment") != TEACHERS_SUITE)
    if runs.height == 0:
        return runs.with_columns(pl.lit(None, pl.String).alias("variant"), pl.lit(None, pl.Float64).alias("tthr"),
                                 pl.lit(None, pl.Int64).alias("swap_episode"))
    tthr = (pl.col("agent.trust_threshold").cast(pl.Float64) if "agent.trust_threshold" in runs.columns
            else pl.lit(0.6))
    return with_variant(runs).with_columns(tthr.alias("tthr"), swap_episode(runs)).sort(*RUN_KEYS, nulls_last=True)


def with_variant(runs: pl.DataFrame) -> pl.DataFrame:
    """``runs`` with ``variant``, the reproduction label of each run's reading (``records.variant_of``),
    made once per distinct reading: a reading option a run does not record (stored before the option
    existed) is the option's default."""
    reading_cols = [c for c in runs.columns if c.startswith("reading_")]
    keys = [*reading_cols, "n_teachers"]
    readings = runs.select(keys).unique(maintain_order=True)
    labels = [variant_of({c.removeprefix("reading_"): row[c] for c in reading_cols if row[c] is not None},
                         int(row["n_teachers"] or 0)) for row in readings.iter_rows(named=True)]
    return runs.join(readings.with_columns(pl.Series("variant", labels, pl.String)), on=keys, how="left",
                     nulls_equal=True, maintain_order="left")


def _maze_key(row: dict) -> str:
    return json.dumps({k: v for k, v in sorted(row.items())
                       if k.startswith("maze.") or (k.startswith("teachers.") and ".zones" in k)}, default=str)


class MazeCache:
    """Maze documents by maze + zone configuration (all runs of a condition share one maze)."""

    def __init__(self, store, runs: pl.DataFrame) -> None:
        self.store, self.docs, self.by_run = store, {}, {}
        cols = [c for c in runs.columns if c.startswith("maze.") or (c.startswith("teachers.") and ".zones" in c)]
        for row in runs.select(["run_id", *cols]).iter_rows(named=True):
            self.by_run[row["run_id"]] = _maze_key(row)

    def __call__(self, run_id: str) -> dict:
        key = self.by_run.get(run_id, run_id)
        if key not in self.docs:
            self.docs[key] = self.store.maze(run_id)
        return self.docs[key]


def episode_table(store, run_ids: list[str], n_teachers: int) -> pl.DataFrame:
    """run_id, episode, length, success (+ map-level zone trust per teacher), sorted."""
    if not run_ids:
        return pl.DataFrame(schema={"run_id": pl.String, "episode": pl.Int32, "length": pl.Int64,
                                    "success": pl.Boolean})
    lf = store.episodes(run_ids, sort=False)
    names = lf.collect_schema().names()
    extra = [c for k in range(n_teachers) for c in (f"trust_in_zone_t{k}", f"trust_out_zone_t{k}") if c in names]
    base = [c for c in ("reached_goal",) if c in names]
    return lf.select("run_id", "episode", "length", "success", *base, *extra).collect().sort("run_id", "episode")


def trajectory_cells(store, pairs: pl.DataFrame, n_teachers: int) -> pl.DataFrame:
    """The cells visited in given episodes: one row per (run_id, episode, state) with the trust in
    each teacher at the cell's *last* visit of the episode (the trust the agent used there, as the
    paper's trajectory maps show it), whether the cell is in each teacher's zone, and the visits.

    ``pairs``: run_id, episode. Reads steps.parquet (only the columns and episodes named)."""
    schema = {"run_id": pl.String, "episode": pl.Int32, "state": pl.Int32, "visits": pl.UInt32}
    if pairs.height == 0:
        return pl.DataFrame(schema=schema)
    pairs = pairs.select(pl.col("run_id").cast(pl.String), pl.col("episode").cast(pl.Int32)).unique()
    n_k = n_teachers
    frames = []
    # One scan per episode value with a literal predicate: Parquet row-group statistics then skip
    # every row group of other episodes (a trapped run has ~200 of them).
    for (episode,), grp in pairs.group_by("episode"):
        lf = store.steps(sorted(grp["run_id"].to_list()), sort=False)
        names = lf.collect_schema().names()
        tcols = [c for k in range(n_k) for c in (f"trust_t{k}", f"in_zone_t{k}") if c in names]
        aggs = [pl.len().alias("visits")]
        for c in tcols:
            aggs.append(pl.col(c).sort_by("step").last().cast(pl.Float64 if c.startswith("trust") else pl.Boolean))
        frames.append(lf.filter(pl.col("episode") == int(episode)).select("run_id", "episode", "step", "state", *tcols)
                      .group_by("run_id", "episode", "state").agg(aggs))
    out = pl.concat(pl.collect_all(frames), how="diagonal_relaxed") if frames else pl.DataFrame(schema=schema)
    return out.sort("run_id", "episode", "state")


def last_policies(store, pairs: pl.DataFrame) -> dict[str, np.ndarray]:
    """run_id -> the actor's policy (n, n, 4) at the end of the given episode (maps.parquet holds
    the values that changed per episode; the store fills them forward, one scan per run)."""
    return {rid: store.policy(rid, int(episode)) for rid, episode in pairs.select("run_id", "episode").iter_rows()}


def greedy_path(policy: np.ndarray, walls: np.ndarray, start, goal, east: np.ndarray | None = None,
                south: np.ndarray | None = None) -> tuple[list, bool]:
    """Cells of the greedy policy's path from ``start``: argmax action per cell (ties: lowest action),
    until the goal, a revisited cell (a loop) or a move into a wall cell or a wall between cells
    (``east``/``south``; the agent stays: a loop too)."""
    n = walls.shape[0]
    east = np.zeros((n, n), dtype=bool) if east is None else east
    south = np.zeros((n, n), dtype=bool) if south is None else south
    cell, seen, path = tuple(int(v) for v in start), set(), []
    goal = tuple(int(v) for v in goal)
    while cell not in seen:
        seen.add(cell)
        path.append(cell)
        if cell == goal:
            return path, True
        dr, dc = ACTION_DELTAS[int(np.argmax(policy[cell[0], cell[1]]))]
        r, c = cell[0] + int(dr), cell[1] + int(dc)
        if not (0 <= r < n and 0 <= c < n) or walls[r, c]:
            break
        crossed = east[r, min(c, cell[1])] if dc else south[min(r, cell[0]), c]
        if crossed:
            break
        cell = (r, c)
    return path, False


def _zone_fraction(cells: list, mask: np.ndarray) -> float:
    return float(np.mean([bool(mask[r, c]) for r, c in cells])) if cells else float("nan")


def episode_measures(eps: pl.DataFrame) -> pl.DataFrame:
    """One row per run of an episode table (run_id, episode, length, success; reached_goal,
    swap_episode and the stored trust_in_zone_t{k} / trust_out_zone_t{k} when present): every
    per-run number computed from the episodes alone (the registry's ``EPISODES_SOURCE`` metrics)."""
    swap = pl.col("swap_episode") if "swap_episode" in eps.columns else pl.lit(None, pl.Int64)
    reached = "reached_goal" if "reached_goal" in eps.columns else "success"
    by_episode = pl.col("episode")
    return eps.group_by("run_id").agg(
        pl.col("length").sum().alias("total_steps_episodes"),
        pl.len().alias("n_episodes"),
        by_episode.max().alias("last_episode"),
        (~pl.col("reached_goal")).sum().cast(pl.Int64).alias("cut_episodes") if "reached_goal" in eps.columns
        else pl.lit(None, pl.Int64).alias("cut_episodes"),
        pl.col(reached).sort_by(by_episode).last().alias("last_reached"),
        pl.col("length").sort_by(by_episode).last().alias("last_length"),
        pl.col("length").filter(by_episode < AREA_EPISODES).sum().alias("area100"),
        pl.col("length").filter(by_episode.is_between(EARLY[0], EARLY[1] - 1)).mean().alias("early10"),
        pl.col("length").sort_by(by_episode).tail(FINAL_WINDOW).mean().alias("final10"),
        pl.col("success").cast(pl.Float64).sort_by(by_episode).tail(FINAL_WINDOW).mean().alias("final_success"),
        pl.col("length").filter(by_episode.is_between(swap - SWAP_WINDOW, swap - 1)).mean().alias("pre"),
        pl.col("length").filter(by_episode.is_between(swap, swap + SWAP_WINDOW - 1)).mean().alias("post"),
        *[pl.col(c).sort_by(by_episode).last().alias(c.replace("trust_", "map_").replace("_zone", ""))
          for c in eps.columns if c.startswith("trust_")],
    ).with_columns((pl.col("post") / pl.col("pre")).log10().alias("drop"))


def episodes_to_convergence(runs: pl.DataFrame) -> pl.Expr:
    """The episodes a run played until its success streak ended training; null for a run that did
    not converge or that played a fixed number of episodes (its length is the config's, not a
    result: ``registry`` says "fixed N episodes")."""
    fixed = pl.col("outcome") == FIXED_EPISODES if "outcome" in runs.columns else pl.lit(False)
    return (pl.when(pl.col("converged").fill_null(False) & ~fixed.fill_null(False)).then(pl.col("n_episodes"))
            .cast(pl.Int64).alias("episodes_to_converge"))


STOPPED = "stopped"           # the outcome of a run a person stopped (a teaching session)


def stopped_by_person(runs: pl.DataFrame) -> pl.Expr:
    """A person stopped the run (a teaching session's outcome): its last episode ended where they
    stopped, not at the step limit. ``runs``: person, outcome, last_reached."""
    return (pl.col("person").fill_null(False) & (pl.col("outcome") == STOPPED)
            & ~pl.col("last_reached").fill_null(True)).alias("stopped_by_person")


def run_metrics(store, runs: pl.DataFrame | None = None, *, greedy: bool = True) -> pl.DataFrame:
    """One row per complete run: every per-run number of the metric registry (``tirl_report.registry``
    names, defines and labels each column) and the key columns.

    From the episodes (``episode_measures``): total_steps (sum of episode lengths), n_episodes,
    episodes_to_converge, area100, early10, final10, final_success, cut_episodes, pre / post (mean
    length over the SWAP_WINDOW episodes before / from the run's ``swap_episode``, e.g. [110, 120) /
    [120, 130) in Exp 2; null without a swap), drop (log10(post / pre)), map_in_t{k} / map_out_t{k}
    (the stored trust map means over every free cell in / out of k's zone at the last episode); on
    the last episode's trajectory (``trajectory_summary``): traj_cells, traj_zone_frac, traj_own_t{k},
    traj_out_t{k}, traj_other_t{k}, traj_free_t{k}; over the visited cells of the last trust map
    (``visited_trust``): map_visited_in_t{k} / map_visited_out_t{k}; opt_zone_frac; for Exp 3 (and
    its zone placements) with ``greedy``: greedy_zone_frac, greedy_reaches_goal, greedy_cells (the
    greedy policy of the last episode's actor, ``greedy_path``), ``avoidance_facts`` (detour_cost,
    v_zone, v_same_distance) and early_zone_steps."""
    runs = load_runs(store) if runs is None else runs
    if runs.height == 0:
        return pl.DataFrame()
    n_k = int(runs["n_teachers"].max() or 0)
    ids = runs["run_id"].to_list()
    eps = episode_table(store, ids, n_k).join(runs.select("run_id", "swap_episode"), on="run_id", how="left")
    per_run = episode_measures(eps)
    facts = [c for c in ("run_id", "variant", "experiment", "sparsity", "seed", "n_teachers", "tthr", "converged",
                         "outcome", "total_steps", "wall_time_s", "swap_episode") if c in runs.columns]
    person = pl.any_horizontal([pl.col(c) == HUMAN for c in runs.columns if re.fullmatch(r"teachers\.\d+\.kind", c)]
                               or [pl.lit(False)]).fill_null(False).alias("person")
    out = runs.select(*facts, person).join(per_run, on="run_id", how="left")
    out = out.with_columns(episodes_to_convergence(out), stopped_by_person(out))
    # the episode a person stopped is not cut at the step limit
    out = out.with_columns(pl.when(pl.col("stopped_by_person")).then(pl.col("cut_episodes") - 1)
                           .otherwise(pl.col("cut_episodes")).alias("cut_episodes"))

    # the last episode's trajectory, per teacher
    mazes = MazeCache(store, runs)
    taught = out.filter(pl.col("n_teachers") > 0)
    cells = trajectory_cells(store, taught.select("run_id", pl.col("last_episode").alias("episode")), n_k)
    traj = trajectory_summary(cells, taught.select("run_id", "n_teachers"), n_k)
    out = out.join(traj, on="run_id", how="left")
    out = out.join(visited_trust(store, taught.select("run_id", "n_teachers"), mazes, n_k), on="run_id", how="left")
    opt = {rid: _opt_fraction(mazes(rid)) for rid in taught["run_id"].to_list()}
    out = out.with_columns(pl.col("run_id").replace_strict(opt, default=None, return_dtype=pl.Float64)
                           .alias("opt_zone_frac"))
    if greedy:
        rows = []
        e3 = taught.filter(pl.col("experiment").str.starts_with("exp3")).select(
            "run_id", pl.col("last_episode").alias("episode"))
        policies = last_policies(store, e3)
        for rid, last in e3.iter_rows():
            doc = mazes(rid)
            policy = policies.get(rid)
            if policy is None:
                policy = store.policy(rid, int(last))
            path, reached = greedy_path(policy, doc["walls"], doc["start"], doc["goal"], doc["east"], doc["south"])
            mask = doc["teachers"][0]["zone_mask"] if doc["teachers"] else np.zeros_like(doc["walls"])
            rows.append({"run_id": rid, "greedy_zone_frac": _zone_fraction(path, mask),
                         "greedy_reaches_goal": reached, "greedy_cells": len(path),
                         **avoidance_facts(store, rid, int(last), doc, mask)})
        greedy_df = pl.DataFrame(rows, schema={"run_id": pl.String, "greedy_zone_frac": pl.Float64,
                                               "greedy_reaches_goal": pl.Boolean, "greedy_cells": pl.Int64,
                                               **AVOIDANCE_SCHEMA})
        out = out.join(greedy_df, on="run_id", how="left").join(
            early_zone_steps(store, e3["run_id"].to_list()), on="run_id", how="left")
    return out.sort(*RUN_ORDER, nulls_last=True)


AVOIDANCE_SCHEMA = {"detour_cost": pl.Int64, "v_zone": pl.Float64, "v_same_distance": pl.Float64}
EARLY_EPISODES = 10          # "how long the agent was held in the zone early on": episodes 0-9


def avoidance_facts(store, run_id: str, episode: int, doc: dict, mask: np.ndarray) -> dict:
    """Why a final policy does or does not avoid teacher 0's zone (E3.avoids): the detour that avoids
    the zone (maze.json's zone report) and the critic's V at the end over the zone's cells against V
    over the cells outside it at the same distance to the goal.

    The V comparison is confounded by visits (both groups are mostly cells the agent rarely visits,
    whose V stays near its start value): the report measures the critic with ``zone_facts`` on the
    zone's optimal-path cells against a control instead; v_zone / v_same_distance stay in
    run_metrics.csv only."""
    from tirl_core.env.maze import Maze
    report = (doc["teachers"][0].get("zone_report") or {}) if doc["teachers"] else {}
    facts = {"detour_cost": report.get("detour_cost"), "v_zone": None, "v_same_distance": None}
    if not mask.any():
        return facts
    maze = Maze(doc["walls"], tuple(doc["start"]), tuple(doc["goal"]), doc["east"], doc["south"])
    dist, v = maze.distance, store.v_map(run_id, episode)
    outside = ~mask & ~doc["walls"]
    zone_v, same_v = [], []
    for d in np.unique(dist[mask & (dist >= 0)]):
        peers = outside & (dist == d)
        if peers.any():
            zone_v.append(v[mask & (dist == d)].mean())
            same_v.append(v[peers].mean())
    if zone_v:
        facts.update(v_zone=float(np.mean(zone_v)), v_same_distance=float(np.mean(same_v)))
    return facts


def early_zone_steps(store, run_ids: list[str]) -> pl.DataFrame:
    """Steps the agent spent inside teacher 0's zone during its first EARLY_EPISODES episodes."""
    schema = {"run_id": pl.String, "early_zone_steps": pl.Int64}
    if not run_ids:
        return pl.DataFrame(schema=schema)
    return (store.steps(sorted(run_ids), sort=False).filter(pl.col("episode") < EARLY_EPISODES)
            .group_by("run_id").agg(pl.col("in_zone_t0").cast(pl.Int64).sum().alias("early_zone_steps"))
            .collect().cast(schema))


def first_visits(episode_of_step: np.ndarray, state_of_step: np.ndarray, n_cells: int) -> np.ndarray:
    """(n_cells,) int32: the first episode each cell was the state of a step in, NEVER for cells never
    visited (the Trust view hatches them: they still hold the initial trust)."""
    first = np.full(n_cells, NEVER, dtype=np.int64)
    np.minimum.at(first, np.asarray(state_of_step, dtype=np.int64), np.asarray(episode_of_step, dtype=np.int64))
    return first.astype(np.int32)


def visited_means(maps: np.ndarray, episodes: np.ndarray, first: np.ndarray, mask: np.ndarray,
                  free: np.ndarray) -> np.ndarray:
    """Per map, the mean over the cells of ``mask`` (and free) visited at or before its episode; NaN
    when none was. The stored trust_in_zone averages every zone cell, visited or not, which reads
    high while the visited zone cells are red."""
    cells = (np.asarray(mask, dtype=bool) & np.asarray(free, dtype=bool)).ravel()
    if not cells.any():
        return np.full(len(episodes), np.nan)
    seen = first[cells][None, :] <= np.asarray(episodes)[:, None]          # (E, cells)
    vals = np.asarray(maps, dtype=np.float64).reshape(len(maps), -1)[:, cells]
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.where(seen & ~np.isnan(vals), vals, 0.0).sum(axis=1)
        count = (seen & ~np.isnan(vals)).sum(axis=1)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def zone_of(doc: dict, teacher: int) -> np.ndarray:
    """Teacher ``teacher``'s zone cells in a maze document (``Store.maze``), (rows, cols) bool."""
    shape = np.asarray(doc["walls"]).shape
    teachers = doc.get("teachers", [])
    if teacher < len(teachers) and teachers[teacher].get("zone_mask") is not None:
        return np.asarray(teachers[teacher]["zone_mask"], dtype=bool).reshape(shape)
    return np.zeros(shape, dtype=bool)


VISITED_BATCH = 64   # runs whose steps are decoded at once (polars reads the files of a batch in parallel)


def visited_states(store, run_ids: list[str]) -> dict[str, np.ndarray]:
    """Per run, the states its steps were taken from (each state it visited), sorted: each run's
    ``state`` column marked in a mask. (A unique over all runs' (run_id, state) pairs hashed every
    step: 17 s of the full grid's 0.95 G steps, against 9 s.)"""
    out = {}
    for start in range(0, len(run_ids), VISITED_BATCH):
        batch = run_ids[start:start + VISITED_BATCH]
        frames = pl.collect_all([store.steps([rid], sort=False).select("state") for rid in batch])
        for rid, frame in zip(batch, frames):
            states = frame["state"].to_numpy()
            if len(states):
                mask = np.zeros(int(states.max()) + 1, dtype=bool)
                mask[states] = True
                out[rid] = np.flatnonzero(mask)
    return out


def visited_trust(store, taught: pl.DataFrame, mazes, n_teachers: int) -> pl.DataFrame:
    """Per taught run (run_id, n_teachers): map_visited_in_t{k} / map_visited_out_t{k}, the mean of
    the last stored trust map in teacher k over the free cells in / out of k's zone that the agent
    visited at least once (``visited_means`` at the last map: the Trust view's sparkline at its end).
    One scan of the trust maps' change rows and one of the steps' states for all the runs."""
    cols = [f"map_visited_{w}_t{k}" for k in range(n_teachers) for w in ("in", "out")]
    schema = {"run_id": pl.String, **{c: pl.Float64 for c in cols}}
    if taught.height == 0:
        return pl.DataFrame(schema=schema)
    ids = taught["run_id"].to_list()
    last = (store.maps(ids, sort=False).filter(pl.col("map") == "trust")
            .group_by("run_id", "teacher", "cell")
            .agg(pl.col("value").sort_by("episode").last()).collect())
    seen_of = visited_states(store, ids)
    maps_of = last.partition_by("run_id", "teacher", as_dict=True)
    rows = []
    for rid, n_k in taught.iter_rows():
        doc, row = mazes(rid), {"run_id": rid}
        walls = np.asarray(doc["walls"], dtype=bool)
        first = np.full(walls.size, NEVER, dtype=np.int32)
        states = seen_of.get(rid)
        if states is not None:
            first[states] = 0
        for k in range(int(n_k or 0)):
            part = maps_of.get((rid, k))
            if part is None:
                continue
            tmap = np.full(walls.size, np.nan)
            tmap[part["cell"].to_numpy()] = part["value"].to_numpy()
            tmap[walls.ravel()] = np.nan
            zone = zone_of(doc, k)
            at = np.array([1])           # one map, taken after every visit
            inside = visited_means(tmap[None], at, first, zone, ~walls)[0] if zone.any() else np.nan
            row[f"map_visited_in_t{k}"] = float(inside)
            row[f"map_visited_out_t{k}"] = float(visited_means(tmap[None], at, first, ~zone, ~walls)[0])
        rows.append(row)
    return pl.DataFrame(rows, schema=schema).with_columns(pl.col(c).fill_nan(None) for c in cols)


def _opt_fraction(doc: dict) -> float:
    if not doc["teachers"]:
        return float("nan")
    return _zone_fraction(list(doc["optimal_path"]), doc["teachers"][0]["zone_mask"])


def trajectory_summary(cells: pl.DataFrame, runs: pl.DataFrame, n_teachers: int) -> pl.DataFrame:
    """Per (run_id[, episode]) from ``trajectory_cells``: traj_cells, traj_zone_frac and per teacher k
    traj_own_t{k}, traj_out_t{k}, traj_other_t{k}, traj_free_t{k} (see ``run_metrics``)."""
    keys = [c for c in ("run_id", "episode") if c in cells.columns]
    if cells.height == 0:
        return pl.DataFrame(schema={"run_id": pl.String})
    zone_cols = [f"in_zone_t{k}" for k in range(n_teachers) if f"in_zone_t{k}" in cells.columns]
    cells = cells.with_columns([pl.col(c).fill_null(False) for c in zone_cols])
    any_zone = pl.any_horizontal(zone_cols) if zone_cols else pl.lit(False)
    aggs = [pl.len().alias("traj_cells")]
    if "in_zone_t0" in cells.columns:
        aggs.append(pl.col("in_zone_t0").cast(pl.Float64).mean().alias("traj_zone_frac"))
    for k in range(n_teachers):
        t, z = f"trust_t{k}", f"in_zone_t{k}"
        if t not in cells.columns:
            continue
        others = [c for c in zone_cols if c != z]
        in_other = (pl.any_horizontal(others) & ~pl.col(z)) if others else pl.lit(False)
        aggs += [pl.col(t).filter(pl.col(z)).mean().alias(f"traj_own_t{k}"),
                 pl.col(t).filter(~pl.col(z)).mean().alias(f"traj_out_t{k}"),
                 pl.col(t).filter(in_other).mean().alias(f"traj_other_t{k}"),
                 pl.col(t).filter(~any_zone).mean().alias(f"traj_free_t{k}"),
                 pl.col(z).sum().cast(pl.Int64).alias(f"traj_own_cells_t{k}"),
                 in_other.sum().cast(pl.Int64).alias(f"traj_other_cells_t{k}")]
    out = cells.group_by(keys).agg(aggs)
    # The table has a column per teacher of its widest run: a run without teacher k has no zone k, so
    # its counts there are null, not 0 (as its trust there), whatever else the table holds.
    out = out.join(runs.select("run_id", pl.col("n_teachers").alias("_own")), on="run_id", how="left")
    out = out.with_columns(pl.when(pl.col("_own") > k).then(pl.col(c)).alias(c) for k in range(n_teachers)
                           for c in (f"traj_own_cells_t{k}", f"traj_other_cells_t{k}") if c in out.columns)
    return out.drop("_own").sort(keys)


# ----------------------------------------------------------------------------- E3.avoids: a run's routes on a zone
#
# "The agent's policy avoided the teacher's erroneous zone (and is therefore not optimal)": measured on
# the routes a run takes at its end, on a zone that need not be the run's own: an Exp 1 run (an expert
# teacher) is measured on the Exp 3 zone of the same maze, the control. A route is the cells the agent
# occupies from the start to the goal, the goal included; a route that does not reach the goal avoids
# nothing and is only counted as tried.

GREEDY = "final actor, greedy"                  # the argmax route of the last episode's actor (greedy_path)
LAST_EPISODE = "last episode"                   # the last episode's trajectory, teacher present (Fig 6)
STREAK = "last success streak"                  # every episode of the successes that end training
ROLLOUT = "final actor, stochastic rollouts"    # teacher-free episodes drawn from the final actor's pi
ROUTE_SOURCES = (GREEDY, LAST_EPISODE, STREAK, ROLLOUT)
ROLLOUTS = 20                # teacher-free stochastic rollouts of the final actor per run
ROLLOUT_SEED = 20240         # the rollouts' generator: seeded per run from this and the run id
ROUTE_SCHEMA = {"run_id": pl.String, "source": pl.String, "routes": pl.Int64, "reached": pl.Float64,
                "zone_share": pl.Float64, "zone_route_share": pl.Float64, "moves": pl.Float64}
ZONE_FACTS_SCHEMA = {"run_id": pl.String, "v_zone_route": pl.Float64, "v_before_zone": pl.Float64,
                     "trust_route_in": pl.Float64, "trust_route_out": pl.Float64}


def zone_route(optimal_path: list, zone: np.ndarray) -> np.ndarray:
    """(n, n) bool: the optimal path's cells inside the zone (the stretch of the best route on which
    the erroneous teacher misleads)."""
    out = np.zeros(np.shape(zone), dtype=bool)
    for r, c in optimal_path:
        out[r, c] = bool(zone[r, c])
    return out


def cells_before_zone(optimal_path: list, zone: np.ndarray) -> list:
    """The optimal path's cells just before it first enters the zone, as many as it has inside the
    zone (fewer if it enters sooner): each is farther from the goal than the zone's path cells, so a
    critic that has learned the maze values them *below* those (the control), a critic that holds the
    zone low values them above (the paper's dip)."""
    inside = [i for i, (r, c) in enumerate(optimal_path) if zone[r, c]]
    if not inside:
        return []
    first = inside[0]
    return list(optimal_path[max(0, first - len(inside)):first])


def route_measures(states: np.ndarray, zone: np.ndarray, route: np.ndarray) -> tuple[float, float]:
    """(zone share, zone-route share) of one route given as the states it visits (repeats allowed):
    the fraction of its distinct cells inside the zone, and the fraction of the zone's optimal-path
    cells (``zone_route``) it visits."""
    z, r = np.asarray(zone, dtype=bool).ravel(), np.asarray(route, dtype=bool).ravel()
    seen = np.zeros(z.size, dtype=bool)   # its distinct cells (np.unique sorted each route: 60 % of route_rows)
    seen[np.asarray(states, dtype=np.int64)] = True
    n_cells, n_route = int(np.count_nonzero(seen)), int(r.sum())
    return (int(np.count_nonzero(seen & z)) / n_cells if n_cells else float("nan"),
            int(np.count_nonzero(seen & r)) / n_route if n_route else float("nan"))


def policy_rollouts(policy: np.ndarray, nxt: np.ndarray, start: int, goal: int, n: int, max_steps: int,
                    rng: np.random.Generator) -> list[tuple[np.ndarray, int]]:
    """``n`` teacher-free episodes of a stored actor: from ``start`` an action drawn from pi(.|s)
    (``policy``: (S, 4) probabilities, as the kernel draws it) and the maze's move (``nxt``: (S, 4)),
    until the goal or ``max_steps`` moves. Returns (visited states, moves) of the rollouts that
    reached the goal."""
    cum = np.cumsum(np.asarray(policy, dtype=np.float64), axis=1)
    cum /= cum[:, -1:]
    state = np.full(n, start, dtype=np.int64)
    visited = np.zeros((n, len(nxt)), dtype=bool)
    visited[:, start] = True
    moves = np.zeros(n, dtype=np.int64)
    active = state != goal
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        action = np.minimum((rng.random(len(idx))[:, None] >= cum[state[idx]]).sum(axis=1), nxt.shape[1] - 1)
        state[idx] = nxt[state[idx], action]
        visited[idx, state[idx]] = True
        moves[idx] += 1
        active[idx] = state[idx] != goal
    return [(np.flatnonzero(visited[i]), int(moves[i])) for i in np.flatnonzero(state == goal)]


def last_streak_start(success: np.ndarray) -> int | None:
    """Position of the first episode of the successes that end the run; None when the last failed."""
    success = np.asarray(success, dtype=bool)
    if not len(success) or not success[-1]:
        return None
    failed = np.flatnonzero(~success)
    return int(failed[-1] + 1) if len(failed) else 0


@dataclass
class RunEnd:
    """What a run ends with, to measure on any zone of its maze (``route_rows``, ``zone_facts``):
    per source the routes that reached the goal (visited states, moves) and how many were tried, the
    greedy path (reached or not), and the critic V and trust in teacher 0 at the end of its last
    episode ((n, n); trust None without a teacher)."""

    run_id: str
    routes: dict
    tried: dict
    greedy: list
    greedy_reached: bool
    v: np.ndarray
    trust: np.ndarray | None
    optimal_path: list


def run_end(store, run_id: str, episodes: pl.DataFrame, doc: dict) -> RunEnd:
    """``RunEnd`` of one run from the store. ``episodes``: its episode, success (and reached_goal)
    rows sorted by episode; ``doc``: its maze document (``Store.maze``)."""
    from tirl_core.env.maze import Maze
    maze = Maze(doc["walls"], tuple(doc["start"]), tuple(doc["goal"]), doc["east"], doc["south"])
    n = maze.size
    last = int(episodes["episode"][-1])
    policy = store.policy(run_id, last)
    path, reached = greedy_path(policy, doc["walls"], doc["start"], doc["goal"], doc["east"], doc["south"])
    routes = {GREEDY: [(np.array([maze.state(r, c) for r, c in path]), len(path) - 1)] if reached else []}
    tried = {GREEDY: 1}

    start = last_streak_start(episodes["success"].to_numpy())
    first = last if start is None else int(episodes["episode"][start])
    steps = (store.steps([run_id], sort=False).filter(pl.col("episode") >= first)
             .select("episode", "step", "state", "next_state").collect().sort("episode", "step"))
    ep, here, there = (steps[c].to_numpy() for c in ("episode", "state", "next_state"))
    cuts = np.flatnonzero(np.diff(ep)) + 1                       # where each episode's steps begin
    trajectories = {int(ep[a]): (np.append(here[a:b], there[b - 1]), int(b - a))
                    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(ep)]) if b > a}
    last_reached = bool(episodes["reached_goal" if "reached_goal" in episodes.columns else "success"][-1])
    routes[LAST_EPISODE] = [trajectories[last]] if last_reached and last in trajectories else []
    tried[LAST_EPISODE] = 1
    streak = [] if start is None else [int(e) for e in episodes["episode"][start:].to_list()]
    routes[STREAK] = [trajectories[e] for e in streak if e in trajectories]
    tried[STREAK] = len(streak)

    rng = np.random.default_rng([ROLLOUT_SEED, zlib.crc32(run_id.encode())])
    routes[ROLLOUT] = policy_rollouts(policy.reshape(n * n, -1), maze.transitions(), maze.start_state,
                                      maze.goal_state, ROLLOUTS, n * n, rng)
    tried[ROLLOUT] = ROLLOUTS
    trust = store.trust_map(run_id, last, 0).astype(np.float64) if doc["teachers"] else None
    return RunEnd(run_id, routes, tried, path, reached, store.v_map(run_id, last).astype(np.float64), trust,
                  [(int(r), int(c)) for r, c in doc["optimal_path"]])


def run_ends(store, runs: pl.DataFrame, episodes: pl.DataFrame, mazes) -> dict[str, RunEnd]:
    """run_id -> ``RunEnd`` for every run of ``runs`` (``episodes``: ``episode_table`` rows covering
    them; ``mazes``: run_id -> maze document, e.g. a ``MazeCache``)."""
    parts = episodes.partition_by("run_id", as_dict=True)
    out = {}
    with store.listed_once():        # a few map reads per run: list the store's folders once
        for rid in runs["run_id"].to_list():
            eps = parts.get((rid,))
            if eps is not None and eps.height:
                out[rid] = run_end(store, rid, eps.sort("episode"), mazes(rid))
    return out


def route_rows(end: RunEnd, zone: np.ndarray) -> list[dict]:
    """``ROUTE_SCHEMA`` rows of one run on ``zone``, one per source: the means over the routes that
    reached the goal of their zone share, zone-route share and moves, and the share that reached it."""
    zone = np.asarray(zone, dtype=bool)
    route = zone_route(end.optimal_path, zone)
    rows = []
    for source in ROUTE_SOURCES:
        done = end.routes.get(source, [])
        m = np.array([(*route_measures(states, zone, route), moves) for states, moves in done], dtype=float)
        mean = m.mean(axis=0) if len(m) else np.full(3, np.nan)
        tried = end.tried.get(source, 0)
        rows.append({"run_id": end.run_id, "source": source, "routes": tried,
                     "reached": len(done) / tried if tried else float("nan"),
                     "zone_share": mean[0], "zone_route_share": mean[1], "moves": mean[2]})
    return rows


def zone_facts(end: RunEnd, zone: np.ndarray) -> dict:
    """The ``ZONE_FACTS_SCHEMA`` row of one run on ``zone``: the critic's V at the end on the zone's
    optimal-path cells and on the path cells just before the zone (``cells_before_zone``), and the
    final trust in teacher 0 on the final greedy path's cells inside and outside the zone (paths
    that reach the goal)."""
    zone = np.asarray(zone, dtype=bool)
    route = zone_route(end.optimal_path, zone)
    before = cells_before_zone(end.optimal_path, zone)
    facts = {"run_id": end.run_id, "v_zone_route": float(end.v[route].mean()) if route.any() else None,
             "v_before_zone": float(np.mean([end.v[rc] for rc in before])) if before else None,
             "trust_route_in": None, "trust_route_out": None}
    if end.trust is not None and end.greedy_reached:
        on = np.array([zone[rc] for rc in end.greedy], dtype=bool)
        values = np.array([end.trust[rc] for rc in end.greedy])
        facts.update(trust_route_in=float(values[on].mean()) if on.any() else None,
                     trust_route_out=float(values[~on].mean()) if (~on).any() else None)
    return facts
