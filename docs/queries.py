"""Questions a researcher asks of a run store, answered in polars over tirl_logging's readers.

    python docs/queries.py --runs runs/            # every question
    python docs/queries.py --runs runs/ --only 3   # one of them

Each ``q*`` function takes a ``tirl_logging.Store`` and returns a polars DataFrame. Scans are lazy:
filters and column selections reach the Parquet reader, so a question about one experiment reads
only the columns it names. The tests run every question against a store made by real runs.

Every question answers for the paper reading (``variant == "paper"``, ``tirl_logging.labels``; and
the no-teacher baseline where it takes part), as docs/queries.sql does: a store of ``tirl
reproduce`` holds eleven readings at the same sparsities and seeds, which must not be pooled.
A raw glob works too, for readers without tirl_logging (runs with fewer teachers lack the later
``_t{k}`` columns, hence ``missing_columns``)::

    pl.scan_parquet("runs/*/*/episodes.parquet", missing_columns="insert", extra_columns="ignore")

(the first file sets the schema there; ``Store.episodes()`` builds the union of all of them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import tirl_logging  # noqa: E402
from tirl_logging.labels import with_labels  # noqa: E402
from tirl_core.experiments.reproduce import PAPER_PRESETS  # noqa: E402
from tirl_core.spec.records import NO_TEACHER, PAPER  # noqa: E402


def _runs(store, variants=(PAPER,), **filters) -> pl.DataFrame:
    """Complete runs of the given readings (``Store.runs`` filters, ``variant`` added)."""
    runs = with_labels(store.runs(status="complete", **filters))
    return runs.filter(pl.col("variant").is_in(list(variants)))


def _ids(store, **filters) -> list[str]:
    return _runs(store, **filters)["run_id"].to_list()


def _teachers(runs: pl.DataFrame) -> int:
    return int(runs["n_teachers"].max() or 0) if runs.height else 0


def q1_exp2_length_after_the_swap(store, first: int = 120, last: int = 140) -> pl.DataFrame:
    """Exp 2 (paper reading): mean episode length per sparsity over episodes 120-140 (the teacher
    turns erroneous at 120), with the spread over seeds."""
    return (store.episodes(_ids(store, experiment="exp2"), sort=False)
            .filter(pl.col("episode").is_between(first, last))
            .group_by("sparsity", "seed").agg(pl.col("length").mean().alias("mean_length"))
            .group_by("sparsity").agg(pl.len().alias("seeds"), pl.col("mean_length").mean().alias("mean_length"),
                                      pl.col("mean_length").std().alias("sd_over_seeds"))
            .sort("sparsity").collect())


def q2_followed_inside_vs_outside_the_zone(store) -> pl.DataFrame:
    """Fraction of instructions followed inside vs outside each teacher's zone, per experiment and
    teacher (paper reading; sums over all episodes of all seeds)."""
    runs = _runs(store)
    parts = []
    for k in range(_teachers(runs)):
        parts.append(store.episodes(runs["run_id"].to_list(), sort=False)
                     .filter(pl.col(f"instructions_t{k}").is_not_null())
                     .group_by("experiment").agg(
                         pl.lit(k).alias("teacher"),
                         (pl.col(f"followed_in_zone_t{k}").sum() / pl.col(f"instructions_in_zone_t{k}").sum())
                         .alias("followed_in_zone"),
                         (pl.col(f"followed_out_zone_t{k}").sum() / pl.col(f"instructions_out_zone_t{k}").sum())
                         .alias("followed_out_zone"),
                         pl.col(f"instructions_in_zone_t{k}").sum().alias("instructions_in_zone")))
    if not parts:
        return pl.DataFrame()
    return pl.concat(pl.collect_all(parts)).sort("experiment", "teacher")


def q3_trust_in_zone_at_the_last_episode(store, experiment: str = "exp3") -> pl.DataFrame:
    """Trust inside the zone at the last episode, per seed (paper reading; mean over the zone's free
    cells)."""
    return (store.episodes(_ids(store, experiment=experiment), sort=False)
            .group_by("run_id").agg(pl.all().sort_by("episode").last())
            .select("seed", "sparsity", "episode", "trust_in_zone_t0", "trust_out_zone_t0")
            .sort("sparsity", "seed").collect())


def q4_total_steps_per_condition(store) -> pl.DataFrame:
    """Total steps and episodes to the end of training per experiment and sparsity (paper reading and
    the no-teacher baseline; mean and sd over seeds): with an expert at sparsity >= 0.3 training ends
    at the minimum number of episodes, so the step count is the fairer comparison."""
    return (_runs(store, (PAPER, NO_TEACHER))
            .group_by("experiment", "sparsity").agg(
                pl.len().alias("seeds"), pl.col("total_steps").mean().alias("mean_total_steps"),
                pl.col("total_steps").std().alias("sd_total_steps"), pl.col("episodes").mean().alias("mean_episodes"),
                pl.col("converged").mean().alias("converged_fraction"))
            .sort("experiment", "sparsity", nulls_last=True))


def q5_exp2_trust_drop_after_the_swap(store, swap: int = 120) -> pl.DataFrame:
    """Exp 2 (paper reading): episodes after the swap until the trust inside the zone falls below the
    trust threshold (null: it never does), and the episode length before / after the swap."""
    runs = _runs(store, experiment="exp2").select("run_id", pl.col("agent.trust_threshold").alias("tthr"))
    eps = store.episodes(runs["run_id"].to_list(), sort=False).join(runs.lazy(), on="run_id")
    return (eps.group_by("run_id", "sparsity", "seed").agg(
                (pl.col("episode").filter((pl.col("episode") >= swap) & (pl.col("trust_in_zone_t0") < pl.col("tthr")))
                 .min() - swap).alias("episodes_to_low_trust"),
                pl.col("length").filter(pl.col("episode").is_between(swap - 20, swap - 1)).mean().alias("length_before"),
                pl.col("length").filter(pl.col("episode").is_between(swap, swap + 19)).mean().alias("length_after"))
            .sort("sparsity", "seed").collect())


def q6_exp4_trust_in_own_vs_other_zone(store) -> pl.DataFrame:
    """Exp 4 (paper reading): at the last episode, each teacher's mean trust over the free cells of its
    own zone and of the other teacher's zone (maps + maze: trust maps are whole tables per episode)."""
    rows = []
    for rid, episodes in _runs(store, experiment="exp4").select("run_id", "episodes").iter_rows():
        maze = store.maze(rid)
        free = ~maze["walls"]
        masks = [t["zone_mask"] & free for t in maze["teachers"]]
        for k, teacher in enumerate(maze["teachers"]):
            trust = store.trust_map(rid, episodes - 1, k)
            other = masks[1 - k] & ~masks[k]
            rows.append({"run_id": rid, "teacher": teacher["name"],
                         "trust_own_zone": float(trust[masks[k]].mean()),
                         "trust_other_zone": float(trust[other].mean()) if other.any() else None})
    return pl.DataFrame(rows, schema={"run_id": pl.String, "teacher": pl.String, "trust_own_zone": pl.Float64,
                                      "trust_other_zone": pl.Float64})


