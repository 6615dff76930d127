"""Exp 3, one non-expert teacher with one erroneous zone (Figs 4c, 6): an optimum sparsity, more
teaching wastes time early, low trust only in the zone, a final policy that avoids it."""

from __future__ import annotations

import numpy as np
import polars as pl

from .. import stats
from .common import MIN_RUNS, Claim, early, info_levels, levels, mean_ci, row, trust_test, tthr, unit

NEAR_OPTIMUM = 0.2           # "an optimum near 0.6": the argmin lies within 0.2 of 0.6, strictly inside the grid
PAPER_OPTIMUM = 0.6
AVOID_FACTOR = 0.5           # "avoids the zone": at most half the optimal path's fraction of cells in the zone


def optimum(claim, ctx, variant, m):
    groups = levels(m, "total_steps")
    rows = info_levels(claim, variant, "exp3", groups, "mean total steps")
    lv = list(groups)
    if len(lv) < 3:
        return rows + [row(claim, variant, "exp3", "all sparsities", None, "sparsity with the fewest total steps",
                           None, test=f"needs >= 3 sparsities (has {len(lv)})")]
    near = [s for s in lv[1:-1] if abs(s - PAPER_OPTIMUM) <= NEAR_OPTIMUM + 1e-9]
    means = {s: float(np.mean(v)) for s, v in groups.items()}
    best = min(means, key=means.get)

    def p_near(g):
        mm = {s: np.mean(v) for s, v in g.items()}
        return float(min(mm, key=mm.get) in near)
    # The one statistic whose resamples are drawn level by level inside each resample (not with
    # stats.resample_indices): kept so that stored reports stay comparable.
    rng = np.random.default_rng(stats.BOOT_SEED)
    hits = np.mean([p_near({s: v[rng.integers(0, len(v), len(v))] for s, v in groups.items()})
                    for _ in range(stats.N_BOOT)])
    rows.append(row(claim, variant, "exp3", "all sparsities", None,
                    f"sparsity with the fewest mean total steps (bootstrap probability it is in "
                    f"{{{', '.join(f'{s:g}' for s in near)}}}: {hits:.2f})", best, None, None,
                    sum(len(v) for v in groups.values()),
                    f"in {{{', '.join(f'{s:g}' for s in near)}}} (inside the grid, within {NEAR_OPTIMUM:g} of 0.6)",
                    best in near))
    for end in (lv[0], lv[-1]):
        if end == best:
            continue
        d, lo, hi = stats.diff_ci(groups[end], groups[best])
        rows.append(row(claim, variant, "exp3", "all sparsities", None,
                        f"total steps at sparsity {end:g} minus at the optimum {best:g}", d, lo, hi,
                        len(groups[end]) + len(groups[best]), "CI lower bound > 0", lo > 0))
    return rows


def zone_trust(claim, ctx, variant, m):
    threshold = tthr(m)
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        sub = m.filter(pl.col("sparsity") == s)
        rows.append(trust_test(claim, variant, "exp3", s, sub["traj_own_t0"].to_numpy(),
                               "trust on last-episode trajectory cells inside the zone", True, threshold))
        rows.append(trust_test(claim, variant, "exp3", s, sub["traj_out_t0"].to_numpy(),
                               "trust on last-episode trajectory cells outside the zone", False, threshold))
        for col, label in (("map_in_t0", "whole map: mean trust over the zone's free cells"),
                           ("map_out_t0", "whole map: mean trust over free cells outside the zone")):
            if col in sub.columns:
                v = sub[col].cast(pl.Float64).to_numpy()
                mm, lo, hi = mean_ci(v[~np.isnan(v)])
                rows.append(row(claim, variant, "exp3", unit(s), s, label, mm, lo, hi, int((~np.isnan(v)).sum())))
    return rows


def avoids(claim, ctx, variant, m):
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        sub = m.filter(pl.col("sparsity") == s)
        f_opt = float(sub["opt_zone_frac"].drop_nulls().mean()) if sub["opt_zone_frac"].drop_nulls().len() else np.nan
        rows.append(row(claim, variant, "exp3", unit(s), s, "optimal path: fraction of cells in the zone", f_opt))
        # A policy that never reaches the goal (a trapped run) avoids nothing: only goal-reaching paths count.
        reached = sub.filter(pl.col("last_reached").fill_null(False))
        if "greedy_reaches_goal" in sub.columns:
            greedy_ok = sub.filter(pl.col("greedy_reaches_goal").fill_null(False))
        else:
            greedy_ok = sub.clear()
        for frame, col, label in ((reached, "traj_zone_frac", "last-episode trajectory (episodes that reached the "
                                   "goal): fraction of distinct cells in the zone"),
                                  (greedy_ok, "greedy_zone_frac", "greedy policy path (paths that reach the goal): "
                                   "fraction of cells in the zone")):
            if col not in frame.columns:
                continue
            v = frame[col].cast(pl.Float64).to_numpy()
            v = v[~np.isnan(v)]
            if len(v) < MIN_RUNS:
                rows.append(row(claim, variant, "exp3", unit(s), s, label, None, n=len(v),
                                test=f"needs >= {MIN_RUNS} runs"))
                continue
            mm, lo, hi = mean_ci(v)
            rows.append(row(claim, variant, "exp3", unit(s), s, label, mm, lo, hi, len(v),
                            f"CI upper bound < {AVOID_FACTOR:g} x the optimal path's {f_opt:.3f}",
                            hi < AVOID_FACTOR * f_opt))
        if "greedy_reaches_goal" in sub.columns:
            g = sub["greedy_reaches_goal"].drop_nulls().cast(pl.Float64).to_numpy()
            if len(g):
                mm, lo, hi = mean_ci(g)
                rows.append(row(claim, variant, "exp3", unit(s), s, "greedy policy path reaches the goal (fraction)",
                                mm, lo, hi, len(g)))
        rows += why_not_avoided(claim, ctx, variant, s, sub, greedy_ok)
        rows.append(row(claim, variant, "exp3", unit(s), s, "last episode reached the goal (runs)",
                        float(reached.height), None, None, sub.height))
        if reached.height and "last_length" in reached.columns:
            n_opt = ctx.optimal_moves(reached["run_id"][0])
            if n_opt:
                mm, lo, hi = mean_ci(reached["last_length"].cast(pl.Float64).to_numpy() / n_opt)
                rows.append(row(claim, variant, "exp3", unit(s), s, "last-episode length / optimal path length "
                                "(the paper: 'the agent policy is not optimal')", mm, lo, hi, reached.height))
    return rows


