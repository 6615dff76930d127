"""Exp 3, one non-expert teacher with one erroneous zone (Figs 4c, 6): an optimum sparsity, more
teaching wastes time early, low trust only in the zone, a final policy that avoids it.

E3.avoids is decided against a control: the same measurements on Exp 1 runs (an expert teacher, no
erroneous zone) at the same sparsity and seeds, on the same maze, measured on the Exp 3 zone. What a
route is and how it is measured: ``metrics.RunEnd`` and ``metrics.route_rows``."""

from __future__ import annotations

import numpy as np
import polars as pl

from .. import stats
from ..metrics import GREEDY, LAST_EPISODE, ROUTE_SOURCES
from .common import MIN_RUNS, Claim, early, info_levels, levels, mean_ci, row, trust_test, tthr, unit

NEAR_OPTIMUM = 0.2           # "an optimum near 0.6": the argmin lies within 0.2 of 0.6, strictly inside the grid
PAPER_OPTIMUM = 0.6
AVOID_FACTOR = 0.5           # "avoided": at most half the control's share of the zone's optimal-path cells visited
STRICT_FACTOR = 0.5          # the stricter reading: a zone share at most half the optimal path's
DECIDING_SOURCES = (GREEDY, LAST_EPISODE)   # the policy itself, and the trajectory Fig 6 draws
CONTROL_EXPERIMENT = "exp1"


# ----------------------------------------------------------------------------- E3.optimum

def _argmin_row(claim, variant, groups: dict, near: list, what: str, *, decides: bool) -> dict:
    """The level with the lowest mean of ``groups`` (levels tied for it all named) and the bootstrap
    distribution of that argmin; with ``decides`` a test: every lowest level lies in ``near``."""
    means = {s: float(np.mean(v)) for s, v in groups.items()}
    low = min(means.values())
    best = [s for s, v in means.items() if np.isclose(v, low, rtol=1e-12, atol=0.0)]
    dist = stats.argmin_distribution(groups)
    p_near = sum(p for s, p in dist.items() if s in near)
    tied = f" (tied: {', '.join(f'{s:g}' for s in best)})" if len(best) > 1 else ""
    label = (f"sparsity with the fewest mean {what}{tied}; bootstrap distribution of the argmin: "
             f"{', '.join(f'{s:g}: {p:.2f}' for s, p in dist.items())} "
             f"(in {{{', '.join(f'{s:g}' for s in near)}}}: {p_near:.2f})")
    n = sum(len(v) for v in groups.values())
    if not decides:
        return row(claim, variant, "exp3", "all sparsities", None, label, best[0], None, None, n)
    return row(claim, variant, "exp3", "all sparsities", None, label, best[0], None, None, n,
               f"in {{{', '.join(f'{s:g}' for s in near)}}} (inside the grid, within {NEAR_OPTIMUM:g} of 0.6)",
               all(s in near for s in best))


def _ends_rows(claim, variant, groups: dict, what: str, *, decides: bool) -> list[dict]:
    """Both ends of the grid against the level with the lowest mean: significantly more (a test with
    ``decides``)."""
    means = {s: float(np.mean(v)) for s, v in groups.items()}
    best = min(means, key=means.get)
    lv = list(groups)
    rows = []
    for end in (lv[0], lv[-1]):
        if end == best:
            continue
        d, lo, hi = stats.diff_ci(groups[end], groups[best])
        label = f"{what} at sparsity {end:g} minus at the optimum {best:g}"
        n = len(groups[end]) + len(groups[best])
        rows.append(row(claim, variant, "exp3", "all sparsities", None, label, d, lo, hi, n, "CI lower bound > 0",
                        lo > 0) if decides else row(claim, variant, "exp3", "all sparsities", None, label, d, lo, hi,
                                                    n))
    return rows


