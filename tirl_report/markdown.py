"""report.md: the sections, tables and number formats of the reproduction report.

Long prose lives in ``templates/*.md`` (package data), read with ``template(name)`` and filled with
``str.format`` (so ``{{`` and ``}}`` stand for literal braces there); the tables are built here
from the claims' measurements and the run metrics.
"""

from __future__ import annotations

import math
import os
import re
from importlib import resources
from pathlib import Path

import polars as pl

from tirl_core.spec.records import variant_order

from . import stats
from .metrics import FIXED_EPISODES
from .claims import (CLAIMS, NOT_MEASURABLE, NOT_REPRODUCED, PARTLY, REPRODUCED, VERDICT_MARK, Claim, Context, exp2,
                     exp3)
from .claims.exp1 import FINAL_TOL


def template(name: str, **values) -> str:
    """The text of ``templates/<name>``, formatted with ``values`` (str.format)."""
    return resources.files("tirl_report").joinpath("templates", name).read_text(encoding="utf-8").format(**values)


def method_section() -> str:
    return template("method.md", N_BOOT=stats.N_BOOT, BOOT_SEED=stats.BOOT_SEED, RECOVERY_MAX=exp2.RECOVERY_MAX,
                    FINAL_TOL=FINAL_TOL, SAME_TOL=exp2.SAME_TOL, DROP_MIN=exp2.DROP_MIN,
                    AVOID_FACTOR=exp3.AVOID_FACTOR, N_PERM=stats.N_PERM, ALPHA=stats.ALPHA)


def protocol_section() -> str:
    return template("protocol.md")


def pick_run(runs: pl.DataFrame, experiment: str, sparsity: float = exp3.PAPER_OPTIMUM) -> str | None:
    """The run the trust-map figures show: paper reading, the sparsity > 0 closest to 0.6, lowest seed."""
    cand = runs.filter((pl.col("experiment") == experiment) & (pl.col("variant") == "paper") & (pl.col("sparsity") > 0))
    if cand.height == 0:
        return None
    cand = cand.with_columns((pl.col("sparsity") - sparsity).abs().alias("_d")).sort("_d", "seed", "run_id")
    return str(cand["run_id"][0])


def fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    v = float(v)
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    if a >= 0.01:
        return f"{v:.3f}"
    return f"{v:.2g}"


def value_ci(row: dict) -> str:
    if row["value"] is None:
        return "–"
    if row["lo"] is None and row["hi"] is None:
        return fmt(row["value"])
    return f"{fmt(row['value'])} [{fmt(row['lo'])}, {fmt(row['hi'])}]"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    def cell(x):
        return str(x).replace("|", "\\|").replace("\n", " ")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return lines


def store_size(root: Path, exclude: Path | None = None) -> tuple[int, int]:
    """(bytes, files) under the store root, the report folder excluded (what ``du`` counts, roughly)."""
    total = files = 0
    exclude = exclude.resolve() if exclude is not None else None
    for dirpath, dirnames, filenames in os.walk(root):
        if exclude is not None and Path(dirpath).resolve().is_relative_to(exclude):
            dirnames[:] = []
            continue
        for f in filenames:
            try:
                total += os.lstat(os.path.join(dirpath, f)).st_size
                files += 1
            except OSError:
                pass
    return total, files


def human_bytes(n: int) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if n < 1024 or unit == "TB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n:.1f} TB"


