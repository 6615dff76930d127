"""The kernel and runner as a whole: determinism (chunk sizes, processes, seeds), the stopping rule,
the ifr coin, MTIS and the trust threshold inside the kernel, the baselines, and every preset."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from core_support import binomial_message, run_digest, run_memory, small, steps_bytes, summary_bytes, within_binomial

from tirl_core.engine import kernel as K
from tirl_core.spec.config import load_config, preset_names
from tirl_core.spec.records import ACTOR, step_column_names
from tirl_core.engine.runner import Engine

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent

# ----------------------------------------------------------------------------- determinism

DET_CASES = {
    "exp3": ("exp3", ["train.episodes=8"], 0.6),
    "exp4": ("exp4", ["train.episodes=6", "reading.td_gate=none"], 0.4),
    "exp2-literal": ("exp2", ["train.episodes=6", "teachers.0.schedule.1.start_episode=3", "reading.td_gate=abs",
                              "reading.no_feedback=zero", "reading.wrong_instruction=random",
                              "reading.replay_sampling=without_replacement", "reading.replay_apply=batch"], 0.8),
    "none": ("none", ["train.episodes=3", "train.step_cut_factor=3"], None),
    # stochastic error models: their draws, the delayed-feedback history and the drift refresh
    "exp4-error-models": ("exp4", ["train.episodes=6", "teachers.0.error={model='boltzmann', beta=1.0}",
                                   "teachers.1.error={model='delayed', delay=2}"], 0.7),
    "exp3-drift": ("exp3", ["train.episodes=6", "teachers.0.error={model='drift', start=0.1, end=0.6, episodes=4}"],
                   0.8),
}


def det_cfg(case: str, chunk: int = 65536, seed: int = 0):
    preset, sets, sparsity = DET_CASES[case]
    return small(preset, sets + [f"train.chunk_steps={chunk}"], sparsity=sparsity, seed=seed)


_reference: dict = {}


def reference_run(case: str):
    if case not in _reference:
        _reference[case] = run_memory(det_cfg(case))
    return _reference[case]


@pytest.mark.parametrize("chunk", [7, 65536])
def test_policy_and_teacher_distributions_current_after_every_call(chunk):
    """run_chunk computes a rewritten pi / h_dist row when it is read (kernel.mark_stale): whenever it
    returns, every row is softmax(prefs / tau) and softmax(H), bitwise, as if computed after each update."""
    cfg = det_cfg("exp4", chunk)
    eng = Engine.build(cfg)
    a = eng.arrays
    for episode in range(3):
        eng.begin_episode(episode)
        ended = False
        while not ended:
            _, ended = eng.step()
            pi, h_dist = np.empty_like(a["pi"]), np.empty_like(a["h_dist"])
            for s in range(pi.shape[0]):
                K.softmax_at(a["prefs"], s, cfg.agent.tau, pi)
                for k in range(h_dist.shape[0]):
                    K.softmax_at3(a["h"], k, s, h_dist)
            assert pi.tobytes() == a["pi"].tobytes() and h_dist.tobytes() == a["h_dist"].tobytes()
    assert (a["h"] != 0).any() and (a["prefs"] != 0).any()


@pytest.mark.parametrize("chunk", [1, 7, 64, 65536])
@pytest.mark.parametrize("case", sorted(DET_CASES))
def test_bitwise_identical_across_chunk_sizes(case, chunk):
    ref_result, ref = reference_run(case)
    result, sink = run_memory(det_cfg(case, chunk))
    assert result.total_steps == ref_result.total_steps > 0
    if chunk == 1:
        assert len(sink._chunks) == result.total_steps
    assert steps_bytes(sink.steps) == steps_bytes(ref.steps)
    assert len(sink.episodes) == len(ref.episodes)
    for mine, theirs in zip(sink.episodes, ref.episodes):
        assert summary_bytes(mine) == summary_bytes(theirs), f"episode {mine.episode}"
    assert (result.status, result.episodes, result.final_streak) == (ref_result.status, ref_result.episodes,
                                                                     ref_result.final_streak)


CHILD = """
import sys
sys.path[:0] = [{repo!r}, {tests!r}]
from core_support import run_digest, run_memory, small
preset, sets, sparsity = {preset!r}, {sets!r}, {sparsity!r}
result, sink = run_memory(small(preset, sets, sparsity=sparsity, seed={seed}))
print(run_digest(sink, result))
"""


def _child_digest(case: str, chunk: int, seed: int = 0) -> str:
    preset, sets, sparsity = DET_CASES[case]
    code = CHILD.format(repo=str(REPO), tests=str(TESTS), preset=preset,
                        sets=sets + [f"train.chunk_steps={chunk}"], sparsity=sparsity, seed=seed)
    out = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), capture_output=True, text=True,
                         timeout=300, env={**os.environ, "PYTHONHASHSEED": str(chunk)})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.parametrize("case", ["exp3", "exp4"])
def test_bitwise_identical_across_processes(case):
    result, sink = reference_run(case)
    here = run_digest(sink, result)
    assert len(here) == 64
    assert _child_digest(case, 65536) == here
    assert _child_digest(case, 7) == here


@pytest.mark.parametrize("case", sorted(DET_CASES))
def test_different_seeds_differ(case):
    ref_result, ref = reference_run(case)
    result, sink = run_memory(det_cfg(case, seed=1))
    assert run_digest(sink, result) != run_digest(ref, ref_result)
    n = min(len(sink.steps["action"]), len(ref.steps["action"]))
    assert not np.array_equal(sink.steps["action"][:n], ref.steps["action"][:n])


def test_same_seed_same_records_in_one_process():
    a = run_memory(det_cfg("exp3"))
    b = run_memory(det_cfg("exp3"))
    assert run_digest(a[1], a[0]) == run_digest(b[1], b[0])


# ----------------------------------------------------------------------------- stopping rule

GUIDE = "teachers=[{sparsity=1.0, schedule=[{start_episode=0, behaviour='expert'}]}]"
ALWAYS_FOLLOW = [GUIDE, "reading.trust=off", "agent.ifr=1.0"]


def test_success_streak_ends_training():
    cfg = small(sets=ALWAYS_FOLLOW + ["train.success_streak=5"])
    result, sink = run_memory(cfg)
    shortest = len(sink.meta.env.path) - 1
    assert result.status == "converged" and result.converged and sink.status == "converged"
    assert result.episodes == 5 == len(sink.episodes) and result.final_streak == 5
    assert [e.length for e in sink.episodes] == [shortest] * 5
    assert all(e.success and e.reached_goal for e in sink.episodes)
    assert result.total_steps == 5 * shortest == sink.info["total_steps"]


def test_fixed_episodes_ignore_the_streak():
    cfg = small(sets=ALWAYS_FOLLOW + ["train.success_streak=2", "train.episodes=4"])
    result, sink = run_memory(cfg)
    assert result.status == "fixed_episodes" and result.episodes == 4 == len(sink.episodes)


def test_max_episodes_guard_is_reported():
    cfg = small(sets=ALWAYS_FOLLOW + ["train.max_episodes=3"])      # streak 100 can never be reached
    result, sink = run_memory(cfg)
    assert result.status == "max_episodes" == sink.status
    assert result.episodes == 3 and not result.converged and result.final_streak == 3


def test_episode_is_cut_at_step_cut_factor_times_size_squared():
    # Erroneous everywhere, always followed: every action is non-optimal, and the move into the goal
    # is always optimal, so the goal is never reached; each episode is cut at 2 * 5**2 = 50 steps.
    liar = "teachers=[{sparsity=1.0, zones=[{kind='diagonal', width=20}]}]"
    cfg = load_config(sets=["maze.size=5", "maze.generator=open", liar, "reading.trust=off", "agent.ifr=1.0",
                            "train.step_cut_factor=2", "train.max_episodes=3"])
    result, sink = run_memory(cfg)
    assert [e.length for e in sink.episodes] == [50, 50, 50]
    assert not any(e.reached_goal or e.success for e in sink.episodes)
    st = sink.steps
    assert st["step"].max() == 49 and not st["terminal"].any()
    assert st["global_step"].tolist() == list(range(150))
    assert result.status == "max_episodes" and result.total_steps == 150


def test_success_means_goal_within_size_squared_steps():
    # No teacher on a 7x7 maze: the first episodes reach the goal after more than 49 steps.
    cfg = load_config(sets=["maze.size=7", "maze.loops=0.2", "train.episodes=30"])
    result, sink = run_memory(cfg)
    eps = sink.episodes
    assert all(e.success == (e.reached_goal and e.length <= 49) for e in eps)
    assert any(e.reached_goal and e.length > 49 for e in eps), "no slow episode to check"
    assert any(e.success for e in eps)
    streak = 0
    for e in eps:
        streak = streak + 1 if e.success else 0
    assert result.final_streak == streak
    # The summary agrees with the step records.
    st = sink.steps
    lengths = np.bincount(st["episode"], minlength=len(eps))
    assert lengths.tolist() == [e.length for e in eps]
    assert [e.steps_total for e in eps] == np.cumsum(lengths).tolist()
    for e in eps[:5]:
        rows = st["episode"] == e.episode
        assert e.episode_return == pytest.approx(float(st["reward"][rows].astype(np.float64).sum()), rel=1e-5)


def test_success_boundary_is_inclusive():
    # A near-random walker (alpha_actor 1e-6) on an open 3x3 grid: episodes of exactly 3**2 = 9
    # steps that reach the goal count as successes, 10 steps do not.
    cfg = load_config(sets=["maze.size=3", "maze.generator=open", "train.episodes=60", "agent.alpha_actor=0.000001"])
    _, sink = run_memory(cfg)
    nine = [e for e in sink.episodes if e.length == 9]
    ten = [e for e in sink.episodes if e.length == 10]
    assert nine and ten, "no boundary episode to check"
    assert all(e.reached_goal and e.success for e in nine)
    assert all(e.reached_goal and not e.success for e in ten)


# ----------------------------------------------------------------------------- ifr coin

@pytest.mark.parametrize("ifr", [0.0, 0.3, 0.6, 1.0])
def test_ifr_coin(ifr):
    cfg = small(sets=[GUIDE, "reading.trust=off", f"agent.ifr={ifr}", "train.episodes=150",
                      "train.step_cut_factor=4"])
    _, sink = run_memory(cfg)
    st = sink.steps
    n = len(st["chooser"])
    assert n > 1500
    assert (st["instruction_t0"] >= 0).all()           # sparsity 1: instructed every step
    followed = int((st["chooser"] == 0).sum())
    assert set(np.unique(st["chooser"])) <= {-1, 0}
    np.testing.assert_array_equal(st["followed_t0"], st["chooser"] == 0)
    # A followed step plays the instruction.
    rows = st["chooser"] == 0
    np.testing.assert_array_equal(st["action"][rows], st["instruction_t0"][rows])
    if ifr in (0.0, 1.0):
        assert followed == n * ifr
    else:
        assert within_binomial(followed, n, ifr), binomial_message(followed, n, ifr)


# ----------------------------------------------------------------------------- action selection inside the kernel

def _engine_with_trust(trusts: list[float], ifr: float = 1.0):
    """K teachers instructing every step and never giving feedback (so trust is never rewritten),
    trust preset to ``trusts`` in every state."""
    teachers = ", ".join("{instruction_sparsity=1.0, feedback_sparsity=0.0, schedule=[{start_episode=0, behaviour='expert'}]}"
                         for _ in trusts)
    cfg = load_config(sets=["maze.size=9", "maze.loops=0.2", f"teachers=[{teachers}]", f"agent.ifr={ifr}"])
    eng = Engine.build(cfg)
    eng.arrays["behaviour"][:] = eng.teachers.behaviours(0)
    for k, t in enumerate(trusts):
        eng.arrays["trust"][k, :] = t
    return eng


def _drive(eng: Engine, min_steps: int) -> dict:
    cols: dict = {}
    total = 0
    while total < min_steps:
        written, _ = eng.step()
        for name, col in eng.columns(written).items():
            cols.setdefault(name, []).append(col.copy())
        total += written
    return {k: np.concatenate(v) for k, v in cols.items()}


def test_mtis_in_kernel_softmax_of_trust():
    eng = _engine_with_trust([0.9, 0.7])
    st = _drive(eng, 3000)
    n = len(st["chooser"])
    assert (eng.arrays["trust"] == np.array([[0.9], [0.7]])).all()   # never rewritten
    assert set(np.unique(st["chooser"])) == {0, 1}                    # ifr 1: a teacher every step
    # P(teacher 0) = e^0.9 / (e^0.9 + e^0.7) = 1 / (1 + e^-0.2) = 0.549834
    first = int((st["chooser"] == 0).sum())
    assert within_binomial(first, n, 0.549834), binomial_message(first, n, 0.549834)
    np.testing.assert_allclose(st["trust_t0"], 0.9, rtol=1e-7)
    np.testing.assert_allclose(st["trust_t1"], 0.7, rtol=1e-7)


def test_mtis_in_kernel_only_validated_teachers():
    st = _drive(_engine_with_trust([0.5, 0.7]), 500)
    assert (st["chooser"] == 1).all()
    st = _drive(_engine_with_trust([0.5999, 0.61]), 500)     # 0.5999 < Tthr 0.6
    assert (st["chooser"] == 1).all()


def test_trust_equal_to_the_threshold_validates_one_teacher_and_several_alike():
    # The follow rule (spec.follow_rule.trusted): T(s) >= Tthr, for one teacher and for MTIS.
    st = _drive(_engine_with_trust([0.6, 0.61]), 3000)
    assert set(np.unique(st["chooser"])) == {0, 1}
    # P(teacher 0) = e^0.6 / (e^0.6 + e^0.61) = 1 / (1 + e^0.01) = 0.497500
    first, n = int((st["chooser"] == 0).sum()), len(st["chooser"])
    assert within_binomial(first, n, 0.497500), binomial_message(first, n, 0.497500)


def test_mtis_in_kernel_none_validated_the_actor_acts():
    st = _drive(_engine_with_trust([0.5, 0.3, 0.5999]), 500)
    assert (st["chooser"] == -1).all()
    assert (st["instruction_t0"] >= 0).all() and (st["instruction_t2"] >= 0).all()


def test_single_teacher_threshold_is_inclusive():
    # Algorithm 6 for one teacher: valid = T(s) >= Tthr (spec.follow_rule.trusted).
    st = _drive(_engine_with_trust([0.6]), 500)
    assert (st["chooser"] == 0).all()
    st = _drive(_engine_with_trust([0.5999]), 500)
    assert (st["chooser"] == -1).all()


# ----------------------------------------------------------------------------- baselines

ZONE_TEACHER = "{sparsity=0.7, zones=[{kind='square', row=0, col=0, edge=6}]}"
SWAP_TEACHER = ("{sparsity=1.0, zones=[{kind='square', row=0, col=0, edge=6}], "
                "schedule=[{start_episode=0, behaviour='expert'}, {start_episode=2, behaviour='erroneous'}]}")


def test_trust_off_follows_every_instruction_even_in_the_zone():
    cfg = small(sets=[f"teachers=[{ZONE_TEACHER}]", "reading.trust=off", "agent.ifr=1.0",
                      "train.episodes=5", "train.step_cut_factor=3"])
    _, sink = run_memory(cfg)
    st = sink.steps
    given = st["instruction_t0"] >= 0
    np.testing.assert_array_equal(st["chooser"] == 0, given)
    assert (given & st["in_zone_t0"]).sum() > 50 and (~given).sum() > 50
    assert (st["trust_t0"] == 1.0).all()


def test_trust_oracle_never_follows_inside_an_erroneous_zone():
    cfg = small(sets=[f"teachers=[{SWAP_TEACHER}]", "reading.trust=oracle", "agent.ifr=1.0",
                      "train.episodes=5", "train.step_cut_factor=3"])
    _, sink = run_memory(cfg)
    st = sink.steps
    zone, ep, followed = st["in_zone_t0"], st["episode"], st["chooser"] == 0
    erroneous = ep >= 2
    assert (zone & erroneous).sum() > 20 and (zone & ~erroneous).sum() > 5
    assert not followed[zone & erroneous].any()
    np.testing.assert_array_equal(st["trust_t0"], np.where(zone & erroneous, 0.0, 1.0))
    # Outside the zone, or in the expert phase, the oracle trusts fully: always followed at ifr 1.
    assert followed[~(zone & erroneous)].all()


def test_trust_model_reads_the_stored_trust():
    cfg = small("exp3", ["train.episodes=5"], sparsity=0.6)
    _, sink = run_memory(cfg)
    st = sink.steps
    # The first episode starts from T = 1 everywhere; the recorded trust is the one used at s.
    assert st["trust_t0"][0] == 1.0
    assert ((st["trust_t0"] >= 0) & (st["trust_t0"] <= 1 + 1e-6)).all()
    final = sink.episodes[-1].trust[0]
    assert final.shape == (121,) and (final <= 1 + 1e-6).all() and (final < 1).any()
    follow = st["chooser"] == 0
    assert (st["trust_t0"][follow] >= 0.6).all()


def test_no_teacher_runs_without_teacher_columns():
    cfg = small("none", ["train.episodes=2", "train.step_cut_factor=2"])
    result, sink = run_memory(cfg)
    st = sink.steps
    assert sink.meta.n_teachers == 0
    assert sorted(st) == sorted(step_column_names(0))
    assert not any("_t" in name for name in st)
    assert (st["chooser"] == ACTOR).all()
    assert sink.episodes[0].counters.shape == (0, 6) and sink.episodes[0].trust.shape == (0, 121)
    assert result.episodes == 2


# ----------------------------------------------------------------------------- presets

PRESET_SETS = {
    "exp2": ["train.episodes=6", "teachers.0.schedule.1.start_episode=3"],
}


@pytest.mark.parametrize("preset", ["exp1", "exp2", "exp3", "exp4", "none"])
def test_every_preset_runs_to_its_end_on_a_small_maze(preset):
    assert preset in preset_names()
    cfg = small(preset, PRESET_SETS.get(preset, ["train.max_episodes=5"]))
    result, sink = run_memory(cfg)
    expected = ("fixed_episodes", 6) if preset == "exp2" else ("max_episodes", 5)
    assert (result.status, result.episodes) == expected
    assert sink.status == result.status and len(sink.episodes) == result.episodes
    assert sink.steps["episode"][-1] == result.episodes - 1
    assert result.total_steps == len(sink.steps["state"]) == sum(e.length for e in sink.episodes)
    assert sink.meta.n_teachers == {"exp4": 2, "none": 0}.get(preset, 1)
    if preset == "exp2":
        assert [e.behaviour[0] for e in sink.episodes] == ["expert"] * 3 + ["erroneous"] * 3


def _on_path(eng: Engine, k: int) -> int:
    return sum(bool(eng.teachers.zone[k, eng.env.maze.state(r, c)]) for r, c in eng.env.maze.optimal_path())


@pytest.mark.parametrize("preset", ["exp2", "exp3"])
def test_exp2_exp3_zone_overlaps_optimal_path_on_default_maze(preset):
    eng = Engine.build(load_config(preset))
    assert eng.env.maze.size == 60 and eng.teachers.zone[0].sum() == 100       # one 10x10 square
    assert _on_path(eng, 0) > 0


def test_exp4_zones_disjoint_and_both_on_the_optimal_path():
    eng = Engine.build(load_config("exp4"))
    zone = eng.teachers.zone
    assert eng.env.maze.size == 60 and zone.shape[0] == 2
    assert zone[0].sum() == zone[1].sum() == 100
    assert not (zone[0] & zone[1]).any()
    assert _on_path(eng, 0) > 0 and _on_path(eng, 1) > 0
    g0, g1 = eng.teachers.geometries[0][0], eng.teachers.geometries[1][0]
    assert (g0["row"], g0["col"]) != (g1["row"], g1["col"])


# ----------------------------------------------------------------------------- the kernel's named buffers

def test_every_step_column_holds_its_own_quantity():
    """The kernel writes its buffers by name (kernel.StepBuffers / TeacherBuffers): two columns of one
    dtype swapped anywhere between records.py and the kernel would break these identities."""
    _, sink = run_memory(small("exp3", ["train.episodes=4"], sparsity=0.6))
    steps, nxt = sink.steps, sink.meta.env.maze.transitions()
    assert (steps["next_state"] == nxt[steps["state"], steps["action"]]).all()          # state vs next_state
    assert (steps["state"][1:][~steps["terminal"][:-1] & (steps["step"][1:] > 0)]
            == steps["next_state"][:-1][~steps["terminal"][:-1] & (steps["step"][1:] > 0)]).all()
    assert (steps["global_step"] == np.arange(len(steps["global_step"]))).all()          # step vs global_step
    starts = np.flatnonzero(steps["step"] == 0)
    assert (steps["episode"][starts] == np.arange(len(starts))).all()                   # episode vs step
    assert ((steps["chooser"] == 0) == steps["followed_t0"]).all()                        # chooser
    given = steps["instruction_t0"] >= 0
    assert (steps["action"][steps["followed_t0"]] == steps["instruction_t0"][steps["followed_t0"]]).all()
    assert set(np.unique(steps["feedback_t0"])) <= {-1, 0, 1} and given.any()


def test_engine_refuses_output_buffers_that_do_not_match_the_records():
    from collections import namedtuple

    from tirl_core.engine.runner import check_buffers
    eng = Engine.build(small("exp3", ["train.chunk_steps=16"], sparsity=0.6))
    check_buffers(eng.buffers)                                       # what the engine built passes
    steps, teachers = eng.buffers
    fields = list(steps._fields)
    i, j = fields.index("state"), fields.index("next_state")         # two int32 columns
    fields[i], fields[j] = fields[j], fields[i]
    swapped = namedtuple("StepBuffers", fields)(**steps._asdict())
    with pytest.raises(AssertionError, match="do not match records"):
        check_buffers((swapped, teachers))
    retyped = steps._replace(reward=np.zeros(16, dtype=np.float64))
    with pytest.raises(AssertionError, match="do not match records"):
        check_buffers((retyped, teachers))


# ----------------------------------------------------------------------------- the kernel's cache

def test_cached_kernel_code_is_dropped_when_a_compiled_in_module_changes():
    """numba keys run_chunk's cache on kernel.py only; kernel._drop_stale_cache also watches the
    modules compiled into it (splitmix.py, teacher_signals.py) through a digest beside the cache."""
    run_memory(det_cfg("exp3"))                      # run_chunk compiled and cached
    cache = K.run_chunk._cache
    stamp = Path(cache._cache_path) / "kernel.run_chunk.compiled_in"
    good = stamp.read_text()
    assert cache._cache_file._load_index(), "run_chunk has no cached code to drop"
    stamp.write_text("an older teacher_signals.py")  # as if that module had been edited
    K._drop_stale_cache()
    assert cache._cache_file._load_index() == {}     # dropped: the next process compiles afresh
    assert stamp.read_text() == good
    K._drop_stale_cache()                            # unchanged sources: nothing dropped, nothing rewritten
    assert stamp.read_text() == good


# ----------------------------------------------------------------------------- the parameter vectors

def test_each_config_field_reaches_the_kernel_slot_named_for_it():
    cfg = load_config("exp3", sets=["agent.ifr=0.3", "agent.trust_threshold=0.45", "agent.tau=1.5",
                                    "agent.batch_size=7", "agent.buffer_size=321", "reading.td_gate=abs",
                                    "reading.trust_state=s_prev", "reading.replay_apply=batch", "reading.trust=oracle"])
    eng = Engine.build(cfg)
    hp, opts = eng.arrays["hp"], eng.arrays["opts"]
    assert (hp.dtype, opts.dtype, len(hp), len(opts)) == (np.float64, np.int64, len(K.HP_LAYOUT), len(K.OPT_LAYOUT))
    # the indices the kernel reads, by hand
    assert (hp[K.HP_IFR], hp[K.HP_TTHR], hp[K.HP_TAU], hp[K.HP_GAMMA]) == (0.3, 0.45, 1.5, 0.99)
    assert (opts[K.OPT_BATCH], opts[K.OPT_BUFFER], opts[K.OPT_GATE], opts[K.OPT_TRUST_STATE], opts[K.OPT_APPLY],
            opts[K.OPT_TRUST], opts[K.OPT_SAMPLING]) == (7, 321, K.GATE_ABS, K.TRUST_AT_SPREV, K.APPLY_BATCH,
                                                         K.TRUST_ORACLE, K.SAMPLE_WITH)
    # and every slot by its name (as tests/reference.py reads them)
    for field, value in K.by_name(hp, K.HP_LAYOUT).items():
        assert value == getattr(cfg.agent, field.removeprefix("agent."))
    assert K.by_name(opts, K.OPT_LAYOUT)["agent.buffer_size"] == 321


def test_a_layout_with_a_gap_or_an_unknown_field_fails_when_the_kernel_is_built():
    with pytest.raises(AssertionError, match="not 0..1"):
        K._check_layout({0: "agent.gamma", 2: "agent.tau"}, "hp")
    with pytest.raises(AssertionError, match="'agent.gama' is not a field"):
        K._check_layout({0: "agent.gama"}, "hp")
    with pytest.raises(AssertionError, match="'train.trust' is not a field"):
        K._check_layout({0: "agent.gamma", 1: "train.trust"}, "opts")
