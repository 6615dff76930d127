"""The metric registry: every named quantity once, and the same number under the same name wherever
it is shown.

A hand-built run (the ring maze of report_support) whose three trust-in-zone numbers differ by
construction, the registry's texts for undefined values, the per-group summary, and the small real
store (conftest) read through every consumer: the report's run_metrics.csv, ``tirl query``'s
``run_metrics`` view, the Runs table and the Trust caption.
"""

from __future__ import annotations

import io
import json
import re
from contextlib import redirect_stdout

import numpy as np
import polars as pl
import pytest
from report_support import GOAL, LONG, N, RING, ring_config, scripted_run, zone_mask
from test_dashboard_views import open_view

import tirl_logging
from tirl_report import metrics, registry

# Down into the zone's first cell and back, then the long way round: the only zone cell visited is (4, 0).
PEEK = [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (3, 0), (2, 0), (1, 0)] + LONG


@pytest.fixture(scope="module")
def peek_run(tmp_path_factory):
    """One Exp 3 run on the ring maze walking PEEK, its trust map: (4, 0) 0.1, the zone's other
    free cells (5, 0) 0.3 and (5, 1) 0.5, the two unvisited cells off the zone (5, 2), (5, 3) 0.0,
    every other cell 0.9."""
    root = tmp_path_factory.mktemp("peek") / "runs"
    root.mkdir()
    maze_file = root.parent / "ring.txt"
    maze_file.write_text(RING)
    trust = np.full((N, N), 0.9)
    trust[4, 0], trust[5, 0], trust[5, 1], trust[5, 2], trust[5, 3] = 0.1, 0.3, 0.5, 0.0, 0.0
    rid = scripted_run(root, ring_config(maze_file, "exp3", 0, 0.6), PEEK, np.zeros((N, N)), trust)
    table = registry.run_table(tirl_logging.open_store(root))
    return table.row(0, named=True) | {"rid": rid}


def test_the_three_trust_in_zone_numbers_are_three_names(peek_run):
    zone = zone_mask()
    assert zone[4, 0] and zone[5, 0] and zone[5, 1]
    row = peek_run
    # along the trajectory: the trust at the one zone cell the agent chose an action in
    assert row["traj_own_t0"] == pytest.approx(0.1, abs=1e-3)
    # the trust map over the zone cells ever visited: (4, 0) only
    assert row["map_visited_in_t0"] == pytest.approx(0.1, abs=1e-3)
    # the trust map over every free zone cell: (0.1 + 0.3 + 0.5) / 3
    assert row["map_in_t0"] == pytest.approx(0.3, abs=1e-3)
    # outside: 14 visited cells at 0.9; all cells add the unvisited (5, 2), (5, 3) at 0 and the goal at 0.9
    assert GOAL == (5, 4)
    assert row["map_visited_out_t0"] == pytest.approx(0.9, abs=1e-3)
    assert row["map_out_t0"] == pytest.approx(15 * 0.9 / 17, abs=1e-3)
    labels = {registry.metric(m).label for m in ("traj_own_t0", "map_visited_in_t0", "map_in_t0")}
    assert len(labels) == 3


def test_ids_and_labels_are_unique_and_filterable():
    for n_teachers in (1, 2):
        cols = registry.run_columns(n_teachers)
        assert len({m.id for m in cols}) == len(cols)
        assert len({m.label for m in cols}) == len(cols)
        assert not [m.label for m in cols if "," in m.label]     # Runs' metric filter splits on commas
    assert registry.metric("traj_own_t1", 2).label == "teacher 1: trust in zone (trajectory)"
    assert "teacher 1" in registry.metric("traj_own_t1", 2).definition
    assert registry.episode_metric("trust_in_zone_t0").label == registry.metric("map_in_t0").label
    with pytest.raises(KeyError):
        registry.metric("trust in zone")


