"""The advice models side by side: per error model, a leaderboard of every way of using the teacher on
the same cells (levels x sparsities) and seeds, with the baselines (no teacher, TIRL with trust=off and
with trust=oracle).

Per method: steps to converge (IQM of the runs' total steps, 95% bootstrap CI over runs), the benefit
against no teacher (IQM ratio), the regret against oracle trust (IQM difference from TIRL with
trust=oracle), the ratio to TIRL (IQM ratio: *significant* when its 95% CI excludes 1) and, for a
method that holds a per-state trust (config.ADVICE_TRUST_MAP), the detection AUC over the final
trajectories and the calibration over the visited states: the reliability diagram of the method's
runs pooled (``pooled_bins``: mean trust against mean true correctness per bin) and its expected
calibration error (``pooled_calibration``, metrics.calibration_gap of those bins). The numbers' names and definitions: ``tirl_report.registry.LEADERBOARD_METRICS``.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from tirl_core.experiments.teacher_suite import ADVICE, TIRL
from tirl_core.spec.config import ADVICE_TRUST_MAP

from .. import stats
from .metrics import calibration_bins, calibration_gap, soft_auc

NO_TEACHER, TRUST_OFF, TRUST_ORACLE = "no teacher", "tirl, trust=off", "tirl, trust=oracle"
NAN3 = (float("nan"),) * 3


def steps_iqm(steps: np.ndarray) -> tuple[float, float, float]:
    """IQM of the runs' total steps with its 95% bootstrap CI over runs."""
    return stats.mean_ci(np.asarray(steps, dtype=float), estimator="iqm")


def benefit_vs_none(steps: np.ndarray, none: np.ndarray) -> tuple[float, float, float]:
    """IQM total steps over the no-teacher runs' IQM (< 1: the teacher saves steps), 95% CI."""
    return stats.ratio_ci(steps, none, estimator="iqm")


def regret_vs_oracle(steps: np.ndarray, oracle: np.ndarray) -> tuple[float, float, float]:
    """IQM total steps minus that of TIRL with trust=oracle on the same cells (> 0: steps lost against
    knowing the teacher's true per-state correctness), 95% CI."""
    return stats.diff_ci(steps, oracle, estimator="iqm")


def ratio_vs_tirl(steps: np.ndarray, tirl: np.ndarray) -> tuple[float, float, float]:
    """IQM total steps over TIRL's (trust model) on the same cells, 95% CI."""
    return stats.ratio_ci(steps, tirl, estimator="iqm")


def significant(c: tuple[float, float, float], null: float) -> bool:
    """The 95% CI ``c`` = (value, low, high) excludes ``null``."""
    return bool(c[1] > null or c[2] < null)


def pooled_auc(pools: dict, run_ids: list[str], where: str) -> tuple[float, float, float]:
    """Soft AUC over the states (``where``: visited or trajectory) of all ``run_ids`` together, 95%
    bootstrap CI over runs (the suite's one bootstrap family: stats.resample_indices)."""
    ids = [r for r in run_ids if r in pools]
    if not ids:
        return NAN3
    trust = [pools[r][where][0] for r in ids]
    wrong = [1.0 - pools[r][where][1] for r in ids]
    value = soft_auc(1.0 - np.concatenate(trust), np.concatenate(wrong))
    if value != value or len(ids) < 2:
        return value, value, value
    reps = []
    for draw in stats.resample_indices([len(ids)])[0]:
        reps.append(soft_auc(1.0 - np.concatenate([trust[i] for i in draw]), np.concatenate([wrong[i] for i in draw])))
    reps = np.asarray(reps)
    reps = reps[~np.isnan(reps)]
    lo, hi = np.quantile(reps, [(1 - stats.CI) / 2, 1 - (1 - stats.CI) / 2]) if len(reps) else (value, value)
    return value, float(lo), float(hi)


def pooled_bins(pools: dict, run_ids: list[str], where: str = "visited") -> pl.DataFrame:
    """The reliability diagram of ``run_ids`` pooled: their states (``where``) at the end of training
    together, binned by the true correctness (metrics.calibration_bins); empty without a pooled run."""
    ids = [r for r in run_ids if r in pools]
    if not ids:
        return calibration_bins(np.empty(0), np.empty(0))
    return calibration_bins(np.concatenate([pools[r][where][0] for r in ids]),
                            np.concatenate([pools[r][where][1] for r in ids]))


