"""Extreme input (issue 18, item 8): every numeric config field has an upper bound, and whatever the
config loader or the CLI is fed (huge or non-finite numbers, values nested thousands deep, binary
files, FIFOs, grids too large to build) ends as one 'tirl: error:' line and a non-zero exit, or is
accepted within the documented bounds. A run at the bounds that size memory works.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tirl.cli import main
from tirl_core.spec.config import RunConfig, load_config
from tirl_core.spec.config_docs import field_docs

REPO = Path(__file__).resolve().parent.parent
# Every numeric field by a path --set accepts (list items: the first item of exp4's lists).
NUMERIC = {name.replace(".N.", ".0."): allowed for name, tp, _, _, allowed in field_docs()
           if tp in ("int", "float")}


def run_cli(argv: list[str]) -> tuple[int, list[str]]:
    """main(argv) in process with stdout/stderr captured (hypothesis forbids function fixtures)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, err.getvalue().splitlines()


def assert_one_line_or_accepted(code: int, err: list[str]) -> None:
    if code == 0:
        assert not err, err
        return
    assert len(err) == 1 and err[0].startswith("tirl: error:"), err
    assert len(err[0]) <= 600 and err[0].isprintable(), err[0][:200]


def test_every_numeric_field_has_an_upper_bound():
    unbounded = [name for name, allowed in NUMERIC.items() if "<" not in allowed]
    assert not unbounded, f"fields without an upper bound: {unbounded}"


def toml_literal(value) -> str:
    if isinstance(value, float):
        return {float("inf"): "inf", float("-inf"): "-inf"}.get(value, "nan" if value != value else repr(value))
    if isinstance(value, list):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return str(value)