def grid_section(ctx: Context, root: Path, report_dir: Path, quick: bool) -> list[str]:
    runs = ctx.runs
    all_runs = ctx.store.runs()
    size, files = store_size(root, report_dir)
    lines = ["## The grid and the store", ""]
    status = all_runs.group_by("status").len().sort("status")
    lines.append(f"- Store: `{root}` — {all_runs.height} run folders ("
                 + ", ".join(f"{n} {s}" for s, n in status.iter_rows()) + f"), {files:,} files, "
                 f"{human_bytes(size)} on disk (report folder excluded); {int(runs['total_steps'].sum() or 0):,} "
                 "environment steps stored, one Parquet row each.")
    if quick:
        lines.append("- **Quick grid** (`--quick`): few seeds and sparsities; the verdicts below are a smoke test of "
                     "the pipeline, not a reproduction. Run `tirl reproduce` without `--quick` for the paper's grid.")
    lines.append("- Only complete runs are used; incomplete, failed or stale folders are listed above and ignored.")
    if runs.height:
        any_run = runs.row(0, named=True)
        maze_cols = {k: any_run.get(k) for k in ("maze.size", "maze.generator", "maze.loops", "maze.seed")}
        sizes = sorted(runs["maze_size"].unique().to_list())
        rid = pick_run(runs, "exp3") or str(runs["run_id"][0])
        mdoc = ctx.mazes(rid)
        edge = maze_cols["maze.size"]
        which = f"sizes {sizes}" if len(sizes) > 1 else "every run"
        lines.append(f"- Maze: {edge}×{edge} ({which}), {mdoc['model']} walls, generator "
                     f"`{maze_cols['maze.generator']}`, loops {maze_cols['maze.loops']}, maze seed "
                     f"{maze_cols['maze.seed']}; optimal path {len(mdoc['optimal_path']) - 1} moves "
                     f"({len(mdoc['optimal_path'])} cells). Zones (square, edge from the presets) are placed on the "
                     "optimal path: Exp 2/3 halfway, Exp 4 at 30 % and 70 % of the path (see Figs 5–7).")
        tthr = sorted(runs["tthr"].drop_nulls().unique().to_list())
        lines.append(f"- Trust threshold Tthr = {', '.join(f'{t:g}' for t in tthr)} (Table I); every other "
                     "hyper-parameter as in Table I (`docs/config.md`).")
    lines += ["", "Runs per reading and experiment (sparsities; seeds):", ""]
    rows = []
    for (variant, exp), grp in sorted(runs.group_by("variant", "experiment"),
                                      key=lambda kv: (variant_key(kv[0][0]), kv[0][1])):
        sp = sorted(grp["sparsity"].drop_nulls().unique().to_list())
        seeds = sorted(grp["seed"].unique().to_list())
        nc = grp.filter(~pl.col("converged").fill_null(False) & (pl.col("outcome") != FIXED_EPISODES))
        mm = ctx.metrics.filter(pl.col("run_id").is_in(grp["run_id"].implode()))
        cut = int((mm["cut_episodes"].fill_null(0) > 0).sum()) if "cut_episodes" in mm.columns else 0
        trapped = int((grp["outcome"] == "trapped").sum())
        shared = int(grp["shared"].is_not_null().sum()) if "shared" in grp.columns else 0
        rows.append([variant, exp, grp.height, ", ".join(f"{s:g}" for s in sp) or "–",
                     f"{len(seeds)} ({seeds[0]}–{seeds[-1]})", nc.height, trapped, cut, shared,
                     f"{int(grp['total_steps'].sum() or 0):,}", f"{float(grp['wall_time_s'].sum() or 0):.0f}"])
    lines += table(["reading", "experiment", "runs", "sparsities", "seeds", "not converged", "trapped",
                    "runs with cut episodes", "shared", "steps", "engine s"], rows)
    lines += ["", template("grid_notes.md").strip(), ""]
    lines += shared_lines(runs)
    nc = (ctx.metrics.filter(~pl.col("converged").fill_null(False) & (pl.col("outcome") != FIXED_EPISODES)
                             & (pl.col("variant") != "no-teacher"))
          .group_by("variant", "experiment", "sparsity").agg(pl.len().alias("n"),
                                                              pl.col("cut_episodes").mean().alias("cut")))
    if nc.height:
        totals = ctx.metrics.group_by("variant", "experiment", "sparsity").len()
        nc = nc.join(totals, on=["variant", "experiment", "sparsity"])
        cells = [f"`{r['variant']}` {r['experiment']} sparsity {r['sparsity']:g}: {r['n']}/{r['len']} "
                 f"(mean {r['cut']:.0f} cut episodes)"
                 for r in sorted(nc.iter_rows(named=True), key=lambda r: (variant_key(r["variant"]), r["experiment"],
                                                                          r["sparsity"]))]
        lines += ["**Runs that did not converge** (trapped or out of episodes): " + "; ".join(cells) + ".", ""]
    lines += timing_lines(runs)
    return lines


def shared_lines(runs: pl.DataFrame) -> list[str]:
    """Which runs were computed once for many (docs/schema.md, "Shared runs")."""
    if "shared" not in runs.columns or runs["shared"].drop_nulls().len() == 0:
        return []
    shared = runs.filter(pl.col("shared").is_not_null())
    by = shared.group_by("shared").agg(pl.col("experiment").sort().unique(maintain_order=True).alias("experiments"))
    combos = by.group_by(pl.col("experiments").list.join(", ")).len().sort("len", descending=True)
    what = "; ".join(f"{n} of {exps}" for exps, n in combos.iter_rows())
    return [f"**Shared runs**: {shared.height} runs read {shared['shared'].n_unique()} trajectories, each computed "
            f"once (their teachers never speak, so each run is, step for step, the run without them; "
            f"`docs/schema.md`, Shared runs): {what}. Their *engine s* is the shared computation's time up to "
            "where each run stopped, counted once per run.", ""]


