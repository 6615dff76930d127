"""Per-run numbers of the teachers suite, read back from the store: how well trust detects a teacher's
errors, how calibrated it is, and what it buys.

- **detection**: ROC AUC of 1 - T(s) as a score for "the teacher is wrong at s" over the visited
  states (every state visited so far) and over one episode's trajectory. The label is the teacher's
  true correctness c(s) (maze.json, computed by the engine): a state counts as wrong with weight
  1 - c(s) and as right with weight c(s) (a soft-label AUC; with c in {0, 1} the usual AUC). A teacher
  equally reliable everywhere gives exactly 0.5: there is nothing to tell apart.
- **calibration**: mean T(s) in bins of c(s) over the visited states (a reliability diagram for trust)
  and its gap, sum over bins of (share of states) x |mean T - mean c|.
- **benefit**: total steps, compared in ``report`` with no teacher, trust=off and trust=oracle.
"""

from __future__ import annotations

import json

import numpy as np
import polars as pl

from tirl_core.experiments.teacher_suite import PRESET, TIRL, model_of
from tirl_core.spec.config import ADVICE_FIELD, ADVICE_TRUST_MAP
from tirl_logging import StoreError
from tirl_logging.layout import correctness_at

CAL_EDGES = np.linspace(0.0, 1.0, 11)     # ten bins of the true correctness
LABEL_EPS = 1e-6                          # weight below which a class counts as absent
VISIT_BATCH = 100                         # runs whose steps are scanned together (memory stays small)


def soft_auc(score: np.ndarray, wrong: np.ndarray) -> float:
    """P(score of a wrong state > score of a right one) + 1/2 P(tie), states weighted by how wrong
    (``wrong``) and how right (1 - ``wrong``) they are; NaN when either class is absent."""
    score = np.asarray(score, dtype=np.float64)
    w_pos = np.asarray(wrong, dtype=np.float64)
    w_neg = 1.0 - w_pos
    total_pos, total_neg = w_pos.sum(), w_neg.sum()
    if total_pos <= LABEL_EPS * max(len(score), 1) or total_neg <= LABEL_EPS * max(len(score), 1):
        return float("nan")
    values, inverse = np.unique(score, return_inverse=True)
    pos = np.bincount(inverse, w_pos, len(values))
    neg = np.bincount(inverse, w_neg, len(values))
    below = np.cumsum(neg) - neg
    return float((pos * (below + 0.5 * neg)).sum() / (total_pos * total_neg))


def calibration_bins(trust: np.ndarray, correct: np.ndarray) -> pl.DataFrame:
    """Per bin of the true correctness: states, mean correctness, mean trust (empty bins left out)."""
    trust, correct = np.asarray(trust, dtype=np.float64), np.asarray(correct, dtype=np.float64)
    # + 1e-6: a correctness stored as float32 (0.7 -> 0.69999999) stays in the bin its value names
    idx = np.clip(np.digitize(correct + 1e-6, CAL_EDGES[1:-1]), 0, len(CAL_EDGES) - 2)
    n = np.bincount(idx, minlength=len(CAL_EDGES) - 1)
    sum_c = np.bincount(idx, correct, len(CAL_EDGES) - 1)
    sum_t = np.bincount(idx, trust, len(CAL_EDGES) - 1)
    keep = n > 0
    return pl.DataFrame({"bin": np.flatnonzero(keep).astype(np.int32), "states": n[keep].astype(np.int64),
                         "correctness": sum_c[keep] / n[keep], "trust": sum_t[keep] / n[keep]})


def calibration_gap(bins: pl.DataFrame) -> float:
    if bins.height == 0:
        return float("nan")
    w = bins["states"].to_numpy() / bins["states"].sum()
    return float((w * np.abs(bins["trust"].to_numpy() - bins["correctness"].to_numpy())).sum())


def suite_runs(store) -> pl.DataFrame:
    """Complete runs of the suite's experiment with their model (None: the no-teacher baseline)."""
    runs = store.runs(status="complete")
    if runs.height == 0 or "experiment" not in runs.columns:
        return runs
    runs = runs.filter(pl.col("experiment") == PRESET)
    if runs.height == 0:
        return runs
    models = [None if setup in (None, "none") else model_of(setup) for setup in runs["error_setup"].to_list()]
    # agent.advice: the advice model (a run stored before the field existed is TIRL's)
    advice = pl.col(ADVICE_FIELD).fill_null(TIRL) if ADVICE_FIELD in runs.columns else pl.lit(TIRL)
    return runs.with_columns(pl.Series("model", models, pl.String), pl.col("reading_trust").alias("trust"),
                             advice.alias("advice")).sort("model", "error_setup", "sparsity", "advice", "trust",
                                                          "seed", nulls_last=True)


def visits(store, run_ids: list[str]) -> dict[str, pl.DataFrame]:
    """run_id -> (episode, state) of every state visit, one row per distinct pair (one scan)."""
    if not run_ids:
        return {}
    frame = (store.steps(run_ids, sort=False).select("run_id", "episode", "state").unique().collect()
             .sort("run_id", "episode", "state"))
    return {rid: part.drop("run_id") for (rid,), part in frame.partition_by("run_id", as_dict=True).items()}


