"""The teachers suite's report (beside the registry it takes its labels from, outside the
``teachers_suite`` package the registry imports): per error model, trust detection over episodes (AUC with CIs), the
reliability diagram, the benefit table (total steps against no teacher, trust=off and trust=oracle,
with CIs) and one verdict line; ``report.md`` with its figures and CSVs, from the store only.

Verdict rules (fixed before looking at the numbers, stated in the report):
- detection, from the AUC at the end of training over the states of the last trajectory (where the
  agent now acts, so where trust decides) of every trust-model run of the model pooled (its levels and
  sparsities; 95% bootstrap CI over runs): *detects it* when the CI's lower end is >= DETECTS,
  *partly* when >= PARTLY, else *does not*; the same over all visited states is shown beside it; a
  model whose instructions are always right has nothing to detect (the line reports its trust level);
- benefit, per cell (level x sparsity) the ratio of mean total steps, trust model / trust=off, with its
  95% CI: it *pays off* when more than half of the cells save steps (CI below 1) and none costs (CI
  above 1), *costs* in the mirror case, *in some cells* when fewer do, *mixed* when both happen.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import polars as pl

import tirl_logging
from tirl_core.experiments.teacher_suite import ADVICE, MODELS, SPARSITIES, TIRL, TRUST_SOURCES
from tirl_core.spec.atomic_file import replace_from_temp, write_atomic
from tirl_logging.layout import make_output_folder

from . import figures, registry, stats
from .markdown import fmt, table
from .teachers_suite import figures as suite_figures
from .teachers_suite.leaderboard import NO_TEACHER, leaderboard, method_reliability, pooled_auc, significant
from .teachers_suite.metrics import suite_metrics, suite_runs

DETECTS, PARTLY = 0.75, 0.55


def _ci(values) -> tuple[float, float, float]:
    return stats.mean_ci(np.asarray(values, dtype=float))


def _text(c: tuple[float, float, float], digits: str = ".2f") -> str:
    v, lo, hi = c
    if v != v:
        return "–"
    return f"{v:{digits}} [{lo:{digits}}, {hi:{digits}}]"


def benefit_rows(table_: pl.DataFrame, baseline: np.ndarray) -> pl.DataFrame:
    """Per (model, level, sparsity): mean total steps of the trust-model runs and their ratios to no
    teacher, trust=off and trust=oracle of the same cell (95% CIs, runs resampled per group)."""
    rows = []
    for (model, level, sparsity), cell in table_.group_by("model", "error_setup", "sparsity", maintain_order=True):
        steps = {t: cell.filter(pl.col("trust") == t)["total_steps"].cast(pl.Float64).to_numpy() for t in TRUST_SOURCES}
        mine = steps["model"]
        row = {"model": model, "level": level, "sparsity": sparsity, "runs": len(mine),
               "not_converged": int((~cell.filter(pl.col("trust") == "model")["converged"].fill_null(False)).sum()),
               "steps": _ci(mine)}
        row["vs_none"] = stats.ratio_ci(mine, baseline) if len(baseline) else (np.nan,) * 3
        for t in ("off", "oracle"):
            row[f"vs_{t}"] = stats.ratio_ci(mine, steps[t]) if len(steps[t]) else (np.nan,) * 3
        rows.append(row)
    return pl.DataFrame(rows) if rows else pl.DataFrame()


def verdict(name: str, auc: tuple, auc_visited: tuple, benefit: pl.DataFrame, model_runs: pl.DataFrame,
            tthr: float) -> str:
    v, lo, _ = auc
    if v != v:
        share = float((model_runs["trust_visited"] < tthr).mean()) if model_runs.height else float("nan")
        mean_t = float(model_runs["trust_visited"].mean()) if model_runs.height else float("nan")
        detect = (f"nothing to detect (its instructions are always right); mean trust on visited states "
                  f"{fmt(mean_t)}, below Tthr in {share:.0%} of the runs' means")
    else:
        word = "detects it" if lo >= DETECTS else "partly detects it" if lo >= PARTLY else "does not detect it"
        detect = (f"trust {word} (pooled AUC on the final trajectories {_text(auc)}, over all visited states "
                  f"{_text(auc_visited)})")
    saves = sum(1 for r in benefit["vs_off"].to_list() if r[2] < 1)
    costs = sum(1 for r in benefit["vs_off"].to_list() if r[1] > 1)
    n = benefit.height
    if saves > n / 2 and costs == 0:
        pay = "it pays off"
    elif costs > n / 2 and saves == 0:
        pay = "it costs steps"
    elif saves and costs:
        pay = "the benefit is mixed"
    elif saves:
        pay = "it pays off in some cells"
    elif costs:
        pay = "it costs steps in some cells"
    else:
        pay = "no clear effect on steps"
    ratios = [r[0] for r in benefit["vs_off"].to_list() if r[0] == r[0]]
    oracle = [r[0] for r in benefit["vs_oracle"].to_list() if r[0] == r[0]]
    mean_ratio = fmt(np.mean(ratios)) if ratios else "–"
    mean_oracle = fmt(np.mean(oracle)) if oracle else "–"
    return (f"**{name}**: {detect}; {pay} (total steps / trust=off: fewer in {saves}, more in {costs} of {n} cells, "
            f"mean ratio {mean_ratio}; / oracle {mean_oracle}).")


def _save(chart, path: Path) -> list[str]:
    return [p.name for p in figures.save_chart(chart, path)]


def build_teachers_report(store_root: str | Path, report_dir: str | Path, quick: bool = False) -> Path:
    """Write report.md, per-model figures (PNG + SVG) and CSVs into ``report_dir`` from the suite's runs in
    the store at ``store_root``; returns the path of report.md."""
    t0 = time.perf_counter()
    root, report_dir = Path(store_root), Path(report_dir)
    store = tirl_logging.open_store(root)
    runs = suite_runs(store)
    if runs.height == 0 or runs.filter(pl.col("model").is_not_null()).height == 0:
        raise tirl_logging.StoreError(f"no complete runs of the teachers suite in {root}: nothing to report "
                                      "(tirl reproduce --suite teachers)")
    make_output_folder(root, report_dir)   # never through a planted link
    per_run, curves, bins, pools = suite_metrics(store, runs)
    baseline = runs.filter(pl.col("model").is_null())["total_steps"].cast(pl.Float64).to_numpy()
    tthr = float(runs["agent.trust_threshold"].drop_nulls()[0]) if "agent.trust_threshold" in runs.columns else 0.6
    tirl = per_run.filter(pl.col("advice") == TIRL)      # the sections below are TIRL's; the leaderboard all
    mine = tirl.filter((pl.col("trust") == "model") & pl.col("model").is_not_null())
    benefit = benefit_rows(tirl.filter(pl.col("model").is_not_null()), baseline)
    boards = {m.name: leaderboard(per_run, baseline, pools, m.name) for m in MODELS}
    boards = {name: board for name, board in boards.items() if board.height}
    reliability = {name: method_reliability(per_run, pools, name) for name in boards}
    t_metrics = time.perf_counter() - t0

    sections, verdicts = [], []
    for m in MODELS:
        model_runs = mine.filter(pl.col("model") == m.name)
        if model_runs.height == 0:
            continue
        cell_benefit = benefit.filter(pl.col("model") == m.name)
        ids = model_runs["run_id"].to_list()
        verdicts.append(verdict(m.name, pooled_auc(pools, ids, "trajectory"), pooled_auc(pools, ids, "visited"),
                                cell_benefit, model_runs, tthr))
        sections += _model_section(m, model_runs, cell_benefit, curves, bins, report_dir)

    n_models = len(verdicts)
    seeds = int(runs["seed"].n_unique())
    size = int(runs["maze_size"].max())
    lines = ["# TIRL teachers suite: which unreliable teachers does trust detect, and does it pay off?", "",
             f"Generated {time.strftime('%Y-%m-%d %H:%M:%S %Z')} by `tirl_report.teachers_report` from the run store "
             f"`{root}` ({'quick grid' if quick else 'full grid'}). Runs: {runs.height} complete "
             f"({n_models} error models, their levels x sparsities {', '.join(f'{s:g}' for s in SPARSITIES)} x trust "
             f"model / off / oracle x {seeds} seeds, and {len(baseline)} no-teacher runs) on the {size}x{size} maze "
             "of the `teachers` preset. Definitions: docs/teachers.md.", "",
             _guard_text(per_run), "",
             "## Verdicts", "", *[f"- {v}" for v in verdicts], "", _method_text(tthr), ""]
    lines += _leaderboard_section(boards, reliability, report_dir)
    lines += sections
    lines += ["## Files", "", "- `run_metrics.csv`: one row per run (detection and calibration at the end, steps)",
              "- `detection_curves.csv`: per run and episode, AUC over visited states and the trajectory",
              "- `calibration_bins.csv`: per run, the reliability diagram's bins at the end",
              "- `benefit.csv`: per model, level and sparsity, mean total steps and the ratios with 95% CIs",
              "- `leaderboard.csv`: per error model and method (advice model or baseline), the leaderboard's numbers "
              "with 95% CIs",
              "- `leaderboard_calibration.csv`: per error model and method with a per-state trust, the pooled "
              "reliability diagram's bins (visited states at the end)", "",
              f"*Metrics in {t_metrics:.0f} s, report in {time.perf_counter() - t0:.0f} s.*", ""]
    _write_csv(per_run, report_dir / "run_metrics.csv")
    _write_csv(_flat(benefit), report_dir / "benefit.csv")
    _write_csv(_flat(pl.concat([b.with_columns(pl.lit(n).alias("model")) for n, b in boards.items()],
                               how="diagonal_relaxed") if boards else pl.DataFrame()), report_dir / "leaderboard.csv")
    _write_csv(pl.concat([b.with_columns(pl.lit(n).alias("model")) for n, b in reliability.items() if b.height])
               if any(b.height for b in reliability.values()) else pl.DataFrame(),
               report_dir / "leaderboard_calibration.csv")
    _write_csv(curves, report_dir / "detection_curves.csv")
    _write_csv(bins, report_dir / "calibration_bins.csv")
    path = report_dir / "report.md"
    write_atomic(path, "\n".join(lines))          # never through a planted temporary name
    return path


def _leaderboard_section(boards: dict[str, pl.DataFrame], reliability: dict[str, pl.DataFrame],
                         report_dir: Path) -> list[str]:
    """The advice models side by side: the summary (each method's steps over TIRL's, per error model) and
    one leaderboard per error model, with the reliability diagram of the methods holding a per-state
    trust."""
    if not boards:
        return []
    label = {mid: registry.LEADERBOARD_BY_ID[mid].label for mid in registry.LEADERBOARD_BY_ID}
    out = ["## Advice models side by side", "",
           "Every advice model (`agent.advice`, docs/advice-models.md) on the same cells (levels x sparsities) and "
           "seeds of each error model, beside TIRL with trust=off and trust=oracle and no teacher. "
           f"*{label['steps_iqm']}*: the IQM of the runs' total steps; *{label['benefit_vs_none']}*: its ratio to "
           f"the no-teacher IQM; *{label['regret_vs_oracle']}*: its difference from TIRL with trust=oracle; "
           f"*{label['ratio_vs_tirl']}*: its ratio to TIRL's (trust model). Brackets: 95% bootstrap CIs over runs; a "
           "difference is **significant** when its CI excludes no difference (1 for a ratio, 0 for a difference). "
           f"*{label['auc_trajectory']}*: for a method with a per-state trust map (Advise's holds max_a P(a | s), "
           f"Bayes' the posterior mean; COACH holds none). *{label['calibration_ece']}*: "
           f"{registry.LEADERBOARD_BY_ID['calibration_ece'].help} Advise's map is how sure its labels make it, not a "
           "probability that the teacher is right: its calibration error says how far the two are apart.", "",
           "### Steps against TIRL, per error model", "",
           "IQM total steps of each method over TIRL's on the same cells (< 1: fewer steps); * significant.", ""]
    methods = [m for m in (*ADVICE, "tirl, trust=off", "tirl, trust=oracle", NO_TEACHER)
               if any(m in b["method"].to_list() for b in boards.values())]
    rows = []
    for name, board in boards.items():
        by = {r["method"]: r for r in board.iter_rows(named=True)}
        cells = []
        for method in methods:
            r = by.get(method)
            if r is None or r["ratio_vs_tirl"][0] != r["ratio_vs_tirl"][0]:
                cells.append("–")
            else:
                cells.append(f"{r['ratio_vs_tirl'][0]:.2f}{'*' if r['significant_vs_tirl'] else ''}")
        rows.append([name, by["tirl"]["runs"] if "tirl" in by else 0, board["method"][0], *cells])
    out += table(["error model", "TIRL runs", "fewest steps", *methods], rows) + [""]
    for name, board in boards.items():
        out += [f"### Leaderboard: {name}", ""]
        head = ["rank", "method", "runs", "not converged", label["steps_iqm"], label["benefit_vs_none"],
                label["regret_vs_oracle"], label["ratio_vs_tirl"], label["auc_trajectory"], label["calibration_ece"]]
        body = []
        for i, r in enumerate(board.iter_rows(named=True), 1):
            ratio = "–" if r["method"] == "tirl" else _text(tuple(r["ratio_vs_tirl"]))
            if r["significant_vs_tirl"]:
                ratio += " **significant**"
            benefit = _text(tuple(r["benefit_vs_none"])) + (" **significant**" if r["method"] != NO_TEACHER and
                                                            significant(tuple(r["benefit_vs_none"]), 1.0) else "")
            body.append([i, f"`{r['method']}`", r["runs"], r["not_converged"], _text(tuple(r["steps_iqm"]), ",.0f"),
                         benefit, _text(tuple(r["regret_vs_oracle"]), ",.0f"), ratio,
                         _text(tuple(r["auc_trajectory"])), _text(tuple(r["calibration_ece"]))])
        out += table(head, body) + [""]
        bins = reliability.get(name, pl.DataFrame())
        if bins.height:
            chart = suite_figures.calibration_chart(
                bins.with_columns(pl.col("method").alias("level"), pl.col("trust").alias("lo"),
                                  pl.col("trust").alias("hi")),
                title=f"{name}: each method's per-state trust against the teacher's true correctness "
                      "(visited states at the end, runs pooled)", facet=None, width=320, height=260,
                color_title="method")
            files = _save(chart, report_dir / f"leaderboard_calibration_{name.replace(' ', '_')}")
            out += [f"![{f}]({f})" for f in files if f.endswith(".png")] + [""]
    return out


def _guard_text(per_run: pl.DataFrame) -> str:
    """How many runs stopped at a guard (trapped, or the episode limit), per trust source: their total
    steps are lower bounds, so they are named next to the numbers they enter."""
    stopped = per_run.filter(~pl.col("converged").fill_null(False))
    if stopped.height == 0:
        return "Every run converged (100 successful episodes in a row)."
    parts = []
    for (source, outcome), part in stopped.group_by(
            pl.when(pl.col("model").is_null()).then(pl.lit("no teacher"))
            .when(pl.col("advice") != TIRL).then(pl.col("advice")).otherwise(pl.col("trust")).alias("source"),
            "outcome", maintain_order=True):
        parts.append(f"{part.height} {outcome} ({source})")
    return ("Runs that stopped at a guard instead of converging, their total steps counting as lower bounds: "
            + ", ".join(sorted(parts)) + ".")


def _method_text(tthr: float) -> str:
    return (f"How to read it. *AUC*: ROC AUC of 1 - T(s) as a score for 'the teacher is wrong at s' over the "
            "states the agent visited (or the last trajectory's), each state weighted by the teacher's true "
            "probability of being wrong there (1 - c(s), from the engine); 1 = trust is lowest exactly where the "
            "teacher errs, 0.5 = no better than chance, and exactly 0.5 for a teacher equally reliable "
            "everywhere (the pooled AUC over a model's levels then asks whether trust is lower for its worse "
            f"levels). *Calibration gap*: mean |T - c| over the bins of the reliability diagram. *Steps / x*: mean "
            f"total steps with the trust model over mean total steps of x (< 1: the trust model needs fewer). "
            f"Trust=oracle sets T(s) = c(s), the best a per-state trust can know; with Tthr = {tthr:g} it follows a "
            f"teacher wherever c(s) >= {tthr:g}. Verdict thresholds: detects when the pooled AUC's CI starts at "
            f">= {DETECTS}, partly at >= {PARTLY} (on the final trajectories: where trust now decides); pays off when "
            "more than half of the cells need fewer steps than trust=off (CI below 1) and none more. Brackets: 95% "
            "bootstrap CIs over runs (seeds). The oracle is the ideal per-state trust under the threshold rule, not "
            "a bound on steps: it refuses a teacher that is right less often than Tthr even where following it "
            "would still help.")


def _model_section(m, model_runs: pl.DataFrame, benefit: pl.DataFrame, curves: pl.DataFrame, bins: pl.DataFrame,
                   report_dir: Path) -> list[str]:
    slug = m.name.replace(" ", "_")
    out = [f"## {m.name}", "", f"{m.about}.", ""]
    header = ["level", "sparsity", "AUC visited", "AUC last trajectory", "calibration gap", "mean T visited",
              "steps", "/ no teacher", "/ trust=off", "/ oracle", "not converged"]
    rows = []
    for b in benefit.sort("level", "sparsity").iter_rows(named=True):
        cell = model_runs.filter((pl.col("error_setup") == b["level"]) & (pl.col("sparsity") == b["sparsity"]))
        rows.append([f"`{b['level']}`", f"{b['sparsity']:g}", _text(_ci(cell["auc_visited"].drop_nans().drop_nulls())),
                     _text(_ci(cell["auc_trajectory"].drop_nans().drop_nulls())),
                     _text(_ci(cell["calibration_gap"])), _text(_ci(cell["trust_visited"])),
                     _text(b["steps"], ",.0f"), _text(b["vs_none"]), _text(b["vs_off"]), _text(b["vs_oracle"]),
                     f"{b['not_converged']}/{b['runs']}"])
    out += table(header, rows) + [""]
    ids = model_runs.select("run_id", pl.col("error_setup").alias("level"), "sparsity")
    per_episode = curves.join(ids, on="run_id")
    curves_m = _episode_curves(per_episode, "auc_visited")
    files = []
    if curves_m.height:
        chart = suite_figures.auc_curves_chart(curves_m, title=f"{m.name}: trust detection over episodes "
                                               "(AUC over visited states, mean and 95% band over seeds)")
        files += _save(chart, report_dir / f"auc_{slug}")
    trust_m = _episode_curves(per_episode, "trust_visited")
    correct_m = _episode_curves(per_episode, "correctness_visited")
    if trust_m.height:
        chart = suite_figures.trust_level_chart(trust_m, correct_m, title=f"{m.name}: mean trust and true correctness "
                                                "over the visited states, per episode (mean and 95% band over seeds)")
        files += _save(chart, report_dir / f"trust_{slug}")
    cal = bins.join(ids, on="run_id")
    if cal.height:
        rows_c = []
        for (g, s, b), part in cal.group_by("level", "sparsity", "bin"):
            center, lo, hi = _ci(part["trust"])
            rows_c.append({"level": g, "sparsity": s, "correctness": float(part["correctness"].mean()), "trust": center,
                           "lo": lo, "hi": hi, "states": int(part["states"].sum())})
        chart = suite_figures.calibration_chart(pl.DataFrame(rows_c).sort("level", "sparsity", "correctness"),
                                                title=f"{m.name}: trust against true correctness at the end "
                                                      "(mean over seeds, 95% CI)")
        files += _save(chart, report_dir / f"calibration_{slug}")
    out += [f"![{f}]({f})" for f in files if f.endswith(".png")] + [""]
    return out


def _episode_curves(per_episode: pl.DataFrame, value: str) -> pl.DataFrame:
    """Per level, sparsity and episode: mean of ``value`` over runs with its 95% bootstrap band."""
    frames = []
    for (s,), part in per_episode.group_by("sparsity"):
        part = part.select("run_id", "level", "episode", value).drop_nans().drop_nulls()
        if part.height:
            frames.append(stats.group_curves(part, "level", value=value).with_columns(pl.lit(s).alias("sparsity")))
    return pl.concat(frames) if frames else pl.DataFrame()


def _flat(benefit: pl.DataFrame) -> pl.DataFrame:
    """The benefit table with each (value, lo, hi) triple as three columns."""
    if benefit.height == 0:
        return benefit
    rows = []
    for r in benefit.iter_rows(named=True):
        out = {}
        for k, v in r.items():
            if isinstance(v, (tuple, list)):
                out[k], out[f"{k}_lo"], out[f"{k}_hi"] = (float(x) for x in v)
            else:
                out[k] = v
        rows.append(out)
    return pl.DataFrame(rows)


def _write_csv(df: pl.DataFrame, path: Path) -> None:
    flat = [c for c in df.columns if df.schema[c] not in (pl.Object,) and not df.schema[c].is_nested()]
    replace_from_temp(path, lambda tmp: df.select(flat).write_csv(tmp))