def test_undefined_values_say_why():
    conv = registry.metric("episodes_to_converge")
    fixed = {"outcome": metrics.FIXED_EPISODES, "n_episodes": 240, "converged": True}
    assert conv.text(None, fixed) == "fixed 240 episodes"
    assert conv.text(None, {"outcome": "trapped", "converged": False}) == "trapped (not converged)"
    assert conv.text(None, {"outcome": "stopped", "person": True, "converged": False}) == registry.STOPPED_BY_YOU
    assert conv.text(143, {"outcome": "converged", "converged": True}) == "143"
    assert registry.metric("traj_own_t0").text(None, {"n_teachers": 0}) == "no teacher"
    assert registry.metric("total_steps").text(78077.0) == "78,077"
    frame = pl.DataFrame({"run_id": ["a", "b"], "converged": [True, True], "outcome": [metrics.FIXED_EPISODES] * 2,
                          "n_episodes": [240, 240]})
    out = frame.with_columns(metrics.episodes_to_convergence(frame))
    assert out["episodes_to_converge"].to_list() == [None, None]


def test_group_summary_has_no_ci_for_one_run():
    per_run = pl.DataFrame({"g": ["one", "two", "two"], "run_id": ["a", "b", "c"], "total_steps": [78077, 100, 300],
                            "episodes_to_converge": [None, 120, 140], "final_success": [1.0, 0.5, 1.0],
                            "n_episodes": [240, 120, 140], "converged": [True, True, True],
                            "outcome": [metrics.FIXED_EPISODES, "converged", "converged"]})
    table = {r["g"]: r for r in registry.group_summary(per_run, "g").iter_rows(named=True)}
    assert table["one"]["total_steps_text"] == f"78,077 ({registry.NO_CI})"
    assert table["one"]["total_steps_lo"] is None
    assert table["one"]["episodes_to_converge_text"] == "fixed 240 episodes"
    assert table["one"]["converged"] == 0
    assert table["two"]["total_steps"] == pytest.approx(200.0)
    assert table["two"]["total_steps_lo"] <= 200.0 <= table["two"]["total_steps_hi"]
    assert table["two"]["episodes_to_converge_text"].startswith("130 [")


# ----------------------------------------------------------------------------- one store, every consumer

@pytest.fixture(scope="module")
def consumers(small_store, tmp_path_factory):
    """The small store's registry table as the report's CSV and as ``tirl query``'s view."""
    from tirl.cli import main
    from tirl_report.build import build_report
    report = tmp_path_factory.mktemp("report")
    build_report(small_store.root, report, quick=True)
    csv = pl.read_csv(report / "run_metrics.csv", infer_schema_length=None)
    sql_csv = tmp_path_factory.mktemp("sql") / "run_metrics.csv"
    with redirect_stdout(io.StringIO()):
        assert main(["query", "select * from run_metrics", "--out", str(small_store.root), "--format", "csv",
                     "--to", str(sql_csv)]) == 0
    return {"csv": csv, "sql": pl.read_csv(sql_csv, infer_schema_length=None)}


def picked_runs(small_store) -> list[str]:
    """Exp 2 (the swap), Exp 3 (a zone and the greedy route), Exp 4 (two teachers), the no-teacher run."""
    return [next(r for r in small_store.by_preset[p] if "-s0-" in r) for p in ("exp2", "exp3", "exp4", "none")]


def same(a, b) -> bool:
    if a is None or b is None or (isinstance(a, float) and np.isnan(a)) or (isinstance(b, float) and np.isnan(b)):
        return (a is None or a != a) and (b is None or b != b)
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return bool(a) == bool(b)
    return float(a) == pytest.approx(float(b), rel=1e-12, abs=1e-12)