class CorrectnessCache:
    """Correctness segments by maze, teacher and training configuration: they do not depend on the seed,
    the sparsity or the trust source, so a grid of hundreds of runs reads a few dozen maze documents."""

    def __init__(self, store, runs: pl.DataFrame) -> None:
        self.store, self.docs = store, {}
        cols = sorted(c for c in runs.columns if c.startswith(("maze.", "teachers.", "train."))
                      and not c.endswith((".sparsity", "_sparsity", ".name")))
        self.keys = {row["run_id"]: json.dumps([row[c] for c in cols], default=str)
                     for row in runs.select(["run_id", *cols]).iter_rows(named=True)}

    def __call__(self, run_id: str, teacher: int = 0) -> list:
        key = (self.keys.get(run_id, run_id), teacher)
        if key not in self.docs:
            segments = self.store.maze(run_id)["teachers"][teacher]["correctness"]
            if segments is None:
                raise StoreError(f"run {run_id} has no stored correctness (written before the error models)")
            self.docs[key] = segments
        return self.docs[key]


def run_detection(store, run_id: str, visited: pl.DataFrame, segments: list, teacher: int = 0
                  ) -> tuple[pl.DataFrame, dict]:
    """Per episode (detection along training) and at the end (with the calibration bins and the
    visited states' trust and correctness, for pooling over runs) for one run and teacher;
    ``segments``: its correctness over the run (``Store.maze``)."""
    episodes, maps = store.trust_maps(run_id, teacher)
    ep_col = visited["episode"].to_numpy()
    st_col = visited["state"].to_numpy()
    n_s = maps.shape[1] * maps.shape[2]
    first = np.full(n_s, np.iinfo(np.int64).max)
    np.minimum.at(first, st_col, ep_col)
    rows = []
    for i, e in enumerate(np.asarray(episodes)):
        trust = maps[i].ravel().astype(np.float64)
        correct = correctness_at(segments, int(e)).ravel().astype(np.float64)
        seen = np.flatnonzero(first <= e)
        traj = st_col[ep_col == e]
        rows.append({"episode": int(e), "auc_visited": soft_auc(1.0 - trust[seen], 1.0 - correct[seen]),
                     "auc_trajectory": soft_auc(1.0 - trust[traj], 1.0 - correct[traj]),
                     "trust_visited": float(trust[seen].mean()) if len(seen) else float("nan"),
                     "correctness_visited": float(correct[seen].mean()) if len(seen) else float("nan"),
                     "trust_trajectory": float(trust[traj].mean()) if len(traj) else float("nan")})
    per_episode = pl.DataFrame(rows, schema={"episode": pl.Int32, "auc_visited": pl.Float64,
                                             "auc_trajectory": pl.Float64, "trust_visited": pl.Float64,
                                             "correctness_visited": pl.Float64, "trust_trajectory": pl.Float64})
    last = int(episodes[-1])
    trust = maps[-1].ravel().astype(np.float64)
    correct = correctness_at(segments, last).ravel().astype(np.float64)
    seen = np.flatnonzero(first <= last)
    traj = np.unique(st_col[ep_col == last])
    bins = calibration_bins(trust[seen], correct[seen])
    final = {**per_episode.row(-1, named=True), "last_episode": last, "visited_states": len(seen),
             "calibration_gap": calibration_gap(bins), "bins": bins,
             "pool_visited": (trust[seen], correct[seen]), "pool_trajectory": (trust[traj], correct[traj])}
    return per_episode, final


def suite_metrics(store, runs: pl.DataFrame) -> tuple[pl.DataFrame, pl.DataFrame, pl.DataFrame, dict]:
    """(per-run metrics, per-episode detection, per-run calibration bins, run_id -> {'visited' |
    'trajectory': (trust, correctness) of those states at the end}) for every run with a teacher."""
    taught = runs.filter(pl.col("model").is_not_null())
    holds_trust = [a for a, held in ADVICE_TRUST_MAP.items() if held is not None]
    ids = taught.filter(pl.col("advice").is_in(holds_trust))["run_id"].to_list()   # coach: no trust to judge
    rows, curves, bins, pools = [], [], [], {}
    with store.listed_once():
        correctness = CorrectnessCache(store, taught)
        for start in range(0, len(ids), VISIT_BATCH):
            batch = ids[start:start + VISIT_BATCH]
            seen = visits(store, batch)
            for rid in batch:
                empty = pl.DataFrame({"episode": [], "state": []}, schema={"episode": pl.Int32, "state": pl.Int32})
                per_episode, final = run_detection(store, rid, seen.get(rid, empty), correctness(rid))
                curves.append(per_episode.with_columns(pl.lit(rid).alias("run_id")))
                bins.append(final.pop("bins").with_columns(pl.lit(rid).alias("run_id")))
                pools[rid] = {"visited": final.pop("pool_visited"), "trajectory": final.pop("pool_trajectory")}
                rows.append({"run_id": rid, **{k: v for k, v in final.items() if k != "episode"}})
    metrics = pl.DataFrame(rows) if rows else pl.DataFrame(schema={"run_id": pl.String})
    keep = ["run_id", "model", "error_setup", "sparsity", "advice", "trust", "seed", "episodes", "total_steps",
            "converged", "outcome"]
    table = runs.select([c for c in keep if c in runs.columns]).join(metrics, on="run_id", how="left")
    curves_f = pl.concat(curves) if curves else pl.DataFrame(schema={"run_id": pl.String, "episode": pl.Int32})
    bins_f = pl.concat(bins) if bins else pl.DataFrame(schema={"run_id": pl.String})
    return table, curves_f, bins_f, pools
