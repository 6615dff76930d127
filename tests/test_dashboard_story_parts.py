"""The parts behind the dashboard's story (issue 13), outside a page: truthful teacher labels, zone
means over visited cells, the optimal path's outline, URL parsers, the median band and honest padding,
the read-only SQL connection, the recording's trust colours, the Compare chart's selections."""

from __future__ import annotations

import json
import re

import numpy as np
import polars as pl
import pytest

from dashboard import data, sql, url
from dashboard import teacher_labels as TL
from tirl_core.spec.records import TRUST_SCALE, UNVISITED_COLOR, rgb
from tirl_logging.rerun_sink import trust_rgb
from tirl_report import figures, stats
from dashboard_support import spec_views
from tirl_report.curves import (DERIVED, KEPT_EMPTY, chart_frame, chart_panels, chart_tables, curves_chart,
                                curves_spec, named_tables)
from tirl_report import metrics as report_metrics


def _doc(correctness, schedule=("erroneous",), zone_cells=4, error=None, p=0.6) -> dict:
    """A checked maze document of a 4x4 maze with one teacher whose zone is its first ``zone_cells``
    cells; ``correctness``: [(start episode, 4x4 map)] as Store.maze gives them (None: not stored)."""
    zone = np.zeros((4, 4), bool)
    zone.flat[:zone_cells] = True
    return {"walls": np.zeros((4, 4), bool), "teachers": [{
        "name": "t", "zone_mask": zone, "p_instruction": p, "p_feedback": p, "correctness": correctness,
        "schedule": [{"start_episode": 30 * i, "behaviour": b} for i, b in enumerate(schedule)],
        "error": error or {"model": "zone", "label": "zone", "config": {}}}]}


def test_a_teacher_is_labelled_from_its_stored_correctness():
    """Not from the zone cells: a mistake teacher on a zoned maze is wrong everywhere, a zone teacher
    inside its zone only, an erroneous schedule with no zone is right; a person's correctness is
    unknown; a silent teacher is silent. Shares hand-computed over the 16 cells."""
    zone = np.zeros((4, 4))
    zone.flat[:4] = 1.0
    zone_doc = _doc([(0, 1.0 - zone)])
    assert TL.phases(zone_doc, 0, {}) == [(0, "zone: wrong in 25 % of states (100 % inside its zone, 0 % outside)",
                                           True)]
    mistake = {"model": "mistake", "label": "mistake(eps=0.3)", "config": {"eps": 0.3}}
    assert TL.phases(_doc([(0, np.full((4, 4), 0.7, np.float32))], error=mistake), 0, {}) == [
        (0, "mistake(eps=0.3): wrong in 30 % of states (30 % inside its zone, 30 % outside)", True)]
    assert TL.phases(_doc([(0, np.ones((4, 4)))], zone_cells=0), 0, {}) == [(0, TL.CORRECT, False)]   # Exp 1
    swap = _doc([(0, np.ones((4, 4))), (30, 1.0 - zone)], schedule=("expert", "erroneous"))
    assert [(s, w) for s, _, w in TL.phases(swap, 0, {})] == [(0, False), (30, True)]
    assert TL.phases(swap, 0, {})[0][1] == TL.CORRECT
    drift = {"model": "drift", "label": "drift(start=0.1, end=0.3, episodes=2)", "config": {}}
    drifting = _doc([(0, np.full((4, 4), 0.9)), (1, np.full((4, 4), 0.8)), (2, np.full((4, 4), 0.7))], error=drift)
    assert TL.phases(drifting, 0, {})[0][1].startswith("drift(start=0.1, end=0.3, episodes=2): wrong in 10 % → 30 %")
    person = {"teachers.0.kind": "human"}
    assert TL.phases(zone_doc, 0, person) == [(0, TL.PERSON, False)] and TL.is_person(person, 0)
    assert TL.phases(_doc([(0, 1.0 - zone)], p=0.0), 0, {}) == [(0, TL.SILENT, False)]
    assert TL.phases(_doc([(0, np.ones((4, 4)))], schedule=("silent",)), 0, {}) == [(0, TL.SILENT, False)]
    delayed = {"model": "delayed", "label": "delayed(delay=3)", "config": {"delay": 3}}
    label, wrong = TL.phases(_doc([(0, np.ones((4, 4)))], error=delayed), 0, {})[0][1:]
    assert wrong and "every instruction right" in label and "delayed(delay=3)" in label
    assert TL.phases(_doc(None), 0, {})[0][1] == f"erroneous: {TL.NOT_STORED}"
    assert TL.percent(0.001) == "<1 %" and TL.percent(0.999) == ">99 %" and TL.percent(1 / 9) == "11 %"