def q7_gate_firing_inside_vs_outside(store) -> pl.DataFrame:
    """Step level: how often the trust gate fires per step (replayed samples whose trust was
    rewritten) and the mean trust the agent saw, inside vs outside teacher 0's zone, per experiment
    of the paper (paper reading, a teacher who speaks: sparsity > 0)."""
    ids = _runs(store, experiment=list(PAPER_PRESETS)).filter(pl.col("sparsity") > 0)["run_id"].to_list()
    return (store.steps(ids, sort=False)
            .group_by("experiment", pl.col("in_zone_t0").alias("in_zone")).agg(
                pl.len().alias("steps"), pl.col("trust_updates_t0").cast(pl.Float64).mean().alias("gate_fires_per_step"),
                pl.col("trust_t0").mean().alias("mean_trust_seen"),
                (pl.col("chooser") == 0).mean().alias("teacher_chose"))
            .sort("experiment", "in_zone").collect())


def q8_trust_map_animation(store, experiment: str = "exp3") -> pl.DataFrame:
    """Trust map over the run for one run (paper reading; the frames an animation shows): frames,
    shape, and the mean trust on the optimal path at the first, middle and last frame."""
    runs = _runs(store, experiment=experiment).sort("path")
    if not runs.height:
        return pl.DataFrame()
    rid = runs["run_id"][0]
    episodes, frames = store.trust_maps(rid, 0)
    path = np.array(store.maze(rid)["optimal_path"])
    on_path = frames[:, path[:, 0], path[:, 1]].mean(axis=1)
    picks = sorted({0, len(episodes) // 2, len(episodes) - 1})
    return pl.DataFrame({"run_id": [rid] * len(picks), "episode": episodes[picks].tolist(),
                         "frames": [len(episodes)] * len(picks), "shape": [str(frames.shape[1:])] * len(picks),
                         "mean_trust_on_optimal_path": on_path[picks].astype(float).tolist()})


QUESTIONS = [q1_exp2_length_after_the_swap, q2_followed_inside_vs_outside_the_zone,
             q3_trust_in_zone_at_the_last_episode, q4_total_steps_per_condition, q5_exp2_trust_drop_after_the_swap,
             q6_exp4_trust_in_own_vs_other_zone, q7_gate_firing_inside_vs_outside, q8_trust_map_animation]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs", help="store root")
    p.add_argument("--only", type=int, help="run only question N (1-based)")
    args = p.parse_args(argv)
    try:
        store = tirl_logging.open_store(args.runs)
        chosen = QUESTIONS if args.only is None else [QUESTIONS[args.only - 1]]
        with pl.Config(tbl_rows=40, tbl_width_chars=160, tbl_cols=12):
            for q in chosen:
                print(f"## {q.__name__}: {' '.join(q.__doc__.split())}")
                print(q(store))
                print()
    except (tirl_logging.StoreError, IndexError) as exc:
        print(f"queries: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
