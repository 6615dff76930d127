"""Config: Table I defaults, TOML loading, --set overrides, one-line errors, and a property test
that any dict either builds a valid config or raises ConfigError."""

from __future__ import annotations

import dataclasses
import math
from typing import get_type_hints

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tirl_core.spec.config import (LIST_ITEM_TYPES, AgentConfig, MazeConfig, PhaseConfig, ReadingConfig, RunConfig,
                                   TeacherConfig, TrainConfig, ZoneConfig, apply_set, from_dict, literal_reading,
                                   load_config, merge, preset_names, to_dict, validate)
from tirl_core.spec.text import ConfigError, parse_value
from tirl_core.spec.config_docs import field_docs


def test_table_one_defaults():
    cfg = RunConfig()
    a = cfg.agent
    assert cfg.maze.size == 60
    assert (a.batch_size, a.buffer_size) == (10, 5000)
    assert (a.ifr, a.trust_threshold, a.gamma, a.gamma_teacher) == (0.6, 0.6, 0.99, 0.75)
    assert (a.alpha_actor, a.alpha_critic, a.alpha_teacher, a.tau) == (6.0, 0.6, 0.7, 2.5)
    assert (a.delta_agent_threshold, a.delta_teacher_threshold) == (1e-4, 1e-3)
    assert cfg.train.success_streak == 100 and cfg.train.step_cut_factor == 100
    assert cfg.teachers == []
    assert validate(RunConfig()) is not None


def test_literal_reading():
    lit = literal_reading()
    assert (lit.td_gate, lit.no_feedback, lit.trust_state, lit.wrong_instruction) == ("abs", "zero", "s", "random")


def test_every_field_has_a_one_line_doc():
    rows = field_docs()
    names = [r[0] for r in rows]
    assert "agent.tau" in names and "teachers.N.zones.N.edge" in names and "teachers.N.schedule.N.behaviour" in names
    for name, doc in ((r[0], r[3]) for r in rows):
        assert doc.strip() and "\n" not in doc, name


def test_presets_are_listed_and_load():
    assert set(preset_names()) >= {"exp1", "exp2", "exp3", "exp4", "none"}
    exp2 = load_config("exp2")
    assert exp2.train.episodes == 240
    assert [(p.start_episode, p.behaviour) for p in exp2.teachers[0].schedule] == [(0, "expert"), (120, "erroneous")]
    assert exp2.teachers[0].zones[0].edge == 10
    assert load_config("exp1").teachers[0].zones == []
    assert len(load_config("exp4").teachers) == 2 and load_config("none").teachers == []


# ----------------------------------------------------------------------------- TOML

TOML = """
experiment = "mine"
seed = 7

[maze]
size = 15
model = "cells"
generator = "walls"

[agent]
tau = 2
batch_size = 4

[[teachers]]
name = "t"
sparsity = 0.25
feedback_sparsity = 0.5
zones = [{ kind = "diagonal", width = 3 }, { kind = "mask", cells = [[1, 2], [3, 4]] }]
schedule = [{ start_episode = 0, behaviour = "expert" }, { start_episode = 9, behaviour = "erroneous" }]
"""


