"""Runs that share one trajectory (engine.shared_runs, tirl_logging.trajectories): a silent teacher
draws nothing, so Exp 1-4 at sparsity 0 and the no-teacher run are one trajectory, computed once
and stored once; each run still reads back exactly as if it had been computed on its own."""

from __future__ import annotations

import functools
import os
import shutil

import numpy as np
import polars as pl
import pytest

import tirl_logging
from tirl_core.engine.runner import MemorySink, run
from tirl_core.engine.shared_runs import trajectory_key
from tirl_core.experiments.executors.local import LocalExecutor
from tirl_core.experiments.sweep import GridPoint, SharedGroup, expand_grid, run_sweep, work_units
from tirl_core.spec.records import STEP_COLUMNS
from tirl_logging import query
from tirl_logging.query_views import CATALOG
from tirl_logging.trajectories import TRAJECTORIES

from conftest import SMALL_MAZE, SMALL_ZONES, small_config

GUARD = ["train.stop_after_cut_episodes=25"]
PRESETS = ("exp1", "exp2", "exp3", "exp4")
AGENT_COLUMNS = [name for name, _, _ in STEP_COLUMNS]


def _points(sparsities=(0.0,), seeds=(0,), presets=PRESETS, none=True):
    points = []
    for preset in presets:
        points += expand_grid([preset], sparsities, seeds, (), SMALL_MAZE + GUARD + SMALL_ZONES.get(preset, []))
    if none:
        points += expand_grid(["none"], [None], seeds, (), SMALL_MAZE + GUARD)
    return points


def _store(root):
    root.mkdir(exist_ok=True)
    return dict(sink_factory=functools.partial(tirl_logging.make_run_sink, str(root), rerun=False, progress=False),
                is_complete=functools.partial(tirl_logging.is_complete_in, str(root)),
                lock=functools.partial(tirl_logging.run_lock, str(root)),
                trajectory_sink=functools.partial(tirl_logging.make_trajectory_sink, str(root)))


@pytest.fixture(scope="module")
def shared_store(tmp_path_factory):
    """Exp 1-4 at sparsity 0 and the no-teacher run (seed 0) swept into one store: one trajectory."""
    root = tmp_path_factory.mktemp("shared")
    points = _points()
    result = run_sweep(points, LocalExecutor(1), **_store(root))
    assert not result.failed, result.failed
    return root, points


@pytest.fixture(scope="module")
def fresh_store(tmp_path_factory, shared_store):
    """The same runs, each computed on its own (no sharing)."""
    root = tmp_path_factory.mktemp("fresh")
    _, points = shared_store
    for p in points:
        run(p.config, tirl_logging.make_run_sink(str(root), rerun=False, progress=False), run_id=p.run_id)
    return root


# ----------------------------------------------------------------------------- the kernel: silent draws nothing

def test_silent_teachers_leave_the_no_teacher_runs_random_stream():
    """Exp 1, Exp 3, Exp 4 (two teachers, MTIS) at sparsity 0 and the no-teacher run: the same agent
    records step for step (Exp 3's erroneous teacher draws its error model's p_wrong only when it speaks)."""
    sinks = {}
    for preset in ("exp1", "exp3", "exp4", "none"):
        sinks[preset] = MemorySink()
        run(small_config(preset, seed=3, sparsity=0.0 if preset != "none" else None), sinks[preset])
    base = sinks["none"]
    for preset, sink in sinks.items():
        for name in AGENT_COLUMNS:
            np.testing.assert_array_equal(sink.steps[name], base.steps[name], err_msg=f"{preset}: {name}")
        assert [e.length for e in sink.episodes] == [e.length for e in base.episodes]
        assert (sink.steps["chooser"] == -1).all()


def test_a_speaking_teacher_still_draws_its_sparsity():
    """p > 0: the run is not the no-teacher run (the stream of every p > 0 run is unchanged: the
    determinism and independent-reference tests in test_core_kernel / test_core_reference hold)."""
    a, b = MemorySink(), MemorySink()
    run(small_config("exp3", seed=3, sparsity=0.2), a)
    run(small_config("none", seed=3), b)
    n = min(len(a.steps["action"]), len(b.steps["action"]))
    assert not np.array_equal(a.steps["action"][:n], b.steps["action"][:n])


# ----------------------------------------------------------------------------- the key

