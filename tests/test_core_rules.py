"""Every update rule against hand-computed values: the @njit helpers alone, then as the kernel
applies them (one step at a time, batch_size=1, buffer_size=1, on a 3x3 corridor maze).

The corridor (goal bottom-left, one optimal action everywhere, 6 moves):

    S . .        states  0 1 2      path  0 -R-> 1 -R-> 2 -D-> 5 -D-> 8 -L-> 7 -L-> 6 (goal)
    # # .                3 4 5
    G . .                6 7 8

Rewards: -0.1 / 3**2 = -1/90 per step, +1 on reaching G. Table I: gamma 0.99, alpha_critic 0.6,
alpha_actor 6, tau 2.5, alpha_teacher 0.7, gamma_teacher 0.75, thresholds 1e-4 (agent) 1e-3 (teacher).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tirl_core.engine import kernel as K
from tirl_core.engine import splitmix
from tirl_core.spec import follow_rule
from tirl_core.spec.config import RunConfig, from_dict, validate
from tirl_core.env.maze import Maze
from tirl_core.spec.records import DOWN, LEFT, RIGHT
from tirl_core.engine.runner import Engine
from tirl_core.env.tabular import TabularEnv
from tirl_core.env import maze_formats

R = -1.0 / 90.0           # step reward on the 3x3 maze

# ----------------------------------------------------------------------------- helpers alone


def test_critic_td_hand_values():
    # delta = r + gamma V(s') - V(s) = -0.01 + 0.99 * 0.2 - 0.5 = -0.312
    assert K.critic_td(-0.01, 0.5, 0.2, 0.99, False) == pytest.approx(-0.312, abs=1e-15)
    # At the terminal goal V(s') counts as 0: 1 - 0.5 = 0.5, whatever V(goal) holds.
    assert K.critic_td(1.0, 0.5, 123.0, 0.99, True) == pytest.approx(0.5, abs=1e-15)
    assert K.critic_td(0.0, 0.0, 1.0, 0.0, False) == 0.0


def test_safsa_td_hand_values():
    # delta_H = f_prev + gamma_t H(s, a) - H(s_prev, a_prev) = 1 + 0.75 * 0.4 - 0.2 = 1.1
    assert K.safsa_td(1.0, 0.4, 0.2, 0.75) == pytest.approx(1.1, abs=1e-15)
    # -1 + 0.75 * 0.4 - 0.2 = -0.9 ; f = 0 (no feedback used as zero): 0 + 0.3 - 0.2 = 0.1
    assert K.safsa_td(-1.0, 0.4, 0.2, 0.75) == pytest.approx(-0.9, abs=1e-15)
    assert K.safsa_td(0.0, 0.4, 0.2, 0.75) == pytest.approx(0.1, abs=1e-15)


def test_softmax_helpers_hand_values():
    # prefs (0, 2.5 ln 3, 0, 0) at tau 2.5 -> exp = (1, 3, 1, 1) -> (1, 3, 1, 1) / 6
    prefs = np.array([[0.0, 2.5 * math.log(3.0), 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    expected = np.array([1.0, 3.0, 1.0, 1.0]) / 6.0
    out = np.zeros(4)
    K.softmax_row(prefs[0], 2.5, out)
    np.testing.assert_allclose(out, expected, atol=1e-15)
    table = np.zeros((2, 4))
    K.softmax_at(prefs, 0, 2.5, table)
    np.testing.assert_allclose(table[0], expected, atol=1e-15)
    assert (table[1] == 0).all()          # only the requested row is written
    # Teacher table (temperature 1): H(s) = (ln 4, 0, 0, 0) -> Hdist = (4, 1, 1, 1) / 7
    h = np.zeros((2, 3, 4))
    h[1, 2, 0] = math.log(4.0)
    h_dist = np.zeros((2, 3, 4))
    K.softmax_at3(h, 1, 2, h_dist)
    np.testing.assert_allclose(h_dist[1, 2], np.array([4.0, 1.0, 1.0, 1.0]) / 7.0, atol=1e-15)
    assert h_dist[0].sum() == 0 and h_dist[1, :2].sum() == 0
    # Large preferences do not overflow (stable softmax).
    big = np.array([1000.0, 0.0, 0.0, 0.0])
    K.softmax_row(big, 1.0, out)
    assert out[0] == pytest.approx(1.0) and np.isfinite(out).all()


def test_stale_rows_computed_when_read_and_flushed():
    # Three states; prefs rows 0 and 2 rewritten (row 2 twice), row 1 never: pi keeps 1/4 there.
    prefs = np.zeros((3, 4))
    pi, h, h_dist = np.full((3, 4), 0.25), np.zeros((1, 3, 4)), np.full((1, 3, 4), 0.25)
    pi_rows, h_rows = K.new_stale_rows(3), K.new_stale_rows(3)
    prefs[2, 1] = 2.5 * math.log(3.0)
    K.mark_stale(pi_rows, 2)
    prefs[0, 3] = 2.5 * math.log(5.0)
    K.mark_stale(pi_rows, 0)
    assert list(pi_rows[:3]) == [K.ROW_STALE, K.ROW_FRESH, K.ROW_STALE]
    assert list(pi_rows[3:6][:pi_rows[6]]) == [2, 0] and (pi == 0.25).all()   # nothing computed yet
    K.fresh_pi(prefs, 2, 2.5, pi, pi_rows)          # read: exp = (1, 3, 1, 1)
    np.testing.assert_allclose(pi[2], np.array([1.0, 3.0, 1.0, 1.0]) / 6.0, atol=1e-15)
    assert pi_rows[2] == K.ROW_LISTED and (pi[0] == 0.25).all()
    prefs[2, 1] = 0.0
    K.mark_stale(pi_rows, 2)                        # stale again, listed once
    assert pi_rows[6] == 2 and pi_rows[2] == K.ROW_STALE
    h[0, 1, 0] = math.log(4.0)
    K.mark_stale(h_rows, 1)
    K.flush_stale(prefs, 2.5, pi, pi_rows, h, h_dist, h_rows)
    np.testing.assert_allclose(pi[0], np.array([1.0, 1.0, 1.0, 5.0]) / 8.0, atol=1e-15)
    np.testing.assert_allclose(pi[2], 0.25, atol=0)
    np.testing.assert_allclose(h_dist[0, 1], np.array([4.0, 1.0, 1.0, 1.0]) / 7.0, atol=1e-15)
    assert (pi[1] == 0.25).all() and (h_dist[0, [0, 2]] == 0.25).all()
    assert not pi_rows[:3].any() and not h_rows[:3].any()   # every row fresh, unlisted
    assert pi_rows[6] == h_rows[6] == 0                     # the lists empty


TRUST_CASES = {
    # identical distributions -> sum_k p_k = 1
    "identical": ([0.1, 0.2, 0.3, 0.4], [0.1, 0.2, 0.3, 0.4], 1.0),
    # disjoint supports -> every product is 0
    "disjoint": ([0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.3, 0.7], 0.0),
    # worked 4-action example: sqrt(.4*.1) + sqrt(.3*.2) + sqrt(.2*.3) + sqrt(.1*.4)
    #   = 0.2 + 0.244949 + 0.244949 + 0.2 = 0.889898
    "worked": ([0.4, 0.3, 0.2, 0.1], [0.1, 0.2, 0.3, 0.4], 0.4 + 2 * math.sqrt(0.06)),
    # Hdist = softmax(ln 4, 0, 0, 0) = (4, 1, 1, 1)/7 against a uniform actor:
    #   sqrt(4/28) + 3 sqrt(1/28) = (2 + 3) / sqrt(28) = 2.5 / sqrt(7) = 0.944911
    "softmax-vs-uniform": ([4 / 7, 1 / 7, 1 / 7, 1 / 7], [0.25] * 4, 2.5 / math.sqrt(7.0)),
}


@pytest.mark.parametrize("case", sorted(TRUST_CASES))
def test_trust_coefficient(case):
    h_dist, pi, expected = TRUST_CASES[case]
    h_dist, pi = np.array(h_dist), np.array(pi)
    assert K.trust_value(h_dist, pi) == pytest.approx(expected, abs=1e-12)
    # The indexed variant the kernel uses: teacher 1, state 2.
    h3 = np.zeros((2, 3, 4))
    h3[1, 2] = h_dist
    pi2 = np.zeros((3, 4))
    pi2[2] = pi
    assert K.trust_at(h3, 1, pi2, 2) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("delta_agent, delta_teacher, signed, absolute", [
    (-0.5, -0.5, True, False),        # large negative TD errors pass the signed gate only
    (-0.5, 0.0, True, False),
    (0.0, -0.5, True, False),
    (5e-5, -5e-4, True, True),        # small in magnitude: both readings pass
    (1e-4, 1e-3, True, True),         # on the thresholds (<=)
    (2e-4, 0.0, False, False),        # agent TD error above 1e-4
    (0.0, 2e-3, False, False),        # teacher TD error above 1e-3
    (0.5, 0.5, False, False),
])
def test_td_gate_readings(delta_agent, delta_teacher, signed, absolute):
    assert K.gate_passes(K.GATE_SIGNED, delta_agent, delta_teacher, 1e-4, 1e-3) is signed
    assert K.gate_passes(K.GATE_ABS, delta_agent, delta_teacher, 1e-4, 1e-3) is absolute
    assert K.gate_passes(K.GATE_NONE, delta_agent, delta_teacher, 1e-4, 1e-3) is True


def _mtis(instructed, trust, threshold=0.6, trust_off=False):
    out = np.full(len(trust), -1.0)
    n = K.mtis_probabilities(np.array(instructed, dtype=np.bool_), np.array(trust, dtype=np.float64),
                             threshold, trust_off, out)
    return n, out


def test_mtis_softmax_over_validated_teachers_only():
    # Teachers 0 and 1 validated (0.9, 0.7 > 0.6), teacher 2 not (0.5):
    #   K = (e^0.9, e^0.7) / (e^0.9 + e^0.7) = (1, e^-0.2) / (1 + e^-0.2) = (0.549834, 0.450166)
    n, out = _mtis([True, True, True], [0.9, 0.7, 0.5])
    assert n == 2
    np.testing.assert_allclose(out, [0.549834, 0.450166, 0.0], atol=1e-6)
    # An uninstructed teacher is never selected, whatever its trust.
    n, out = _mtis([False, True, True], [0.99, 0.7, 0.5])
    assert n == 1
    np.testing.assert_allclose(out, [0.0, 1.0, 0.0], atol=0)
    # Validation is inclusive (T >= Tthr, the follow rule): trust equal to the threshold is validated,
    # 0.5999 is not: (e^0.6, e^0.8) / (e^0.6 + e^0.8) = (1, e^0.2) / (1 + e^0.2) = (0.450166, 0.549834).
    n, out = _mtis([True, True, True], [0.6, 0.8, 0.5999])
    assert n == 2
    np.testing.assert_allclose(out, [0.450166, 0.549834, 0.0], atol=1e-6)
    # Zero trust is never trust, even with Tthr = 0 (the oracle's "wrong here").
    n, out = _mtis([True, True], [0.0, 0.3], threshold=0.0)
    assert n == 1
    np.testing.assert_allclose(out, [0.0, 1.0], atol=0)
    # Three validated: (e^1, e^0.8, e^0.7) normalised.
    n, out = _mtis([True, True, True], [1.0, 0.8, 0.7])
    e = np.exp([1.0, 0.8, 0.7])
    assert n == 3
    np.testing.assert_allclose(out, e / e.sum(), atol=1e-15)


@pytest.mark.parametrize("trust, threshold, expected", [(0.6, 0.6, True), (0.61, 0.6, True), (0.5999, 0.6, False),
                                                        (1.0, 1.0, True), (0.0, 0.0, False), (1e-300, 0.0, True)])
def test_the_follow_rule_compiled_and_plain(trust, threshold, expected):
    # One rule (spec.follow_rule.trusted, plain Python); the kernel runs the same function compiled.
    assert follow_rule.trusted(trust, threshold) is expected
    assert K.trusted(trust, threshold) is expected


def test_mtis_none_validated_returns_zero():
    n, out = _mtis([True, True], [0.5, 0.1])
    assert n == 0 and (out == 0).all()
    n, out = _mtis([False, False], [1.0, 1.0])
    assert n == 0 and (out == 0).all()


def test_mtis_trust_off_validates_every_instructed_teacher():
    n, out = _mtis([True, True, False], [0.0, 0.0, 1.0], trust_off=True)
    assert n == 2
    np.testing.assert_allclose(out, [0.5, 0.5, 0.0], atol=0)


def test_sample_index():
    probs = np.array([0.0, 0.25, 0.0, 0.75])
    assert splitmix.sample_index(probs, 0.0) == 1
    assert splitmix.sample_index(probs, 0.2499) == 1
    assert splitmix.sample_index(probs, 0.25) == 3
    assert splitmix.sample_index(probs, 0.99999) == 3
    # Rounding can leave the cumulative sum a hair below 1: the last positive entry is returned.
    assert splitmix.sample_index(np.array([0.3, 0.3, 0.3999999, 0.0]), 0.9999999999) == 2


def test_rng_is_splitmix64():
    state = np.zeros(1, dtype=np.uint64)
    state[0] = 0
    # splitmix64 from state 0: the first output is 0xE220A8397B1DCDAF (published reference value).
    assert int(splitmix.rng_next(state)) == 0xE220A8397B1DCDAF
    splitmix.rng_seed(state, 42)
    draws = [splitmix.rng_uniform(state) for _ in range(2000)]
    assert all(0.0 <= u < 1.0 for u in draws)
    assert all(0 <= splitmix.rng_below(state, 3) < 3 for _ in range(500))


# ----------------------------------------------------------------------------- the kernel, step by step

CORRIDOR = "S..\n##.\nG..\n"
PATH = [(0, RIGHT, 1), (1, RIGHT, 2), (2, DOWN, 5), (5, DOWN, 8), (8, LEFT, 7), (7, LEFT, 6)]
FREE = [[0, 0], [0, 1], [0, 2], [1, 2], [2, 2], [2, 1], [2, 0]]


def corridor_engine(reading: dict | None = None, batch_size: int = 1, buffer_size: int = 1) -> Engine:
    """Two teachers on the corridor, trust off, ifr 1, so the actions are the optimal ones:

    teacher 0 ("guide"): expert, instructs every step, never gives feedback;
    teacher 1 ("liar"): erroneous everywhere, never instructs, feedback every step -> always -1
    on the (optimal) actions played.
    """
    data = {
        "agent": {"batch_size": batch_size, "buffer_size": buffer_size, "ifr": 1.0},
        "reading": {"trust": "off", **(reading or {})},
        "train": {"chunk_steps": 1},
        "teachers": [
            {"name": "guide", "instruction_sparsity": 1.0, "feedback_sparsity": 0.0,
             "schedule": [{"start_episode": 0, "behaviour": "expert"}]},
            {"name": "liar", "instruction_sparsity": 0.0, "feedback_sparsity": 1.0,
             "zones": [{"kind": "mask", "cells": FREE}]},
        ],
    }
    cfg = validate(from_dict(RunConfig, data))
    eng = Engine.build(cfg, env=TabularEnv.from_maze(maze_formats.maze_from_text(CORRIDOR), cfg.train.step_cut_factor))
    eng.arrays["behaviour"][:] = eng.teachers.behaviours(0)
    return eng


def one_step(eng: Engine) -> dict:
    written, ended = eng.step()
    assert written == 1
    cols = {k: v[0].item() for k, v in eng.columns(1).items()}
    cols["ended"] = ended
    return cols


# pi(s, .) after one update of p(s, a) by alpha_actor * delta = 6 * (-1/90) = -1/15:
#   softmax((-1/15) / 2.5 on a, 0 elsewhere) -> e^(-1/37.5) = 0.973686 ;
#   pi(s, a) = 0.973686 / 3.973686 = 0.245033,  pi(s, other) = 1 / 3.973686 = 0.251656
PI_A, PI_OTHER = 0.2450334, 0.2516555


def test_kernel_first_step_critic_and_actor():
    eng = corridor_engine()
    rec = one_step(eng)
    a = eng.arrays
    assert (rec["state"], rec["action"], rec["next_state"]) == PATH[0]
    assert rec["chooser"] == 0 and rec["instruction_t0"] == RIGHT and rec["instruction_t1"] == -1
    assert rec["reward"] == pytest.approx(R, rel=1e-6)
    # delta = -1/90 + 0.99 * 0 - 0
    assert rec["td_agent"] == pytest.approx(R, rel=1e-6)
    # V(0) = 0.6 * -1/90 = -1/150 ; p(0, right) = 6 * -1/90 = -1/15 ; nothing else moves.
    assert a["v"][0] == pytest.approx(-1 / 150, abs=1e-15)
    assert a["prefs"][0, RIGHT] == pytest.approx(-1 / 15, abs=1e-15)
    assert np.count_nonzero(a["v"]) == 1 and np.count_nonzero(a["prefs"]) == 1
    np.testing.assert_allclose(a["pi"][0], [PI_OTHER, PI_A, PI_OTHER, PI_OTHER], atol=1e-7)
    np.testing.assert_allclose(a["pi"][1:], 0.25, atol=0)
    # First transition of an episode has no previous one: no H, no trust update, td_teacher NaN.
    assert (a["h"] == 0).all() and (a["trust"] == 1).all()
    assert math.isnan(rec["td_teacher_t0"]) and math.isnan(rec["td_teacher_t1"])
    assert rec["trust_updates_t0"] == rec["trust_updates_t1"] == 0
    # Feedback: guide silent, liar flips the optimal action to -1.
    assert rec["feedback_t0"] == 0 and rec["feedback_t1"] == -1


def test_kernel_second_step_safsa_and_signed_gate():
    eng = corridor_engine()            # defaults: td_gate signed, no_feedback skip, trust_state s
    one_step(eng)
    rec = one_step(eng)
    a = eng.arrays
    assert (rec["state"], rec["action"], rec["next_state"]) == PATH[1]
    # Critic/actor on the new transition (1, right, 2): same numbers as the first step, at state 1.
    assert a["v"][1] == pytest.approx(-1 / 150, abs=1e-15)
    assert a["prefs"][1, RIGHT] == pytest.approx(-1 / 15, abs=1e-15)
    np.testing.assert_allclose(a["pi"][1], [PI_OTHER, PI_A, PI_OTHER, PI_OTHER], atol=1e-7)
    # SAFSA for the liar: delta_H = f_prev + 0.75 H(1, right) - H(0, right) = -1 + 0 - 0 = -1
    # H(0, right) = 0 + 0.7 * -1 = -0.7 ; Hdist(0) = softmax(0, -0.7, 0, 0):
    #   e^-0.7 = 0.496585 -> (0.285993, 0.142020, 0.285993, 0.285993)
    assert rec["td_teacher_t1"] == pytest.approx(-1.0)
    assert a["h"][1, 0, RIGHT] == pytest.approx(-0.7, abs=1e-15)
    assert np.count_nonzero(a["h"][1]) == 1
    np.testing.assert_allclose(a["h_dist"][1, 0], [0.2859933, 0.1420201, 0.2859933, 0.2859933], atol=1e-7)
    # The guide gave no feedback: with no_feedback=skip no H update, td_teacher NaN.
    assert math.isnan(rec["td_teacher_t0"])
    assert (a["h"][0] == 0).all() and rec["trust_updates_t0"] == 0
    # Signed gate: delta_agent = -1/90 <= 1e-4 and delta_H = -1 <= 1e-3 -> fires; trust at s_j = 1:
    #   Hdist(1) is still uniform, pi(1) as above:
    #   0.5 * (3 sqrt(0.251656) + sqrt(0.245033)) = 0.5 * (1.504960 + 0.495008) = 0.999983
    assert rec["trust_updates_t1"] == 1
    assert a["trust"][1, 1] == pytest.approx(0.9999834, abs=1e-7)
    assert np.count_nonzero(a["trust"][1] != 1.0) == 1
    assert (a["trust"][0] == 1).all()


def test_kernel_abs_gate_blocks_negative_td_errors():
    eng = corridor_engine({"td_gate": "abs"})
    one_step(eng)
    rec = one_step(eng)
    # |delta_agent| = 1/90 > 1e-4: the absolute-value gate does not fire; H is still updated.
    assert rec["trust_updates_t1"] == 0
    assert (eng.arrays["trust"] == 1.0).all()
    assert eng.arrays["h"][1, 0, RIGHT] == pytest.approx(-0.7, abs=1e-15)


def test_kernel_no_gate_fires_on_every_usable_sample():
    eng = corridor_engine({"td_gate": "none"})
    one_step(eng)
    rec = one_step(eng)
    assert rec["trust_updates_t1"] == 1
    assert eng.arrays["trust"][1, 1] == pytest.approx(0.9999834, abs=1e-7)


def test_kernel_trust_written_at_s_prev():
    eng = corridor_engine({"trust_state": "s_prev"})
    one_step(eng)
    one_step(eng)
    a = eng.arrays
    # T(0) = sum_k sqrt(Hdist(0, k) pi(0, k))
    #      = 3 sqrt(0.285993 * 0.251656) + sqrt(0.142020 * 0.245033)
    #      = 3 * 0.268277 + 0.186548 = 0.991373
    assert a["trust"][1, 0] == pytest.approx(0.9913735, abs=1e-7)
    assert a["trust"][1, 1] == 1.0
    assert np.count_nonzero(a["trust"][1] != 1.0) == 1


def test_kernel_no_feedback_zero_reading():
    eng = corridor_engine({"no_feedback": "zero"})
    one_step(eng)
    rec = one_step(eng)
    a = eng.arrays
    # The guide's silent step is used as f = 0: delta_H = 0 + 0.75 * 0 - 0 = 0 (recorded, not NaN);
    # H stays 0, and the signed gate (-1/90 <= 1e-4, 0 <= 1e-3) rewrites T_guide(1) = 0.999983.
    assert rec["td_teacher_t0"] == 0.0
    assert (a["h"][0] == 0).all()
    assert rec["trust_updates_t0"] == 1
    assert a["trust"][0, 1] == pytest.approx(0.9999834, abs=1e-7)
    np.testing.assert_allclose(a["h_dist"][0, 0], 0.25, atol=1e-15)


def test_kernel_safsa_uses_h_of_current_pair_and_previous_pair():
    eng = corridor_engine()
    a = eng.arrays
    a["h"][1, 1, RIGHT] = 0.4       # H(s, a) of the second transition
    a["h"][1, 0, RIGHT] = 0.2       # H(s_prev, a_prev)
    one_step(eng)
    rec = one_step(eng)
    # delta_H = -1 + 0.75 * 0.4 - 0.2 = -0.9 ; H(0, right) = 0.2 + 0.7 * -0.9 = -0.43
    assert rec["td_teacher_t1"] == pytest.approx(-0.9, abs=1e-6)
    assert a["h"][1, 0, RIGHT] == pytest.approx(-0.43, abs=1e-15)
    assert a["h"][1, 1, RIGHT] == 0.4          # H(s, a) is read, not written
    # Hdist(0) = softmax(0, -0.43, 0, 0): e^-0.43 = 0.650509 -> (0.273934, 0.178197, 0.273934, 0.273934)
    np.testing.assert_allclose(a["h_dist"][1, 0], [0.2739344, 0.1781968, 0.2739344, 0.2739344], atol=1e-7)


def test_kernel_terminal_step_ignores_value_of_goal():
    eng = corridor_engine()
    eng.arrays["v"][6] = 5.0          # V(goal) must not enter the TD error of the last transition
    recs = [one_step(eng) for _ in range(6)]
    assert [(r["state"], r["action"], r["next_state"]) for r in recs] == PATH
    assert [r["ended"] for r in recs] == [False] * 5 + [True]
    last = recs[-1]
    assert last["terminal"] and last["reward"] == 1.0
    # delta = 1 + 0 - V(7) = 1 (V(7) was 0): V(7) = 0.6, p(7, left) = 6,
    # pi(7) = softmax(0, 0, 0, 6/2.5): e^2.4 = 11.023176 -> pi(7, left) = 11.023176 / 14.023176 = 0.786068
    assert last["td_agent"] == pytest.approx(1.0)
    v = eng.arrays["v"]
    assert v[7] == pytest.approx(0.6, abs=1e-15)
    assert eng.arrays["prefs"][7, LEFT] == pytest.approx(6.0, abs=1e-15)
    assert eng.arrays["pi"][7, LEFT] == pytest.approx(0.7860684, abs=1e-7)
    # The intermediate states each got one -1/150 critic update (their successors still had V = 0).
    np.testing.assert_allclose(v[[0, 1, 2, 5, 8]], -1 / 150, atol=1e-15)
    assert v[6] == 5.0
    # Episode reset: the context is back at the start with no previous transition.
    ctx = eng.arrays["ctx"]
    assert ctx[K.CTX_STATE] == 0 and ctx[K.CTX_STEP] == 0 and ctx[K.CTX_EPISODE] == 1
    assert ctx[K.CTX_HAS_PREV] == 0 and ctx[K.CTX_GLOBAL] == 6


def test_kernel_liar_h_along_the_path():
    # Over the episode each replayed transition t >= 1 updates H_liar(s_{t-1}, a_{t-1}) by 0.7 * -1
    # (H(s_t, a_t) is still 0 when read): -0.7 on the first five path pairs, 0 on the last one.
    eng = corridor_engine()
    for _ in range(6):
        one_step(eng)
    h = eng.arrays["h"][1]
    for s, a, _ in PATH[:5]:
        assert h[s, a] == pytest.approx(-0.7, abs=1e-15)
    assert np.count_nonzero(h) == 5
    assert h[7, LEFT] == 0.0


@pytest.mark.parametrize("apply_mode, v0, p0", [
    # Mini-batch of 2 drawn from a buffer of 1: the same transition (0, right, 1) twice.
    # sequential: delta1 = -1/90, V = -1/150; delta2 = -1/90 + 1/150 = -1/225,
    #             V = -1/150 - 0.6/225 = -7/750 ; p = 6 (-1/90 - 1/225) = -7/75
    ("sequential", -7 / 750, -7 / 75),
    # batch: both TD errors from the pre-batch values: V = 2 * 0.6 * -1/90 = -1/75 ; p = 2 * 6 * -1/90 = -2/15
    ("batch", -1 / 75, -2 / 15),
])
def test_kernel_replay_apply_readings(apply_mode, v0, p0):
    eng = corridor_engine({"replay_apply": apply_mode}, batch_size=2, buffer_size=1)
    one_step(eng)
    assert eng.arrays["v"][0] == pytest.approx(v0, abs=1e-15)
    assert eng.arrays["prefs"][0, RIGHT] == pytest.approx(p0, abs=1e-15)
    # pi is recomputed from the final preferences.
    e = math.exp(p0 / 2.5)
    np.testing.assert_allclose(eng.arrays["pi"][0], np.array([1, e, 1, 1]) / (3 + e), atol=1e-15)


def test_kernel_sampling_without_replacement_caps_batch_at_buffer_fill():
    # Without replacement a batch of 2 from a one-transition buffer replays it once: V = -1/150.
    eng = corridor_engine({"replay_sampling": "without_replacement"}, batch_size=2, buffer_size=1)
    one_step(eng)
    assert eng.arrays["v"][0] == pytest.approx(-1 / 150, abs=1e-15)


def test_kernel_without_replacement_draws_distinct_samples():
    # Buffer of 5 holding 5 different transitions, batch 5 without replacement: each replayed once,
    # so after step 5 every one of the first five path states has had exactly the updates it would
    # get from sequential replays of distinct transitions -- in particular the count of trust
    # rewrites equals the number of usable distinct samples (4 with a previous transition, step 5).
    eng = corridor_engine({"replay_sampling": "without_replacement", "td_gate": "none"},
                          batch_size=5, buffer_size=5)
    recs = [one_step(eng) for _ in range(5)]
    assert [r["trust_updates_t1"] for r in recs] == [0, 1, 2, 3, 4]
