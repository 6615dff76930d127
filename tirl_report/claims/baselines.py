"""The baselines: the trust model against trust off, and teaching against no teacher, per experiment."""

from __future__ import annotations

import polars as pl

from .. import stats
from .common import MIN_RUNS, Claim, levels, row

EXPERIMENTS = ("exp1", "exp2", "exp3", "exp4")


def versus(reference: str, experiments: tuple[str, ...], label: str):
    """T(reference) / T(variant) per experiment and sparsity > 0: the variant saves steps iff the
    ratio's CI lies above 1."""
    def measure(claim, ctx, variant, _m):
        if variant == reference:
            return []
        rows = []
        for exp in experiments:
            mine = ctx.metrics.filter((pl.col("experiment") == exp) & (pl.col("variant") == variant))
            if reference == "no-teacher":
                no_teacher = ctx.metrics.filter(pl.col("variant") == "no-teacher")
                ref_all = no_teacher["total_steps"].cast(pl.Float64).to_numpy()
            for s, v in levels(mine, "total_steps", positive=True).items():
                if reference != "no-teacher":
                    ref = ctx.metrics.filter((pl.col("experiment") == exp) & (pl.col("variant") == reference)
                                             & (pl.col("sparsity") == s))["total_steps"].cast(pl.Float64).to_numpy()
                else:
                    ref = ref_all
                if len(ref) < MIN_RUNS or len(v) < MIN_RUNS:
                    continue
                r, lo, hi = stats.ratio_ci(ref, v)
                rows.append(row(claim, variant, exp, f"{exp} sparsity {s:g}", s,
                                f"total steps {label} / total steps with this reading", r, lo, hi, len(v) + len(ref),
                                "CI lower bound > 1", lo > 1))
                if exp != "exp2":  # a fixed-length experiment has no convergence
                    cell = mine.filter(pl.col("sparsity") == s)
                    nc = int((~cell["converged"].fill_null(False)).sum())
                    rows.append(row(claim, variant, exp, f"{exp} sparsity {s:g}", s,
                                    "runs not converged within the budget, with this reading", nc, None, None,
                                    cell.height))
                    if reference != "no-teacher":
                        refc = ctx.metrics.filter((pl.col("experiment") == exp) & (pl.col("variant") == reference)
                                                  & (pl.col("sparsity") == s))
                        rows.append(row(claim, variant, exp, f"{exp} sparsity {s:g}", s,
                                        f"runs not converged within the budget, {label}",
                                        int((~refc["converged"].fill_null(False)).sum()), None, None, refc.height))
        return rows
    return measure


CLAIMS = [
    Claim("B.trust-model", "exp2-4", "The trust model helps with non-expert teachers (vs trust off)",
          "This demonstrates how useful the trust mechanism is when using multiple teachers; the abstract: 'show "
          "the benefits of the trust model'",
          "Per experiment with a non-expert teacher (Exp 2, 3, 4) and sparsity > 0: mean total steps with trust off "
          "(reading.trust=off, an instruction is always valid) divided by mean total steps under the reading; CI by "
          "resampling both. Reproduced in a cell if the CI's lower bound is > 1 (trust saves steps); the claim is "
          "reproduced if it holds in every cell (partly: in some).",
          versus("trust=off", ("exp2", "exp3", "exp4"), "with trust off")),
    Claim("B.teacher", "exp1-4", "Teaching helps: faster than no teacher for every teacher set-up and sparsity",
          "we obtained faster and more robust training for every combination of teacher configurations and for "
          "different values of teaching signals sparsity rates (Conclusions)",
          "Per experiment and sparsity > 0: mean total steps of the no-teacher baseline divided by the mean total "
          "steps under the reading; reproduced in a cell if the CI's lower bound is > 1; the claim if in every cell.",
          versus("no-teacher", EXPERIMENTS, "without teacher")),
]