def test_report_csv_sql_view_runs_and_trust_give_one_number_per_name(small_store, consumers, monkeypatch):
    csv, sql = consumers["csv"], consumers["sql"]
    n_k = int(csv["n_teachers"].max())
    every = [m for m in registry.run_columns(n_k) if m.id in csv.columns]
    assert {"traj_own_t0", "map_visited_in_t0", "map_in_t0", "episodes_to_converge", "final10"} <= {m.id for m in every}
    assert [c for c in sql.columns if c in csv.columns] == sql.columns      # one set of names
    at = open_view(small_store.root, "runs", monkeypatch)
    every_column = next(f for f in at.dataframe if {"run_id", "final10"} <= set(f.value.columns))   # the expander
    shown = every_column.value
    labels = {name: conf.get("label") for name, conf in json.loads(every_column.proto.columns).items()}
    for rid in picked_runs(small_store):
        report_row = csv.filter(pl.col("run_id") == rid).row(0, named=True)
        sql_row = sql.filter(pl.col("run_id") == rid).row(0, named=True)
        runs_row = shown[shown["run_id"] == rid].iloc[0].to_dict()
        for m in every:
            assert same(report_row[m.id], sql_row[m.id]), (rid, m.id, report_row[m.id], sql_row[m.id])
            if m.id in runs_row:
                assert same(report_row[m.id], runs_row[m.id]), (rid, m.id, report_row[m.id], runs_row[m.id])
                assert labels.get(m.id) == m.label, (m.id, labels.get(m.id))
        assert all(m.id in runs_row for m in every if not m.id.startswith(("greedy", "detour", "v_", "early_zone")))
        if not report_row["n_teachers"]:
            continue
        trust = open_view(small_store.root, "trust", monkeypatch, query={"run": rid, "layout": "one teacher"})
        caption = next(c.value for c in trust.caption if c.value.startswith("End of"))
        for base in ("traj_own", "map_visited_in", "map_in", "traj_out", "map_visited_out", "map_out"):
            m = registry.metric(f"{base}_t0")
            found = re.search(re.escape(m.label) + r" \*\*([^*]+)\*\*", caption)
            assert found, (m.label, caption)
            assert found.group(1) == m.text(report_row[m.id], report_row), (rid, m.id, caption)


def test_exp2_runs_say_fixed_episodes_for_convergence(small_store, consumers, monkeypatch):
    exp2 = consumers["csv"].filter(pl.col("experiment") == "exp2")
    assert exp2.height and exp2["episodes_to_converge"].null_count() == exp2.height
    at = open_view(small_store.root, "runs", monkeypatch, query={"experiment": "exp2"})
    table = next(f.value for f in at.dataframe if "episodes_to_converge" in f.value.columns)
    assert set(table["episodes_to_converge"]) == {f"fixed {int(n)} episodes" for n in exp2["n_episodes"].unique()}


def test_the_kept_run_table_reuses_unchanged_runs_and_equals_run_table(small_store, tmp_path):
    """``kept_run_table`` over a store that grew (three runs kept), then changed (one run's episodes
    file rewritten, its rows the same), then lost its two-teacher runs: each kept row of an unchanged
    run is reused (a mark planted in it survives), a changed run is computed again, and the table is
    the one ``run_table`` gives, its columns those of its widest run."""
    import shutil
    from polars.testing import assert_frame_equal
    root = tmp_path / "runs"
    shutil.copytree(small_store.root, root, symlinks=True)
    store = tirl_logging.open_store(root)
    runs = metrics.load_runs(store)
    whole = registry.run_table(store, runs, greedy=False)
    mark = pl.when(pl.col("run_id") == runs["run_id"][0]).then(-1.0).otherwise(pl.col("final10")).alias("final10")
    first = registry.kept_run_table(store, runs.head(3), None, greedy=False).with_columns(mark)
    grown = registry.kept_run_table(store, runs, first, greedy=False)
    assert grown.filter(pl.col("run_id") == runs["run_id"][0])["final10"].item() == -1.0      # reused
    assert_frame_equal(grown.drop(registry.VERSION).with_columns(final10=whole["final10"]), whole)
    victim = runs["run_id"][0]
    episodes = next(root.glob(f"*/{victim}/episodes.parquet"))
    episodes.write_bytes(episodes.read_bytes())          # rewritten in place: another version, the same rows
    mark_other = pl.when(pl.col("run_id") == runs["run_id"][1]).then(-2.0).otherwise(pl.col("final10")).alias("final10")
    changed = registry.kept_run_table(tirl_logging.open_store(root), runs, grown.with_columns(mark_other), greedy=False)
    assert changed.filter(pl.col("run_id") == runs["run_id"][1])["final10"].item() == -2.0    # reused
    assert_frame_equal(changed.drop(registry.VERSION).with_columns(final10=whole["final10"]), whole)
    assert changed.filter(pl.col("run_id") == victim)["final10"].item() == whole.filter(
        pl.col("run_id") == victim)["final10"].item()                                            # computed again
    narrow = runs.filter(pl.col("n_teachers") < 2)
    assert narrow.height < runs.height
    fewer, want = registry.kept_run_table(store, narrow, changed, greedy=False), registry.run_table(store, narrow, greedy=False)
    assert not [c for c in fewer.columns if c.endswith("_t1")]          # no column of a teacher no run has
    assert_frame_equal(fewer.drop(registry.VERSION).with_columns(final10=want["final10"]), want)