def test_trajectory_key_is_what_determines_the_trajectory():
    keys = {p: trajectory_key(small_config(p, sparsity=0.0 if p != "none" else None)) for p in PRESETS + ("none",)}
    assert len(set(keys.values())) == 1 and None not in keys.values()
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["train.episodes=50"])) == keys["exp1"]
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["reading.td_gate=abs"])) == keys["exp1"]
    assert trajectory_key(small_config("exp1", sparsity=0.0, seed=1)) != keys["exp1"]
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["agent.tau=2.0"])) != keys["exp1"]
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["reading.replay_apply=batch"])) != keys["exp1"]
    assert trajectory_key(small_config("exp1", sparsity=0.2)) is None            # it speaks
    # Readings under which a silent teacher's records move with the agent: computed alone.
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["reading.no_feedback=zero"])) is None
    assert trajectory_key(small_config("exp1", sparsity=0.0, sets=["reading.trust=oracle"])) is None
    silent = small_config("exp3", sparsity=0.6, sets=['teachers.0.schedule=[{start_episode = 0, behaviour = "silent"}]'])
    assert trajectory_key(silent) == keys["exp1"]   # a schedule that never speaks


def test_a_single_point_is_computed_on_its_own(tmp_path):
    points = _points(presets=("exp1",), none=False)
    assert [type(u) for u in work_units(points, True)] == [GridPoint]
    result = run_sweep(points, LocalExecutor(1), **_store(tmp_path))
    assert [o.status for o in result.outcomes] == ["converged"]
    store = tirl_logging.open_store(tmp_path)
    assert store.runs()["shared"].to_list() == [None]
    assert (tmp_path / "exp1" / points[0].run_id / "steps.parquet").is_file()
    assert not (tmp_path / TRAJECTORIES).exists()


# ----------------------------------------------------------------------------- the store

def _frames(root, run_id):
    store = tirl_logging.open_store(root)
    return {"steps": store.steps(run_id).collect(),
            "episodes": store.episodes(run_id).collect().drop("wall_time_s"),
            "maps": store.maps(run_id).collect()}


def test_the_grid_computes_the_trajectory_once(shared_store):
    root, points = shared_store
    assert [type(u) for u in work_units(points, True)] == [SharedGroup]
    trajectories = list((root / TRAJECTORIES).iterdir())
    assert len(trajectories) == 1 and (trajectories[0] / "steps.parquet").is_file()
    runs = tirl_logging.open_store(root).runs()
    assert sorted(runs["experiment"].to_list()) == ["exp1", "exp2", "exp3", "exp4", "none"]
    assert runs["status"].to_list() == ["complete"] * 5
    assert set(runs["shared"].to_list()) == {trajectories[0].name}
    assert not any((root / p.experiment / p.run_id / "steps.parquet").exists() for p in points)
    # Exp 2 runs its fixed 240 episodes; the others stop at convergence: they read a prefix.
    by_exp = dict(zip(runs["experiment"], runs["episodes"]))
    assert by_exp["exp2"] == 240 and by_exp["exp1"] == by_exp["exp3"] == by_exp["exp4"] == by_exp["none"] < 240


@pytest.mark.parametrize("experiment", ["exp1", "exp2", "exp3", "exp4", "none"])
def test_a_shared_run_reads_back_bitwise_as_computed_on_its_own(shared_store, fresh_store, experiment):
    root, points = shared_store
    rid = next(p.run_id for p in points if p.experiment == experiment)
    shared, fresh = _frames(root, rid), _frames(fresh_store, rid)
    for table in ("steps", "episodes", "maps"):
        assert shared[table].columns == fresh[table].columns, table
        assert shared[table].equals(fresh[table], null_equal=True), table
    m_shared = tirl_logging.open_store(root).manifest(rid)
    m_fresh = tirl_logging.open_store(fresh_store).manifest(rid)
    for field in ("outcome", "episodes", "total_steps", "converged", "final_streak", "key", "config", "column_names"):
        assert m_shared[field] == m_fresh[field], field


def test_sql_views_read_a_shared_run_as_its_own(shared_store, fresh_store):
    root, points = shared_store
    sql = "select * from steps order by run_id, global_step"
    with query.connect(root) as a, query.connect(fresh_store) as b:
        assert a.sql(sql).pl().equals(b.sql(sql).pl(), null_equal=True)
        one = points[3].run_id   # exp4: two teachers, one read with a filter the scope pushes down
        q = f"select count(*), sum(in_zone_t1::INT), count(td_teacher_t0) from steps where run_id = '{one}'"
        assert a.sql(q).fetchall() == b.sql(q).fetchall()