def test_zone_means_count_visited_cells_only():
    """The stored trust_in_zone averages every zone cell; the sparkline averages the visited ones."""
    maps = np.ones((2, 2, 2))
    maps[:, 0, 0] = 0.1                                    # the one zone cell the agent went through
    zone = np.array([[True, True], [False, False]])
    first = np.array([1, report_metrics.NEVER, 0, 0], dtype=np.int32)  # (0, 0) first visited in episode 1
    means = report_metrics.visited_means(maps, np.array([0, 1]), first, zone, np.ones((2, 2), bool))
    assert np.isnan(means[0]) and means[1] == pytest.approx(0.1)
    assert maps[1][zone].mean() == pytest.approx(0.55)     # what the old sparkline read


def test_first_visits_take_the_earliest_episode():
    first = report_metrics.first_visits(np.array([3, 1, 2, 5]), np.array([0, 0, 2, 2]), 4)
    assert first.tolist() == [1, report_metrics.NEVER, 2, report_metrics.NEVER]


def test_the_optimal_path_is_drawn_as_the_outline_of_its_cells():
    straight = figures.path_outline([(0, 0), (0, 1), (0, 2)], 4)
    assert len(straight) == 8                              # 3 tops, 3 bottoms, 2 ends: no inner sides
    assert {tuple(s) for s in straight} >= {(0, 0, 0, 1), (3, 0, 3, 1), (0, 1, 1, 1)}
    assert not any(tuple(s) == (1, 0, 1, 1) for s in straight)   # the side between two path cells


def test_url_parsers_accept_only_what_the_view_offers():
    assert url.some_of(["exp1", "exp2"])("exp2,exp1") == ["exp2", "exp1"]
    assert url.one_of([0.0, 0.6])("0.6") == 0.6
    assert url.int_pair_in(0, 239)("10,60") == (10, 60)
    for parse, text in ((url.some_of(["exp1"]), "exp1,../../x"), (url.int_in(1, 51), "99"),
                        (url.int_pair_in(0, 10), "5,3"), (url.flag, "yes")):
        with pytest.raises(ValueError):
            parse(text)
    assert url.text_of([0.6, True, "a"]) == "0.6,1,a" and url.short_id("exp2-sp0.6-s0-479e48114a") == "479e48114a"


def test_median_band_fast_equals_the_reports_and_resists_a_stuck_seed():
    rng = np.random.default_rng(3)
    m = rng.exponential(100, size=(9, 40))
    m[4] = 10_000                                          # a trapped seed at the step limit
    m[2, 30:] = np.nan
    slow, fast = stats.bootstrap_band(m, "median"), stats.bootstrap_band_fast(m, "median")
    for a, b in zip(slow, fast):
        assert np.allclose(a, b, equal_nan=True)
    assert np.nanmax(fast[0]) < 1000 < np.nanmin(stats.bootstrap_band(m, "mean")[0])


def test_a_trapped_run_leaves_the_band_where_its_episodes_end():
    eps = pl.DataFrame({"run_id": ["ok"] * 10 + ["trapped"] * 3, "episode": list(range(10)) + [0, 1, 2],
                        "length": [50.0] * 10 + [1000.0] * 3, "g": ["x"] * 13})
    padded = stats.group_curves(eps, "g")
    honest = stats.group_curves(eps, "g", pad_runs=frozenset({"ok"}))
    assert padded.filter(pl.col("episode") == 9)["n_runs"].item() == 2          # the report's padding
    last = honest.filter(pl.col("episode") == 9)
    assert last["n_runs"].item() == 1 and last["center"].item() == 50.0


