"""Teacher error models, measured from real kernel runs (runner.run + MemorySink): each model's rates
against a binomial (or Poisson-binomial) bound, each model's p = 0 / beta = inf limit bitwise equal to
the expert, channel-specific errors, Q* by value iteration, the true correctness the oracle uses and
the run store keeps, and the config rules of the error table."""

from __future__ import annotations

import numpy as np
import pytest
import dataclasses

from core_support import (binomial_message, maze_env, run_digest, run_memory, steps_bytes, summary_bytes,
                          within_bernoulli_sum, within_binomial)

from tirl_core.spec.config import MazeConfig, load_config
from tirl_core.spec.text import ConfigError
from tirl_core.teachers.error_models import MODELS, boltzmann_tables, worst_actions
from tirl_core.env.maze import Maze
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.tabular import q_values
from tirl_core.spec.records import error_label

MAZE_11 = ["maze.size=11", "maze.loops=0.2", "maze.seed=1"]
ZONE = "zones=[{kind='square', row=2, col=2, edge=6}]"
# ifr 0: the agent never follows, so its visits do not depend on the teacher (long episodes, many
# steps); sparsity 1: every step carries an instruction and a feedback.
WANDER = ["agent.ifr=0.0", "reading.trust=off", "train.episodes=10", "train.step_cut_factor=4"]


def model_run(error: str, sets=(), seed: int = 0, zones: str = ZONE, sparsity: float = 1.0, schedule: str = ""):
    teacher = f"{{sparsity={sparsity}, {zones}, error={{{error}}}{', ' + schedule if schedule else ''}}}"
    cfg = load_config(sets=MAZE_11 + [f"teachers=[{teacher}]", *WANDER, *sets], seed=seed)
    result, sink = run_memory(cfg)
    steps = sink.steps
    opt = sink.meta.env.maze.optimal_actions()
    s, a = steps["state"].astype(int), steps["action"].astype(int)
    instr, fb = steps["instruction_t0"].astype(int), steps["feedback_t0"].astype(int)
    given = instr >= 0
    view = {"s": s, "a": a, "instr": instr, "fb": fb, "given": given, "fed": fb != 0,
            "in_zone": steps["in_zone_t0"], "episode": steps["episode"], "step": steps["step"],
            "instr_opt": np.where(given, opt[s, np.maximum(instr, 0)], False), "played_opt": opt[s, a],
            "right_fb": np.where(opt[s, a], 1, -1)}
    return result, sink, view


def expect_rate(count: int, n: int, p: float, what: str) -> None:
    assert n > 300, f"{what}: only {n} signals"
    if p in (0.0, 1.0):
        assert count == n * p, f"{what}: {count}/{n}, expected exactly p={p}"
    else:
        assert within_binomial(count, n, p), f"{what}: {binomial_message(count, n, p)}"


# ----------------------------------------------------------------------------- rates

@pytest.mark.parametrize("p_in, p_out", [(0.7, 0.2), (1.0, 0.0), (0.3, 0.9)])
def test_regional_rates_inside_and_outside(p_in, p_out):
    _, _, v = model_run(f"model='regional', p_in={p_in}, p_out={p_out}")
    for where, mask, p in (("inside", v["in_zone"], p_in), ("outside", ~v["in_zone"], p_out)):
        sig = v["given"] & mask
        expect_rate(int((~v["instr_opt"][sig]).sum()), int(sig.sum()), p, f"wrong instructions {where}")
        fed = v["fed"] & mask
        expect_rate(int((v["fb"][fed] != v["right_fb"][fed]).sum()), int(fed.sum()), p, f"wrong feedback {where}")


@pytest.mark.parametrize("eps", [0.1, 0.4])
@pytest.mark.parametrize("wrong", ["fixed", "random"])
def test_mistake_rates_everywhere(eps, wrong):
    _, _, v = model_run(f"model='mistake', eps={eps}", [f"reading.wrong_instruction={wrong}"])
    expect_rate(int((~v["instr_opt"][v["given"]]).sum()), int(v["given"].sum()), eps, "wrong instructions")
    fed = v["fed"]
    expect_rate(int((v["fb"][fed] != v["right_fb"][fed]).sum()), int(fed.sum()), eps, "wrong feedback")
    # Not confined to the zone: inside and outside both get errors.
    assert (~v["instr_opt"][v["given"] & v["in_zone"]]).any() and (~v["instr_opt"][v["given"] & ~v["in_zone"]]).any()