def test_sql_counts_a_shared_runs_rows_once_per_run(shared_store):
    """Four runs read one trajectory file (a scan lists it once per run), each cut to its own
    episodes unless the file holds no more (its footer's statistics): every run's rows appear once,
    as many as its manifest counts, and no row of another run's episodes leaks in."""
    root, points = shared_store
    store = tirl_logging.open_store(root)
    runs = store.runs(status="complete")
    steps = dict(zip(runs["run_id"], runs["total_steps"]))
    episodes = dict(zip(runs["run_id"], runs["episodes"]))
    con = query.connect(root)
    cut = con.execute("select count(*) filter (where file_episodes > episodes), count(*) filter (where "
                      "file_episodes = episodes) from _catalog where zone_at is not null").fetchall()[0]
    assert cut[0] > 0 and cut[1] > 0   # both kinds of shared run are here
    (_, per_run), = query.run_sql(con, "select run_id, count(*) as n, count(distinct global_step) as steps, "
                                       "max(episode) + 1 as episodes from steps group by run_id")
    assert {r: (n, s) for r, n, s, _ in per_run.iter_rows()} == {r: (n, n) for r, n in steps.items()}
    assert {r: e for r, _, _, e in per_run.iter_rows()} == episodes
    (_, total), = query.run_sql(con, "select count(*) as n from steps")
    assert total["n"].item() == sum(steps.values())
    for rid in steps:
        (_, one), = query.run_sql(con, f"select count(*) as n from steps where run_id = '{rid}'")
        assert one["n"].item() == steps[rid], rid


def test_a_statement_resolves_only_the_shared_runs_it_reads(shared_store, fresh_store):
    """A shared run's trajectory file and zone masks are found when a statement first reads it: a
    question of one run resolves that run alone, and runs resolved later (other maze documents, two
    teachers) get masks of their own, each run answering as its own computation does."""
    root, points = shared_store
    con, fresh = query.connect(root, views=False), query.connect(fresh_store, views=False)
    resolved = f"select run_id from {CATALOG} where zone_at is not null order by run_id"
    assert con.execute(resolved).fetchall() == []   # connect opened no shared run's manifest
    order = [points[3].run_id, points[0].run_id, points[2].run_id, points[3].run_id, points[4].run_id]
    for i, rid in enumerate(order):
        q = (f"select count(*), sum(in_zone_t0::INT), sum(in_zone_t1::INT), sum(global_step) "
             f"from steps where run_id = '{rid}'")
        (_, got), = query.run_sql(con, q)
        (_, want), = query.run_sql(fresh, q)
        assert got.rows() == want.rows(), rid
        assert {r for r, in con.execute(resolved).fetchall()} == set(order[:i + 1]), rid


ZONE_SUMS = ("select count(*), sum(in_zone_t0::INT), count(in_zone_t0), sum(global_step) from steps "
             "where run_id = '{}'")


def test_a_rolled_back_transaction_leaves_the_shared_runs_answering(shared_store, fresh_store):
    """The zone masks a statement adds inside a person's transaction are rolled back with it: the
    next statement over the same runs still answers as their own computation (not nulls)."""
    root, points = shared_store
    con, fresh = query.connect(root, views=False), query.connect(fresh_store, views=False)
    rid = points[2].run_id   # exp3: a zone
    q = ZONE_SUMS.format(rid)
    (_, want), = query.run_sql(fresh, q)
    results = query.run_sql(con, f"begin; {q}; rollback; {q}")   # (the second is read after the rollback)
    assert [results[i][1].rows() for i in (1, 3)] == [want.rows(), want.rows()]


@pytest.fixture(scope="module")
def two_trajectories(tmp_path_factory):
    """Exp 1 and Exp 3 at sparsity 0, seeds 0 and 1: two trajectories of two runs each."""
    root = tmp_path_factory.mktemp("two")
    result = run_sweep(_points(seeds=(0, 1), presets=("exp1", "exp3"), none=False), LocalExecutor(1), **_store(root))
    assert not result.failed, result.failed
    return root


def test_a_resolution_that_fails_part_way_keeps_nothing(two_trajectories):
    """A statement over runs of two trajectories, the second's file damaged after connect: it stops
    with one line, and once the file is whole again the same connection answers every run as a new
    connection does (the first trajectory's runs, resolved before the failure, kept no masks the
    connection's table lacks)."""
    root = two_trajectories
    runs = tirl_logging.open_store(root).runs(status="complete").sort("run_id")["run_id"].to_list()
    files = sorted((root / TRAJECTORIES).glob("*/steps.parquet"))
    assert len(runs) == 4 and len(files) == 2
    con = query.connect(root, views=False)
    whole = {f: f.read_bytes() for f in files}
    # the second run in scan order reads the trajectory the first does not
    first = query.connect(root, views=False)
    query.run_sql(first, ZONE_SUMS.format(runs[0]))
    read_first = {r for r, in first.execute(f"select steps_file from {CATALOG} where zone_at is not null").fetchall()}
    damaged = next(f for f in files if str(f) not in read_first)
    with open(damaged, "r+b") as f:
        f.seek(len(whole[damaged]) - 12)
        f.write(b"broken footr")
    everything = "select run_id, count(*), sum(in_zone_t0::INT) from steps group by run_id order by run_id"
    with pytest.raises(tirl_logging.StoreError) as err:
        query.run_sql(con, everything)
    assert "\n" not in str(err.value)
    os.remove(damaged)
    damaged.write_bytes(whole[damaged])
    fresh = query.connect(root, views=False)
    for q in (ZONE_SUMS.format(runs[0]), everything):   # first the run resolved before the failure, alone
        (_, got), = query.run_sql(con, q)
        (_, want), = query.run_sql(fresh, q)
        assert got.rows() == want.rows(), q
    assert got["sum(CAST(in_zone_t0 AS INTEGER))"].null_count() == 0