def test_the_query_connection_reads_the_store_and_nothing_else(story_store):
    root = story_store["root"]
    runs, cut = sql.query(root, "select count(*) as n from runs")
    assert not cut and runs["n"].item() == data.runs_table(data.key(root)).height
    eps, _ = sql.query(root, "select count(*) as n, sum(case when reached_goal then 0 else 1 end) as cut "
                             f"from episodes where run_id = '{story_store['trapped']}'")
    trapped = data.run_row(data.key(root), story_store["trapped"])
    assert eps["n"].item() == trapped["episodes"] and eps["cut"].item() >= 3 and trapped["outcome"] == "trapped"
    steps, _ = sql.query(root, "select max(episode) as e from steps")   # float16 step columns read too
    assert steps["e"].item() >= 100
    for bad, why in ((f"copy (select 1) to '{root}/x.csv'", "only SELECT"), ("attach 'x.db'", "only SELECT"),
                     ("create table t as select 1", "only SELECT"), ("select 1; drop table runs", "only SELECT"),
                     ("select * from read_csv('/etc/passwd')", "disabled by configuration"),
                     ("set enable_external_access = true", "only SELECT")):
        with pytest.raises(sql.QueryError, match=why):
            sql.query(root, bad)
    assert not (root / "x.csv").exists()
    assert len(sql.examples()) >= 4
    for title, body in sql.examples():
        sql.query(root, body)                               # every example runs on this store


def test_the_recording_colours_trust_on_the_dashboards_scale():
    maps = np.array([[[0.0, 0.5], [1.0, 1.0]]])
    visited = np.array([[[True, True], [True, False]]])
    img = trust_rgb(maps, visited, np.zeros((2, 2), bool))
    assert img.dtype == np.uint8 and img.shape == (1, 2, 2, 3)
    assert tuple(img[0, 0, 0]) == rgb(TRUST_SCALE[0]) and tuple(img[0, 1, 0]) == rgb(TRUST_SCALE[-1])
    assert tuple(img[0, 0, 1]) == rgb(TRUST_SCALE[5])         # 0.5: the middle yellow
    assert tuple(img[0, 1, 1]) == rgb(UNVISITED_COLOR)        # trust 1.0 but never visited: grey, not green


def _spec(chart) -> dict:
    return json.loads(chart.to_json())


def test_the_compare_chart_isolates_groups_crosshairs_and_zooms():
    eps = pl.DataFrame({"run_id": [f"r{i}" for i in range(4) for _ in range(30)],
                        "episode": list(range(30)) * 4, "length": np.linspace(500, 50, 120).tolist(),
                        "g": ["a (n=2)"] * 60 + ["b.1 (n=2)"] * 60})
    curves = stats.group_curves(eps, "g")
    spec = _spec(curves_chart(curves, "g", interactive=True, overview=True, swap_episode=20))
    params = {p["name"]: p for p in spec["params"]}
    assert params["pick"]["bind"] == "legend" and len(params["pick"]["views"]) == 1
    assert params["hover"]["select"]["nearest"] and len(params["hover"]["views"]) == 1
    assert params["brush"]["select"]["encodings"] == ["x"]
    text = json.dumps(spec)
    assert '"labelOverlap": "greedy"' in text and "b\\\\.1 (n=2)" in text   # a dotted label escaped in the tooltip
    static = _spec(curves_chart(curves, "g"))
    # the report's figure: no selections, the display parameters fixed (no input bound)
    # (and what they mean for a row, computed once per change: the columns of the x axis and the smoothing)
    assert {p["name"] for p in static["params"]} == {"logy", "smooth", "xaxis", "logx", "seeds", "band", "cuts",
                                                     *DERIVED}
    assert not any("bind" in p or "select" in p for p in static["params"])
    assert all("bind" in p for p in _spec(curves_chart(curves, "g", controls=True))["params"] if p["name"] not in DERIVED)
    assert figures.chart_bytes(curves_chart(curves, "g", interactive=True, overview=True), "png")