def test_mistake_scoped_to_zones_is_right_outside():
    _, _, v = model_run("model='mistake', eps=0.5, scope='zones'")
    out = v["given"] & ~v["in_zone"]
    assert v["instr_opt"][out].all() and (v["fb"][v["fed"] & ~v["in_zone"]] == v["right_fb"][v["fed"] & ~v["in_zone"]]).all()
    sig = v["given"] & v["in_zone"]
    expect_rate(int((~v["instr_opt"][sig]).sum()), int(sig.sum()), 0.5, "wrong instructions inside")


@pytest.mark.parametrize("beta", [0.0, 1.0, 3.0])
def test_boltzmann_instruction_and_feedback_rates(beta):
    _, sink, v = model_run(f"model='boltzmann', beta={beta}")
    env = sink.meta.env
    probs, fb_pos, correct = boltzmann_tables(env.optimal_q(), env.opt, beta)
    s, a = v["s"], v["a"]
    g = v["given"]
    # P(instruction optimal | s) = correct[s]; per action, P(instruction == b | s) = probs[s, b].
    assert within_bernoulli_sum(int(v["instr_opt"][g].sum()), correct[s[g]]), "optimal instructions"
    for b in range(4):
        assert within_bernoulli_sum(int((v["instr"][g] == b).sum()), probs[s[g], b]), f"instructions = {b}"
    fed = v["fed"]
    assert within_bernoulli_sum(int((v["fb"][fed] == 1).sum()), fb_pos[s[fed], a[fed]]), "positive feedback"
    if beta == 0.0:   # a coin flip: P(+1) = 1/2 for every played action (the goal is never a start state)
        assert np.allclose(fb_pos[s[fed], a[fed]], 0.5) and np.allclose(probs[s], 0.25)


def test_drift_rates_follow_the_episode():
    start, end, episodes = 0.0, 0.8, 8
    _, _, v = model_run(f"model='drift', start={start}, end={end}, episodes={episodes}")
    level = start + (end - start) * np.minimum(v["episode"] / episodes, 1.0)
    g, fed = v["given"], v["fed"]
    assert within_bernoulli_sum(int((~v["instr_opt"][g]).sum()), level[g]), "wrong instructions"
    assert within_bernoulli_sum(int((v["fb"][fed] != v["right_fb"][fed]).sum()), level[fed]), "wrong feedback"
    assert not (~v["instr_opt"][g & (v["episode"] == 0)]).any()       # start = 0: episode 0 is an expert's
    early, late = g & (v["episode"] < 3), g & (v["episode"] >= 7)
    assert (~v["instr_opt"][late]).mean() > (~v["instr_opt"][early]).mean() + 0.3


@pytest.mark.parametrize("action, p", [(3, 0.6), (1, 0.3)])
def test_biased_prefers_its_action(action, p):
    _, sink, v = model_run(f"model='biased', action={action}, p={p}")
    opt = sink.meta.env.maze.optimal_actions()
    s, g = v["s"], v["given"]
    n_opt = opt.sum(axis=1)
    # With probability p the preferred action, else the expert's uniform optimal pick.
    expected = p + (1 - p) * opt[s, action] / np.maximum(n_opt[s], 1)
    assert within_bernoulli_sum(int((v["instr"][g] == action).sum()), expected[g]), "preferred instructions"
    # Feedback: the preferred action, where it is not optimal, is approved with probability p.
    fed = v["fed"]
    lure = fed & (v["a"] == action) & ~v["played_opt"]
    expect_rate(int((v["fb"][lure] == 1).sum()), int(lure.sum()), p, "approved preferred action")
    other = fed & (v["a"] != action)
    np.testing.assert_array_equal(v["fb"][other], v["right_fb"][other])


def test_adversarial_gives_the_worst_action_and_inverted_feedback():
    _, sink, v = model_run("model='adversarial', scope='zones'")
    maze = sink.meta.env.maze
    worst = worst_actions(sink.meta.env.optimal_q())
    inside, outside = v["given"] & v["in_zone"], v["given"] & ~v["in_zone"]
    np.testing.assert_array_equal(v["instr"][inside], worst[v["s"][inside]])
    assert v["instr_opt"][outside].all() and inside.sum() > 200
    # The worst action moves away from the goal (or bumps) and is never optimal.
    dist = maze.distance.ravel()
    nxt = maze.transitions()
    s_in = v["s"][inside]
    assert (dist[nxt[s_in, worst[s_in]]] >= dist[s_in]).all()
    fed_in, fed_out = v["fed"] & v["in_zone"], v["fed"] & ~v["in_zone"]
    np.testing.assert_array_equal(v["fb"][fed_in], -v["right_fb"][fed_in])
    np.testing.assert_array_equal(v["fb"][fed_out], v["right_fb"][fed_out])