def pooled_calibration(pools: dict, run_ids: list[str], where: str = "visited") -> tuple[float, float, float]:
    """Expected calibration error of the pooled reliability diagram (``pooled_bins``): sum over bins of
    (share of states) x |mean trust - mean correctness| (metrics.calibration_gap), 95% bootstrap CI
    over runs. 0: trust says how often the teacher is right; NaN without a pooled run."""
    ids = [r for r in run_ids if r in pools]
    if not ids:
        return NAN3
    value = calibration_gap(pooled_bins(pools, ids, where))
    if len(ids) < 2:
        return value, value, value
    reps = np.asarray([calibration_gap(pooled_bins(pools, [ids[i] for i in draw], where))
                       for draw in stats.resample_indices([len(ids)])[0]])
    reps = reps[~np.isnan(reps)]
    lo, hi = np.quantile(reps, [(1 - stats.CI) / 2, 1 - (1 - stats.CI) / 2]) if len(reps) else (value, value)
    return value, float(lo), float(hi)


def holds_trust(method: str) -> bool:
    """The method keeps a per-state trust map to judge (config.ADVICE_TRUST_MAP; baselines do not:
    trust=off is 1 and trust=oracle is the truth itself)."""
    return ADVICE_TRUST_MAP.get(method) is not None


def advice_cells(per_run: pl.DataFrame, model: str) -> pl.DataFrame:
    """(error_setup, sparsity) of ``model`` on which the advice models ran."""
    return (per_run.filter((pl.col("model") == model) & (pl.col("advice") != TIRL))
            .select("error_setup", "sparsity").unique().sort("error_setup", "sparsity"))


def method_runs(per_run: pl.DataFrame, model: str) -> dict[str, pl.DataFrame]:
    """Method name -> its runs of ``model`` on the advice cells (the no-teacher baseline is added by
    ``leaderboard``): TIRL with trust=off and =oracle, then every advice model with its own trust."""
    cells = advice_cells(per_run, model)
    rows = per_run.filter(pl.col("model") == model).join(cells, on=["error_setup", "sparsity"], how="semi")
    out = {TRUST_OFF: rows.filter((pl.col("advice") == TIRL) & (pl.col("trust") == "off")),
           TRUST_ORACLE: rows.filter((pl.col("advice") == TIRL) & (pl.col("trust") == "oracle"))}
    for advice in (TIRL, *ADVICE):
        out[advice] = rows.filter((pl.col("advice") == advice) & (pl.col("trust") == "model"))
    return out


def leaderboard(per_run: pl.DataFrame, baseline: np.ndarray, pools: dict, model: str) -> pl.DataFrame:
    """One row per method of error model ``model`` (empty when no advice model ran on it), sorted by
    steps IQM: runs, not converged, steps (IQM, CI), benefit vs no teacher, regret vs oracle, ratio to
    TIRL and whether it is significant, detection AUC (final trajectories; NaN where the method holds
    no per-state trust, or its teacher is right everywhere it was seen) and calibration error (visited
    states; NaN without a per-state trust)."""
    runs = method_runs(per_run, model)
    if runs[TIRL].height == 0 or all(runs[a].height == 0 for a in ADVICE):
        return pl.DataFrame()
    def steps(frame):
        return frame["total_steps"].cast(pl.Float64).to_numpy()
    oracle, tirl = steps(runs[TRUST_ORACLE]), steps(runs[TIRL])
    rows = []
    for name, frame, values in [(NO_TEACHER, None, np.asarray(baseline, dtype=float))] + [
            (n, f, steps(f)) for n, f in runs.items()]:
        if len(values) == 0:
            continue
        judged = frame is not None and holds_trust(name)
        ids = frame["run_id"].to_list() if judged else []
        auc = pooled_auc(pools, ids, "trajectory") if judged else NAN3
        ece = pooled_calibration(pools, ids, "visited") if judged else NAN3
        vs_tirl = ratio_vs_tirl(values, tirl) if name != TIRL else NAN3
        rows.append({"method": name, "runs": len(values),
                     "not_converged": 0 if frame is None else int((~frame["converged"].fill_null(False)).sum()),
                     "steps_iqm": steps_iqm(values), "benefit_vs_none": benefit_vs_none(values, baseline),
                     "regret_vs_oracle": regret_vs_oracle(values, oracle) if len(oracle) else NAN3,
                     "ratio_vs_tirl": vs_tirl, "significant_vs_tirl": significant(vs_tirl, 1.0),
                     "auc_trajectory": auc, "calibration_ece": ece})
    return pl.DataFrame(rows).sort(pl.col("steps_iqm").list.first())


def method_reliability(per_run: pl.DataFrame, pools: dict, model: str) -> pl.DataFrame:
    """The reliability diagram of every method of error model ``model`` that holds a per-state trust
    (``holds_trust``), on the advice cells: method, bin, states, correctness, trust (``pooled_bins``)."""
    frames = [pooled_bins(pools, frame["run_id"].to_list()).with_columns(pl.lit(name).alias("method"))
              for name, frame in method_runs(per_run, model).items() if holds_trust(name) and frame.height]
    frames = [f for f in frames if f.height]
    return pl.concat(frames).select("method", pl.exclude("method")) if frames else pl.DataFrame()
