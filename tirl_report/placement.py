"""Where Exp 3's zone sits, whether the final policy avoids it and what the critic holds there
(E3.avoids): a report section.

Reads the paper-reading Exp 3 runs at the placement sparsity (the preset's zone, halfway along the
optimal path) and the ``exp3-placement`` runs of ``tirl reproduce`` (the same zone at other
fractions of the path), one row per placement, each beside the Exp 1 control (paper reading, same
sparsity and seeds) measured on that placement's zone.
"""

from __future__ import annotations

import numpy as np
import polars as pl

from tirl_core.spec.records import PLACEMENT_EXPERIMENT, PLACEMENT_SPARSITY

from .claims.exp3 import control_runs, maze_groups
from .metrics import GREEDY
from .stats import mean_ci

FRACTION = "teachers.0.zones.0.path_fraction"


def _ci(values, fmt: str = ".3f") -> str:
    v = np.asarray([x for x in values if x is not None and not np.isnan(x)], dtype=float)
    if not len(v):
        return "–"
    m, lo, hi = mean_ci(v)
    return f"{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]" if len(v) > 1 else f"{m:{fmt}}"


def _greedy(frame: pl.DataFrame, column: str) -> list:
    return frame.filter(pl.col("source") == GREEDY)[column].to_list()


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
        groups = maze_groups(ctx, grp["run_id"].to_list())
        if not groups:
            continue
        doc, zone, ids = groups[0]           # one placement row per fraction: its largest maze group
        grp = grp.filter(pl.col("run_id").is_in(ids))
        report = doc["teachers"][0].get("zone_report") or {}
        ctrl_ids, _ = control_runs(ctx, "paper", PLACEMENT_SPARSITY, grp["seed"].to_list(), doc)
        r3, f3 = ctx.zone_frames(ids, zone)
        r1, f1 = ctx.zone_frames(ctrl_ids, zone)
        dip = f3.drop_nulls(["v_zone_route", "v_before_zone"])
        held = grp["early_zone_steps"].cast(pl.Float64).to_list() if "early_zone_steps" in grp.columns else []
        rows.append({
            "fraction": fraction, "runs": grp.height, "path_cells": report.get("path_cells"),
            "detour": report.get("detour_cost"),
            "converged": int(grp["converged"].fill_null(False).sum()),
            "trapped": int((grp["outcome"] == "trapped").sum()),
            "early": _ci(held, ",.0f"),
            "share": _ci(_greedy(r3, "zone_share")), "share_e1": _ci(_greedy(r1, "zone_share")),
            "route": _ci(_greedy(r3, "zone_route_share")), "route_e1": _ci(_greedy(r1, "zone_route_share")),
            "moves": _ci(_greedy(r3, "moves"), ".0f"), "moves_e1": _ci(_greedy(r1, "moves"), ".0f"),
            "v_route": _ci(f3["v_zone_route"].to_list()), "v_route_e1": _ci(f1["v_zone_route"].to_list()),
            "v_before": _ci(f3["v_before_zone"].to_list()),
            "v_dip": _ci((dip["v_zone_route"] - dip["v_before_zone"]).to_list()),
            "control_runs": len(ctrl_ids),
        })
    return rows


def placement_section(ctx) -> list[str]:
    rows = placement_rows(ctx)
    if not rows:
        return []
    lines = ["## Zone placement and E3.avoids", "",
             f"Exp 3, paper reading, sparsity {PLACEMENT_SPARSITY:g}: the preset's 10×10 zone centred on the "
             "optimal-path cell at each fraction of the path (0.5 is the preset, the other rows are the "
             f"`{PLACEMENT_EXPERIMENT}` runs), each beside the control: Exp 1 (expert teacher, paper reading, same "
             "sparsity and seeds, same maze) measured on the same zone. Mean [95% CI] over runs.", "",
             "- *detour*: moves a route avoiding the zone costs more than the optimal path (– when no route avoids "
             "it); *held early*: steps inside the zone in episodes 0–9.",
             "- The final actor's greedy route (routes that reach the goal): *zone share*, its distinct cells inside "
             "the zone; *zone route visited*, the share of the zone's optimal-path cells it visits; *moves*, its "
             "length.",
             "- *The critic's dip*: V at the end on the zone's optimal-path cells, in Exp 3 and on the same cells in "
             "Exp 1, and in Exp 3 on the path cells just before the zone (as many, each farther from the goal); "
             "*V dip* = zone route − before, per run (< 0: the critic holds the zone below the cells leading to it).",
             ""]
    header = ["path fraction", "runs (control)", "zone cells on the path", "detour", "converged", "trapped",
              "held early", "zone share: Exp 3", "Exp 1", "zone route visited: Exp 3", "Exp 1", "moves: Exp 3",
              "Exp 1", "V zone route: Exp 3", "Exp 1", "V before the zone: Exp 3", "V dip: Exp 3"]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "---|" * len(header))
    for r in rows:
        lines.append("| " + " | ".join(str(x) for x in (
            f"{r['fraction']:g}", f"{r['runs']} ({r['control_runs']})", r["path_cells"],
            "–" if r["detour"] is None else f"+{r['detour']}", r["converged"], r["trapped"], r["early"],
            r["share"], r["share_e1"], r["route"], r["route_e1"], r["moves"], r["moves_e1"], r["v_route"],
            r["v_route_e1"], r["v_before"], r["v_dip"])) + " |")
    lines += ["", "Reading the table: the paper explains the avoidance by the critic (\"the agent spent a lot of time "
              "trapped in this zone ... [and estimated] expected reward in states overlapping the teacher's erroneous "
              "zone to be very low\"). The control comparison measures it on the cells where it matters: the zone's "
              "stretch of the optimal route, against the same cells when the teacher was an expert and against the "
              "cells that lead into the zone. An earlier version of this section compared V over *all* zone cells "
              "with V over all outside cells at the same goal distance; both groups are mostly cells the agent "
              "rarely visits, whose V stays near its start value, so that comparison measured visit counts, not the "
              "critic's view of the zone, and it is left out. A placement where no route avoids the zone (detour –) "
              "holds agents in it: those are the runs the trapped guard stops.", ""]
    return lines