@pytest.mark.parametrize("delay", [1, 4])
def test_delayed_feedback_judges_the_earlier_action(delay):
    _, sink, v = model_run(f"model='delayed', delay={delay}", sparsity=0.7)
    opt = sink.meta.env.maze.optimal_actions()
    s, a, step, fb = v["s"], v["a"], v["step"], v["fb"]
    assert v["instr_opt"][v["given"]].all()              # instructions unchanged
    assert not v["fed"][step < delay].any()              # nothing to judge yet
    late = step >= delay
    idx = np.flatnonzero(late & v["fed"])
    np.testing.assert_array_equal(fb[idx], np.where(opt[s[idx - delay], a[idx - delay]], 1, -1))
    expect_rate(int(v["fed"][late].sum()), int(late.sum()), 0.7, "feedback rate after the delay")
    assert (fb[idx] != v["right_fb"][idx]).any()         # it does differ from judging the current action


@pytest.mark.parametrize("channels", ["feedback", "instructions"])
def test_channel_specific_errors(channels):
    _, _, v = model_run(f"model='zone', channels='{channels}'")
    zin, g, fed = v["in_zone"], v["given"], v["fed"]
    wrong_instr = ~v["instr_opt"][g & zin]
    wrong_fb = v["fb"][fed & zin] != v["right_fb"][fed & zin]
    if channels == "feedback":     # right instructions, wrong feedback
        assert not wrong_instr.any() and wrong_fb.all()
    else:                          # wrong instructions, right feedback
        assert wrong_instr.all() and not wrong_fb.any()
    assert v["instr_opt"][g & ~zin].all()
    assert (v["fb"][fed & ~zin] == v["right_fb"][fed & ~zin]).all()


# ----------------------------------------------------------------------------- limits: the expert, bitwise

EXPERT_SCHEDULE = "schedule=[{start_episode=0, behaviour='expert'}]"


def records_bytes(sink, result) -> bytes:
    """Every step and episode record and the result, bit for bit, minus the schedule's behaviour
    name (an erroneous-phase teacher and an expert one differ there by construction)."""
    episodes = [summary_bytes(dataclasses.replace(e, behaviour=None)) for e in sink.episodes]
    return b"|".join([steps_bytes(sink.steps), *episodes, f"{result.status}:{result.total_steps}".encode()])
LIMITS = {
    "regional": "model='regional', p_in=0.0, p_out=0.0",
    "mistake": "model='mistake', eps=0.0",
    "boltzmann": "model='boltzmann', beta=1e4",
    "drift": "model='drift', start=0.0, end=0.0",
    "biased": "model='biased', p=0.0",
    "delayed": "model='delayed', delay=0",
    "adversarial (scope zones, no zone)": "model='adversarial', scope='zones'",
}


@pytest.mark.parametrize("case", sorted(LIMITS))
@pytest.mark.parametrize("seed", [0, 5])
def test_limit_is_the_expert_bitwise(case, seed):
    # trust model and ifr 0.6: the signals steer learning, so any difference in a draw shows.
    sets = ["agent.ifr=0.6", "reading.trust=model"]
    zones = "zones=[]" if "no zone" in case else ZONE
    result, sink, _ = model_run(LIMITS[case], sets, seed=seed, zones=zones, sparsity=0.6)
    expert_result, expert, _ = model_run("model='zone'", sets, seed=seed, zones=zones, sparsity=0.6,
                                         schedule=EXPERT_SCHEDULE)
    assert result.total_steps > 300
    assert records_bytes(sink, result) == records_bytes(expert, expert_result)


def test_zone_is_regional_one_zero_bitwise():
    sets = ["agent.ifr=0.6", "reading.trust=model"]
    a = model_run("model='zone'", sets, sparsity=0.6)
    b = model_run("model='regional', p_in=1.0, p_out=0.0", sets, sparsity=0.6)
    assert run_digest(a[1], a[0]) == run_digest(b[1], b[0])


