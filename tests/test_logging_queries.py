"""docs/queries.py: every question runs against a store made by real runs and gives sane answers."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

import tirl_logging

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("tirl_queries", ROOT / "docs" / "queries.py")
queries = importlib.util.module_from_spec(spec)
SQL = ROOT / "docs" / "queries.sql"
spec.loader.exec_module(queries)


@pytest.fixture(scope="module")
def store(small_store):
    return tirl_logging.open_store(small_store.root)


def test_there_are_at_least_five_questions():
    assert len(queries.QUESTIONS) >= 5


@pytest.mark.parametrize("question", queries.QUESTIONS, ids=lambda q: q.__name__)
def test_every_question_answers(store, question):
    df = question(store)
    assert isinstance(df, pl.DataFrame) and df.height > 0


def test_answers_agree_with_the_runs(store, small_store):
    q1 = queries.q1_exp2_length_after_the_swap(store)
    assert q1["sparsity"].to_list() == [0.3, 0.6] and q1["seeds"].to_list() == [1, 2]
    exp2 = [small_store.memory[r] for r in small_store.by_preset["exp2"]]
    want = sum(sum(e.length for e in m.episodes[120:141]) / 21 for m in exp2 if m.meta.config.teachers[0].sparsity == 0.6) / 2
    assert q1.filter(pl.col("sparsity") == 0.6)["mean_length"][0] == pytest.approx(want)
    q3 = queries.q3_trust_in_zone_at_the_last_episode(store)
    for row in q3.iter_rows(named=True):
        (rid,) = [r for r in small_store.by_preset["exp3"] if small_store.complete[r].seed == row["seed"]]
        last = small_store.memory[rid].episodes[-1]
        assert row["episode"] == last.episode and row["trust_in_zone_t0"] == pytest.approx(last.trust_in_zone[0])
    q4 = queries.q4_total_steps_per_condition(store)
    assert q4["seeds"].sum() == len(small_store.complete)
    q2 = queries.q2_followed_inside_vs_outside_the_zone(store)
    assert set(q2["experiment"]) >= {"exp2", "exp3", "exp4"}
    assert q2.filter(pl.col("experiment") == "exp4")["teacher"].to_list() == [0, 1]


def test_the_script_runs_from_the_command_line(small_store):
    result = subprocess.run([sys.executable, str(ROOT / "docs" / "queries.py"), "--runs", str(small_store.root)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for q in queries.QUESTIONS:
        assert f"## {q.__name__}" in result.stdout
    bad = subprocess.run([sys.executable, str(ROOT / "docs" / "queries.py"), "--runs", "/nonexistent/store"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_the_questions_answer_for_the_paper_reading(story_store):
    """A store holding another reading of Exp 2 (the literal one, seed 0 at sparsity 0.6): the worked
    questions leave it out, in polars and in SQL alike, instead of counting it as a third seed."""
    from tirl_logging import query as Q
    from tirl_logging.labels import with_labels
    store = tirl_logging.open_store(story_store["root"])
    runs = with_labels(store.runs(status="complete"))
    assert runs.filter(pl.col("run_id") == story_store["literal"])["variant"].to_list() == ["literal"]
    q1 = queries.q1_exp2_length_after_the_swap(store)
    assert q1.filter(pl.col("sparsity") == 0.6)["seeds"].to_list() == [2]
    q4 = queries.q4_total_steps_per_condition(store)
    assert q4.filter((pl.col("experiment") == "exp2") & (pl.col("sparsity") == 0.6))["seeds"].to_list() == [2]
    answers = {title.split(":")[0]: frame for title, frame in Q.run_sql(Q.connect(store), SQL.read_text())}
    for question in (queries.q1_exp2_length_after_the_swap, queries.q4_total_steps_per_condition,
                     queries.q5_exp2_trust_drop_after_the_swap):
        want, got = question(store), answers[question.__name__]
        assert got.columns == want.columns and got.height == want.height, question.__name__
        assert story_store["literal"] not in (got["run_id"].to_list() if "run_id" in got.columns else [])
    assert answers["q1_exp2_length_after_the_swap"]["seeds"].to_list() == q1["seeds"].to_list()
