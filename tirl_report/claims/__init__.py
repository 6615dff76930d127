"""The paper's claims (Section V), one module per experiment plus the baselines. Each claim is one
``Claim`` record: its id, what the paper says, the criterion the report prints and the measure
that computes it, written once.

- ``claim_measurements(store)``: one row per (claim, variant, unit, quantity) with value, 95% CI,
  threshold and whether the row's test passes (``MEASUREMENT_SCHEMA``);
- ``claim_verdicts(measurements)``: one row per (claim, variant): reproduced / partly /
  not reproduced / not measurable, derived from the test rows only.
"""

from __future__ import annotations

import polars as pl

from tirl_core.spec.records import variant_order

from ..metrics import open_store
from . import baselines, exp1, exp2, exp3, exp4
from .common import MEASUREMENT_SCHEMA, Claim
from .context import Context

__all__ = ["CLAIMS", "Claim", "Context", "EXPERIMENTS", "MEASUREMENT_SCHEMA", "NOT_MEASURABLE", "NOT_REPRODUCED",
           "PARTLY", "REPRODUCED", "VERDICT_MARK", "claim_measurements", "claim_verdicts"]

CLAIMS: list[Claim] = [*exp1.CLAIMS, *exp2.CLAIMS, *exp3.CLAIMS, *exp4.CLAIMS, *baselines.CLAIMS]
EXPERIMENTS = baselines.EXPERIMENTS
REPRODUCED, PARTLY, NOT_REPRODUCED, NOT_MEASURABLE = "reproduced", "partly", "not reproduced", "not measurable"
VERDICT_MARK = {REPRODUCED: "✅ reproduced", PARTLY: "◐ partly", NOT_REPRODUCED: "❌ not reproduced",
                NOT_MEASURABLE: "– not measurable"}
if len({c.id for c in CLAIMS}) != len(CLAIMS):
    raise AssertionError("a claim id is defined twice")


def claim_measurements(store, metrics: pl.DataFrame | None = None, context: Context | None = None) -> pl.DataFrame:
    """Every claim x variant measured: the rows of the report's tables (see MEASUREMENT_SCHEMA).

    Rows with ``test`` set decide the verdict (``passes``); the others are context. ``unit`` is the
    cell a test belongs to (a sparsity, 'all sparsities', or 'expN sparsity s')."""
    ctx = context or Context(open_store(store), metrics)
    rows: list[dict] = []
    variants = [v for v in variant_order() if v in set(ctx.metrics["variant"].to_list())] if ctx.metrics.height else []
    for claim in CLAIMS:
        for variant in variants:
            if claim.experiment in EXPERIMENTS:
                m = ctx.metrics.filter((pl.col("experiment") == claim.experiment) & (pl.col("variant") == variant))
                if m.height == 0:
                    continue
            else:
                m = ctx.metrics.filter(pl.col("variant") == variant)
            rows += claim.measure(claim.id, ctx, variant, m)
    return pl.DataFrame(rows, schema=MEASUREMENT_SCHEMA)


def claim_verdicts(measurements: pl.DataFrame) -> pl.DataFrame:
    """One row per (claim, variant): a unit passes if all its tests pass; the claim is reproduced if
    every measurable unit passes, partly if some do, not reproduced if none does, not measurable if no
    test could be evaluated."""
    rows = []
    tests = measurements.filter(pl.col("test").is_not_null())
    for (claim, variant), grp in sorted(tests.group_by("claim", "variant"), key=lambda kv: kv[0]):
        units = {}
        for unit, passes in grp.select("unit", "passes").iter_rows():
            if passes is None:
                units.setdefault(unit, None)
            else:
                units[unit] = passes if units.get(unit) is None else (units[unit] and passes)
        judged = {u: p for u, p in units.items() if p is not None}
        ok = [u for u, p in judged.items() if p]
        if not judged:
            verdict = NOT_MEASURABLE
        elif len(ok) == len(judged):
            verdict = REPRODUCED
        elif ok:
            verdict = PARTLY
        else:
            verdict = NOT_REPRODUCED
        rows.append({"claim": claim, "variant": variant, "verdict": verdict, "units_passed": len(ok),
                     "units_judged": len(judged), "passed_units": ", ".join(ok)})
    return pl.DataFrame(rows, schema={"claim": pl.String, "variant": pl.String, "verdict": pl.String,
                                      "units_passed": pl.Int64, "units_judged": pl.Int64,
                                      "passed_units": pl.String})