def optimum(claim, ctx, variant, m):
    """Decided in episodes (what Fig 4c plots against), reported in total steps too."""
    converged = m.filter(pl.col("converged").fill_null(False))
    episodes = levels(converged, "n_episodes")
    steps = levels(m, "total_steps")
    rows = info_levels(claim, variant, "exp3", episodes, "mean episodes to the end of training (converged runs)")
    rows += info_levels(claim, variant, "exp3", steps, "mean total steps")
    for s in sorted(m["sparsity"].drop_nulls().unique().to_list()):
        left = m.filter((pl.col("sparsity") == s) & ~pl.col("converged").fill_null(False)).height
        if left:
            rows.append(row(claim, variant, "exp3", unit(s), s, "runs that did not converge (left out of the "
                            "episodes)", float(left), None, None, m.filter(pl.col("sparsity") == s).height))
    lv = list(episodes)
    if len(lv) < 3:
        return rows + [row(claim, variant, "exp3", "all sparsities", None, "sparsity with the fewest mean episodes",
                           None, test=f"needs >= 3 sparsities (has {len(lv)})")]
    near = [s for s in lv[1:-1] if abs(s - PAPER_OPTIMUM) <= NEAR_OPTIMUM + 1e-9]
    rows.append(_argmin_row(claim, variant, episodes, near, "episodes", decides=True))
    rows += _ends_rows(claim, variant, episodes, "episodes", decides=True)
    if len(steps) >= 3:
        rows.append(_argmin_row(claim, variant, steps, near, "total steps", decides=False))
        rows += _ends_rows(claim, variant, steps, "total steps", decides=False)
    return rows


# ----------------------------------------------------------------------------- E3.trust

def zone_trust(claim, ctx, variant, m):
    threshold = tthr(m)
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        sub = m.filter(pl.col("sparsity") == s)
        rows.append(trust_test(claim, variant, "exp3", s, sub["traj_own_t0"].to_numpy(),
                               "trust on last-episode trajectory cells inside the zone", True, threshold))
        rows.append(trust_test(claim, variant, "exp3", s, sub["traj_out_t0"].to_numpy(),
                               "trust on last-episode trajectory cells outside the zone", False, threshold))
        trust = route_trust(ctx, variant, s, sub["run_id"].to_list())
        for (who,), grp in sorted(trust.group_by("who"), key=lambda kv: not kv[0][0].startswith("Exp 3")):
            for col, where in (("trust_route_in", "inside"), ("trust_route_out", "outside")):
                v = grp[col].drop_nulls().to_numpy()
                if len(v):
                    mm, lo, hi = mean_ci(v)
                    rows.append(row(claim, variant, "exp3", unit(s), s, f"{who}: final trust on the final greedy "
                                    f"route's cells {where} the zone (Fig 6b)", mm, lo, hi, len(v)))
        for col, label in (("map_in_t0", "whole map: mean trust over the zone's free cells"),
                           ("map_out_t0", "whole map: mean trust over free cells outside the zone")):
            if col in sub.columns:
                v = sub[col].cast(pl.Float64).to_numpy()
                mm, lo, hi = mean_ci(v[~np.isnan(v)])
                rows.append(row(claim, variant, "exp3", unit(s), s, label, mm, lo, hi, int((~np.isnan(v)).sum())))
    return rows


# ----------------------------------------------------------------------------- E3.avoids: routes on the zone

def _maze_key(doc: dict) -> tuple:
    """What makes two runs' routes comparable: the walls, start and goal, and teacher 0's zone."""
    zone = np.asarray(doc["teachers"][0]["zone_mask"], dtype=bool) if doc["teachers"] else None
    arrays = tuple(np.asarray(doc[k]).tobytes() for k in ("walls", "east", "south"))
    return (np.shape(doc["walls"]), arrays, tuple(doc["start"]), tuple(doc["goal"]),
            None if zone is None else zone.tobytes())


def maze_groups(ctx, run_ids: list[str]) -> list[tuple[dict, np.ndarray, list[str]]]:
    """The runs split by maze and zone, (maze document, teacher 0's zone, run ids) per group, largest
    first; runs without a zone are left out. Routes and zones are compared only within a group: a
    store may hold the same experiment on several mazes (e.g. a reproduction at another size)."""
    groups: dict[tuple, tuple[dict, list[str]]] = {}
    for rid in run_ids:
        doc = ctx.mazes(rid)
        if doc["teachers"]:
            groups.setdefault(_maze_key(doc), (doc, []))[1].append(rid)
    return [(doc, np.asarray(doc["teachers"][0]["zone_mask"], dtype=bool), ids)
            for doc, ids in sorted(groups.values(), key=lambda g: -len(g[1]))]