def test_the_chart_reads_a_table_per_kind_and_panel_and_computes_only_what_each_layer_draws():
    """Vega copies every row a layer reads before the layer sets a field: the chart sends a table per
    kind of row (and per panel), without the columns that kind leaves empty, and each layer computes
    only the values it draws."""
    eps = pl.DataFrame({"run_id": [f"r{i}" for i in range(4) for _ in range(30)],
                        "episode": list(range(30)) * 4, "length": np.linspace(500, 50, 120).tolist(),
                        "g": ["a (n=2)"] * 60 + ["b (n=2)"] * 60, "exp": ["e1"] * 30 + ["e2"] * 30 + ["e1"] * 60})
    curves = stats.group_curves(eps, "g")
    per_run = eps.rename({"length": "value"})
    frame = chart_frame(curves, "g", per_run=per_run, cuts=per_run.filter(pl.col("episode") == 3))
    tables = chart_tables(frame)
    assert set(tables) == {"curve", "run", "cut"} and sum(t.height for t in tables.values()) == frame.height
    assert {"center", "lo", "hi"} <= set(tables["curve"].columns) and "value" not in tables["curve"].columns
    assert "value" in tables["run"].columns and not {"center", "lo", "hi", "n_runs"} & set(tables["run"].columns)
    assert tables["run"].sort("run_id", "x_episode").equals(
        frame.filter(pl.col("kind") == "run").select(tables["run"].columns).sort("run_id", "x_episode"))

    kinds = ("curve", "run", "cut")
    spec = curves_spec(named_tables("t", kinds), "g", ["a (n=2)", "b (n=2)"], kinds,
                       interactive=True, overview=True, controls=True).to_dict(validate=False)
    drawn = spec_views(spec)
    assert drawn["curves_runs"]["data"] == {"name": "t_run"} and drawn["curves_cuts"]["data"] == {"name": "t_cut"}
    assert drawn["curves_center"]["data"] == {"name": "t_curve"}
    computed = {name: {t["as"] for t in v.get("transform", []) if "calculate" in t} for name, v in drawn.items()}
    assert computed["curves_runs"] == {"x_shown", "xv", "value_shown", "yv"}
    assert computed["curves_band"] == {"x_shown", "xv", "lo_shown", "hi_shown", "ylo", "yhi"}
    assert computed["curves_center"] == {"x_shown", "xv", "center_shown", "yc"}

    # panels: a table per kind and panel (the rows of that panel only), charts side by side on shared axes
    curves_p = pl.concat([stats.group_curves(eps.filter(pl.col("exp") == e), "g").with_columns(exp=pl.lit(e))
                          for e in ("e1", "e2")])
    frame_p = chart_frame(curves_p, "g", per_run=per_run, facet="exp")
    panels = chart_panels(frame_p)
    assert panels == ("e1", "e2")
    tables_p = chart_tables(frame_p, panels)
    assert set(tables_p) == {"curve", "curve_p0", "curve_p1", "run_p0", "run_p1"}
    assert set(tables_p["run_p1"]["run_id"]) == {"r1"} and set(tables_p["curve_p1"]["facet"]) == {"e2"}
    # the zoom strip's table: every panel's crosshair anchors, and only the columns the strip draws
    assert tables_p["curve"].height == tables_p["curve_p0"]["anchor"].sum() + tables_p["curve_p1"]["anchor"].sum()
    assert set(tables_p["curve"].columns) == {*KEPT_EMPTY, "center", "anchor", "facet"}
    spec_p = curves_spec(named_tables("t", ("curve", "run"), 2), "g", ["a (n=2)", "b (n=2)"], ("curve", "run"),
                         panels=panels, interactive=True, overview=True, controls=True).to_dict(validate=False)
    main = spec_p["vconcat"][0]
    assert [p["title"] for p in main["concat"]] == ["e1", "e2"]
    assert main["resolve"]["scale"] == {"x": "shared", "y": "shared"}
    drawn_p = spec_views(spec_p)
    assert drawn_p["curves_runs_p1"]["data"] == {"name": "t_run_p1"}
    params = {p["name"]: p for p in spec_p["params"] if "select" in p}
    assert sorted(re.sub(r"_\d+$", "", v) for v in params["pick"]["views"]) == ["curves_center_p0", "curves_center_p1"]


def test_policy_arrows_point_where_each_greedy_action_goes():
    walls = np.zeros((3, 3), bool)
    actions = np.array([[1, 2, -1], [0, 3, 1], [2, 2, 2]])
    optimal = np.zeros((3, 3, 4), bool)
    optimal[..., 1] = True
    spec = _spec(figures.policy_chart(walls, actions, optimal, cell=6, select="cell"))
    arrows = [layer for layer in spec["layer"] if layer.get("mark", {}).get("shape") == figures.ARROW_SHAPE]
    assert arrows, "arrows are drawn even at 6 px per cell"
    rows = spec["datasets"][arrows[0]["data"]["name"]]
    assert len(rows) == 8 and {r["angle"] for r in rows} == {0, 90, 180, 270}
    params = spec.get("params", []) + [p for layer in spec["layer"] for p in layer.get("params", [])]
    assert any(p.get("name") == "cell" and p["select"]["on"] == "click" for p in params)


