"""What Compare's chart is sent (AppTest over a real 4-run store): the group curves by default, their
values the mean and 95% bootstrap band computed by hand from the runs' own episode tables, no band
for a group of one run, and every run's own line only when asked for once the runs are many
(``comparisons.SEED_LINES_RUNS``); an episode range selects from the same curves and keeps the spec.
"""

from __future__ import annotations

import json

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
from streamlit.testing.v1 import AppTest

import tirl_logging
from conftest import small_config
from dashboard import comparisons, data
from test_dashboard_views import APP
from tirl_core.engine.runner import run, run_id_for
from tirl_report import registry


@pytest.fixture(scope="module")
def four_runs(tmp_path_factory) -> dict:
    """exp1 on a 12x12 maze: seeds 0, 1, 2 at sparsity 0.6 (a group of three), seed 0 at 0.3 (one run)."""
    root = tmp_path_factory.mktemp("four") / "runs"
    configs = {"0.6": [small_config("exp1", s, 0.6) for s in (0, 1, 2)], "0.3": [small_config("exp1", 0, 0.3)]}
    for cfgs in configs.values():
        for cfg in cfgs:
            run(cfg, tirl_logging.make_run_sink(root, rerun=False, progress=False))
    return {"root": root, **{g: [run_id_for(c) for c in cfgs] for g, cfgs in configs.items()}}