def test_a_checked_parquet_file_says_how_many_episodes_it_holds(shared_store):
    from tirl_logging import validate as V
    root, _ = shared_store
    trajectory = next((root / TRAJECTORIES).iterdir()) / "steps.parquet"
    grid = tirl_logging.open_store(root)._entries()[0].grid
    rows, held = V.checked_parquet(root, trajectory, trajectory.parent.name, "steps", grid, 0)
    frame = pl.read_parquet(trajectory, columns=["episode"])
    assert (rows, held) == (frame.height, frame["episode"].max() + 1)


def test_resume_finds_shared_runs_complete(shared_store):
    root, points = shared_store
    trajectory = next((root / TRAJECTORIES).iterdir())
    stamp = os.stat(trajectory / "steps.parquet").st_mtime_ns
    result = run_sweep(points, LocalExecutor(1), **_store(root))
    assert result.outcomes == [] and sorted(result.skipped_complete) == sorted(p.run_id for p in points)
    assert os.stat(trajectory / "steps.parquet").st_mtime_ns == stamp


def test_a_missing_or_foreign_trajectory_makes_its_runs_corrupt_and_a_resume_redoes_them(shared_store, tmp_path):
    src, points = shared_store
    root = tmp_path / "store"
    shutil.copytree(src, root)
    trajectory = next((root / TRAJECTORIES).iterdir())
    moved = tmp_path / "elsewhere"
    shutil.move(trajectory, moved)
    runs = tirl_logging.open_store(root).runs()
    assert runs["status"].to_list() == ["corrupt"] * 5
    assert all("not in the store" in e for e in runs["error"].to_list())
    os.symlink(moved, trajectory)   # a reference is never followed out of the store
    runs = tirl_logging.open_store(root).runs()
    assert runs["status"].to_list() == ["corrupt"] * 5 and all("symlink" in e for e in runs["error"].to_list())
    with pytest.raises(tirl_logging.StoreError):
        tirl_logging.open_store(root).steps(points[0].run_id)
    os.unlink(trajectory)
    result = run_sweep(points, LocalExecutor(1), **_store(root))
    assert sorted(o.run_id for o in result.outcomes) == sorted(p.run_id for p in points)
    assert tirl_logging.open_store(root).runs()["status"].to_list() == ["complete"] * 5
    assert _frames(root, points[1].run_id)["steps"].equals(_frames(src, points[1].run_id)["steps"], null_equal=True)


def test_a_trajectory_of_another_key_is_refused(shared_store, tmp_path):
    import json
    src, points = shared_store
    root = tmp_path / "store"
    shutil.copytree(src, root)
    doc_path = next((root / TRAJECTORIES).iterdir()) / "trajectory.json"
    doc = json.loads(doc_path.read_text())
    doc["key"] = "0" * 64
    doc_path.write_text(json.dumps(doc))
    runs = tirl_logging.open_store(root).runs()
    assert runs["status"].to_list() == ["corrupt"] * 5
    assert all("another trajectory key" in e for e in runs["error"].to_list())


def test_tirl_runs_says_which_runs_are_shared(shared_store, capsys):
    from tirl.cli import main
    root, points = shared_store
    assert main(["runs", "--out", str(root)]) == 0
    out = capsys.readouterr().out
    trajectory = next((root / TRAJECTORIES).iterdir()).name
    assert "shared" in out and out.count(trajectory) == 5
    assert "5 runs share 1 computed trajectories" in out


def test_dry_run_counts_the_trajectories_the_grid_computes(tmp_path, capsys):
    """Exp 1 and Exp 3 at sparsities 0 and 0.6, two seeds: 8 runs, 6 trajectories (per seed one
    shared by Exp 1 and Exp 3 at sparsity 0; the four runs at 0.6 each alone)."""
    import json
    from tirl.cli import main
    from conftest import SMALL_MAZE
    sets = [a for s in SMALL_MAZE + GUARD for a in ("--set", s)]
    assert main(["sweep", "--preset", "exp1,exp3", "--sparsity", "0,0.6", "--seeds", "2", "--out", str(tmp_path),
                 "--dry-run", *sets]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["total"] == 4 * 2 and doc["trajectories"] == 2 + 4
    shared = [r for r in doc["runs"] if r["shared"]]
    assert len(shared) == 4 and all(r["sparsity"] == 0 for r in shared)
    assert len({r["shared"] for r in shared}) == 2