def maze_label(doc: dict, groups: list) -> str:
    """'' for a store with one maze; else the maze named in each row ('; 10x10 maze')."""
    if len(groups) < 2:
        return ""
    rows, cols = np.shape(doc["walls"])
    return f"; {rows}x{cols} maze, start {tuple(doc['start'])}, goal {tuple(doc['goal'])}"


def same_maze(a: dict, b: dict) -> bool:
    walls = all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in ("walls", "east", "south"))
    return walls and tuple(a["start"]) == tuple(b["start"]) and tuple(a["goal"]) == tuple(b["goal"])


def control_runs(ctx, variant: str, s: float, seeds: list, doc: dict) -> tuple[list[str], str]:
    """The Exp 1 runs at sparsity ``s`` with the given seeds on the same maze: of the same reading
    when the store has them, else of the paper reading (the grid runs Exp 1 in the paper reading
    only; with an expert teacher the readings of an erroneous teacher's points do not apply).
    Returns (run ids, the control's reading)."""
    e1 = ctx.metrics.filter((pl.col("experiment") == CONTROL_EXPERIMENT) & (pl.col("sparsity") == s)
                            & pl.col("seed").is_in(seeds))
    reading = variant if e1.filter(pl.col("variant") == variant).height else "paper"
    ids = e1.filter(pl.col("variant") == reading)["run_id"].to_list()
    return [rid for rid in ids if same_maze(ctx.mazes(rid), doc)], reading


def _values(frame: pl.DataFrame, source: str | None, column: str) -> np.ndarray:
    sub = frame if source is None else frame.filter(pl.col("source") == source)
    v = sub[column].cast(pl.Float64).to_numpy()
    return v[~np.isnan(v)]


# (column, what, statistic, the direction the paper's avoidance predicts, test threshold, the sources it
# decides on): where a route goes is tested on the policy's route and on Fig 6's trajectory; "therefore
# not optimal" on the policy's route only (one episode's length is mostly its exploration).
COMPARISONS = (
    ("zone_share", "zone share of the route (distinct cells inside the zone)", "difference", stats.LESS, 0.0,
     DECIDING_SOURCES),
    ("zone_route_share", "share of the zone's optimal-path cells visited", "ratio", stats.LESS, AVOID_FACTOR,
     DECIDING_SOURCES),
    ("moves", "moves to the goal", "difference", stats.GREATER, 0.0, (GREEDY,)),
)


def compare(claim, variant, s, e3: np.ndarray, e1: np.ndarray, label: str, statistic: str, alternative: str,
            threshold: float | None, ctrl: str) -> dict:
    """One Exp 3 against Exp 1 row: the difference (or ratio) of the means with its bootstrap CI and
    a one-sided permutation p; with a ``threshold`` a test (CI beyond it, p <= stats.ALPHA)."""
    sign = "/" if statistic == "ratio" else "-"
    name = (f"{label}: Exp 3 ({np.mean(e3):.3g}) {sign} Exp 1 `{ctrl}` ({np.mean(e1):.3g})" if len(e3) and len(e1)
            else label)
    if len(e3) < MIN_RUNS or len(e1) < MIN_RUNS:
        return row(claim, variant, "exp3", unit(s), s, name, None, n=len(e3) + len(e1),
                   test=None if threshold is None else f"needs >= {MIN_RUNS} runs a side")
    value, lo, hi = (stats.ratio_ci if statistic == "ratio" else stats.diff_ci)(e3, e1)
    p = stats.permutation_p(e3, e1, alternative)
    name += f"; one-sided permutation p = {p:.3g}"
    if threshold is None:
        return row(claim, variant, "exp3", unit(s), s, name, value, lo, hi, len(e3) + len(e1))
    if alternative == stats.LESS:
        test, ok = f"CI upper bound < {threshold:g} and p <= {stats.ALPHA:g}", hi < threshold
    else:
        test, ok = f"CI lower bound > {threshold:g} and p <= {stats.ALPHA:g}", lo > threshold
    return row(claim, variant, "exp3", unit(s), s, name, value, lo, hi, len(e3) + len(e1), test,
               ok and p <= stats.ALPHA)