def test_a_run_without_a_teacher_counts_no_cells_of_its_zone():
    """Trajectory counts per teacher in a table of a one- and a two-teacher run: the one-teacher run
    has none for teacher 1 (null, not 0), the two-teacher run its own (hand-counted)."""
    cells = pl.DataFrame({"run_id": ["a", "a", "b", "b", "b"], "trust_t0": [0.9, 0.8, 0.5, 0.6, 0.7],
                          "in_zone_t0": [True, False, True, False, False],
                          "trust_t1": [None, None, 0.4, 0.3, 0.2], "in_zone_t1": [None, None, False, True, True]},
                         schema_overrides={"trust_t1": pl.Float64, "in_zone_t1": pl.Boolean})
    out = metrics.trajectory_summary(cells, pl.DataFrame({"run_id": ["a", "b"], "n_teachers": [1, 2]}), 2)
    a, b = out.row(0, named=True), out.row(1, named=True)
    assert a["traj_own_cells_t0"] == 1 and a["traj_own_cells_t1"] is None and a["traj_other_cells_t1"] is None
    assert b["traj_own_cells_t0"] == 1 and b["traj_own_cells_t1"] == 2 and b["traj_other_cells_t0"] == 2
    assert b["traj_other_cells_t1"] == 1


class _Reads(dict):
    """A run's row that records the fields read from it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.read = set()

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)


def test_every_metrics_reason_reads_only_the_fields_texts_hands_it(small_store):
    """``texts`` gives a metric's ``undefined`` the ``REASON_FIELDS`` of a row, not the whole row:
    over every run of the small store (fixed-length, converged, failed-to-converge, no teacher) and
    rows made to reach every reason, each reads no other field."""
    store = tirl_logging.open_store(small_store.root)
    rows = registry.run_table(store, greedy=False).to_dicts()
    rows += [{"outcome": o, "person": p, "converged": c, "n_teachers": 0, "n_episodes": 3}
             for o in ("fixed_episodes", "stopped", "trapped", "converged") for p in (True, False) for c in (True, False)]
    read = set()
    for m in registry.METRICS:
        if m.undefined is None:
            continue
        for row in rows:
            probe = _Reads(row)
            m.undefined(probe)
            read |= probe.read
    assert read and read <= set(registry.REASON_FIELDS), read - set(registry.REASON_FIELDS)
    texts = registry.texts(pl.DataFrame(rows[:-16]), ["episodes_to_converge"])
    assert texts["episodes_to_converge"].to_list() == [
        registry.metric("episodes_to_converge").text(r.get("episodes_to_converge"), r) for r in rows[:-16]]


def test_a_runs_variant_reads_an_unrecorded_reading_option_as_its_default():
    """One label per reading for the report and the dashboard (``metrics.with_variant``): a run stored
    before an option existed (its column null) is the paper's reading, as one that records the
    default; the rows keep their order."""
    runs = pl.DataFrame({"run_id": ["a", "b", "c", "d", "e"],
                         "reading_td_gate": [None, "signed", "abs", "signed", "weird"],
                         "n_teachers": [1, 1, 1, 0, 1]})
    assert metrics.with_variant(runs).select("run_id", "variant").rows() == [
        ("a", "paper"), ("b", "paper"), ("c", "td_gate=abs"), ("d", "no-teacher"), ("e", "custom")]
