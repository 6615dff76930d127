"""`tirl reproduce --quick` end to end on a small maze, and the report's numbers checked against
direct polars queries over the same store (no tirl_report helper in the recomputation).

One quick reproduction (20x20 maze, 3 seeds, 129 runs; conftest's ``quick_reproduction``, made once per
session) is what every test reads.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from tirl_report import claims, markdown, metrics, stats
from tirl_report.claims.exp2 import DROP_MIN
from tirl_core.spec.config import ReadingConfig

pytestmark = pytest.mark.slow

FIGURES = ["fig4a_exp1", "fig4b_exp2", "fig4c_exp3", "fig4d_exp4", "fig5a", "fig5b", "fig5c", "fig6",
           "fig6b_exp3_trust_detection", "fig7a", "fig7b", "fig8_exp2_readings", "fig8_exp3_readings",
           "fig8_exp4_readings"]


@pytest.fixture(scope="module")
def measurements(quick_reproduction) -> pl.DataFrame:
    return claims.claim_measurements(quick_reproduction.root)


def paper_filter() -> pl.Expr:
    """The paper reading: every reading_* key column at its default (straight from the config)."""
    default = dataclasses.asdict(ReadingConfig())
    return pl.all_horizontal([pl.col(f"reading_{k}") == v for k, v in default.items()])


def scan(root: Path, experiment: str, table: str) -> pl.LazyFrame:
    lf = pl.scan_parquet(str(root / experiment / "*" / f"{table}.parquet"), missing_columns="insert",
                         extra_columns="ignore")
    if table != "episodes":  # steps and maps files carry run_id only; episodes carry every key column
        keys = [c for c in scan(root, experiment, "episodes").collect_schema().names()
                if c == "run_id" or c in ("experiment", "seed", "sparsity") or c.startswith("reading_")]
        lf = lf.join(scan(root, experiment, "episodes").select(keys).unique(), on="run_id")
    return lf


def reported(meas: pl.DataFrame, claim: str, quantity: str, variant: str = "paper") -> pl.DataFrame:
    out = meas.filter((pl.col("claim") == claim) & (pl.col("variant") == variant)
                      & (pl.col("quantity") == quantity))
    assert out.height, f"no {claim} / {quantity} rows for {variant}"
    return out


# ----------------------------------------------------------------------------- end to end

def test_quick_reproduce_runs_end_to_end(quick_reproduction):
    assert quick_reproduction.exit_code == 0
    assert (quick_reproduction.report_dir / "report.md").is_file()


def test_report_says_which_runs_are_shared(quick_reproduction):
    """Exp 1-4 at sparsity 0 and the no-teacher run of a seed are one trajectory (3 seeds: 3 of 5 runs)."""
    text = (quick_reproduction.report_dir / "report.md").read_text()
    assert "**Shared runs**: 15 runs read 3 trajectories" in text
    assert "3 of exp1, exp2, exp3, exp4, none" in text


def test_every_figure_is_written_as_png_and_svg_and_linked(quick_reproduction):
    text = (quick_reproduction.report_dir / "report.md").read_text()
    for name in FIGURES:
        png, svg = quick_reproduction.report_dir / f"{name}.png", quick_reproduction.report_dir / f"{name}.svg"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert png.stat().st_size > 5_000, name
        assert "<svg" in svg.read_text()[:2000], name
        assert f"]({name}.png)" in text and f"({name}.svg)" in text, f"{name} not linked from report.md"


def test_report_states_every_claim_with_a_verdict_per_reading(quick_reproduction, measurements):
    text = (quick_reproduction.report_dir / "report.md").read_text()
    verdicts = claims.claim_verdicts(measurements)
    for claim in claims.CLAIMS:
        assert f"### {claim.id} — {claim.title}" in text
        assert claim.criterion[:60] in text
        paper = verdicts.filter((pl.col("claim") == claim.id) & (pl.col("variant") == "paper"))
        assert paper.height == 1, claim.id
        assert paper["verdict"][0] in claims.VERDICT_MARK
    # the readings and baselines are judged too (quick grid: Exp 2-4 at sparsity 0.6)
    for variant in ("literal", "td_gate=abs", "trust=off", "trust=oracle"):
        assert verdicts.filter(pl.col("variant") == variant).height > 0, variant
    # grid and store size are stated
    n_runs = len(list(quick_reproduction.root.glob("*/*/run.json")))
    assert f"{n_runs} run folders" in text and "on disk" in text


def test_claims_csv_is_what_claim_measurements_returns(quick_reproduction, measurements, tmp_path):
    """The report's claims table, measured again from the store alone (no engine, no report), column
    for column through the same CSV writer."""
    written = pl.read_csv(quick_reproduction.report_dir / "claims.csv", schema_overrides=claims.MEASUREMENT_SCHEMA)
    again = tmp_path / "claims.csv"
    measurements.select([c for c in measurements.columns if measurements.schema[c] != pl.Object]).write_csv(again)
    assert pl.read_csv(again, schema_overrides=claims.MEASUREMENT_SCHEMA).equals(written)


def test_verdicts_follow_from_the_test_rows(measurements):
    verdicts = claims.claim_verdicts(measurements)
    for row in verdicts.iter_rows(named=True):
        tests = measurements.filter((pl.col("claim") == row["claim"]) & (pl.col("variant") == row["variant"])
                                    & pl.col("test").is_not_null() & pl.col("passes").is_not_null())
        cells = tests.group_by("unit").agg(pl.col("passes").all())
        passed = int(cells["passes"].sum()) if cells.height else 0
        assert row["units_judged"] == cells.height
        assert row["units_passed"] == passed
        expected = (claims.NOT_MEASURABLE if cells.height == 0 else claims.REPRODUCED if passed == cells.height
                    else claims.PARTLY if passed else claims.NOT_REPRODUCED)
        assert row["verdict"] == expected


# ----------------------------------------------------------------------------- numbers vs direct queries

def test_exp1_total_steps_and_rho_match_a_direct_query(quick_reproduction, measurements):
    per_run = (scan(quick_reproduction.root, "exp1", "episodes").filter(paper_filter())
               .group_by("run_id", "sparsity", "seed").agg(pl.col("length").sum().alias("total"))
               .collect().sort("sparsity", "seed"))
    assert per_run.height == 9
    rows = reported(measurements, "E1.faster", "mean total steps")
    for s in (0.0, 0.6, 1.0):
        values = per_run.filter(pl.col("sparsity") == s)["total"].cast(pl.Float64).to_numpy()
        row = rows.filter(pl.col("sparsity") == s).row(0, named=True)
        assert row["value"] == pytest.approx(values.mean(), rel=1e-12)
        assert row["n"] == len(values)
        _, lo, hi = stats.mean_ci(values, 0.95, 1000, 0)  # same resamples: same seed, same run order
        assert (row["lo"], row["hi"]) == pytest.approx((lo, hi), rel=1e-12)
    # the manifests agree with the episode table
    manifests = pl.concat([pl.read_json(p).select("run_id", "total_steps")
                           for p in (quick_reproduction.root / "exp1").glob("*/run.json")], how="diagonal_relaxed")
    joined = per_run.join(manifests, on="run_id")
    assert (joined["total"] == joined["total_steps"]).all()
    # Spearman's rho over all runs, ranks by polars
    xs = per_run["sparsity"].rank("average").to_numpy()
    ys = per_run["total"].rank("average").to_numpy()
    rho = float(np.corrcoef(xs, ys)[0, 1])
    reported_rho = reported(measurements, "E1.faster", "Spearman rho(sparsity, total steps)")["value"][0]
    assert reported_rho == pytest.approx(rho, abs=1e-12)
    text = (quick_reproduction.report_dir / "report.md").read_text()
    assert markdown.fmt(reported_rho) in text


def test_exp3_trajectory_trust_in_zone_matches_a_direct_query(quick_reproduction, measurements):
    steps = scan(quick_reproduction.root, "exp3", "steps").filter(paper_filter() & (pl.col("sparsity") > 0))
    last = steps.group_by("run_id").agg(pl.col("episode").max())
    cells = (steps.join(last, on=["run_id", "episode"], how="semi")
             .sort("run_id", "step")
             .group_by("run_id", "sparsity", "state")
             .agg(pl.col("trust_t0").last().cast(pl.Float64), pl.col("in_zone_t0").first()))
    per_run = (cells.group_by("run_id", "sparsity", "in_zone_t0").agg(pl.col("trust_t0").mean())
               .collect().sort("sparsity", "run_id"))
    for quantity, inside in (("trust on last-episode trajectory cells inside the zone", True),
                             ("trust on last-episode trajectory cells outside the zone", False)):
        rows = reported(measurements, "E3.trust", quantity)
        for s in (0.6, 1.0):
            values = per_run.filter((pl.col("sparsity") == s) & (pl.col("in_zone_t0") == inside))["trust_t0"]
            row = rows.filter(pl.col("sparsity") == s).row(0, named=True)
            if values.len() < 2:
                assert row["value"] is None
                continue
            assert row["n"] == values.len()
            assert row["value"] == pytest.approx(float(values.mean()), rel=1e-9)
            # the verdict's rule, applied by hand: low inside / high outside the zone vs Tthr = 0.6
            assert row["passes"] == (row["hi"] < 0.6 if inside else row["lo"] > 0.6)


def test_e3_avoidance_facts_match_a_direct_query(quick_reproduction, measurements):
    """E3.avoids' context rows (steps held in the zone early, the detour) recomputed from the tables and
    maze.json; the placement section has one row per zone placement, the preset's 0.5 included."""
    import json
    steps = scan(quick_reproduction.root, "exp3", "steps").filter(paper_filter() & (pl.col("sparsity") == 0.6))
    held = (steps.filter(pl.col("episode") < 10).group_by("run_id")
            .agg(pl.col("in_zone_t0").cast(pl.Int64).sum()).collect())
    row = reported(measurements, "E3.avoids", "steps inside the zone in episodes 0-9 (held there early on)").filter(
        pl.col("sparsity") == 0.6).row(0, named=True)
    assert row["n"] == held.height and row["value"] == pytest.approx(float(held["in_zone_t0"].mean()), rel=1e-9)
    doc = json.loads(next((quick_reproduction.root / "exp3").glob("exp3-sp0.6-*/maze.json")).read_text())
    detour = doc["teachers"][0]["zone_report"]["detour_cost"]
    row = measurements.filter((pl.col("claim") == "E3.avoids") & (pl.col("variant") == "paper")
                              & (pl.col("quantity") == "moves a route avoiding the zone costs more than the optimal path")
                              & (pl.col("sparsity") == 0.6))
    if detour is None:
        assert row.height == 0
    else:
        assert row.row(0, named=True)["value"] == detour
    text = (quick_reproduction.report_dir / "report.md").read_text()
    section = text.split("## Zone placement and E3.avoids", 1)[1].split("\n## ", 1)[0]
    table = [ln for ln in section.splitlines() if ln.startswith("| 0.")]
    assert [ln.split(" | ")[0] for ln in table] == ["| 0.2", "| 0.35", "| 0.5", "| 0.65", "| 0.8"]
    assert all(ln.split(" | ")[1] == "3 (3)" for ln in table)      # 3 runs, beside 3 Exp 1 control runs