def route_trust(ctx, variant: str, s: float, ids: list[str]) -> pl.DataFrame:
    """Final trust in the teacher on the final greedy route's cells, inside and outside the Exp 3
    zone, per run of an Exp 3 group and of its Exp 1 control (the paper's Figs 5-7 pairing: low trust
    where the route crosses the zone, high elsewhere; the expert's trust high on both): run_id, who
    ('Exp 3' or 'Exp 1 `reading`'), trust_route_in, trust_route_out."""
    schema = {"run_id": pl.String, "who": pl.String, "trust_route_in": pl.Float64, "trust_route_out": pl.Float64}
    groups = maze_groups(ctx, ids)
    frames = [pl.DataFrame(schema=schema)]
    for doc, zone, group in groups:
        seeds = ctx.metrics.filter(pl.col("run_id").is_in(group))["seed"].to_list()
        ctrl_ids, ctrl = control_runs(ctx, variant, s, seeds, doc)
        where = maze_label(doc, groups)
        frames += [ctx.zone_frames(runs, zone)[1].select("run_id", pl.lit(who + where).alias("who"),
                                                           "trust_route_in", "trust_route_out").cast(schema)
                   for runs, who in ((group, "Exp 3"), (ctrl_ids, f"Exp 1 `{ctrl}`"))]
    return pl.concat(frames)


def avoids(claim, ctx, variant, m):
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        sub = m.filter(pl.col("sparsity") == s)
        groups = maze_groups(ctx, sub["run_id"].to_list())
        for doc, zone, ids in groups:
            where = maze_label(doc, groups)
            in_group = sub.filter(pl.col("run_id").is_in(ids))
            ctrl_ids, ctrl = control_runs(ctx, variant, s, in_group["seed"].to_list(), doc)
            r3, f3 = ctx.zone_frames(ids, zone)
            r1, f1 = ctx.zone_frames(ctrl_ids, zone)
            for source in ROUTE_SOURCES:
                for column, what, statistic, alternative, threshold, deciding in COMPARISONS:
                    rows.append(compare(claim, variant, s, _values(r3, source, column), _values(r1, source, column),
                                        f"{source}: {what}{where}", statistic, alternative,
                                        threshold if source in deciding else None, ctrl))
                reached3, reached1 = _values(r3, source, "reached"), _values(r1, source, "reached")
                if len(reached3):
                    mm, lo, hi = mean_ci(reached3)
                    rows.append(row(claim, variant, "exp3", unit(s), s, f"{source}: share of routes that reach the "
                                    f"goal (Exp 1 `{ctrl}`: "
                                    f"{np.mean(reached1) if len(reached1) else float('nan'):.2f}){where}",
                                    mm, lo, hi, len(reached3)))
            rows += route_lengths(claim, variant, s, r3, doc, where)
            rows += critic_dip(claim, variant, s, f3, f1, ctrl, where)
            rows += why_held(claim, variant, s, in_group, where)
    return rows


def route_lengths(claim, variant, s, r3: pl.DataFrame, doc: dict, where: str = "") -> list[dict]:
    """The final greedy route's moves against the optimal path and against the shortest route that
    avoids the zone entirely (maze.json's zone report)."""
    report = (doc["teachers"][0].get("zone_report") or {}) if doc["teachers"] else {}
    optimal, avoiding = len(doc["optimal_path"]) - 1, report.get("avoiding_length")
    moves = _values(r3, GREEDY, "moves")
    if not len(moves):
        return []
    mm, lo, hi = mean_ci(moves / optimal)
    rows = [row(claim, variant, "exp3", unit(s), s, f"{GREEDY}: moves / the optimal path's {optimal} (the paper: "
                "'the agent policy is not optimal')" + where, mm, lo, hi, len(moves))]
    if avoiding is not None:
        mm, lo, hi = mean_ci(moves - avoiding)
        rows.append(row(claim, variant, "exp3", unit(s), s, f"{GREEDY}: moves minus the shortest route avoiding the "
                        f"zone entirely ({avoiding} moves; > 0: longer than a full detour){where}", mm, lo, hi,
                        len(moves)))
    return rows