def open_compare(root, monkeypatch) -> AppTest:
    monkeypatch.setenv(data.RUNS_ENV, str(root))
    at = AppTest.from_file(str(APP), default_timeout=90)
    at.switch_page("views/compare.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def chart_table(at: AppTest) -> pl.DataFrame:
    """The tables the chart was sent beside its spec (Arrow, one per kind of row), as one polars frame."""
    chart = at.get("vega_lite_chart")[0].proto
    sent = [pl.from_arrow(pa.ipc.open_stream(d.data.data).read_all()) for d in chart.datasets
            if d.name.startswith(comparisons.CHART_DATA + "_")]
    assert sent
    return pl.concat(sent, how="diagonal_relaxed")


def spec(at: AppTest) -> dict:
    return json.loads(at.get("vega_lite_chart")[0].proto.spec)


def bound_inputs(at: AppTest) -> set[str]:
    return {p["name"] for p in spec(at)["params"] if "bind" in p and "select" not in p}


def lengths(root, run_ids: list[str]) -> np.ndarray:
    """runs x episodes of the stored episode lengths, cut to the episodes every run has."""
    tables = [pl.read_parquet(next(root.glob(f"*/{r}/episodes.parquet"))).sort("episode")["length"].to_numpy()
              for r in run_ids]
    n = min(len(t) for t in tables)
    return np.array([t[:n] for t in tables], dtype=float)


def test_the_group_curve_is_the_mean_and_bootstrap_band_of_its_runs(four_runs, monkeypatch):
    at = open_compare(four_runs["root"], monkeypatch)
    table = chart_table(at)
    curve = table.filter(pl.col("kind") == "curve")
    assert set(curve["series"]) == {"0.6 (n=3)", f"0.3 ({registry.NO_CI})"}   # n per group, said on screen
    three = lengths(four_runs["root"], four_runs["0.6"])
    # by hand: the mean of the three runs; the band, 1000 resamples of the runs (a generator seeded 0,
    # one (1000, 3) draw), the 2.5% and 97.5% quantiles of the resampled means
    draws = np.random.default_rng(0).integers(0, 3, size=(1000, 3))
    group = curve.filter(pl.col("series") == "0.6 (n=3)").sort("x_episode")
    for episode in (0, 1, 5, three.shape[1] - 1):
        values = three[:, episode]
        lo, hi = np.quantile(values[draws].mean(axis=1), [0.025, 0.975])
        row = group.filter(pl.col("x_episode") == episode).row(0, named=True)
        assert row["center"] == pytest.approx(values.mean(), rel=1e-5)
        assert (row["lo"], row["hi"]) == (pytest.approx(lo, rel=1e-5), pytest.approx(hi, rel=1e-5))
        assert row["n_runs"] == 3
    one = curve.filter(pl.col("series") == f"0.3 ({registry.NO_CI})")
    only = lengths(four_runs["root"], four_runs["0.3"])[0]
    assert one.sort("x_episode")["center"].to_list()[:len(only)] == pytest.approx(only.tolist(), rel=1e-5)
    assert one["lo"].null_count() == one.height and one["hi"].null_count() == one.height   # no CI for one run
    # 4 runs: every run's own line comes with the chart, switched in the browser by its own input
    assert set(table.filter(pl.col("kind") == "run")["run_id"]) == set(four_runs["0.6"] + four_runs["0.3"])
    assert "seeds" in bound_inputs(at) and "compare_per_seed" not in [t.key for t in at.toggle]


def test_per_seed_lines_are_sent_only_when_asked_for_over_many_runs(four_runs, monkeypatch):
    monkeypatch.setattr(comparisons, "SEED_LINES_RUNS", 3)      # 4 runs are "many" here
    at = open_compare(four_runs["root"], monkeypatch)
    table = chart_table(at)
    assert set(table["kind"]) == {"curve"}, "the group curves only"
    assert "seeds" not in bound_inputs(at)                      # no input for lines the chart does not hold
    assert "come on request" in " ".join(c.value for c in at.caption)
    without = spec(at)
    at.toggle(key="compare_per_seed").set_value(True).run()
    assert not at.exception
    table = chart_table(at)
    runs = table.filter(pl.col("kind") == "run")
    assert set(runs["run_id"]) == set(four_runs["0.6"] + four_runs["0.3"])
    assert at.query_params["seeds"] == "1" and "seeds" not in bound_inputs(at)   # the toggle is their control
    # the same spec with the lines or without: Streamlit replaces the chart's tables, it does not draw it anew
    assert spec(at) == without
    # each line is the run's own stored lengths
    rid = four_runs["0.6"][1]
    own = lengths(four_runs["root"], [rid])[0]
    drawn = runs.filter(pl.col("run_id") == rid).sort("x_episode")["value"].to_list()
    assert drawn == pytest.approx(own.tolist(), rel=1e-5)
    at.toggle(key="compare_per_seed").set_value(False).run()
    assert set(chart_table(at)["kind"]) == {"curve"}


def test_an_episode_range_selects_from_the_same_curves_and_keeps_the_spec(four_runs, monkeypatch):
    at = open_compare(four_runs["root"], monkeypatch)
    whole, before = chart_table(at).filter(pl.col("kind") == "curve"), spec(at)
    at.slider(key="compare_range").set_value((2, 6)).run()
    assert not at.exception
    inside = chart_table(at).filter(pl.col("kind") == "curve")
    assert sorted(set(inside["x_episode"])) == [2.0, 3.0, 4.0, 5.0, 6.0]
    key = ["series", "x_episode"]
    expected = whole.filter(pl.col("x_episode").is_between(2, 6)).sort(key)
    assert inside.sort(key).select(*key, "center", "lo", "hi").equals(expected.select(*key, "center", "lo", "hi"))
    assert spec(at) == before          # only the data changed: the chart's spec is the one built before


@pytest.fixture(scope="module")
def cut_runs(tmp_path_factory) -> dict:
    """exp3 on a 12x12 maze with the step limit at one maze's worth of steps: seeds 0 and 1 have
    episodes cut at the step limit."""
    root = tmp_path_factory.mktemp("cut") / "runs"
    configs = [small_config("exp3", s, 0.6, ["train.step_cut_factor=1"]) for s in (0, 1)]
    for cfg in configs:
        run(cfg, tirl_logging.make_run_sink(root, rerun=False, progress=False))
    cut = sum(pl.read_parquet(p).filter(~pl.col("reached_goal")).height for p in root.glob("*/*/episodes.parquet"))
    return {"root": root, "cut_episodes": cut}


def caption(at: AppTest) -> str:
    return " ".join(c.value for c in at.caption)


def test_the_caption_lists_the_cut_runs_input_when_the_lines_come_on_request(cut_runs, monkeypatch):
    assert cut_runs["cut_episodes"] >= 2
    monkeypatch.setattr(comparisons, "SEED_LINES_RUNS", 1)      # 2 runs are "many" here
    at = open_compare(cut_runs["root"], monkeypatch)
    assert set(chart_table(at)["kind"]) == {"curve", "cut"}      # no lines, the cut marks
    assert bound_inputs(at) == {"logy", "smooth", "xaxis", "logx", "band", "cuts"}
    # the caption names every input under the chart by its label, the cut runs' too
    assert ("the inputs under the chart (log y, smoothing, x axis, log x (steps), 95% band, runs with cut "
            "episodes) redraw it") in caption(at)


def test_cut_marks_past_the_cap_are_left_out_of_the_chart_and_the_exports(cut_runs, monkeypatch):
    at = open_compare(cut_runs["root"], monkeypatch)
    marks = chart_table(at).filter(pl.col("kind") == "cut")
    assert marks.height == cut_runs["cut_episodes"]              # under the cap: an x per cut episode
    assert comparisons.cut_marks(marks).height == marks.height
    monkeypatch.setattr(comparisons, "MAX_CUT_MARKS", cut_runs["cut_episodes"] - 1)
    at.run()
    assert not at.exception
    assert "cut" not in set(chart_table(at)["kind"])
    # the exports draw the page's cut marks (comparisons.cut_marks): none past the cap either
    assert comparisons.cut_marks(marks) is None
    assert (f"{cut_runs['cut_episodes']} cut episodes, too many to mark on the chart or in the exports"
            in caption(at))


def test_lines_are_thinned_to_every_kth_episode_keeping_each_last_and_the_swap():
    """Over the point budget each line keeps every k-th episode, its last and the episodes asked for
    (the swap); k is what the caption states. Under the budget nothing is left out."""
    frame = pl.DataFrame({"run_id": ["a"] * 240 + ["b"] * 100, "episode": list(range(240)) + list(range(100)),
                          "value": np.arange(340.0)})
    same, k = comparisons.thin_for_display(frame, ["run_id"], 340)
    assert k == 1 and same.equals(frame)
    thin, k = comparisons.thin_for_display(frame, ["run_id"], 40, keep=(121,))
    assert k == 9 and thin.height <= 40 + 2 * 2
    kept = {r: set(thin.filter(pl.col("run_id") == r)["episode"]) for r in ("a", "b")}
    assert kept["a"] == set(range(0, 240, 9)) | {239, 121}
    assert kept["b"] == set(range(0, 100, 9)) | {99}
