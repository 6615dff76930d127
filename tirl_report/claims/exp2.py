"""Exp 2, an expert that turns erroneous at the swap (Figs 4b, 5): the first half is Exp 1's, the
performance drops after the swap and recovers, trust follows. The swap episode is each run's own
(``metrics.swap_episode``, from its stored schedule: episode 120 in the paper's preset)."""

from __future__ import annotations

import warnings

import numpy as np
import polars as pl

from .. import stats
from ..metrics import SWAP_WINDOW
from .common import Claim, levels, mean_ci, rho_rows, row, trust_test, tthr, unit

RECOVERY_WINDOW = 10         # Exp 2 recovery: a 10-episode window of the mean curve ...
RECOVERY_TOL = 1.05          # ... back within 5 % of the pre-swap level
DROP_MIN = 1.05              # a "drop": the 10 episodes from the swap at least 5 % longer than the 10 before
RECOVERY_MAX = 48            # "a few dozen episodes": at most four dozen
SAME_TOL = 0.10              # Exp 2 first episodes "identical" to Exp 1: ratio CI inside [0.9, 1.1]


def swap_of(m: pl.DataFrame) -> int | None:
    """The swap episode the runs of ``m`` share; None when they have none (or not one)."""
    swaps = m["swap_episode"].drop_nulls().unique().to_list() if "swap_episode" in m.columns else []
    return int(swaps[0]) if len(swaps) == 1 else None


def first_half(claim, ctx, variant, m):
    if variant != "paper":
        return []
    e1 = ctx.metrics.filter((pl.col("experiment") == "exp1") & (pl.col("variant") == "paper"))
    pairs = m.select("sparsity", "seed", pl.col("area100").alias("a2")).join(
        e1.select("sparsity", "seed", pl.col("area100").alias("a1")), on=["sparsity", "seed"], how="inner")
    rows = []
    for s in sorted(pairs["sparsity"].unique().to_list()):
        p = pairs.filter(pl.col("sparsity") == s)
        a1, a2 = p["a1"].cast(pl.Float64).to_numpy(), p["a2"].cast(pl.Float64).to_numpy()
        both = np.stack([a2, a1], axis=1)
        r, lo, hi = stats.stratified_bootstrap({0: both}, lambda g: g[0][..., 0].mean(-1) / g[0][..., 1].mean(-1),
                                               vectorized=True)
        rows.append(row(claim, variant, "exp2", unit(s), s,
                        "Exp 2 / Exp 1 steps in episodes 0-99 (same seeds, paired)", r, lo, hi, len(p),
                        f"CI inside [{1 - SAME_TOL:g}, {1 + SAME_TOL:g}]", lo >= 1 - SAME_TOL and hi <= 1 + SAME_TOL))
        rows.append(row(claim, variant, "exp2", unit(s), s, "seeds with identical steps in episodes 0-99",
                        float(np.sum(a1 == a2)), None, None, len(p)))
    return rows


def drop(claim, ctx, variant, m):
    swap = swap_of(m)
    rows = []
    for s, v in levels(m, "drop", positive=True).items():
        d, lo, hi = mean_ci(v)
        rows.append(row(claim, variant, "exp2", unit(s), s,
                        f"length of episodes {swap}-{swap + SWAP_WINDOW - 1} / length of episodes "
                        f"{swap - SWAP_WINDOW}-{swap - 1} (10^mean of per-run log10 ratios)",
                        10 ** d, 10 ** lo, 10 ** hi, len(v), f"CI lower bound > {DROP_MIN:g}", 10 ** lo > DROP_MIN))
    return rows


def has_drop(m: pl.DataFrame, s: float) -> bool:
    v = levels(m, "drop", positive=True).get(s)
    return v is not None and 10 ** mean_ci(v)[1] > DROP_MIN


def larger(claim, ctx, variant, m):
    return rho_rows(claim, variant, "exp2", levels(m, "drop", positive=True), "+", label="log10 drop")


