"""tirl_core.Session: the compiled run advanced one step at a time. Stepped with the simulated
teachers' signals, or given those same signals by the caller, it writes `tirl run`'s step records
bit for bit; a caller's instruction and feedback drive the agent; a session is a run in the store."""

from __future__ import annotations

import numpy as np
import pytest

import tirl_logging
from core_support import run_memory, small, steps_bytes, summary_bytes
from tirl_core import Session
from tirl_core.env.gym_tasks import for_env
from tirl_core.engine.runner import MemorySink
from tirl_core.engine.session import SessionError

CASES = {
    "exp3, small chunks": ("exp3", ["train.chunk_steps=64"], 0.6),
    "exp4, two teachers": ("exp4", [], 0.6),
    "exp2, the swap": ("exp2", ["teachers.0.schedule.1.start_episode=12"], 0.6),
    "no teacher": ("none", [], None),
    "literal reading": ("exp3", ["reading.td_gate=abs", "reading.no_feedback=zero", "reading.wrong_instruction=random"], 0.6),
    # the stopping rule's other outcomes (seed 1): the values overflow after episode 2; two cut
    # episodes in a row end a fixed budget of 25
    "diverged": ("exp3", ["reading.replay_apply=batch"], 0.6),
    "trapped within a fixed budget": ("none", ["train.step_cut_factor=1", "train.stop_after_cut_episodes=2"], None),
}


def _config(case: str, seed: int = 1):
    preset, sets, sparsity = CASES[case]
    return small(preset, sets + ["train.episodes=25", "train.max_episodes=25"], sparsity=sparsity, seed=seed)


def _same_records(ref: MemorySink, sink: MemorySink) -> None:
    assert sorted(ref.steps) == sorted(sink.steps)
    assert steps_bytes(ref.steps) == steps_bytes(sink.steps)          # every step column, bit for bit
    assert [summary_bytes(e) for e in ref.episodes] == [summary_bytes(e) for e in sink.episodes]
    assert [len(c["episode"]) for c in ref._chunks] == [len(c["episode"]) for c in sink._chunks]


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_session_with_the_simulated_teachers_is_tirl_run_bit_for_bit(case):
    cfg = _config(case)
    result, ref = run_memory(cfg)
    sink = MemorySink()
    session = Session(cfg, sink=sink)
    assert session.reset() == ref.steps["state"][0]
    while not session.done:
        session.step()
    closed = session.close()
    _same_records(ref, sink)
    assert (closed.status, closed.episodes, closed.total_steps) == (result.status, result.episodes, result.total_steps)
    assert sink.status == ref.status and sink.meta.run_id.endswith(closed.run_id[-8:])


def test_a_session_whose_values_overflow_reports_diverged_as_tirl_run_does():
    cfg = _config("diverged")
    result, ref = run_memory(cfg)
    assert result.status == "diverged" and result.diverged == "v is not finite after episode 2"
    sink = MemorySink()
    session = Session(cfg, sink=sink)
    while not session.done:
        session.step()
    assert session.episode == 2 and session.tally.episodes == 3     # the third ended, not yet handed over
    closed = session.close()
    assert (closed.status, closed.diverged, closed.episodes, closed.converged) == ("diverged", result.diverged, 3, False)
    assert sink.status == ref.status == "diverged" and sink.info["diverged"] == ref.info["diverged"] == result.diverged
    _same_records(ref, sink)


@pytest.mark.parametrize("case", ["exp3, small chunks", "exp4, two teachers", "literal reading"])
@pytest.mark.parametrize("feedback_after", [False, True])
def test_the_simulated_signals_given_by_the_caller_give_the_same_run(case, feedback_after):
    """Instructions replace the kernel's draw (the draws still happen); feedback given with the step or
    after it (give_feedback) is the same: it enters learning through the next stored transition."""
    cfg = _config(case, seed=2)
    _, ref = run_memory(cfg)
    st, n_k = ref.steps, len(cfg.teachers)
    sink = MemorySink()
    session = Session(cfg, sink=sink)
    i = 0
    while not session.done:
        instruction = [int(st[f"instruction_t{k}"][i]) for k in range(n_k)]
        feedback = [int(st[f"feedback_t{k}"][i]) for k in range(n_k)]
        if feedback_after:
            session.step(instruction=instruction)
            session.give_feedback(feedback)
        else:
            session.step(instruction=instruction, feedback=feedback)
        i += 1
    session.close()
    _same_records(ref, sink)


