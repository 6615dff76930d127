"""tirl_report's parts on small real stores: one bootstrap family (the dashboard's fast band is the
report's band), zone geometries for drawing, and the swap episode read from each run's schedule."""

from __future__ import annotations

import re

import numpy as np
import polars as pl
import pytest

import tirl_logging
from conftest import small_config
from tirl_core.engine.runner import run
from tirl_report import figures, metrics, stats
from tirl_report.claims import exp2
from tirl_report.claims.context import Context


@pytest.mark.parametrize("estimator", ["mean", "iqm", "median"])
def test_fast_bands_equal_the_reports_bands(estimator):
    rng = np.random.default_rng(3)
    m = rng.lognormal(4, 1, (17, 130))
    m[2, 90:] = np.nan                                  # a run that stopped early (pad='none')
    m[:, 125:] = np.nan                                 # episodes nobody reached
    m[5, 10] = m[6, 10]                                 # ties
    for a, b in zip(stats.bootstrap_band(m, estimator, n_boot=300, seed=4),
                    stats.bootstrap_band_fast(m, estimator, n_boot=300, seed=4)):
        assert np.array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=1e-12)


def test_fast_group_curves_equal_group_curves(small_store):
    eps = tirl_logging.open_store(small_store.root).episodes().select("run_id", "experiment", "episode", "length",
                                                                       "success").collect()
    for estimator in ("mean", "iqm"):
        slow = stats.group_curves(eps, "experiment", estimator=estimator, smooth=5, episode_range=(3, 150))
        fast = stats.group_curves_fast(eps, "experiment", estimator=estimator, smooth=5, episode_range=(3, 150))
        assert slow.columns == fast.columns and slow.height == fast.height
        for col in ("center", "lo", "hi"):
            np.testing.assert_allclose(slow[col].to_numpy(), fast[col].to_numpy(), rtol=1e-12)
        assert slow["n_runs"].to_list() == fast["n_runs"].to_list()


def test_every_interval_draws_the_same_resamples():
    """mean_ci (the report's CIs), bootstrap_band (the figures' bands) and stratified_bootstrap (the
    claims' statistics) resample runs with the same draws: one family, one N_BOOT."""
    values = np.random.default_rng(9).lognormal(5, 1, 13)
    by_band = stats.mean_ci(values)
    by_groups = stats.stratified_bootstrap({0: values}, lambda g: g[0].mean(axis=-1), vectorized=True)
    assert by_band == pytest.approx(by_groups, rel=1e-12)
    idx = stats.resample_indices([13], stats.N_BOOT, stats.BOOT_SEED)[0]
    means = values[idx].mean(axis=1)
    assert by_band[1:] == pytest.approx(tuple(np.quantile(means, [0.025, 0.975])), rel=1e-12)


def test_zone_geometries_draw_any_geometry():
    n = 5
    mask = np.eye(n, dtype=bool)
    doc = {"walls": np.zeros((n, n), bool), "teachers": [
        {"name": "sq", "zones": [{"kind": "square", "row": 0, "col": 0, "edge": 2}], "zone_mask": mask, "schedule": []},
        {"name": "diag", "zones": [{"kind": "diagonal", "width": 1, "offset": 0}], "zone_mask": mask, "schedule": []},
        {"name": "cells", "zones": [{"kind": "mask", "cells": [[1, 2]]}], "zone_mask": mask, "schedule": []}]}
    zones = figures.zone_geometries(doc)
    assert zones[0] == [{"kind": "square", "row": 0, "col": 0, "edge": 2}]
    assert zones[1][0]["kind"] == "mask" and np.array_equal(zones[1][0]["mask"], mask)
    assert zones[2] == [{"kind": "mask", "cells": [[1, 2]]}]
    rects = figures.zone_rects(zones, n)
    assert rects.filter(pl.col("teacher") == 1).height == n          # one rectangle per diagonal cell
    assert rects.filter(pl.col("teacher") == 2).rows() == [(2, 2, 3, 1, 2)]


