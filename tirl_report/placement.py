"""Where Exp 3's zone sits and whether the final policy avoids it (E3.avoids): a report section.

Reads the paper-reading Exp 3 runs at the placement sparsity (the preset's zone, halfway along the
optimal path) and the ``exp3-placement`` runs of ``tirl reproduce`` (the same zone at other
fractions of the path), one row per placement.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from tirl_core.spec.records import PLACEMENT_EXPERIMENT, PLACEMENT_SPARSITY

from .claims.exp3 import AVOID_FACTOR
from .stats import mean_ci

FRACTION = "teachers.0.zones.0.path_fraction"


def _ci(values, fmt: str = ".3f") -> str:
    v = np.asarray([x for x in values if x is not None and not np.isnan(x)], dtype=float)
    if not len(v):
        return "–"
    m, lo, hi = mean_ci(v)
    return f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if len(v) > 1 else f"{m:{fmt}}"


def placement_rows(ctx) -> list[dict]:
    m = ctx.metrics
    if m.height == 0 or FRACTION not in ctx.runs.columns:
        return []
    frac = ctx.runs.select("run_id", pl.col(FRACTION).cast(pl.Float64).alias("fraction"))
    m = m.join(frac, on="run_id", how="left").filter(
        (pl.col("variant") == "paper") & (pl.col("sparsity") == PLACEMENT_SPARSITY)
        & pl.col("experiment").is_in(["exp3", PLACEMENT_EXPERIMENT]))
    rows = []
    for (fraction,), grp in sorted(m.group_by("fraction"), key=lambda kv: kv[0][0] or 0):
        doc = ctx.mazes(grp["run_id"][0])
        report = (doc["teachers"][0].get("zone_report") or {}) if doc["teachers"] else {}
        opt_share = float(grp["opt_zone_frac"].drop_nulls().mean() or np.nan)
        reached = grp.filter(pl.col("greedy_reaches_goal").fill_null(False))
        shares = reached["greedy_zone_frac"].cast(pl.Float64).to_numpy()
        early = "–"
        if "early_zone_steps" in grp.columns:
            early = _ci(grp["early_zone_steps"].cast(pl.Float64).to_list(), ",.0f")
        rows.append({
            "fraction": fraction, "runs": grp.height, "path_cells": report.get("path_cells"),
            "detour": report.get("detour_cost"),
            "converged": int(grp["converged"].fill_null(False).sum()),
            "trapped": int((grp["outcome"] == "trapped").sum()),
            "early": early,
            "v_zone": _ci(grp["v_zone"].to_list()), "v_same": _ci(grp["v_same_distance"].to_list()),
            "greedy_share": _ci(shares.tolist()), "opt_share": opt_share,
            "avoids": int(np.sum(shares <= AVOID_FACTOR * opt_share)), "reached": reached.height,
        })
    return rows


def placement_section(ctx) -> list[str]:
    rows = placement_rows(ctx)
    if not rows:
        return []
    lines = ["## Zone placement and E3.avoids", "",
             f"Exp 3, paper reading, sparsity {PLACEMENT_SPARSITY:g}: the preset's 10×10 zone centred on the "
             "optimal-path cell at each fraction of the path (0.5 is the preset, the other rows are the "
             f"`{PLACEMENT_EXPERIMENT}` runs). *detour*: moves a route avoiding the zone costs more than the optimal "
             "path (– when no route avoids it). *held early*: steps inside the zone in episodes 0–9. *V*: the "
             "critic at the end over the zone's cells and over cells outside it at the same distance to the goal. "
             f"*avoids*: runs whose final greedy path has at most {AVOID_FACTOR:g}× the optimal path's share of zone "
             "cells (among the greedy paths that reach the goal).", ""]
    header = ["path fraction", "runs", "zone cells on the path", "detour", "converged", "trapped", "held early",
              "V zone", "V same distance", "greedy path share in zone", "optimal share", "avoids"]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for r in rows:
        lines.append("| " + " | ".join(str(x) for x in (
            f"{r['fraction']:g}", r["runs"], r["path_cells"], "–" if r["detour"] is None else f"+{r['detour']}",
            r["converged"], r["trapped"], r["early"], r["v_zone"], r["v_same"], r["greedy_share"],
            f"{r['opt_share']:.3f}", f"{r['avoids']}/{r['reached']}")) + " |")
    lines += ["", "Reading the table: the paper explains the avoidance by the critic (\"the agent spent a lot of time "
              "trapped in this zone ... [and estimated] expected reward in states overlapping the teacher's erroneous "
              "zone to be very low\"). Where the V columns show the zone valued *above* its same-distance peers, the "
              "critic has recovered: once the agent passes the zone every episode, TD learning restores its values, "
              "and the final policy avoids the zone only as far as the detour is cheap. A placement where no route "
              "avoids the zone (detour –) holds agents in it: those are the runs the trapped guard stops.", ""]
    return lines