def test_greedy_action_only_where_one_action_is_best():
    """The policy maps' arrows: H = [0, 0, -1.65, 0] (the teacher disapproved "down" once and favoured
    nothing) has no greedy action, not argmax's "up"; a unique best (positive or not) has one."""
    import numpy as np

    from tirl_report.metrics import greedy_actions
    h = np.array([[[0.0, 0.0, -1.65, 0.0], [0.0, 0.2, 0.0, 0.0]],
                  [[-0.3, -0.1, -0.5, -0.9], [0.0, 0.0, 0.0, 0.0]]])
    assert greedy_actions(h).tolist() == [[-1, 1], [1, -1]]
    pi = np.array([0.25 + 1e-9, 0.25, 0.25, 0.25 - 1e-9])
    assert int(greedy_actions(pi, 1e-6)) == -1 and int(greedy_actions(pi)) == 0


def test_a_runaway_query_is_stopped_and_spills_nowhere(story_store, monkeypatch, tmp_path):
    """A shared ?sql= link runs on open: a question that would pin the cores is interrupted with a
    one-line message, the connection keeps answering, and DuckDB has no temp folder to write or read."""
    root = story_store["root"]
    monkeypatch.setattr(sql, "QUERY_SECONDS", 0.5)
    with pytest.raises(sql.QueryError, match="stopped after 0.5 s"):
        sql.query(root, "select count(*) from range(10000000000000)")
    n, _ = sql.query(root, "select count(*) as n from runs")
    assert n["n"].item() > 0
    settings, _ = sql.query(root, "select current_setting('temp_directory') as t, current_setting('memory_limit') as m")
    assert settings["t"].item() == "" and settings["m"].item().endswith("GiB")
    spill = tmp_path / ".tmp"
    spill.mkdir()
    (spill / "x.csv").write_text("a\n1\n")
    with pytest.raises(sql.QueryError):
        sql.query(root, f"select * from read_csv('{spill}/x.csv')")


def test_robust_bands_draw_fewer_resamples_only_over_many_runs():
    """Compare's median/IQM bands keep the report's 1000 resamples on a small store and draw fewer
    (never under the floor) when the runs x episodes would make a control change slow; the mean's
    band always has the report's count."""
    from dashboard import comparisons
    from tirl_report import stats
    assert comparisons.resamples_for("mean", 5000, 3000) == stats.N_BOOT
    assert comparisons.resamples_for("median", 60, 240) == stats.N_BOOT
    many = comparisons.resamples_for("iqm", 500, 240)
    assert comparisons.MIN_ROBUST_RESAMPLES < many < stats.N_BOOT
    assert many * 500 * 240 <= comparisons.ROBUST_CELL_BUDGET
    assert comparisons.resamples_for("iqm", 100_000, 3000) == comparisons.MIN_ROBUST_RESAMPLES


def test_compare_groups_hold_runs_equal_but_for_the_seed():
    from dashboard import comparisons as C
    runs = pl.DataFrame({"experiment": ["exp3"] * 5, "sparsity": [0.6] * 5, "variant": ["paper"] * 5,
                         "seed": [0, 1, 0, 1, 0], "maze.size": [60, 60, 12, 12, 60],
                         "teachers.0.zones.0.edge": [10, 10, 4, 4, 10],              # follows maze.size
                         "train.stop_after_cut_episodes": [0, 0, 0, 0, 3], "train.chunk_steps": [1, 2, 3, 4, 5]})
    differ = C.differing_fields(runs, ["experiment", "sparsity"])
    assert differ == {"maze.size": [12, 60], "train.stop_after_cut_episodes": [0, 3]}
    assert C.repeated_seeds(runs, ["experiment", "sparsity"])["seed"].to_list() == [0, 1]
    cols, added = C.comparable_grouping(runs, ["experiment", "sparsity"])
    assert cols == ["experiment", "sparsity", "maze.size", "train.stop_after_cut_episodes"] and added == differ
    assert C.repeated_seeds(runs, cols).height == 0 and C.differing_fields(runs, cols) == {}
    assert C.field_text("maze.size", [12, 60]) == "`maze.size` (12, 60)"