def test_toml_file_loading(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(TOML)
    cfg = load_config(config_file=str(path))
    assert (cfg.experiment, cfg.seed, cfg.maze.size, cfg.maze.generator) == ("mine", 7, 15, "walls")
    assert cfg.agent.tau == 2.0 and isinstance(cfg.agent.tau, float)      # int in TOML -> float field
    assert cfg.agent.batch_size == 4 and cfg.agent.ifr == 0.6              # untouched default
    t = cfg.teachers[0]
    assert isinstance(t, TeacherConfig) and (t.p_instruction, t.p_feedback) == (0.25, 0.5)
    assert [type(z) for z in t.zones] == [ZoneConfig, ZoneConfig]
    assert t.zones[1].cells == [[1, 2], [3, 4]] and t.zones[0].width == 3
    assert isinstance(t.schedule[1], PhaseConfig) and t.schedule[1].start_episode == 9


def test_file_merges_over_preset_and_sets_over_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[maze]\nsize = 21\n[train]\nmax_episodes = 9\n')
    cfg = load_config("exp3", config_file=str(path), sets=["maze.size=13"], sparsity=0.2, seed=4)
    assert cfg.maze.size == 13                     # --set beats the file
    assert cfg.maze.generator == "dfs"             # the preset's table is merged, not replaced
    assert cfg.train.max_episodes == 9             # the file beats the default
    assert cfg.teachers[0].sparsity == 0.2 and cfg.seed == 4
    assert cfg.teachers[0].zones[0].edge == 10     # preset list kept


def test_merge_tables_merge_lists_replace():
    base = {"a": {"x": 1, "y": 2}, "l": [1, 2]}
    out = merge(base, {"a": {"y": 3}, "l": [9]})
    assert out == {"a": {"x": 1, "y": 3}, "l": [9]}
    assert base == {"a": {"x": 1, "y": 2}, "l": [1, 2]}     # not mutated


def test_toml_syntax_error_is_one_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[agent]\ntau = = 2\n")
    with pytest.raises(ConfigError, match="TOML syntax error") as exc:
        load_config(config_file=str(path))
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(config_file=str(tmp_path / "nope.toml"))


# ----------------------------------------------------------------------------- --set

def test_set_nested_keys_and_list_indexes():
    cfg = load_config("exp2", sets=[
        "agent.tau=2.0", "maze.size=13", "maze.generator=open",                  # bare string
        "teachers.0.sparsity=0.2", "teachers.0.zones.0.edge=3",
        "teachers.0.schedule.1.start_episode=5", "teachers.0.schedule.1.behaviour='silent'",
        "train.episodes=30", "reading.td_gate=\"abs\"", "experiment=x y",
    ])
    assert cfg.agent.tau == 2.0 and cfg.maze.size == 13 and cfg.maze.generator == "open"
    t = cfg.teachers[0]
    assert t.sparsity == 0.2 and t.zones[0].edge == 3 and t.zones[0].path_fraction == 0.5
    assert (t.schedule[1].start_episode, t.schedule[1].behaviour) == (5, "silent")
    assert cfg.train.episodes == 30 and cfg.reading.td_gate == "abs" and cfg.experiment == "x y"


def test_set_replaces_lists_with_inline_tables():
    cfg = load_config("exp3", sets=["teachers=[{name='a', sparsity=0.1}, {name='b'}]", "teachers.1.sparsity=0.9"])
    assert [(t.name, t.sparsity) for t in cfg.teachers] == [("a", 0.1), ("b", 0.9)]
    assert load_config("exp4", sets=["teachers=[]"]).teachers == []


def test_set_later_wins_and_coerces():
    cfg = load_config(sets=["agent.tau=3", "agent.tau=4", "maze.size=11.0"])
    assert cfg.agent.tau == 4.0 and isinstance(cfg.agent.tau, float)
    assert cfg.maze.size == 11 and isinstance(cfg.maze.size, int)


def test_parse_value():
    assert parse_value("2") == 2 and parse_value("2.5") == 2.5 and parse_value("true") is True
    assert parse_value("[1, 2]") == [1, 2] and parse_value("{a=1}") == {"a": 1}
    assert parse_value("open") == "open" and parse_value("'q'") == "q"


def test_apply_set_does_not_mutate():
    data = {"agent": {"tau": 1.0}}
    out = apply_set(data, "agent.tau=2")
    assert data == {"agent": {"tau": 1.0}} and out == {"agent": {"tau": 2}}


# Each bad input: (sets, words the one-line message must contain: field and value).
BAD_SETS = {
    "unknown top key": (["bogus=1"], ["bogus"]),
    "unknown nested key": (["agent.bogus=1"], ["agent.bogus", "bogus"]),
    "unknown key in list item": (["teachers.0.bogus=1"], ["bogus"]),
    "unknown section key": (["maze.size.x=1"], ["size"]),
    "index out of range": (["teachers.5.sparsity=0.1"], ["teachers.5.sparsity", "'5'"]),
    "index not a number": (["teachers.first.sparsity=0.1"], ["first"]),
    "no equals": (["agent.tau"], ["agent.tau", "key=value"]),
    "empty segment": (["agent..tau=1"], ["agent..tau"]),
    "wrong type str for float": (["agent.tau=abc"], ["agent.tau", "'abc'"]),
    "wrong type float for int": (["maze.size=11.5"], ["maze.size", "11.5"]),
    "wrong type bool for int": (["agent.batch_size=true"], ["agent.batch_size", "True"]),
    "wrong type number for str": (["maze.generator=3"], ["maze.generator", "3"]),
    "wrong type list for table": (["teachers.0.zones=3"], ["teachers.0.zones", "3"]),
    "list item not a table": (["teachers=[1]"], ["teachers.0", "1"]),
    "wrong choice": (["reading.td_gate=maybe"], ["reading.td_gate", "'maybe'", "signed"]),
    "ifr above 1": (["agent.ifr=1.5"], ["agent.ifr", "1.5", "<= 1"]),
    "sparsity negative": (["teachers.0.sparsity=-0.1"], ["teachers.0.sparsity", "-0.1", ">= 0"]),
    "sparsity above 1": (["teachers.0.sparsity=1.01"], ["teachers.0.sparsity", "1.01"]),
    "feedback sparsity below -1": (["teachers.0.feedback_sparsity=-2"], ["teachers.0.feedback_sparsity", "-2"]),
    "tau zero": (["agent.tau=0"], ["agent.tau", "0", "> 0"]),
    "tau nan": (["agent.tau=nan"], ["agent.tau", "nan"]),
    "tau inf": (["agent.alpha_actor=inf"], ["agent.alpha_actor", "inf"]),
    "maze too small": (["maze.size=2"], ["maze.size", "2", ">= 3"]),
    "negative seed": (["seed=-1"], ["seed", "-1"]),
    "huge seed": ([f"seed={2**63}"], ["seed", str(2**63)]),
    "zone edge 0": (["teachers.0.zones.0.edge=0"], ["teachers.0.zones.0.edge", "0"]),
    "zone kind": (["teachers.0.zones.0.kind=circle"], ["teachers.0.zones.0.kind", "'circle'"]),
    "behaviour": (["teachers.0.schedule=[{behaviour='lying'}]"], ["teachers.0.schedule.0.behaviour", "'lying'"]),
    "schedule not from 0": (["teachers.0.schedule=[{start_episode=3}]"], ["teachers.0.schedule", "[3]"]),
    "schedule not increasing": (["teachers.0.schedule=[{start_episode=0}, {start_episode=0}]"], ["teachers.0.schedule", "[0, 0]"]),
    "schedule empty": (["teachers.0.schedule=[]"], ["teachers.0.schedule"]),
    "episodes above guard": (["train.episodes=50", "train.max_episodes=10"], ["train.episodes=50", "10"]),
    "file generator without file": (["maze.generator=file"], ["maze.file"]),
    "too many teachers": (["teachers=[" + ", ".join(["{}"] * 9) + "]"], ["9 teachers"]),
    "table replaced by a number": (["maze=3", "maze.size=5"], ["maze"]),
    "list item replaced by a number": (["teachers=[1]", "teachers.0.sparsity=0.5"], ["teachers.0"]),
    "float field given a huge integer": (["agent.tau=1" + "0" * 400], ["agent.tau"]),
}


@pytest.mark.parametrize("case", sorted(BAD_SETS))
def test_bad_values_raise_one_line_config_error(case):
    sets, words = BAD_SETS[case]
    with pytest.raises(ConfigError) as exc:
        load_config("exp3", sets=sets)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, f"{w!r} not in {msg!r}"


def test_bad_sparsity_argument():
    with pytest.raises(ConfigError, match=r"sparsity=1\.5 out of range"):
        load_config("exp3", sparsity=1.5)


@pytest.mark.parametrize("text, words", [
    ("[agent]\nbogus = 1\n", ["agent", "bogus"]),
    ("[agent]\nifr = 2.0\n", ["agent.ifr=2.0"]),
    ("maze = 5\n", ["maze", "5"]),
    ("[[teachers]]\nsparsity = 'high'\n", ["teachers.0.sparsity", "'high'"]),
])
def test_bad_values_in_toml_file(tmp_path, text, words):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(config_file=str(path))
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown preset 'exp9'"):
        load_config("exp9")


def test_to_dict_round_trip():
    cfg = load_config("exp2", sets=["teachers.0.zones.0.edge=3"])
    again = validate(from_dict(RunConfig, to_dict(cfg)))
    assert again == cfg


# ----------------------------------------------------------------------------- property

def _all_field_names() -> list[str]:
    names: set[str] = set()
    for cls in (RunConfig, MazeConfig, AgentConfig, ReadingConfig, TrainConfig, TeacherConfig, ZoneConfig,
                PhaseConfig):
        names |= {f.name for f in dataclasses.fields(cls)}
    return sorted(names)


def _choices() -> list:
    out = []
    for cls in (MazeConfig, ReadingConfig, ZoneConfig, PhaseConfig):
        for f in dataclasses.fields(cls):
            out += list(f.metadata.get("choices") or ())
    return sorted(set(out))


KEYS = st.one_of(st.sampled_from(_all_field_names()), st.text(max_size=6))
SCALARS = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-5, max_value=12), st.integers(),
    st.sampled_from([2**63 - 1, 2**63, -(2**63), 10**400, -(10**400)]),
    st.floats(min_value=-2.0, max_value=2.0), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(_choices()), st.text(max_size=8),
)
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(KEYS, inner, max_size=4)),
                      max_leaves=12)