def test_e3_avoids_zone_share_against_the_control_matches_a_direct_query(quick_reproduction, measurements):
    """E3.avoids' last-episode comparison: the zone share of the distinct cells of each run's last
    episode (its states and the goal it reaches), Exp 3 minus Exp 1, from steps.parquet and maze.json."""
    import tirl_logging
    store = tirl_logging.open_store(quick_reproduction.root)
    exp3_run = next((quick_reproduction.root / "exp3").glob("exp3-sp0.6-*")).name
    zone = np.asarray(store.maze(exp3_run)["teachers"][0]["zone_mask"], dtype=bool).ravel()

    def shares(experiment: str) -> np.ndarray:
        steps = scan(quick_reproduction.root, experiment, "steps").filter(paper_filter() & (pl.col("sparsity") == 0.6))
        last = steps.group_by("run_id").agg(pl.col("episode").max())
        ep = steps.join(last, on=["run_id", "episode"], how="semi").sort("run_id", "step").collect()
        out = []
        for _, g in ep.group_by("run_id", maintain_order=True):
            if not g["terminal"][-1]:
                continue                                  # a cut episode reaches no goal: not a route
            cells = np.unique(np.append(g["state"].to_numpy(), g["next_state"][-1]))
            out.append(zone[cells].mean())
        return np.array(out)
    e3, e1 = shares("exp3"), shares("exp1")
    row = measurements.filter((pl.col("claim") == "E3.avoids") & (pl.col("variant") == "paper")
                              & (pl.col("sparsity") == 0.6)
                              & pl.col("quantity").str.starts_with("last episode: zone share")).row(0, named=True)
    assert row["value"] == pytest.approx(e3.mean() - e1.mean(), rel=1e-9)
    assert row["n"] == len(e3) + len(e1)
    p = stats.permutation_p(e3, e1, stats.LESS)
    assert f"p = {p:.3g}" in row["quantity"]
    assert row["passes"] == (row["hi"] < 0 and p <= stats.ALPHA)