def test_a_callers_instruction_is_followed_and_its_feedback_learned():
    cfg = small("none", ["train.max_episodes=50"], seed=0)
    sink = MemorySink()
    session = Session(cfg, sink=sink, callers=("you",))
    assert session.names == ["you"] and session.cfg.teachers[0].sparsity == 0.0
    env = session.engine.env
    followed = 0
    for _ in range(200):
        s = session.state
        best = int(np.flatnonzero(env.opt[s])[0])
        step = session.step(instruction=best, feedback=lambda state, action: 1 if env.opt[state, action] else -1)
        assert step.state == s and step.instructions.tolist() == [best]
        assert step.feedback.tolist() == [1 if env.opt[s, step.action] else -1]
        followed += step.chooser == 0
        assert step.chooser != 0 or step.action == best
    # the instruction is valid (trust starts at 1) and played with probability ifr = 0.6
    assert 0.45 < followed / 200 < 0.75
    h = session.h[0]
    visited = np.unique(sink.steps["state"]) if sink.steps else np.unique([session.state])
    session.close()
    st = sink.steps
    played_good = st["feedback_t0"] > 0
    assert played_good.any() and (~played_good).any()
    # H learned the feedback (SAFSA: +-1 plus the discounted H of the next step): optimal actions above the rest
    good = [(s, a) for s, a, f in zip(st["state"][:-1], st["action"][:-1], st["feedback_t0"][:-1]) if f > 0]
    bad = [(s, a) for s, a, f in zip(st["state"][:-1], st["action"][:-1], st["feedback_t0"][:-1]) if f < 0]
    assert np.mean([h[s, a] for s, a in good]) > np.mean([h[s, a] for s, a in bad]) + 0.5
    assert len(visited) > 1


def test_a_session_exposes_the_learned_tables_after_each_step():
    session = Session(small("exp3", sparsity=0.6), seed=4)
    before = (session.trust, session.h, session.v, session.policy)
    for _ in range(30):
        session.step()
    after = (session.trust, session.h, session.v, session.policy)
    assert [a.shape for a in after] == [b.shape for b in before] == [(1, 121), (1, 121, 4), (121,), (121, 4)]
    assert not np.array_equal(after[2], before[2]) and not np.array_equal(after[3], before[3])
    after[2][:] = 99.0                                   # copies: the caller cannot corrupt the agent
    assert not (session.v == 99.0).any()
    session.close()


def test_reset_mid_episode_cuts_it_and_close_ends_the_run():
    sink = MemorySink()
    session = Session(small("exp1", sparsity=0.6), seed=0, sink=sink)
    for _ in range(5):
        session.step()
    start = session.reset()
    assert start == session.engine.env.starts[0] and session.episode == 1
    assert len(sink.episodes) == 1 and sink.episodes[0].length == 5 and not sink.episodes[0].reached_goal
    session.step()
    result = session.close()
    assert result.status == "stopped" and result.episodes == 2 and sink.status == "stopped"
    assert len(sink.steps["episode"]) == 6
    with pytest.raises(SessionError, match="closed"):
        session.step()


@pytest.mark.parametrize("call, words", [
    (lambda s: s.step(instruction=7), ("instruction 7", "0..3")),
    (lambda s: s.step(instruction=True), ("instruction True",)),
    (lambda s: s.step(instruction={"nobody": 1}), ("no teacher 'nobody'",)),
    (lambda s: s.step(instruction=[1, 2]), ("2 values for 1 teacher",)),
    (lambda s: s.step(feedback=2), ("feedback 2", "+1, -1, 0")),
    (lambda s: s.give_feedback(1), ("after step()",)),
])
def test_bad_signals_are_one_line_errors(call, words):
    session = Session(small("exp1", sparsity=0.6))
    with pytest.raises(SessionError) as err:
        call(session)
    assert len(str(err.value).splitlines()) == 1 and all(w in str(err.value) for w in words)


def test_a_session_is_a_run_in_the_store(tmp_path):
    cfg = small("exp3", ["train.episodes=4", "train.max_episodes=4"], sparsity=0.6)
    with Session(cfg, sink=tirl_logging.make_run_sink(tmp_path), callers=("you",)) as session:
        while not session.done:
            session.step(instruction={"you": 1})
    store = tirl_logging.open_store(tmp_path)
    runs = store.runs()
    assert runs["status"].to_list() == ["complete"] and runs["outcome"].to_list() == ["fixed_episodes"]
    rid = runs["run_id"][0]
    assert "-session-" in rid and store.recording_path(rid) is not None
    steps = store.steps(run_ids=[rid]).collect()
    assert steps.height == session.steps and (steps["instruction_t1"] == 1).all()
    assert store.trust_maps(rid, "you")[1].shape == (4, 11, 11)


def test_a_session_on_a_gym_env():
    cfg = for_env(small("exp1", sparsity=0.6), "FrozenLake-v1", {"map_name": "4x4", "is_slippery": True})
    session = Session(cfg, seed=0)
    for _ in range(100):
        step = session.step()
        assert 0 <= step.obs < 16
    assert session.policy.shape == (16, 4)
    session.close()