def _bounds(meta: dict, lo_default: float, hi_default: float) -> tuple[float, float]:
    lo = meta.get("ge") if meta.get("ge") is not None else meta.get("gt")
    hi = meta.get("le") if meta.get("le") is not None else meta.get("lt")
    return (lo_default if lo is None else lo), (hi_default if hi is None else hi)


def _leaf(f: dataclasses.Field, tp: type):
    """Mostly values a user would write for this field (in range, near and just past the bounds),
    now and then anything at all."""
    meta = f.metadata
    if meta.get("choices"):
        valid = st.sampled_from(meta["choices"])
    elif tp is int:
        lo, hi = _bounds(meta, -3, 50)
        lo, hi = int(lo), int(min(hi, lo + 200))
        valid = st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, lo - 1, hi + 1]))
    elif tp is float:
        lo, hi = _bounds(meta, -3.0, 10.0)
        valid = st.one_of(st.floats(lo, hi), st.sampled_from([lo, hi, lo - 0.5, hi + 0.5, 10**400]))
    elif tp is str:
        valid = st.text(max_size=8)
    else:  # zone cells
        valid = st.lists(st.lists(st.integers(-1, 12), min_size=2, max_size=2), max_size=3)
    return st.one_of(*([valid] * 8), VALUES)


def _section(cls, depth: int = 0):
    """Dicts shaped like cls (known keys, mostly plausible values), with junk keys and values mixed in."""
    hints = get_type_hints(cls)
    entries = {}
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        item_cls = LIST_ITEM_TYPES.get((cls, f.name))
        if dataclasses.is_dataclass(tp):
            entries[f.name] = st.one_of(_section(tp, depth + 1), _section(tp, depth + 1), VALUES)
        elif item_cls is not None:
            items = st.lists(_section(item_cls, depth + 1), max_size=3 if depth == 0 else 2)
            entries[f.name] = st.one_of(items, items, items, VALUES)
        else:
            entries[f.name] = _leaf(f, tp)
    known = st.fixed_dictionaries({}, optional=entries)
    junk = st.dictionaries(KEYS, VALUES, min_size=1, max_size=2)
    return st.one_of(*([known] * 12), st.builds(lambda a, b: {**a, **b}, known, junk), VALUES)