def test_exp2_drop_matches_a_direct_query(quick_reproduction, measurements):
    eps = scan(quick_reproduction.root, "exp2", "episodes").filter(paper_filter() & (pl.col("sparsity") > 0))
    per_run = (eps.group_by("run_id", "sparsity").agg(
        pl.col("length").filter(pl.col("episode").is_between(120, 129)).mean().alias("post"),
        pl.col("length").filter(pl.col("episode").is_between(110, 119)).mean().alias("pre"))
        .with_columns((pl.col("post") / pl.col("pre")).log10().alias("drop")).collect())
    rows = reported(measurements, "E2.drop", "length of episodes 120-129 / length of episodes 110-119 "
                    "(10^mean of per-run log10 ratios)")
    for s in (0.6, 1.0):
        values = per_run.filter(pl.col("sparsity") == s)["drop"].to_numpy()
        row = rows.filter(pl.col("sparsity") == s).row(0, named=True)
        assert row["value"] == pytest.approx(10 ** values.mean(), rel=1e-9)
        assert row["passes"] == (row["lo"] > DROP_MIN)


def test_trust_model_benefit_matches_a_direct_query(quick_reproduction, measurements):
    """B.trust-model for the paper reading: mean total steps with trust off / with the trust model."""
    def totals(filter_expr: pl.Expr, experiment: str) -> np.ndarray:
        return (scan(quick_reproduction.root, experiment, "episodes").filter(filter_expr & (pl.col("sparsity") == 0.6))
                .group_by("run_id").agg(pl.col("length").sum()).collect()["length"].cast(pl.Float64).to_numpy())
    off = pl.col("reading_trust") == "off"
    for exp in ("exp2", "exp3", "exp4"):
        ratio = totals(off, exp).mean() / totals(paper_filter(), exp).mean()
        row = measurements.filter((pl.col("claim") == "B.trust-model") & (pl.col("variant") == "paper")
                                  & (pl.col("experiment") == exp)).row(0, named=True)
        assert row["value"] == pytest.approx(ratio, rel=1e-12)


