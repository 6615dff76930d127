"""Build the reproduction report: Figs 4-8 and ``report.md`` from the run store, and nothing else.

``build_report(store_root, report_dir)`` is what ``tirl reproduce`` calls once its runs are in the
store. Everything it writes is computed from ``tirl_logging``'s readers with polars and numpy
(``metrics``, ``claims``): a store copied from another machine gives the same report. The engine
is never run here. The figures are the chart definitions the dashboard draws (``figures``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import polars as pl

import tirl_logging
from tirl_logging.layout import make_output_folder
from tirl_core.spec.records import variant_order
from tirl_core.spec.atomic_file import replace_from_temp, write_atomic

from . import figures, registry, stats
from .curves import curves_chart
from . import markdown as md
from .claims import CLAIMS, EXPERIMENTS, Context, claim_measurements, claim_verdicts, exp3
from .claims.exp2 import swap_of
from .markdown import pick_run
from .placement import placement_section


def _episode_trajectory(store, run_id: str, episode: int, teacher: int) -> tuple[list, np.ndarray]:
    col = f"trust_t{teacher}"
    df = (store.steps([run_id], sort=False).filter(pl.col("episode") == episode)
          .select("step", "state", col).collect().sort("step"))
    n = int(store.runs(run_id=run_id)["maze_size"][0])
    cells = [divmod(int(s), n) for s in df["state"].to_list()]
    return cells, df[col].cast(pl.Float64).to_numpy()


def trust_figure(store, run_id: str, episode: int, teacher: int, title: str, *, all_zones: bool = False):
    """Two panels: the episode's trajectory coloured by the trust the agent used (the paper's view)
    and the whole trust map at the end of the episode; walls, optimal path and the zone drawn."""
    import altair as alt
    doc = store.maze(run_id)
    names = [t["name"] for t in doc["teachers"]]
    geometries = figures.zone_geometries(doc)
    zones = geometries if all_zones else [geometries[teacher]]
    znames = names if all_zones else [names[teacher]]
    cells, values = _episode_trajectory(store, run_id, episode, teacher)
    walls = np.asarray(doc["walls"], dtype=bool)
    cell_px = max(3, min(9, 420 // walls.shape[0]))
    traj = figures.trust_map_chart(walls, path=doc["optimal_path"], zones=zones, trajectory=cells,
                                  trajectory_values=values, title=f"trust along the trajectory ({len(cells)} steps)",
                                  cell=cell_px, teacher_names=znames, segments=doc["wall_segments"])
    tmap = store.trust_map(run_id, episode, teacher).astype(float)
    full = figures.trust_map_chart(walls, values=np.where(walls, np.nan, tmap), path=doc["optimal_path"], zones=zones,
                                  title="whole trust map at the end of the episode", cell=cell_px, teacher_names=znames,
                                  segments=doc["wall_segments"])
    return alt.hconcat(traj, full).properties(title=alt.TitleParams(title, fontSize=14, anchor="start"))


def build_figures(ctx: Context, report_dir: Path) -> dict[str, dict]:
    """Fig 4a-d, 5a-c, 6, 7a-b (paper reading) and Fig 8 (total steps per reading); PNG + SVG each.
    Returns name -> {'files': [...], 'caption': ...}; a figure without data is skipped with a note."""
    store, runs, out = ctx.store, ctx.runs, {}
    paper = runs.filter(pl.col("variant") == "paper")
    letters = dict(zip(EXPERIMENTS, "abcd"))
    titles = {"exp1": "Exp 1: expert teacher", "exp2": "Exp 2: expert, then non-expert from episode 120",
              "exp3": "Exp 3: non-expert teacher (one zone)", "exp4": "Exp 4: two non-expert teachers"}
    for exp in EXPERIMENTS:
        name = f"fig4{letters[exp]}_{exp}"
        ids = paper.filter(pl.col("experiment") == exp)["run_id"].to_list()
        if not ids:
            out[name] = {"files": [], "caption": f"no paper-reading runs of {exp} in the store"}
            continue
        eps = ctx.episodes.filter(pl.col("run_id").is_in(ids)).join(
            paper.select("run_id", pl.col("sparsity").cast(pl.Float64)), on="run_id")
        curves = stats.group_curves(eps, "sparsity", value="length")
        swap = swap_of(paper.filter(pl.col("experiment") == exp))   # each run's own, from its schedule
        n_seeds = paper.filter(pl.col("experiment") == exp).group_by("sparsity").len()["len"].max()
        chart = curves_chart(curves, "sparsity", title=f"Fig 4{letters[exp]}. {titles[exp]} "
                                                     f"(mean and 95% band over {n_seeds} seeds)",
                             swap_episode=swap, width=620, height=340)
        out[name] = {"files": figures.save_chart(chart, report_dir / name),
                     "caption": f"Fig 4{letters[exp]}: {titles[exp]}. Steps to complete each episode (log scale) vs "
                                "episode, mean over seeds and 95% bootstrap band, per sparsity; a run that has "
                                "converged keeps its last-10-episode mean."}
        if exp == "exp2" and swap is not None:
            lo, hi = swap - 20, swap + 60
            zoom = stats.group_curves(eps, "sparsity", value="length", episode_range=(lo, hi))
            chart = curves_chart(zoom, "sparsity", title=f"Fig 4b (zoom). Exp 2, episodes {lo}-{hi}, linear axis",
                                 log_y=False, swap_episode=swap, width=620, height=300)
            out["fig4b_exp2_zoom"] = {
                "files": figures.save_chart(chart, report_dir / "fig4b_exp2_zoom"),
                "caption": f"Fig 4b zoomed on the swap: episodes {lo}-{hi} on a linear axis, where the drop of "
                           "E2.drop and its recovery (E2.vanishes) are visible."}
    maps = []
    rid = pick_run(runs, "exp2")
    swap = None if rid is None else ctx.metrics.filter(pl.col("run_id") == rid)["swap_episode"][0]
    if rid is not None and swap is not None:
        last = int(ctx.metrics.filter(pl.col("run_id") == rid)["last_episode"][0])
        for letter, ep, what in (("a", swap - 1, f"episode {swap - 1} (before the swap)"),
                                 ("b", swap, f"episode {swap} (just after the swap)"),
                                 ("c", last, f"last episode ({last})")):
            maps.append((f"fig5{letter}", rid, ep, 0, f"Fig 5{letter}. Exp 2, {what}", False))
    rid = pick_run(runs, "exp3")
    if rid is not None:
        last = int(ctx.metrics.filter(pl.col("run_id") == rid)["last_episode"][0])
        maps.append(("fig6", rid, last, 0, f"Fig 6. Exp 3, last episode ({last})", False))
    rid = pick_run(runs, "exp4")
    if rid is not None:
        last = int(ctx.metrics.filter(pl.col("run_id") == rid)["last_episode"][0])
        names = [t["name"] for t in store.maze(rid)["teachers"]]
        for k, letter in zip(range(len(names)), "ab"):
            maps.append((f"fig7{letter}", rid, last, k, f"Fig 7{letter}. Exp 4, last episode ({last}): trust in "
                                                        f"{names[k]} (teacher {k}), its own zone", False))
    for name, rid, ep, k, title, all_zones in maps:
        row = runs.filter(pl.col("run_id") == rid).row(0, named=True)
        full_title = f"{title} — run {rid} (sparsity {row['sparsity']:g}, seed {row['seed']})"
        chart = trust_figure(store, rid, ep, k, full_title, all_zones=all_zones)
        out[name] = {"files": figures.save_chart(chart, report_dir / name),
                     "caption": f"{title}. Run `{rid}` (paper reading, sparsity {row['sparsity']:g}, seed "
                                f"{row['seed']}). Left: the cells the episode visits, coloured by the trust the agent "
                                "used at its last visit (the paper's view); right: the whole trust map at the end of "
                                "the episode. Dark: walls; magenta: the optimal path; box: the teacher's erroneous "
                                "zone; red = low trust, green = high."}
    out.update(_reading_figures(ctx, report_dir))
    out.update(_trust_detection_figure(ctx, report_dir))
    return out


def _trust_detection_figure(ctx: Context, report_dir: Path) -> dict[str, dict]:
    """Fig 6b: per Exp 3 run group (reading x sparsity), final trust on the final greedy route's cells
    inside and outside the zone, beside its Exp 1 control (exp3.route_trust)."""
    m = ctx.metrics.filter((pl.col("experiment") == "exp3") & (pl.col("sparsity") > 0))
    rows = []
    for variant in [v for v in variant_order() if v in set(m["variant"].to_list())]:
        for s in sorted(m.filter(pl.col("variant") == variant)["sparsity"].unique().to_list()):
            ids = m.filter((pl.col("variant") == variant) & (pl.col("sparsity") == s))["run_id"].to_list()
            trust = exp3.route_trust(ctx, variant, s, ids)
            for (who,), grp in sorted(trust.group_by("who"), key=lambda kv: kv[0][0] != "Exp 3"):
                for col, where in (("trust_route_in", "inside the zone"), ("trust_route_out", "outside the zone")):
                    v = grp[col].drop_nulls().to_numpy()
                    if not len(v):
                        continue
                    key = {"reading": variant, "sparsity": f"{s:g}", "who": who, "where": where}
                    rows += [{**key, "kind": "run", "value": float(x), "lo": None, "hi": None} for x in v]
                    c, lo, hi = stats.mean_ci(v)
                    rows.append({**key, "kind": "mean", "value": c, "lo": lo, "hi": hi})
    name = "fig6b_exp3_trust_detection"
    if not rows:
        return {name: {"files": [], "caption": "no Exp 3 runs with a teacher in the store"}}
    threshold = float(m["tthr"].drop_nulls().mean())
    chart = figures.trust_detection_chart(pl.DataFrame(rows), threshold, title="Fig 6b. Exp 3 against Exp 1: final "
                                          "trust on the final greedy route's cells, inside and outside the zone")
    return {name: {"files": figures.save_chart(chart, report_dir / name),
                   "caption": "Fig 6b: per Exp 3 run group (reading × sparsity), the trust in the teacher at the end "
                              "of the last episode on the cells of the final actor's greedy route, inside the Exp 3 "
                              "zone (red) and outside it (blue), beside the Exp 1 control (expert teacher, same "
                              "sparsity and seeds, measured on the same zone): a dot per run, the mean with its 95% "
                              f"bootstrap CI, the trust threshold Tthr = {threshold:g} dashed (the paper's Figs 5c, 6 "
                              "and 7: very low trust where the route crosses the zone, high elsewhere)."}}


def _reading_figures(ctx: Context, report_dir: Path) -> dict[str, dict]:
    import altair as alt
    out = {}
    m = ctx.metrics.filter(pl.col("variant").is_in(variant_order()) & (pl.col("sparsity") > 0))
    order = variant_order()
    for exp in ("exp2", "exp3", "exp4"):
        sub = m.filter(pl.col("experiment") == exp)
        levels = sorted(sub.filter(pl.col("variant") != "paper")["sparsity"].unique().to_list())
        panels = []
        for s in levels:
            rows = []
            for v in order:
                vals = sub.filter((pl.col("variant") == v) & (pl.col("sparsity") == s))["total_steps"].to_numpy()
                if len(vals):
                    c, lo, hi = stats.mean_ci(vals)
                    rows.append({"reading": v, "total_steps": c, "lo": lo, "hi": hi})
            if rows:
                panels.append(figures.points_ci_chart(pl.DataFrame(rows), "reading", "total_steps", "lo", "hi",
                                                     title=f"sparsity {s:g}", log_x=True, width=260,
                                                     value_title="total steps (log)"))
        if not panels:
            continue
        name = f"fig8_{exp}_readings"
        chart = alt.hconcat(*panels).properties(title=alt.TitleParams(
            f"Fig 8 ({exp}). Mean total steps per reading, 95% CI over seeds (log scale)", anchor="start"))
        out[name] = {"files": figures.save_chart(chart, report_dir / name),
                     "caption": f"Fig 8 ({exp}): mean total steps to the end of training under each reading and "
                                "baseline, per sparsity, with 95% bootstrap CIs (log scale)."}
    return out


def build_report(store_root: str | Path, report_dir: str | Path, quick: bool = False) -> Path:
    """Write Figs 4-8 (PNG + SVG), claims.csv, run_metrics.csv and report.md into ``report_dir``
    from the store at ``store_root``; returns the path of report.md."""
    t0 = time.perf_counter()
    root, report_dir = Path(store_root), Path(report_dir)
    store = tirl_logging.open_store(root)
    make_output_folder(root, report_dir)   # never through a planted link
    # One listing for the whole report: it makes several lookups per run (maps, policies, mazes) and
    # each would list every run folder again (quadratic: ~45% of the full grid's report under py-spy).
    with store.listed_once():
        ctx = Context(store)
        if ctx.runs.height == 0:
            raise tirl_logging.StoreError(f"no complete runs in {root}: nothing to report")
        meas = claim_measurements(store, context=ctx)
        verdicts = claim_verdicts(meas)
        figs = build_figures(ctx, report_dir)
        _write_csv(meas, report_dir / "claims.csv")
        _write_csv(registry.ordered(ctx.metrics), report_dir / "run_metrics.csv")
        lines = ["# TIRL reproduction report", "",
                 f"Generated {time.strftime('%Y-%m-%d %H:%M:%S %Z')} by `tirl_report.build_report` from the run store "
                 f"`{root}`. Paper: Rutard, Sigaud, Chetouani, *TIRL: Enriching Actor-Critic RL with non-expert human "
                 "teachers and a Trust Model* (Sections IV–V).", ""]
        lines += md.grid_section(ctx, root, report_dir, quick)
        lines += md.summary_section(verdicts)
        lines += md.method_section().splitlines() + [""]
        lines += md.protocol_section().splitlines() + [""]
        lines += md.left_out_lines(store)
        lines += ["## Claims", ""]
        for claim in CLAIMS:
            lines += md.claim_section(claim, meas, verdicts, figs)
        lines += placement_section(ctx)
        lines += md.baselines_section(ctx)
        lines += md.figures_section(figs)
        lines += [f"*Report built in {time.perf_counter() - t0:.0f} s.*", ""]
    path = report_dir / "report.md"
    write_atomic(path, "\n".join(lines))          # never through a planted temporary name
    return path


def _write_csv(df: pl.DataFrame, path: Path) -> None:
    replace_from_temp(path, lambda tmp: df.select([c for c in df.columns if df.schema[c] != pl.Object]).write_csv(tmp))