def timing_lines(runs: pl.DataFrame) -> list[str]:
    """Wall time per reading block from the manifests (first start to last finish; one sweep runs the
    blocks one after another, so the spans add up to the sweep's wall time)."""
    if "started" not in runs.columns or runs["started"].drop_nulls().len() == 0:
        return []
    t = runs.with_columns(pl.col("started").str.to_datetime(time_zone="UTC", strict=False),
                          pl.col("finished").str.to_datetime(time_zone="UTC", strict=False))
    rows, total = [], 0.0
    for (variant,), grp in sorted(t.group_by("variant"), key=lambda kv: variant_key(kv[0][0])):
        span = (grp["finished"].max() - grp["started"].min()).total_seconds()
        total += span
        rows.append([f"`{variant}`", grp.height, f"{int(grp['total_steps'].sum() or 0):,}",
                     f"{float(grp['wall_time_s'].sum() or 0):.0f}", f"{span:.0f}"])
    whole = (t["finished"].max() - t["started"].min()).total_seconds()
    lines = ["Wall time per block (from the run manifests):", ""]
    lines += table(["block", "runs", "steps", "engine s (sum over runs)", "wall s (first start → last finish)"], rows)
    return lines + ["", f"First run started → last run finished: {whole:.0f} s.", ""]


def variant_key(v: str) -> int:
    order = variant_order() + ["no-teacher", "custom"]
    return order.index(v) if v in order else len(order)


def summary_section(verdicts: pl.DataFrame) -> list[str]:
    variants = [v for v in variant_order() if v in set(verdicts["variant"].to_list())]
    lines = ["## Summary: claim × reading", "",
             template("summary_intro.md").strip(), ""]
    short = {REPRODUCED: "✅", PARTLY: "◐", NOT_REPRODUCED: "❌", NOT_MEASURABLE: "–"}
    rows = []
    for claim in CLAIMS:
        row = [f"[{claim.id}](#{anchor(claim)})"]
        for v in variants:
            hit = verdicts.filter((pl.col("claim") == claim.id) & (pl.col("variant") == v))
            row.append(short[hit["verdict"][0]] + (f" {hit['units_passed'][0]}/{hit['units_judged'][0]}"
                                                    if hit["verdict"][0] == PARTLY else "") if hit.height else "")
        rows.append(row)
    lines += table(["claim"] + [f"`{v}`" for v in variants], rows)
    lines += ["", "Per reading, the claims in each verdict class:", ""]
    for v in variants:
        sub = verdicts.filter(pl.col("variant") == v)
        parts = []
        for verdict in (REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_MEASURABLE):
            ids = [c.id for c in CLAIMS if c.id in set(sub.filter(pl.col("verdict") == verdict)["claim"].to_list())]
            if ids:
                parts.append(f"{verdict} ({len(ids)}): " + ", ".join(ids))
        lines.append(f"- `{v}` — " + "; ".join(parts) + ".")
    return lines + [""]


def anchor(claim: Claim) -> str:
    return claim.id.lower().replace(".", "").replace(" ", "-")


def claim_section(claim: Claim, meas: pl.DataFrame, verdicts: pl.DataFrame, figures: dict) -> list[str]:
    lines = [f'<a id="{anchor(claim)}"></a>', f"### {claim.id} — {claim.title}", "",
             f"> Paper: “{claim.paper}”", "", f"**Criterion.** {claim.criterion}", ""]
    figs = [f for f in claim.figures if figures.get(f, {}).get("files")]
    if figs:
        lines.append("Figures: " + ", ".join(f"[{f}]({f}.png) ([svg]({f}.svg))" for f in figs) + ".")
        lines.append("")
    v = verdicts.filter(pl.col("claim") == claim.id)
    if v.height == 0:
        return lines + ["Not measured: no runs of this experiment in the store.", ""]
    m = meas.filter(pl.col("claim") == claim.id)
    rows = []
    for variant in sorted(v["variant"].to_list(), key=variant_key):
        vr = v.filter(pl.col("variant") == variant).row(0, named=True)
        rows.append([f"`{variant}`", VERDICT_MARK[vr["verdict"]], f"{vr['units_passed']}/{vr['units_judged']}",
                     vr["passed_units"] or "–"])
    lines += ["**Verdicts.**", ""] + table(["reading", "verdict", "cells passed", "passing cells"], rows) + [""]
    tests = m.filter(pl.col("test").is_not_null())
    rows = []
    for r in sorted(tests.iter_rows(named=True), key=lambda r: (variant_key(r["variant"]), r["unit"])):
        mark = "✅" if r["passes"] else ("❌" if r["passes"] is False else "–")
        rows.append([f"`{r['variant']}`", r["unit"], r["quantity"], value_ci(r),
                     "–" if r["n"] is None else r["n"], r["test"], mark])
    lines += ["**Tests** (value [95% CI], n = runs or levels):", ""]
    lines += table(["reading", "cell", "measurement", "value [95% CI]", "n", "criterion", "pass"], rows) + [""]
    info = m.filter(pl.col("test").is_null())
    if info.height:
        rows = [[f"`{r['variant']}`", r["unit"], r["quantity"], value_ci(r), "–" if r["n"] is None else r["n"]]
                for r in sorted(info.iter_rows(named=True), key=lambda r: (variant_key(r["variant"]), r["quantity"],
                                                                           r["unit"]))]
        lines += ["**Context** (not part of the verdict):", ""]
        lines += table(["reading", "cell", "measurement", "value [95% CI]", "n"], rows) + [""]
    return lines