def test_a_stochastic_model_is_not_the_expert():
    sets = ["agent.ifr=0.6", "reading.trust=model"]
    a = model_run("model='mistake', eps=0.05", sets, sparsity=0.6)
    b = model_run("model='zone'", sets, sparsity=0.6, schedule=EXPERT_SCHEDULE)
    assert records_bytes(a[1], a[0]) != records_bytes(b[1], b[0])


# ----------------------------------------------------------------------------- Q*, correctness, oracle

def test_value_iteration_gives_the_shortest_paths():
    maze = build_maze(MazeConfig(size=15, loops=0.2, seed=3))
    q = maze_env(maze).optimal_q()
    dist = maze.distance.ravel()
    free = dist >= 0
    np.testing.assert_array_equal(q.max(axis=1)[free & (dist > 0)], -dist[free & (dist > 0)])
    opt = maze.optimal_actions()
    best = q == q.max(axis=1, keepdims=True)
    np.testing.assert_array_equal(best[free & (dist > 0)], opt[free & (dist > 0)])


def test_q_star_in_steps_by_hand_on_a_maze_with_a_wall_cell_and_a_closed_pocket():
    # 3x3, goal (0, 2); (2, 1) is a wall cell (no one moves in, it moves out), (2, 2) a free cell
    # closed off by the wall under (1, 2) and the wall cell: it reaches no goal, its row is 0, and the
    # wall cell's move into it has Q* -inf. Elsewhere Q*(s, a) = -(1 + distance after the move); the
    # goal's row is 0. Actions: up, right, down, left. The maze's Q* is the general value iteration
    # (tabular.q_values) undiscounted at -1 per move.
    walls = np.zeros((3, 3), dtype=bool)
    walls[2, 1] = True
    south = np.zeros((3, 3), dtype=bool)
    south[1, 2] = True
    q = maze_env(Maze(walls, (0, 0), (0, 2), south=south)).optimal_q()
    inf = np.inf
    expected = [[-3, -2, -4, -3], [-2, -1, -3, -3], [0, 0, 0, 0],
                [-3, -3, -5, -4], [-2, -2, -3, -4], [-1, -2, -2, -3],
                [-4, -5, -5, -5], [-3, -inf, -4, -5], [0, 0, 0, 0]]
    np.testing.assert_array_equal(q, np.array(expected, dtype=float))