def test_a_saved_figure_is_the_bytes_each_format_gives_alone(tmp_path):
    # save_chart draws the PNG from the SVG it wrote: both files must be what each format gives alone
    from tirl_report.curves import curves_chart
    chart = curves_chart(stats.group_curves(pl.DataFrame({
        "run_id": ["a"] * 3 + ["b"] * 3, "g": ["x"] * 3 + ["y"] * 3, "episode": [0, 1, 2] * 2,
        "length": [9, 5, 4, 8, 6, 3]}), "g"), "g", title="saved")
    png, svg = figures.save_chart(chart, tmp_path / "fig")
    spec = chart.to_json()
    assert png.read_bytes() == figures.spec_bytes(spec, "png")
    def clip_ids_renumbered(svg: bytes) -> bytes:      # Vega numbers clip paths across the process's charts
        return re.sub(rb"clip\d+", b"clip", svg)
    assert clip_ids_renumbered(svg.read_bytes()) == clip_ids_renumbered(figures.spec_bytes(spec, "svg"))
    with pytest.raises(ValueError, match="unknown chart format"):
        figures.save_chart(chart, tmp_path / "bad", formats=("gif",))


SWAP = 30
SWAPPED = ["train.episodes=45", f"teachers.0.schedule.1.start_episode={SWAP}"]


@pytest.fixture(scope="module")
def swap_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("swap") / "runs"
    for seed in (0, 1):
        run(small_config("exp2", seed, 0.6, SWAPPED), tirl_logging.make_run_sink(root))
    run(small_config("exp3", 0, 0.6), tirl_logging.make_run_sink(root))
    return tirl_logging.open_store(root)


def test_the_swap_episode_is_each_runs_own(swap_store):
    runs = metrics.load_runs(swap_store)
    swaps = dict(zip(runs["experiment"].to_list(), runs["swap_episode"].to_list()))
    assert swaps == {"exp2": SWAP, "exp3": None}
    m = metrics.run_metrics(swap_store, runs, greedy=False)
    eps = swap_store.episodes().collect()
    for rid in runs.filter(pl.col("experiment") == "exp2")["run_id"].to_list():
        lengths = eps.filter(pl.col("run_id") == rid).sort("episode")["length"].to_numpy()
        row = m.filter(pl.col("run_id") == rid).row(0, named=True)
        assert row["pre"] == pytest.approx(lengths[SWAP - 10:SWAP].mean())
        assert row["post"] == pytest.approx(lengths[SWAP:SWAP + 10].mean())
    assert m.filter(pl.col("experiment") == "exp3")["pre"].to_list() == [None]   # no swap, no pre-swap window


def test_exp2_claims_measure_around_the_stored_swap(swap_store):
    ctx = Context(swap_store)
    m = ctx.metrics.filter(pl.col("experiment") == "exp2")
    rows = exp2.drop("E2.drop", ctx, "paper", m)
    assert rows and rows[0]["quantity"].startswith(f"length of episodes {SWAP}-{SWAP + 9} / length of episodes "
                                                   f"{SWAP - 10}-{SWAP - 1}")
    trust = exp2.trust("E2.trust", ctx, "paper", m)
    assert {r["quantity"].split(":")[0] for r in trust} == {f"episode {SWAP - 1}", f"episode {SWAP}", "last episode"}
    traj = ctx.exp2_trajectories()
    assert sorted(set(traj.filter(pl.col("which") != "last")["episode"].to_list())) == [SWAP - 1, SWAP]


def test_greedy_path_stops_at_a_wall_between_cells():
    walls = np.zeros((3, 3), dtype=bool)
    policy = np.zeros((3, 3, 4))
    policy[:, :, 1] = 1.0                            # always right ...
    policy[:, 2, :] = [0, 0, 1, 0]                   # ... then down the last column
    east, south = np.zeros((3, 3), bool), np.zeros((3, 3), bool)
    assert metrics.greedy_path(policy, walls, (0, 0), (2, 2), east, south) == ([(0, 0), (0, 1), (0, 2), (1, 2),
                                                                               (2, 2)], True)
    east[0, 1] = True                                # a wall between (0, 1) and (0, 2): the move bumps
    assert metrics.greedy_path(policy, walls, (0, 0), (2, 2), east, south) == ([(0, 0), (0, 1)], False)
    east[0, 1], south[1, 2] = False, True            # a wall under (1, 2)
    assert metrics.greedy_path(policy, walls, (0, 0), (2, 2), east, south) == ([(0, 0), (0, 1), (0, 2), (1, 2)],
                                                                               False)