@settings(max_examples=250, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(_section(RunConfig))
@example({"a\nb": 1})                          # TOML allows quoted keys with newlines: still one line
@example({"maze": {"size\n": 5}})
@example({"agent": {"tau": 10**400}})
@example({"teachers": [{"zones": [{"kind": "mask", "cells": [[0, 0]]}], "schedule": [{"start_episode": 0}]}]})
def test_any_dict_gives_a_valid_config_or_config_error(data):
    try:
        cfg = validate(from_dict(RunConfig, data))
    except ConfigError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg
        return
    assert isinstance(cfg, RunConfig)
    # A config that passed is valid all the way down: re-validating its own dict succeeds.
    assert validate(from_dict(RunConfig, to_dict(cfg))) == cfg
    for t in cfg.teachers:
        assert 0 <= t.p_instruction <= 1 and 0 <= t.p_feedback <= 1
    for f in (cfg.agent.tau, cfg.agent.ifr, cfg.maze.loops):
        assert math.isfinite(f)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from(["maze", "maze.size", "agent.tau", "teachers", "teachers.0",
                                                        "teachers.0.zones", "teachers.0.zones.0.edge", "train",
                                                        "teachers.0.schedule.0.start_episode", "reading.trust"]),
              st.sampled_from(["3", "1.5", "'x'", "[]", "[1]", "[{}]", "{}", "{a=1}", "true", "nan", "-1",
                               "[{edge=2}]", "open", "1" + "0" * 400])),
    st.text(max_size=12)), max_size=4))
def test_any_set_sequence_gives_a_valid_config_or_config_error(sets):
    try:
        cfg = load_config("exp3", sets=sets)
    except ConfigError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(cfg, RunConfig)
