"""The advice models (agent.advice) against hand-computed values: each rule alone on a 2-state,
2-action example, then as the kernel runs it (Advise recovering an always-right teacher's policy as
C -> 1, COACH without feedback being the plain actor-critic bit for bit, Bayes' follow rules).

The 2-state example: states 0 and 1, actions 0 and 1; agent policy pi(0) = (0.3, 0.7), pi(1) uniform.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from core_support import run_memory, small

from tirl_core.engine import kernel as K
from tirl_core.engine.runner import Engine
from tirl_core.spec.config import ADVICE_MODELS, ADVICE_TRUST_MAP, load_config
from tirl_core.spec.records import ACTOR, STEP_COLUMNS
from tirl_core.spec.text import ConfigError

PI = np.array([[0.3, 0.7], [0.5, 0.5]])
LOG4 = math.log(4.0)          # log(C / (1 - C)) at C = 0.8

# ----------------------------------------------------------------------------- Advise (Griffith et al. 2013)


def test_advise_teacher_policy_from_label_counts():
    labels = np.zeros((1, 2, 2))
    labels[0, 0] = (2.0, -1.0)    # D(0, .): two net positive labels on action 0, one net negative on 1
    out = np.empty(2)
    assert K.advise_log_odds(0.8) == pytest.approx(LOG4, abs=1e-15)
    # P(a | 0) = 0.8^D (0.2)^-D / sum = 4^D / sum: (16, 1/4) / 16.25
    best = K.advise_policy(labels, 0, 0, LOG4, out)
    np.testing.assert_allclose(out, [16 / 16.25, 0.25 / 16.25], atol=1e-15)
    assert best == pytest.approx(16 / 16.25, abs=1e-15)          # what the trust map keeps
    # no labels at state 1: the teacher's policy is uniform, max 1/2 (= initial_trust of advise with 2 actions)
    assert K.advise_policy(labels, 0, 1, LOG4, out) == 0.5 == K.initial_trust(K.ADVICE_ADVISE, 2)
    np.testing.assert_allclose(out, [0.5, 0.5], atol=0)


def test_advise_combines_by_product_with_the_agent_and_every_teacher():
    labels = np.zeros((2, 2, 2))
    labels[0, 0] = (2.0, -1.0)
    out = np.empty(2)
    # one teacher: pi_c proportional to (0.3 * 16, 0.7 * 1/4) = (4.8, 0.175)
    K.advise_combine(PI, labels[:1], 0, np.array([LOG4]), out)
    np.testing.assert_allclose(out, [4.8 / 4.975, 0.175 / 4.975], atol=1e-15)
    # a second teacher with D(0, .) = (0, 1): times (1, 4) -> (4.8, 0.7)
    labels[1, 0] = (0.0, 1.0)
    K.advise_combine(PI, labels, 0, np.array([LOG4, LOG4]), out)
    np.testing.assert_allclose(out, [4.8 / 5.5, 0.7 / 5.5], atol=1e-15)
    # C = 0.5 ignores the teacher: the agent's own policy
    K.advise_combine(PI, labels, 0, np.array([K.advise_log_odds(0.5)] * 2), out)
    np.testing.assert_allclose(out, PI[0], atol=1e-15)


@pytest.mark.parametrize("c", [0.999999, 1.0])
def test_advise_with_c_to_one_recovers_an_always_right_teachers_policy(c):
    # The teacher's action at 0 is 1 (one positive label), at 1 it is 0 (a positive and a negative on 1);
    # the agent prefers the other action at 0. As C -> 1 the combined policy is the teacher's.
    labels = np.zeros((1, 2, 2))
    labels[0, 0, 1] = 1.0
    labels[0, 1] = (1.0, -1.0)
    pi = np.array([[0.9, 0.1], [0.2, 0.8]])
    out = np.empty(2)
    lo = K.advise_log_odds(c)
    assert math.isfinite(lo)                       # C = 1 is taken as 1 - 1e-12, no overflow
    K.advise_combine(pi, labels, 0, np.array([lo]), out)
    # pi_c(0 | 0) = 0.9 (1 - C) / (0.9 (1 - C) + 0.1 C): 9e-6 at C = 1 - 1e-6, 9e-12 at C = 1
    assert out[0] == pytest.approx(9.0 * math.exp(-lo) / (1 + 9.0 * math.exp(-lo)), rel=1e-9)
    assert out[1] >= 1 - 10 * (1 - min(c, K.ADVISE_C_MAX))
    K.advise_combine(pi, labels, 1, np.array([lo]), out)
    # D(1, .) = (1, -1): pi_c(0 | 1) = 0.2 C^2 / (0.2 C^2 + 0.8 (1 - C)^2) -> 1
    assert out[0] >= 1 - 5 * (1 - min(c, K.ADVISE_C_MAX)) ** 2


ALWAYS_RIGHT = "teachers=[{sparsity=1.0, schedule=[{start_episode=0, behaviour='expert'}]}]"


def test_advise_in_the_kernel_with_c_one_plays_the_teachers_actions():
    """An expert instructing every step, C = 1: every action is an optimal one (the instruction counts as
    a positive label before the choice), and the first episode is a shortest path."""
    cfg = small(sets=[ALWAYS_RIGHT, "agent.advice=advise", "agent.advice_c=1.0", "train.episodes=3"], seed=4)
    result, sink = run_memory(cfg)
    eng = Engine.build(cfg)
    steps = sink.steps
    assert eng.env.opt[steps["state"], steps["action"]].all()
    # the action an instruction named counts as followed: always, where one action is optimal (where two
    # are, the expert names either, and both hold positive labels)
    single = eng.env.opt[steps["state"]].sum(axis=1) == 1
    assert single.any() and (steps["chooser"][single] == 0).all()
    assert sink.episodes[0].length == len(eng.env.path) - 1          # the optimal path: cells - 1 moves
    trust = steps["trust_t0"]
    assert (trust[1:] > 0.25).all() and (trust <= 1.0).all()   # max_a P(a | s): above 1/|A| once labelled


# ----------------------------------------------------------------------------- the agent's TD evidence, Bayes


def test_td_evidence_and_agreement():
    prefs = np.array([[0.6, -0.2], [0.0, 0.0]])
    # e(s, a) = p(s, a) - mean_b p(s, b): mean(0.6, -0.2) = 0.2
    assert K.td_evidence(prefs, 0, 0) == pytest.approx(0.4, abs=1e-15)
    assert K.td_evidence(prefs, 0, 1) == pytest.approx(-0.4, abs=1e-15)
    assert K.td_evidence(prefs, 1, 0) == 0.0
    assert [K.agreement(1, 0.4), K.agreement(-1, 0.4), K.agreement(1, -0.4), K.agreement(-1, -0.4)] == [1, -1, -1, 1]
    assert K.agreement(1, 0.0) == K.agreement(-1, 0.0) == 0          # no evidence


def test_beta_reliability_one_update_per_judged_signal():
    beta = np.ones((1, 2, 2))                                       # Beta(1, 1) everywhere
    assert K.initial_trust(K.ADVICE_BAYES, 4) == 0.5
    assert K.beta_update(beta, 0, 0, 1) == pytest.approx(2 / 3, abs=1e-15)      # Beta(2, 1)
    assert K.beta_update(beta, 0, 0, -1) == pytest.approx(0.5, abs=1e-15)       # Beta(2, 2)
    assert K.beta_update(beta, 0, 0, -1) == pytest.approx(0.4, abs=1e-15)       # Beta(2, 3)
    assert K.beta_update(beta, 0, 1, 0) == 0.5 and (beta[0, 1] == 1).all()      # no evidence: unchanged
    np.testing.assert_array_equal(beta[0, 0], [2.0, 3.0])


def test_online_c_is_the_pooled_agreement_posterior_mean():
    agree = np.array([[3.0, 1.0]])
    assert K.estimated_c(agree, 0) == pytest.approx(4 / 6, abs=1e-15)
    assert K.teacher_c(K.ADVICE_ADVISE_ONLINE, agree, 0, 0.8) == pytest.approx(4 / 6, abs=1e-15)
    assert K.teacher_c(K.ADVICE_ADVISE, agree, 0, 0.8) == 0.8


def _tables():
    prefs = np.array([[0.6, -0.2], [0.0, 0.0]])
    return prefs, np.zeros((1, 2, 2)), np.ones((1, 2, 2)), np.zeros((1, 2)), np.full((1, 2), np.nan), np.empty(2)


def test_one_label_into_advise_online_and_bayes():
    prefs, labels, beta, agree, trust, row = _tables()
    # advise_online, +1 on (0, 0): e = 0.4 agrees -> agree = (1, 0), C = 2/3, log odds log 2;
    # D(0, 0) = 1 -> P(. | 0) = (2, 1) / 3, the trust map 2/3
    assert K.absorb_label(K.ADVICE_ADVISE_ONLINE, prefs, labels, beta, agree, trust, 0, 0, 0, 1, 0.8, row) == 1
    np.testing.assert_array_equal(agree[0], [1.0, 0.0])
    assert labels[0, 0, 0] == 1.0 and trust[0, 0] == pytest.approx(2 / 3, abs=1e-15)
    # advise with C = 0.8: D(0, .) = (0, -1) -> P(. | 0) proportional to (1, 1/4): max 0.8
    prefs, labels, beta, agree, trust, row = _tables()
    K.absorb_label(K.ADVICE_ADVISE, prefs, labels, beta, agree, trust, 0, 0, 1, -1, 0.8, row)
    assert trust[0, 0] == pytest.approx(0.8, abs=1e-15) and (agree == 0).all()
    # bayes, -1 on (0, 0): e = 0.4 disagrees -> Beta(1, 2), trust 1/3; a label at state 1 (no evidence): nothing
    prefs, labels, beta, agree, trust, row = _tables()
    assert K.absorb_label(K.ADVICE_BAYES, prefs, labels, beta, agree, trust, 0, 0, 0, -1, 0.8, row) == 1
    assert trust[0, 0] == pytest.approx(1 / 3, abs=1e-15)
    assert K.absorb_label(K.ADVICE_BAYES, prefs, labels, beta, agree, trust, 0, 1, 0, 1, 0.8, row) == 0
    assert math.isnan(trust[0, 1]) and (labels == 0).all()
    # tirl and coach keep no labels
    for advice in (K.ADVICE_TIRL, K.ADVICE_COACH):
        assert K.absorb_label(advice, prefs, labels, beta, agree, trust, 0, 0, 0, 1, 0.8, row) == 0


def test_bayes_in_the_kernel_never_follows_where_the_oracle_says_wrong():
    cfg = small("exp3", ["agent.advice=bayes", "reading.trust=oracle", "train.episodes=4"], sparsity=1.0)
    _, sink = run_memory(cfg)
    steps = sink.steps
    followed_in_zone = (steps["chooser"] == 0) & steps["in_zone_t0"]
    assert steps["in_zone_t0"].any() and not followed_in_zone.any()
    # outside the zone the oracle's 1 lets every instruction through: all followed (no ifr coin for bayes)
    outside = (steps["instruction_t0"] >= 0) & ~steps["in_zone_t0"]
    assert (steps["chooser"][outside] == 0).all()


def test_bayes_threshold_follows_only_at_posterior_mean_at_least_tthr():
    cfg = small("exp3", ["agent.advice=bayes_threshold", "train.episodes=6"], sparsity=1.0)
    _, sink = run_memory(cfg)
    steps = sink.steps
    followed = steps["chooser"] == 0
    assert followed.any() and (steps["trust_t0"][followed] >= cfg.agent.trust_threshold).all()
    assert (steps["trust_t0"] > 0).all() and (steps["trust_t0"] < 1).all()     # posterior means


# ----------------------------------------------------------------------------- COACH (MacGlashan et al. 2017)


def test_coach_feedback_is_the_actors_advantage():
    prefs, pi = np.zeros((2, 2)), np.full((2, 2), 0.5)
    # p(0, 1) += 6 * -1 = -6; pi(0) = softmax((0, -6) / 2.5) = (1, e^-2.4) / (1 + e^-2.4)
    K.coach_update(prefs, pi, 0, 1, -1, 6.0, 2.5)
    e = math.exp(-2.4)
    np.testing.assert_allclose(prefs, [[0.0, -6.0], [0.0, 0.0]], atol=0)
    np.testing.assert_allclose(pi[0], [1 / (1 + e), e / (1 + e)], atol=1e-15)
    np.testing.assert_array_equal(pi[1], [0.5, 0.5])


SILENT = "teachers=[{sparsity=1.0, schedule=[{start_episode=0, behaviour='silent'}]}]"


def test_coach_with_zero_feedback_is_the_plain_actor_critic_bitwise():
    plain_result, plain = run_memory(small(sets=["train.episodes=3"], seed=2))
    coach_result, coach = run_memory(small(sets=[SILENT, "agent.advice=coach", "train.episodes=3"], seed=2))
    assert coach_result.total_steps == plain_result.total_steps > 0
    for name, _, _ in STEP_COLUMNS:
        assert coach.steps[name].tobytes() == plain.steps[name].tobytes(), name
    for mine, theirs in zip(coach.episodes, plain.episodes):
        assert mine.v.tobytes() == theirs.v.tobytes() and mine.policy.tobytes() == theirs.policy.tobytes()
    assert np.isnan(coach.steps["trust_t0"]).all() and np.isnan(coach.episodes[-1].trust).all()   # no trust
    assert coach_result.status == "fixed_episodes"                  # a NaN trust is no divergence


def test_coach_ignores_instructions_and_learns_from_feedback():
    cfg = small("exp3", ["agent.advice=coach", "train.episodes=3"], sparsity=1.0)
    _, sink = run_memory(cfg)
    assert (sink.steps["chooser"] == ACTOR).all() and (sink.steps["instruction_t0"] >= 0).any()
    assert (sink.steps["trust_updates_t0"] == 0).all()


# ----------------------------------------------------------------------------- config and the kernel's slots


def test_every_advice_model_runs_and_keeps_its_documented_trust_map():
    assert set(ADVICE_TRUST_MAP) == set(ADVICE_MODELS) == set(K.ADVICE_CODES) and ADVICE_MODELS[0] == "tirl"
    for advice in ADVICE_MODELS:
        cfg = small("exp3", [f"agent.advice={advice}", "train.episodes=3"], sparsity=0.6)
        eng = Engine.build(cfg)
        assert eng.arrays["opts"][K.OPT_ADVICE] == K.ADVICE_CODES[advice]
        assert eng.arrays["hp"][K.HP_ADVICE_C] == 0.8
        result, sink = run_memory(cfg)
        assert result.status == "fixed_episodes", advice
        trust = sink.episodes[-1].trust
        if ADVICE_TRUST_MAP[advice] is None:
            assert np.isnan(trust).all()
        else:
            assert ((trust >= 0) & (trust <= 1)).all(), advice


def test_advice_fields_are_validated_and_left_out_of_old_run_ids():
    with pytest.raises(ConfigError, match="agent.advice='advice' is not one of tirl, advise"):
        load_config("exp3", sets=["agent.advice=advice"])
    with pytest.raises(ConfigError, match="agent.advice_c=0.0 out of range: must be > 0"):
        load_config("exp3", sets=["agent.advice_c=0"])
    from tirl_core.engine.runner import run_id_for
    assert run_id_for(load_config("exp3", sets=["agent.advice=tirl"])) == run_id_for(load_config("exp3"))
    assert run_id_for(load_config("exp3", sets=["agent.advice=advise"])) != run_id_for(load_config("exp3"))