def test_trajectory_metrics_handle_a_run_that_never_enters_the_zone():
    cells = pl.DataFrame({"run_id": ["a", "a"], "state": [0, 1], "trust_t0": [0.9, 0.8],
                          "in_zone_t0": [False, False]})
    out = metrics.trajectory_summary(cells, pl.DataFrame({"run_id": ["a"], "n_teachers": [1]}), 1)
    row = out.row(0, named=True)
    assert row["traj_own_t0"] is None and row["traj_out_t0"] == pytest.approx(0.85)
    assert row["traj_zone_frac"] == 0.0


def test_greedy_path_stops_at_goal_or_loop():
    walls = np.zeros((3, 3), dtype=bool)
    policy = np.zeros((3, 3, 4))
    policy[:, :, 1] = 1.0            # always right ...
    policy[:, 2, :] = [0, 0, 1, 0]   # ... then down the last column
    path, reached = metrics.greedy_path(policy, walls, (0, 0), (2, 2))
    assert reached and path == [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2)]
    policy[0, 1] = [0, 0, 0, 1]      # (0, 1) points back left: a loop
    path, reached = metrics.greedy_path(policy, walls, (0, 0), (2, 2))
    assert not reached and path == [(0, 0), (0, 1)]


def test_spearman_and_stratified_bootstrap():
    assert stats.spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(stats.spearman([1, 1, 1], [1, 2, 3]))
    value, lo, hi = stats.stratified_bootstrap({0: np.arange(10.0)}, lambda g: g[0].mean())
    assert value == 4.5 and lo < 4.5 < hi