def why_not_avoided(claim, ctx, variant, s, sub: pl.DataFrame, greedy_ok: pl.DataFrame) -> list[dict]:
    """The paper's explanation, measured: the agent was held in the zone early on, so the critic
    values the zone's states low and the policy goes round it. Context rows (no test): how much the
    detour costs, how long the agent was held, V in the zone against V at the same goal distance
    outside it at the end, and how much longer than optimal the final greedy path is."""
    rows = []
    for col, label in (("detour_cost", "moves a route avoiding the zone costs more than the optimal path"),
                       ("early_zone_steps", "steps inside the zone in episodes 0-9 (held there early on)"),
                       ("v_zone", "critic V at the end: zone cells"),
                       ("v_same_distance", "critic V at the end: cells outside the zone at the same goal distance")):
        if col in sub.columns:
            v = sub[col].cast(pl.Float64).drop_nulls().to_numpy()
            if len(v):
                mm, lo, hi = mean_ci(v)
                rows.append(row(claim, variant, "exp3", unit(s), s, label, mm, lo, hi, len(v)))
    if "v_zone" in sub.columns and "v_same_distance" in sub.columns:
        both = sub.drop_nulls(["v_zone", "v_same_distance"])
        if both.height >= MIN_RUNS:
            d, lo, hi = stats.diff_ci(both["v_zone"].to_numpy(), both["v_same_distance"].to_numpy())
            rows.append(row(claim, variant, "exp3", unit(s), s, "V(zone) - V(same distance outside): negative if "
                            "the critic holds the zone low, as the paper explains the avoidance",
                            d, lo, hi, both.height))
    if greedy_ok.height and "greedy_cells" in greedy_ok.columns:
        n_opt = ctx.optimal_moves(greedy_ok["run_id"][0])
        if n_opt:
            mm, lo, hi = mean_ci((greedy_ok["greedy_cells"].cast(pl.Float64).to_numpy() - 1) / n_opt)
            rows.append(row(claim, variant, "exp3", unit(s), s, "greedy path moves / optimal path moves", mm, lo, hi,
                            greedy_ok.height))
    return rows


CLAIMS = [
    Claim("E3.optimum", "exp3", "Exp 3: an optimum near sparsity 0.6",
          "We identify an optimum at sparsity rate = 0.6 in Figure 4c (the text also says 'the higher the sparsity "
          "rate, the higher the convergence speed except for sparsity 1.0 which is a little slower than 0.8', which "
          "would put the optimum at 0.8)",
          f"The sparsity with the fewest mean total steps must lie strictly inside the grid and within "
          f"{NEAR_OPTIMUM:g} of 0.6, and both ends of the grid (lowest and highest sparsity) must need "
          f"significantly more total steps than it (CI of the difference > 0).", optimum, ("fig4c_exp3",)),
    Claim("E3.early", "exp3", "Exp 3: more teaching wastes more time early in training",
          "the higher the sparsity rate, the lower the performance at the beginning of the training ... a high "
          "sparsity rate induces wastes of time or dead-ends at the beginning of training",
          "Early length = mean length of episodes 0-9 per run. Reproduced if Spearman's rho between sparsity (> 0) "
          "and early length has a 95% CI entirely above 0.", early("exp3", "+"), ("fig4c_exp3",)),
    Claim("E3.trust", "exp3", "Exp 3: trust is low on trajectory states inside the zone, high outside",
          "very low trust has only been attributed to states crossed by the agent's policy which overlap the "
          "erroneous zone of the teacher (Fig 6)",
          "On the last episode's trajectory (trajectory trust as in E2.trust): reproduced at a sparsity if the mean "
          "trust on cells inside the zone has a CI upper bound < Tthr and on cells outside a CI lower bound > Tthr. "
          "The whole-map means (every free cell, visited or not) are shown for context.", zone_trust, ("fig6",)),
    Claim("E3.avoids", "exp3", "Exp 3: the final policy avoids the erroneous zone",
          "the agent's policy avoided the teacher's erroneous zone (and is therefore not optimal)",
          "Fraction of cells inside the zone: of the last episode's distinct trajectory cells (runs whose last "
          "episode reached the goal), and of the greedy path of the last episode's actor (argmax action from the "
          "start until the goal or a loop; paths that reach the goal), against the optimal path's fraction. "
          f"Reproduced at a sparsity if both CIs' upper bounds are below {AVOID_FACTOR:g} x the optimal path's "
          "fraction (at least half of the zone cells the optimal path crosses are bypassed). A run that "
          "never reaches the goal (trapped) avoids nothing and is left out; the counts are shown.", avoids, ("fig6",)),
]