def critic_dip(claim, variant, s, f3: pl.DataFrame, f1: pl.DataFrame, ctrl: str, where: str = "") -> list[dict]:
    """The paper's explanation, measured with a control: "the agent [estimated] expected reward in
    states overlapping the teacher's erroneous zone to be very low". V at the end on the zone's
    optimal-path cells, against the same cells under Exp 1, and against the path cells just before
    the zone (farther from the goal: below the zone's cells unless the critic holds the zone low)."""
    rows = [compare(claim, variant, s, _values(f3, None, "v_zone_route"), _values(f1, None, "v_zone_route"),
                    "critic V on the zone's optimal-path cells" + where, "difference", stats.LESS, None, ctrl)]
    for frame, who in ((f3, "Exp 3"), (f1, f"Exp 1 `{ctrl}`")):
        both = frame.drop_nulls(["v_zone_route", "v_before_zone"])
        if both.height:
            d = (both["v_zone_route"] - both["v_before_zone"]).to_numpy()
            mm, lo, hi = mean_ci(d)
            rows.append(row(claim, variant, "exp3", unit(s), s, f"critic V, {who}: the zone's optimal-path cells minus "
                            "the path cells just before the zone (< 0: the dip)" + where, mm, lo, hi, both.height))
    return rows


def why_held(claim, variant, s, sub: pl.DataFrame, where: str = "") -> list[dict]:
    """How long the agent was held in the zone early on, and what a full detour costs."""
    rows = []
    for col, label in (("detour_cost", "moves a route avoiding the zone costs more than the optimal path"),
                       ("early_zone_steps", "steps inside the zone in episodes 0-9 (held there early on)")):
        if col in sub.columns:
            v = sub[col].cast(pl.Float64).drop_nulls().to_numpy()
            if len(v):
                mm, lo, hi = mean_ci(v)
                rows.append(row(claim, variant, "exp3", unit(s), s, label + where, mm, lo, hi, len(v)))
    return rows


def avoids_strict(claim, ctx, variant, m):
    """The stricter reading: the zone share of the route at most STRICT_FACTOR x the optimal path's."""
    rows = []
    for s in sorted(m.filter(pl.col("sparsity") > 0)["sparsity"].unique().to_list()):
        groups = maze_groups(ctx, m.filter(pl.col("sparsity") == s)["run_id"].to_list())
        for doc, zone, ids in groups:
            where = maze_label(doc, groups)
            f_opt = float(np.mean([zone[r, c] for r, c in doc["optimal_path"]]))
            rows.append(row(claim, variant, "exp3", unit(s), s, "optimal path: zone share" + where, f_opt))
            r3, _ = ctx.zone_frames(ids, zone)
            for source in DECIDING_SOURCES:
                v = _values(r3, source, "zone_share")
                label = f"{source}: zone share of the route (routes that reach the goal){where}"
                if len(v) < MIN_RUNS:
                    rows.append(row(claim, variant, "exp3", unit(s), s, label, None, n=len(v),
                                    test=f"needs >= {MIN_RUNS} runs"))
                    continue
                mm, lo, hi = mean_ci(v)
                rows.append(row(claim, variant, "exp3", unit(s), s, label, mm, lo, hi, len(v),
                                f"CI upper bound < {STRICT_FACTOR:g} x the optimal path's {f_opt:.3f}",
                                hi < STRICT_FACTOR * f_opt))
    return rows