def baselines_section(ctx: Context) -> list[str]:
    m = ctx.metrics
    lines = ["## Speed per condition (total steps)", "",
             "Mean total environment steps to the end of training (sum of episode lengths; Exp 2: 240 episodes), "
             "95% bootstrap CI over seeds, and the mean number of episodes. The no-teacher baseline is the "
             "actor-critic alone on the same maze.", ""]
    rows = []
    nt = m.filter(pl.col("variant") == "no-teacher")
    if nt.height:
        c, lo, hi = stats.mean_ci(nt["total_steps"].to_numpy())
        rows.append(["`no-teacher`", "none", "–", nt.height, f"{fmt(c)} [{fmt(lo)}, {fmt(hi)}]",
                     fmt(float(nt["n_episodes"].mean())), f"{nt['converged'].mean():.2f}"])
    for (variant, exp, s), grp in sorted(m.filter(pl.col("variant") != "no-teacher").group_by(
            "variant", "experiment", "sparsity"), key=lambda kv: (kv[0][1], variant_key(kv[0][0]), kv[0][2] or 0)):
        c, lo, hi = stats.mean_ci(grp["total_steps"].to_numpy())
        rows.append([f"`{variant}`", exp, f"{s:g}", grp.height, f"{fmt(c)} [{fmt(lo)}, {fmt(hi)}]",
                     fmt(float(grp["n_episodes"].mean())), f"{grp['converged'].mean():.2f}"])
    lines += table(["reading", "experiment", "sparsity", "runs", "total steps [95% CI]", "episodes",
                     "converged"], rows)
    return lines + [""]


def figures_section(figures: dict) -> list[str]:
    lines = ["## Figures", ""]
    for name, fig in figures.items():
        if not fig["files"]:
            lines += [f"- {name}: {fig['caption']}", ""]
            continue
        lines += [f"![{name}]({name}.png)", "", f"*{fig['caption']}* ([PNG]({name}.png), [SVG]({name}.svg))", ""]
    return lines


# ----------------------------------------------------------------------------- runs left out (issue 18)
# The store decides what is a result (a damaged, foreign or symlinked run is listed "corrupt" with its
# reason); the report says which run folders it left out or flagged and why, in text that cannot
# become markup (a folder name or an error is anyone's text).

LEFT_OUT_SHOWN = 50
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()#!<>~$:])")  # as dashboard.data.md_escape; "|": table()


def literal(text: object, cap: int = 300) -> str:
    """Store text as literal markdown on one line (no image, link or HTML can come out of it)."""
    flat = " ".join(str(text).split())
    return _MARKDOWN_SPECIAL.sub(r"\\\1", flat if len(flat) <= cap else flat[:cap - 1] + "…")


def left_out_lines(store) -> list[str]:
    """The run folders that are not results (corrupt, failed, incompatible, stale, running) or whose
    learned values diverged, each with the store's reason."""
    runs = store.runs()
    odd = runs.filter((pl.col("status") != "complete") | (pl.col("outcome") == "diverged")).sort("status", "run_id")
    if odd.height == 0:
        return ["- **Runs left out or flagged.** None: every run folder of the store is a complete result.", ""]
    kinds = odd.select(pl.when(pl.col("status") == "complete").then(pl.lit("diverged")).otherwise("status")
                       .alias("kind"))
    counts = ", ".join(f"{n} {kind}" for kind, n in kinds.group_by("kind").len().sort("kind").iter_rows())
    lines = [f"- **Runs left out or flagged.** {odd.height} run folder(s) ({counts}). A damaged, copied or "
             "symlinked run is *corrupt* and never read; failed, stale, running and incompatible runs are not "
             "results; a *diverged* run (its learned values overflowed) is a complete result up to the "
             "divergence.", ""]
    rows = [[literal(r["run_id"], 80), r["status"], literal(r["outcome"] or "–"), literal(r["error"] or "–")]
            for r in odd.head(LEFT_OUT_SHOWN).iter_rows(named=True)]
    lines += table(["run folder", "status", "outcome", "reason"], rows)
    if odd.height > LEFT_OUT_SHOWN:
        lines.append(f"\n… and {odd.height - LEFT_OUT_SHOWN} more (`tirl runs` lists them all).")
    return lines + [""]