EXTREME = st.one_of(
    st.integers(min_value=-2**70, max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([2**63 - 1, -2**63, 10**18, 2**32, 1e308, -1e308, 1e-308, 5e-324]),
    st.recursive(st.integers(-5, 5), lambda inner: st.lists(inner, max_size=3), max_leaves=12),
)
RAW = st.sampled_from(["9" * 5000, "1" + "0" * 400, "1e400", "-1e400", "0x" + "f" * 40, "[" * 3000 + "]" * 3000,
                       "{a = {b = {c = {d = {e = {f = {g = {h = {i = {j = {k = {l = {m = {n = {o = {p = {q = 1}}}}}}}}}}}}}}}}}",
                       "'" + "x" * 100_000 + "'", '"\\u0000"', "[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]]"])


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(field=st.sampled_from(sorted(NUMERIC)), value=st.one_of(EXTREME.map(toml_literal), RAW))
def test_any_value_of_any_numeric_field_is_accepted_in_bounds_or_one_line(field, value):
    code, err = run_cli(["config", "show", "--preset", "exp4", "--set", f"{field}={value}"])
    assert_one_line_or_accepted(code, err)
    if code == 0:   # accepted: the resolved config is one that validates
        cfg = load_config("exp4", sets=[f"{field}={value}"], seed=0)   # as the CLI: --seed defaults to 0
        assert isinstance(cfg, RunConfig)


def toml_value(value) -> str:
    """Any generated value as a TOML literal (inline tables and arrays nest)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return toml_literal(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    return str(value)


NESTED = st.recursive(st.one_of(st.integers(-2**70, 2**70), st.floats(), st.text(max_size=5), st.booleans()),
                      lambda inner: st.one_of(st.lists(inner, max_size=3),
                                              st.dictionaries(st.sampled_from(["agent", "maze", "train", "tau",
                                                                               "size", "teachers", "x"]),
                                                              inner, max_size=3)),
                      max_leaves=20)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(section=st.sampled_from(["agent", "maze", "train", "teachers", "reading", "bogus"]), data=NESTED,
       depth=st.one_of(st.just(0), st.integers(1, 5000)))
def test_any_nested_structure_in_a_config_file_is_accepted_or_one_line(section, data, depth, tmp_path):
    path = tmp_path / "c.toml"
    if depth:   # one value nested `depth` arrays deep under a real field
        path.write_text(f"[{section}]\nsize = " + "[" * depth + toml_value(data) + "]" * depth + "\n")
    else:
        path.write_text(f"{section} = {toml_value(data)}\n")
    code, err = run_cli(["config", "show", "--config", str(path)])
    assert_one_line_or_accepted(code, err)


@pytest.mark.parametrize("content", ["binary", "fifo", "dev_zero", "huge", "deep_table"])
def test_config_files_that_are_no_config_are_one_line(content, tmp_path):
    path = tmp_path / "c.toml"
    if content == "binary":
        path.write_bytes(bytes(range(256)) * 4)
    elif content == "fifo":
        os.mkfifo(path)
    elif content == "dev_zero":
        path = Path("/dev/zero")
    elif content == "huge":
        with open(path, "wb") as fh:
            fh.truncate(17 << 20)
    else:
        path.write_text("".join(f"[{'.'.join(['a'] * (i + 1))}]\nx = 1\n" for i in range(40)))
    proc = subprocess.run([sys.executable, "-m", "tirl", "config", "show", "--config", str(path)],
                          capture_output=True, text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode != 0 and len(lines) == 1 and lines[0].startswith("tirl: error:"), proc.stderr[-2000:]


@settings(max_examples=60, deadline=None)
# (seeds from 11 to 99 999 would build a valid grid of that many configs first: not extreme, only slow)
@given(seeds=st.one_of(st.integers(-2**40, 10), st.integers(10**5, 2**70)), start=st.integers(-2**40, 2**70),
       jobs=st.integers(-2**40, 2**70),
       sparsities=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=4))
def test_any_sweep_grid_is_refused_in_one_line_or_built(seeds, start, jobs, sparsities, tmp_path_factory):
    out = tmp_path_factory.mktemp("out") / "a-file"
    out.write_text("not a store")            # a grid that builds still runs nothing: the store is refused
    sp = ",".join(repr(s) for s in sparsities) or "0.5"
    code, err = run_cli(["sweep", "--preset", "exp3", "--seeds", str(seeds), "--seed-start", str(start), "--jobs",
                         str(jobs), "--sparsity", sp, "--out", str(out), "--quiet"])
    assert code != 0
    assert len(err) == 1 and err[0].startswith("tirl: error:"), err


def test_a_run_at_the_bounds_that_size_memory_works(tmp_path):
    """The largest buffers, batch, cut and episode counts the config allows, on a tiny maze: no
    MemoryError or OverflowError escapes (the learned values may overflow: outcome diverged)."""
    sets = ["maze.size=5", "train.episodes=2", "train.max_episodes=1000000", "train.success_streak=1000000",
            "train.step_cut_factor=1000", "train.chunk_steps=1048576", "agent.buffer_size=1000000",
            "agent.batch_size=1000", "agent.tau=1000000", "agent.alpha_actor=1000", "agent.alpha_critic=1000",
            "agent.alpha_teacher=1000", "agent.delta_agent_threshold=1000000",
            "agent.delta_teacher_threshold=1000000", "train.stop_after_cut_episodes=1000000"]
    proc = subprocess.run([sys.executable, "-m", "tirl", "run", "--preset", "exp1", "--no-rerun", "--out",
                           str(tmp_path), *sum((["--set", s] for s in sets), [])], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "CI": "1", "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "status" in proc.stdout


@pytest.mark.parametrize("error", [MemoryError(), RecursionError("maximum recursion depth exceeded"),
                                   RuntimeError("line one\nline two"), KeyError("x" * 10_000)])
def test_an_unforeseen_exception_is_one_line_and_debug_keeps_the_traceback(error, monkeypatch):
    import tirl.cli as cli

    def explode(args):
        raise error
    monkeypatch.setattr(cli, "cmd_presets", explode)
    code, err = run_cli(["presets"])
    assert code != 0 and len(err) == 1 and err[0].startswith("tirl: error:") and len(err[0]) <= 600, err
    code, err = run_cli(["--debug", "presets"])
    assert code != 0 and err[0].startswith("Traceback") and err[-1].startswith("tirl: error:")
