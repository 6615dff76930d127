"""The advice models' leaderboard (tirl_report.teachers_suite.leaderboard) on hand-made runs: the
calibration of a per-state trust (pooled reliability diagram and its expected calibration error) with
hand-computed values, and which methods are judged (those with a trust map; never COACH or a baseline)."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from tirl_report import registry
from tirl_report.teachers_suite import leaderboard as board

# Two runs' visited states at the end: (trust, true correctness).
POOLS = {"a": {"visited": (np.array([0.2, 0.9]), np.array([0.0, 1.0])),
               "trajectory": (np.array([0.2, 0.9]), np.array([0.0, 1.0]))},
         "b": {"visited": (np.array([0.5, 0.6]), np.array([0.0, 1.0])),
               "trajectory": (np.array([0.5, 0.6]), np.array([0.0, 1.0]))}}


def test_pooled_reliability_diagram_and_its_calibration_error_by_hand():
    bins = board.pooled_bins(POOLS, ["a", "b"])
    # c = 0: trust 0.2 and 0.5 (mean 0.35); c = 1: trust 0.9 and 0.6 (mean 0.75)
    assert bins["bin"].to_list() == [0, 9] and bins["states"].to_list() == [2, 2]
    np.testing.assert_allclose(bins["trust"].to_numpy(), [0.35, 0.75])
    ece, lo, hi = board.pooled_calibration(POOLS, ["a", "b"])
    assert ece == pytest.approx(0.5 * 0.35 + 0.5 * 0.25)            # 0.30
    # each resample is a, b or both: a alone 0.15 (0.5 x 0.2 + 0.5 x 0.1), b alone 0.45, both 0.30
    assert lo == pytest.approx(0.15) and hi == pytest.approx(0.45)
    assert board.pooled_calibration(POOLS, ["a"]) == pytest.approx((0.15, 0.15, 0.15))
    assert all(np.isnan(board.pooled_calibration(POOLS, ["not stored"])))
    assert registry.LEADERBOARD_BY_ID["calibration_ece"].computed_by is board.pooled_calibration


def _runs() -> pl.DataFrame:
    """One error model, one cell, two seeds of TIRL (model / off / oracle), advise and coach."""
    rows = []
    for advice, trust, steps in [("tirl", "model", (900, 1100)), ("tirl", "off", (1500, 1700)),
                                 ("tirl", "oracle", (700, 800)), ("advise", "model", (1000, 1200)),
                                 ("coach", "model", (3000, 3100))]:
        for seed, s in enumerate(steps):
            rows.append({"run_id": f"{advice}-{trust}-{seed}", "model": "zone", "error_setup": "zone",
                         "sparsity": 0.6, "advice": advice, "trust": trust, "seed": seed, "total_steps": s,
                         "converged": True})
    return pl.DataFrame(rows)


def test_leaderboard_judges_calibration_only_where_a_trust_map_is_held():
    per_run = _runs()
    pools = {rid: POOLS["a" if rid.endswith("0") else "b"] for rid in per_run["run_id"]}
    rows = {r["method"]: r for r in board.leaderboard(per_run, np.array([4000.0, 4200.0]), pools, "zone")
            .iter_rows(named=True)}
    assert set(rows) == {board.NO_TEACHER, board.TRUST_OFF, board.TRUST_ORACLE, "tirl", "advise", "coach"}
    for method in ("tirl", "advise"):
        assert rows[method]["calibration_ece"][0] == pytest.approx(0.30)
    for method in ("coach", board.TRUST_OFF, board.TRUST_ORACLE, board.NO_TEACHER):
        assert all(np.isnan(rows[method]["calibration_ece"])), method
        assert all(np.isnan(rows[method]["auc_trajectory"])), method
    reliability = board.method_reliability(per_run, pools, "zone")
    assert sorted(reliability["method"].unique().to_list()) == ["advise", "tirl"]
    np.testing.assert_allclose(reliability.filter(pl.col("method") == "advise")["trust"].to_numpy(), [0.35, 0.75])
