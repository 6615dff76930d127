"""The teachers suite: `tirl reproduce --suite teachers --quick` end to end on a small maze (a reduced
model list: the grid is data), and its numbers checked against direct recomputations over the same
store (pairwise AUC from the definition, total steps from the episode tables)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

import tirl_logging
from tirl_core.experiments import teacher_suite
from tirl.cli import main
from tirl_logging import layout as L
from tirl_report.teachers_suite.metrics import calibration_bins, calibration_gap, soft_auc

pytestmark = pytest.mark.slow

SMALL = ["--set", "maze.size=12", "--set", "teachers.0.zones.0.edge=3"]
# Three models of different kinds: the paper's zone (spatial), a uniform one, a feedback-only one.
MODELS = ("zone", "mistake", "delayed")


@dataclasses.dataclass
class Suite:
    root: Path
    report_dir: Path
    exit_code: int


@pytest.fixture(scope="module")
def suite(tmp_path_factory) -> Suite:
    root = tmp_path_factory.mktemp("teachers") / "runs"
    mp = pytest.MonkeyPatch()
    models = tuple(dataclasses.replace(m, levels=m.levels[:1]) for m in teacher_suite.MODELS if m.name in MODELS)
    mp.setattr(teacher_suite, "MODELS", models)
    mp.setattr(teacher_suite, "QUICK_SEEDS", 2)
    try:
        code = main(["reproduce", "--suite", "teachers", "--quick", *SMALL, "--jobs", "2", "--quiet", "--out", str(root)])
    finally:
        mp.undo()
    return Suite(root, root / "report-teachers", code)


def test_the_suite_runs_end_to_end_and_states_a_verdict_per_model(suite):
    assert suite.exit_code == 0
    store = tirl_logging.open_store(suite.root)
    runs = store.runs(status="complete")
    # models x 1 level x 3 sparsities x 3 trust sources x 2 seeds, the advice models on each model's
    # first level at sparsity 0.6 x 2 seeds, and 2 no-teacher runs
    assert runs.height == len(MODELS) * 3 * 3 * 2 + len(MODELS) * len(teacher_suite.ADVICE) * 2 + 2
    assert set(runs["error_model"].to_list()) == {"zone", "mistake", "delayed", "none"}
    report = (suite.report_dir / "report.md").read_text()
    verdicts = report.split("## Verdicts", 1)[1].split("How to read it", 1)[0]
    lines = [ln for ln in verdicts.splitlines() if ln.startswith("- **")]
    assert [ln.split("**")[1] for ln in lines] == list(MODELS)
    zone_line, mistake_line, delayed_line = lines
    assert "trust detects it" in zone_line                         # the paper's result, again
    assert "does not detect it" in mistake_line or "partly" in mistake_line
    assert "nothing to detect" in delayed_line
    for name in MODELS:
        assert (suite.report_dir / f"calibration_{name}.png").stat().st_size > 1000
        assert f"## {name}" in report
    assert (suite.report_dir / "auc_zone.png").is_file() and (suite.report_dir / "auc_zone.svg").is_file()


def test_the_leaderboard_ranks_every_advice_model_with_auc_and_calibration_where_a_trust_map_is_held(suite):
    report = (suite.report_dir / "report.md").read_text()
    assert "## Advice models side by side" in report
    board = pl.read_csv(suite.report_dir / "leaderboard.csv")
    for name in MODELS:
        methods = set(board.filter(pl.col("model") == name)["method"].to_list())
        assert methods == {"tirl", *teacher_suite.ADVICE, "tirl, trust=off", "tirl, trust=oracle", "no teacher"}
        assert f"### Leaderboard: {name}" in report
    zone = board.filter(pl.col("model") == "zone")
    held = zone.filter(pl.col("method").is_in(["tirl", "advise", "bayes"]))
    assert held["calibration_ece"].is_between(0, 1).all()
    none = zone.filter(pl.col("method").is_in(["coach", "tirl, trust=off", "no teacher"]))
    assert none["calibration_ece"].is_nan().all() and none["auc_trajectory"].is_nan().all()
    # the ECE is the gap of the pooled reliability diagram in leaderboard_calibration.csv
    bins = pl.read_csv(suite.report_dir / "leaderboard_calibration.csv").filter(
        (pl.col("model") == "zone") & (pl.col("method") == "bayes"))
    w = bins["states"].to_numpy() / bins["states"].sum()
    ece = float((w * np.abs(bins["trust"].to_numpy() - bins["correctness"].to_numpy())).sum())
    assert zone.filter(pl.col("method") == "bayes")["calibration_ece"].item() == pytest.approx(ece)
    assert (suite.report_dir / "leaderboard_calibration_zone.png").stat().st_size > 1000


def _pairwise_auc(score: np.ndarray, wrong: np.ndarray) -> float:
    """The definition, every pair: sum w+_i w-_j (1[s_i > s_j] + 1/2 1[s_i = s_j]) / (W+ W-)."""
    right = 1.0 - wrong
    gt = (score[:, None] > score[None, :]) + 0.5 * (score[:, None] == score[None, :])
    return float((wrong[:, None] * right[None, :] * gt).sum() / (wrong.sum() * right.sum()))


def test_final_auc_and_steps_recomputed_from_the_store(suite):
    metrics = pl.read_csv(suite.report_dir / "run_metrics.csv")
    store = tirl_logging.open_store(suite.root)
    checked = 0
    taught = metrics.filter((pl.col("trust") == "model") & pl.col("model").is_not_null())
    # COACH holds no per-state trust: no detection, no calibration (every other advice model is checked below)
    coach = taught.filter(pl.col("advice") == "coach")
    assert coach.height and coach["auc_visited"].is_null().all() and coach["calibration_gap"].is_null().all()
    taught = taught.filter(pl.col("advice") != "coach")
    assert set(taught["advice"].to_list()) == {"tirl", *(a for a in teacher_suite.ADVICE if a != "coach")}
    for row in taught.iter_rows(named=True):
        rid = row["run_id"]
        run_dir = store.run_dir(rid)
        doc = json.loads((run_dir / L.MAZE).read_text())
        n = doc["size"]
        steps = pl.read_parquet(run_dir / "steps.parquet", columns=["state"])
        visited = np.unique(steps["state"].to_numpy())
        episodes, maps = store.trust_maps(rid, 0)
        trust = maps[-1].ravel().astype(np.float64)[visited]
        zone = np.array([[ch == "z" for ch in r] for r in doc["teachers"][0]["zone_mask"]]).ravel()[visited]
        wrong = {"zone": zone.astype(float), "mistake(eps=0.1)": np.full(len(visited), 0.1),
                 "delayed(delay=1)": np.zeros(len(visited))}[row["error_setup"]]
        if wrong.sum() == 0:
            assert row["auc_visited"] is None or np.isnan(row["auc_visited"])
        else:
            assert row["auc_visited"] == pytest.approx(_pairwise_auc(1.0 - trust, wrong), abs=1e-9), rid
            checked += 1
        total = pl.read_parquet(run_dir / "episodes.parquet", columns=["length"])["length"].sum()
        assert row["total_steps"] == total
    assert checked >= 12
    # A uniformly unreliable teacher leaves nothing to tell apart: exactly chance.
    mistake = taught.filter(pl.col("error_setup") == "mistake(eps=0.1)")
    assert mistake["auc_visited"].to_list() == pytest.approx([0.5] * mistake.height)


def test_benefit_ratios_are_the_ratios_of_mean_total_steps(suite):
    benefit = pl.read_csv(suite.report_dir / "benefit.csv")
    metrics = pl.read_csv(suite.report_dir / "run_metrics.csv")
    metrics = metrics.filter(pl.col("advice") == "tirl")     # the benefit table is TIRL's; the leaderboard all
    for row in benefit.iter_rows(named=True):
        cell = metrics.filter((pl.col("error_setup") == row["level"]) & (pl.col("sparsity") == row["sparsity"]))
        mean = {t: cell.filter(pl.col("trust") == t)["total_steps"].mean() for t in ("model", "off", "oracle")}
        none = metrics.filter(pl.col("model").is_null())["total_steps"].mean()
        assert row["vs_off"] == pytest.approx(mean["model"] / mean["off"])
        assert row["vs_oracle"] == pytest.approx(mean["model"] / mean["oracle"])
        assert row["vs_none"] == pytest.approx(mean["model"] / none)
        assert row["vs_off_lo"] <= row["vs_off"] <= row["vs_off_hi"]


def test_the_paper_report_leaves_the_suite_out(suite):
    """A store holding both suites: the paper's metrics never see the teachers suite's runs (its
    no-teacher runs on the smaller maze would join the paper's no-teacher baseline)."""
    from tirl_report.metrics import load_runs
    store = tirl_logging.open_store(suite.root)
    assert store.runs(status="complete").height > 0 and load_runs(store).height == 0


def test_an_empty_store_is_a_one_line_error(tmp_path, capsys):
    from tirl_report.teachers_report import build_teachers_report
    (tmp_path / "runs").mkdir()
    with pytest.raises(tirl_logging.StoreError, match="no complete runs of the teachers suite"):
        build_teachers_report(tmp_path / "runs", tmp_path / "report")
    assert main(["reproduce", "--suite", "nonsense", "--out", str(tmp_path / "runs")]) == 2
    assert "invalid choice: 'nonsense'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the statistics

def test_soft_auc_is_the_pairwise_definition():
    rng = np.random.default_rng(0)
    score = np.round(rng.random(300), 2)                  # ties on purpose
    wrong = rng.random(300)
    assert soft_auc(score, wrong) == pytest.approx(_pairwise_auc(score, wrong), abs=1e-12)
    hard = (rng.random(300) < 0.3).astype(float)
    assert soft_auc(score, hard) == pytest.approx(_pairwise_auc(score, hard), abs=1e-12)
    assert soft_auc(hard, hard) == 1.0 and soft_auc(-hard, hard) == 0.0
    assert soft_auc(score, np.full(300, 0.3)) == pytest.approx(0.5)     # uniform: nothing to tell apart
    assert np.isnan(soft_auc(score, np.zeros(300))) and np.isnan(soft_auc(score, np.ones(300)))


def test_calibration_bins_and_gap():
    correct = np.array([0.0, 0.0, 0.7, 0.7, 0.7, 1.0])
    trust = np.array([0.2, 0.4, 0.7, 0.7, 0.4, 0.9])
    bins = calibration_bins(trust, correct)
    assert bins["bin"].to_list() == [0, 7, 9] and bins["states"].to_list() == [2, 3, 1]
    np.testing.assert_allclose(bins["trust"].to_numpy(), [0.3, 0.6, 0.9])
    assert calibration_gap(bins) == pytest.approx((2 * 0.3 + 3 * 0.1 + 1 * 0.1) / 6)