def recovery(matrix: np.ndarray, swap: int) -> np.ndarray:
    """Episodes after the swap until the mean curve's 10-episode window is within RECOVERY_TOL of its
    level over the SWAP_WINDOW episodes before the swap; the number of windows + 1 when it never is.
    ``matrix``: (..., runs, episodes) -> (...)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        means = np.nanmean(matrix, axis=-2)                       # (..., episodes)
    pre = means[..., swap - SWAP_WINDOW:swap].mean(axis=-1)
    n_windows = matrix.shape[-1] - swap - RECOVERY_WINDOW + 1
    if n_windows < 1:
        return np.full(means.shape[:-1], np.nan)
    csum = np.concatenate([np.zeros(means.shape[:-1] + (1,)), np.cumsum(means[..., swap:], axis=-1)], axis=-1)
    windows = (csum[..., RECOVERY_WINDOW:] - csum[..., :-RECOVERY_WINDOW])[..., :n_windows] / RECOVERY_WINDOW
    ok = windows <= RECOVERY_TOL * pre[..., None]
    return np.where(ok.any(axis=-1), ok.argmax(axis=-1), n_windows + 1).astype(float)


def recovery_rows(ctx, m, swap: int | None):
    matrices = ctx.length_matrices(m, None, positive=True)
    out = {}
    if swap is None:
        return matrices, out
    for s, mat in matrices.items():
        if mat.shape[1] < swap + RECOVERY_WINDOW:
            continue
        out[s] = (stats.stratified_bootstrap({0: mat}, lambda g: recovery(g[0], swap), vectorized=True),
                  len(mat),
                  mat.shape[1] - swap - RECOVERY_WINDOW + 2)
    return matrices, out


def vanishes(claim, ctx, variant, m):
    swap = swap_of(m)
    _, rec = recovery_rows(ctx, m, swap)
    rows = []
    for s, ((r, lo, hi), n, never) in rec.items():
        judged = has_drop(m, s)
        rows.append(row(claim, variant, "exp2", unit(s), s,
                        f"recovery: episodes after {swap} until the mean curve is within {RECOVERY_TOL:g}x its "
                        f"episodes-{swap - SWAP_WINDOW}-{swap - 1} level ({never:g} = never)", r, lo, hi, n,
                        f"CI upper bound <= {RECOVERY_MAX} (judged where E2.drop finds a drop)",
                        (hi <= RECOVERY_MAX) if judged else None))
    return rows


def slower(claim, ctx, variant, m):
    swap = swap_of(m)
    matrices, rec = recovery_rows(ctx, m, swap)
    if len(rec) < 2:
        return [row(claim, variant, "exp2", "all sparsities", None, "Spearman rho(sparsity, recovery)", None,
                    test=f"needs >= 2 sparsities (has {len(rec)})")]
    mats = {s: matrices[s] for s in rec}

    def rho(g):
        return stats.spearman_rows(list(g), np.stack([recovery(v, swap) for v in g.values()], axis=-1))
    r, lo, hi = stats.stratified_bootstrap(mats, rho, vectorized=True)
    return [row(claim, variant, "exp2", "all sparsities", None, "Spearman rho(sparsity, recovery episodes)", r, lo,
                hi, len(mats), "CI lower bound > 0", lo > 0)]


def trust(claim, ctx, variant, m):
    threshold = tthr(m)
    swap = swap_of(m)
    if swap is None:
        return []
    traj = ctx.exp2_trajectories()
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        ids = m.filter(pl.col("sparsity") == s)["run_id"].to_list()
        t = traj.filter(pl.col("run_id").is_in(ids))
        before = t.filter(pl.col("which") == "before")
        after = t.filter(pl.col("which") == "after")
        last = t.filter(pl.col("which") == "last")
        rows.append(trust_test(claim, variant, "exp2", s, before["traj_all_t0"].to_numpy(),
                               f"episode {swap - 1}: mean trust on the trajectory (Fig 5a: high)", False, threshold))
        rows.append(trust_test(claim, variant, "exp2", s, after["traj_own_t0"].to_numpy(),
                               f"episode {swap}: trust on trajectory cells in the zone (Fig 5b: not yet reduced)",
                               False, threshold))
        rows.append(trust_test(claim, variant, "exp2", s, last["traj_own_t0"].to_numpy(),
                               "last episode: trust on trajectory cells in the zone (Fig 5c: very low)", True,
                               threshold))
    return rows


CLAIMS = [
    Claim("E2.first-half", "exp2", "Exp 2: the first 120 episodes are those of Exp 1",
          "for the 120 first episodes, results are identical to the first experiment",
          "Per sparsity, mean steps in episodes 0-99 in Exp 2 divided by the same in Exp 1, pairing runs by seed "
          f"(CI: paired bootstrap). Reproduced if the CI lies inside [{1 - SAME_TOL:g}, {1 + SAME_TOL:g}] at every "
          "sparsity. Paper reading only (Exp 1 is not run under the other readings).",
          first_half, ("fig4a_exp1", "fig4b_exp2")),
    Claim("E2.drop", "exp2", "Exp 2: performance drops after the swap at episode 120",
          "we identify a performance drop at the beginning of the 120 last episodes",
          "Per run, drop = log10(mean length of episodes 120-129 / mean length of episodes 110-119); per sparsity the "
          "mean over seeds, shown as a factor 10^mean. Reproduced at a sparsity > 0 if the factor's 95% CI lies above "
          f"{DROP_MIN:g} (episodes at least 5 % longer: a drop, not a fluctuation); the claim is reproduced if this "
          "holds at every sparsity > 0 (partly: at some).", drop, ("fig4b_exp2", "fig4b_exp2_zoom")),
    Claim("E2.vanishes", "exp2", "Exp 2: the drop vanishes within a few dozen episodes",
          "which vanishes in a few dozen episodes",
          f"Recovery = the first k >= 0 such that the mean curve (over seeds), averaged over episodes "
          f"[120+k, 130+k), is <= {RECOVERY_TOL:g} x its mean over episodes 110-119; CI by resampling seeds. "
          f"Reproduced at a sparsity if there is a drop there (E2.drop) and the CI's upper bound is <= "
          f"{RECOVERY_MAX} episodes (four dozen): the drop has vanished within about {RECOVERY_MAX + RECOVERY_WINDOW} "
          "episodes. Not measurable at a sparsity without a drop.", vanishes, ("fig4b_exp2", "fig4b_exp2_zoom")),
    Claim("E2.larger", "exp2", "Exp 2: the higher the sparsity, the bigger the drop",
          "The higher the sparsity rates, the bigger is the performance drop",
          "Spearman's rho between sparsity (> 0) and the per-run drop (E2.drop). Reproduced if its 95% CI is "
          "entirely above 0.", larger, ("fig4b_exp2",)),
    Claim("E2.slower", "exp2", "Exp 2: the higher the sparsity, the slower the drop vanishes",
          "and the slower it vanishes (the paper's own explanation says the opposite: the agent takes more time to "
          "lose trust 'when the teaching signal is more sparse', i.e. at a *lower* sparsity rate)",
          "Spearman's rho between sparsity (> 0) and the recovery of E2.vanishes, over the sparsity levels; CI by "
          "resampling seeds within each sparsity. Reproduced if the CI is entirely above 0.", slower, ("fig4b_exp2",)),
    Claim("E2.trust", "exp2",
          "Exp 2: trust high before the swap, unchanged just after, very low in the zone at the end",
          "Fig 5a (episode 119): the trust is high. Fig 5b (120): the trust in the teacher erroneous zone has not been "
          "reduced. Fig 5c (last episode): very low trust attributed to states crossed by the agent's policy which "
          "overlap the erroneous zone.",
          "Trajectory trust = for each distinct cell the episode visits, the trust in the teacher the agent used at "
          "its last visit (steps.trust_t0); per run, the mean over the cells considered. Reproduced at a sparsity if: "
          "episode 119, all trajectory cells: CI lower bound > Tthr (0.6, the trust threshold: instructions are "
          "followed); episode 120, trajectory cells in the zone: CI lower bound > Tthr; last episode (239), "
          "trajectory cells in the zone: CI upper bound < Tthr (instructions ignored). Runs whose trajectory does not "
          "enter the zone do not count; fewer than 2 such runs: not measurable.",
          trust, ("fig5a", "fig5b", "fig5c")),
]