AVOIDS_CRITERION = (
    "The paper's words: 'the agent's policy avoided the teacher's erroneous zone (and is therefore not optimal)', "
    "while its Fig 6 shows that policy still crossing part of the zone ('states crossed by the agent's policy which "
    "overlap the erroneous zone'): avoiding is a route that goes round where the teacher misled, not one that never "
    "touches the zone. So it is measured against what the agent does without an erroneous teacher: Exp 1 (expert "
    "teacher) at the same sparsity and seeds on the same maze, its routes measured on the Exp 3 zone (the paper "
    "reading's Exp 1 when the store has no Exp 1 runs of the reading; the control's reading is named in each row). "
    f"Per sparsity, on the final actor's greedy route (argmax from the start, the policy itself) and on the last "
    f"episode's trajectory (what Fig 6 draws), Exp 3 against Exp 1: (1) the route's share of cells inside the zone is "
    f"lower (difference CI upper bound < 0), (2) it visits at most {AVOID_FACTOR:g}x the control's share of the "
    f"zone's optimal-path cells (ratio CI upper bound < {AVOID_FACTOR:g}: it bypasses most of the stretch the "
    f"teacher misleads on) and (3) the greedy route is longer (difference CI lower bound > 0: 'therefore not "
    f"optimal'; one episode's length is mostly its exploration, so the last episode's is context); each also "
    f"with a one-sided permutation p <= {stats.ALPHA:g} (runs' labels exchanged; every relabelling when there are at "
    f"most {stats.N_PERM:,}). Only routes that reach the goal count (a trapped run avoids nothing); the last success "
    "streak and 20 teacher-free stochastic rollouts of the final actor are the same comparisons shown as context. "
    "The critic's V on the zone's optimal-path cells, against Exp 1 and against the path cells just before the "
    "zone, measures the paper's explanation (context). The earlier criterion (a zone share at most half the "
    "optimal path's) is kept as the stricter reading E3.avoids-strict.")

CLAIMS = [
    Claim("E3.optimum", "exp3", "Exp 3: an optimum near sparsity 0.6",
          "We identify an optimum at sparsity rate = 0.6 in Figure 4c; before it: 'the higher the sparsity rate, the "
          "higher the convergence speed except for sparsity 1.0 which is a little slower than sparsity rate 0.8'",
          "Decided in episodes, the quantity Fig 4c plots (time to complete an episode against the episode index; "
          "the paper's 'convergence speed' is read off it, and its sentence about 0.8 and 1.0 describes episodes): "
          "the number of episodes to the end of training (100 successes in a row) of the converged runs. The "
          f"sparsity with the fewest mean episodes must lie strictly inside the grid and within {NEAR_OPTIMUM:g} of "
          "0.6 (levels tied for the fewest: all of them), and both ends of the grid (lowest and highest sparsity) "
          "must need significantly more episodes than it (CI of the difference > 0). Total steps (which also count "
          "how long each episode is) are reported beside it with the same rows, not deciding; for both, the "
          "bootstrap distribution of the argmin.", optimum, ("fig4c_exp3",)),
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
          "The whole-map means (every free cell, visited or not) are shown for context.", zone_trust,
          ("fig6", "fig6b_exp3_trust_detection")),
    Claim("E3.avoids", "exp3", "Exp 3: the final policy avoids the erroneous zone (against the expert control)",
          "the agent's policy avoided the teacher's erroneous zone (and is therefore not optimal)",
          AVOIDS_CRITERION, avoids, ("fig6", "fig6b_exp3_trust_detection")),
    Claim("E3.avoids-strict", "exp3", "Exp 3, stricter reading of E3.avoids: the final route crosses at most half the "
          "optimal path's share of zone cells",
          "the agent's policy avoided the teacher's erroneous zone (read strictly: the route stays out of most of it)",
          f"The report's first criterion, kept as a named stricter reading (docs/readings.md): the share of the "
          f"route's distinct cells inside the zone, on the final actor's greedy route and on the last episode's "
          f"trajectory (routes that reach the goal), must have a CI upper bound below {STRICT_FACTOR:g} x the optimal "
          "path's share. No control: it asks more than the paper, whose Fig 6 route crosses the zone.", avoids_strict,
          ("fig6",)),
]