def test_q_values_discounted_by_hand():
    # A two-state chain: s0 -a0-> s1 (reward 0), s0 -a1-> end (reward 1); s1 -a0/a1-> end (reward 2).
    # gamma 0.5: Q(s1, .) = 2; Q(s0, a0) = 0 + 0.5 * 2 = 1, Q(s0, a1) = 1. A third, padded outcome of
    # probability 0 never counts.
    nxt = np.array([[[1, 1], [0, 0]], [[1, 1], [1, 1]]], dtype=np.int32)
    prob = np.array([[[1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [0.5, 0.5]]])
    rew = np.array([[[0.0, 9.0], [1.0, 9.0]], [[2.0, 9.0], [2.0, 2.0]]])
    term = np.array([[[False, False], [True, False]], [[True, False], [True, True]]])
    np.testing.assert_array_equal(q_values(nxt, prob, rew, term, gamma=0.5), [[1.0, 1.0], [2.0, 2.0]])


def test_boltzmann_limits_of_the_tables():
    maze = build_maze(MazeConfig(size=11, loops=0.2, seed=1))
    q, opt = maze_env(maze).optimal_q(), maze.optimal_actions()
    probs, fb_pos, correct = boltzmann_tables(q, opt, 1e4)
    live = maze.distance.ravel() > 0
    np.testing.assert_array_equal(fb_pos[live], opt[live].astype(float))       # exactly 0 or 1
    np.testing.assert_array_equal(correct[live], 1.0)
    np.testing.assert_allclose(probs[live], opt[live] / opt[live].sum(axis=1, keepdims=True))
    probs, fb_pos, correct = boltzmann_tables(q, opt, 0.0)
    np.testing.assert_allclose(probs, 0.25)
    np.testing.assert_allclose(correct[live], opt[live].sum(axis=1) / 4)


@pytest.mark.parametrize("error, expected", [
    ("model='mistake', eps=0.3", "uniform 0.7"),
    ("model='zone'", "zone"),
    ("model='boltzmann', beta=1.0", "boltzmann"),
    ("model='biased', action=0, p=0.4", "biased"),
    ("model='zone', channels='feedback'", "ones"),
])
def test_oracle_trust_is_the_stored_correctness(error, expected):
    _, sink, v = model_run(error, ["reading.trust=oracle", "train.episodes=4"])
    tt = sink.meta.teachers
    correct = tt.error_arrays(0)[2][0]
    maze = sink.meta.env.maze
    zone = tt.zone[0]
    wanted = {"uniform 0.7": np.full(maze.n_states, 0.7), "zone": np.where(zone, 0.0, 1.0),
              "ones": np.ones(maze.n_states),
              "boltzmann": boltzmann_tables(sink.meta.env.optimal_q(), maze.optimal_actions(), 1.0)[2],
              "biased": np.where(maze.optimal_actions()[:, 0], 1.0, 0.6)}[expected]
    live = maze.distance.ravel() > 0
    np.testing.assert_allclose(correct[live], wanted[live])
    # The kernel's oracle used exactly this table (as float32 in the record).
    np.testing.assert_array_equal(sink.steps["trust_t0"], correct[v["s"]].astype(np.float32))
    segments = tt.correctness_segments(0, horizon=10)
    assert len(segments) == 1 and segments[0][0] == 0 and np.array_equal(segments[0][1], correct)


def test_correctness_segments_follow_schedule_and_drift():
    cfg = load_config(sets=MAZE_11 + [f"teachers=[{{sparsity=0.5, {ZONE}, error={{model='drift', start=0.0, "
                                      "end=0.4, episodes=4}, schedule=[{start_episode=0, behaviour='expert'}, "
                                      "{start_episode=2, behaviour='erroneous'}]}]"])
    from tirl_core.engine.runner import Engine
    tt = Engine.build(cfg).teachers
    segs = tt.correctness_segments(0, horizon=100)
    starts = [e for e, _ in segs]
    assert starts == [0, 2, 3, 4]                               # expert, then drift at 0.2, 0.3, 0.4
    np.testing.assert_allclose([m.mean() for _, m in segs], [1.0, 0.8, 0.7, 0.6])


# ----------------------------------------------------------------------------- config

def test_every_model_is_described_and_labelled():
    from tirl_core.spec.error_config import ERROR_MODELS
    assert set(MODELS) == set(ERROR_MODELS)
    assert error_label({"model": "mistake", "eps": 0.2}) == "mistake(eps=0.2)"
    assert error_label({"model": "biased", "action": 3, "p": 0.5}) == "biased(action=left, p=0.5)"
    assert error_label({"model": "boltzmann", "beta": 2.0, "scope": "zones"}) == "boltzmann(beta=2)@zones"
    assert error_label({"model": "zone", "channels": "feedback"}) == "zone/feedback"
    assert error_label(None) == "zone"


def test_error_set_from_the_command_line_syntax(tmp_path):
    cfg = load_config("exp3", sets=["teachers.0.error.model=mistake", "teachers.0.error.eps=0.25"])
    assert cfg.teachers[0].error.model == "mistake" and cfg.teachers[0].error.eps == 0.25
    cfg = load_config("exp4", sets=["teachers.1.error={model='boltzmann', beta=2.0}"])
    assert cfg.teachers[1].error.beta == 2.0 and cfg.teachers[0].error.model == "zone"
    toml = tmp_path / "tired.toml"
    toml.write_text('[[teachers]]\nsparsity = 0.6\n\n[teachers.error]\nmodel = "drift"\nend = 0.4\nepisodes = 80\n')
    cfg = load_config(config_file=str(toml))
    assert (cfg.teachers[0].error.model, cfg.teachers[0].error.end, cfg.teachers[0].error.episodes) == ("drift", 0.4, 80)


@pytest.mark.parametrize("sets, words", [
    (["teachers.0.error.model=mistake", "teachers.0.error.beta=2.0"], "beta=2.0 applies to model boltzmann, not 'mistake'"),
    (["teachers.0.error.eps=0.3"], "eps=0.3 applies to model mistake, not 'zone'"),
    (["teachers.0.error.model=typo"], "is not one of"),
    (["teachers.0.error.eps=1.5", "teachers.0.error.model=mistake"], "out of range"),
    (["teachers.0.error.scope=zones"], "applies to model"),
    (["teachers.0.error.nope=1"], "unknown config key"),
])
def test_bad_error_config_is_one_line(sets, words):
    with pytest.raises(ConfigError, match=words) as exc:
        load_config("exp3", sets=sets)
    assert "\n" not in str(exc.value) and "teachers.0.error" in str(exc.value)
