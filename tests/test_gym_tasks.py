"""TIRL on Gymnasium's tabular tasks (env.id = gym:<ID>): the environment tables from env.unwrapped.P,
the value-iteration expert, learning with an expert and with an erroneous teacher on FrozenLake 8x8
and CliffWalking, stochastic transitions, random starts (Taxi), and the one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from reference import assert_kernel_matches_reference
from tirl_core.spec.config import load_config, preset_names
from tirl_core.spec.text import ConfigError
from tirl_core.env.gym_tasks import for_env, tabular_env
from tirl_core.engine.runner import Engine, MemorySink, run

FROZEN_8X8 = {"map_name": "8x8", "is_slippery": False}
# CliffWalking's -1 per step and -100 at the cliff are ~100x the maze's returns: Table I's actor
# (alpha 6) locks onto bumping into a wall before it ever meets the goal; these settings learn.
CLIFF = ["env.reward_scale=0.01", "agent.alpha_actor=0.3"]
# Zones the agent cannot route around: the cells next to FrozenLake's goal, a band across the cliff walk.
FROZEN_ZONE = 'teachers.0.zones=[{kind="mask", cells=[[4,6],[4,7],[5,5],[5,7],[6,5],[6,7],[7,5],[7,6]]}]'
CLIFF_ZONE = 'teachers.0.zones=[{kind="mask", cells=[[0,5],[1,5],[2,5],[0,6],[1,6],[2,6]]}]'


def gym_config(env_id: str, preset: str, kwargs: dict | None = None, sets=(), sparsity=None, seed=0):
    cfg = load_config(preset, sets=[f'env.id="gym:{env_id}"', *sets], sparsity=sparsity, seed=seed)
    return for_env(cfg, kwargs=kwargs)


def run_memory(cfg) -> tuple:
    sink = MemorySink()
    return run(cfg, sink), sink


# ----------------------------------------------------------------------------- the model

def test_frozen_lake_tables_match_the_gymnasium_env_step_for_step():
    cfg = gym_config("FrozenLake-v1", "none", FROZEN_8X8)
    env, t = gymnasium.make("FrozenLake-v1", **FROZEN_8X8), tabular_env(cfg)
    assert (t.n_states, t.n_actions, t.shape, t.has_grid, t.stochastic) == (64, 4, (8, 8), True, False)
    assert t.cells == ["".join(c.decode() for c in row).replace("F", ".") for row in env.unwrapped.desc]
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    assert obs == t.starts[0] == 0
    for _ in range(500):
        a = int(rng.integers(4))
        s2, r, term, trunc, _ = env.step(a)
        assert (t.next_state[obs, a, 0], t.reward[obs, a, 0], t.terminal[obs, a, 0]) == (s2, r, term)
        obs = env.reset()[0] if term or trunc else s2
    # the expert: value iteration's greedy actions lead from the start into the goal
    assert t.goal_states.sum() == 1 and t.goal_states[63] and t.path[-1] == (7, 7)
    assert len(t.path) - 1 == 14   # the shortest way round the holes


def test_cliff_walking_cliff_is_never_entered_and_the_path_hugs_the_edge():
    t = tabular_env(gym_config("CliffWalking-v1", "none"))
    assert t.shape == (4, 12) and t.cells[3] == "SXXXXXXXXXXG"
    assert t.walls[3, 1:11].all() and not t.walls[:3].any()        # the cliff: states the agent never acts in
    assert t.path == [(3, 0)] + [(2, c) for c in range(12)] + [(3, 11)]
    assert t.success_steps == 37 and t.cut_steps == 3700           # the paper's rule, on the 37 states it acts in


def test_taxi_has_no_grid_random_starts_and_six_actions():
    t = tabular_env(gym_config("Taxi-v4", "none"))
    assert (t.n_states, t.n_actions, t.shape, t.has_grid) == (500, 6, (1, 500), False)
    assert len(t.starts) == 300 and np.isclose(np.diff(np.concatenate(([0], t.start_cum))), 1 / 300).all()
    assert t.action_names[4:] == ("pickup", "dropoff")
    assert t.goal_states.sum() == 4          # the passenger dropped at each of the 4 destinations


# ----------------------------------------------------------------------------- the kernel on them

@pytest.mark.parametrize("env_id, kwargs", [("FrozenLake-v1", {"map_name": "4x4", "is_slippery": True}),
                                            ("Taxi-v4", {})])
def test_kernel_matches_the_python_reference_with_random_outcomes_and_starts(env_id, kwargs):
    cfg = gym_config(env_id, "exp1", kwargs, ["train.step_cut_factor=2"], sparsity=0.6, seed=3)
    eng = Engine.build(cfg)
    assert eng.env.stochastic or len(eng.env.starts) > 1
    assert_kernel_matches_reference(cfg, 12, ("v", "pi", "h", "trust", "ctx", "rng"))


def test_slippery_frozen_lake_outcomes_follow_the_model():
    cfg = gym_config("FrozenLake-v1", "none", {"map_name": "4x4", "is_slippery": True},
                     ["train.episodes=300", "train.max_episodes=300"])
    _, sink = run_memory(cfg)
    st = sink.steps
    s, a, s2 = st["state"], st["action"], st["next_state"]
    P = gymnasium.make("FrozenLake-v1", map_name="4x4", is_slippery=True).unwrapped.P
    # state 5 is a hole; take the busiest (state, action) and compare outcome frequencies with P
    pairs, counts = np.unique(s.astype(np.int64) * 4 + a, return_counts=True)
    busiest = pairs[np.argsort(counts)[-3:]]
    for pair in busiest:
        ss, aa = divmod(int(pair), 4)
        mask = (s == ss) & (a == aa)
        n = int(mask.sum())
        expected: dict[int, float] = {}
        for p, nxt, _, _ in P[ss][aa]:
            expected[nxt] = expected.get(nxt, 0.0) + p
        for nxt, p in expected.items():
            k = int((s2[mask] == nxt).sum())
            assert abs(k - n * p) <= 4.5 * np.sqrt(n * p * (1 - p)) + 1, (ss, aa, nxt, k, n, p)


# ----------------------------------------------------------------------------- learning

def _steps_to_converge(env_id, kwargs, sets, sparsity, seeds):
    out = []
    for seed in seeds:
        preset = "none" if sparsity is None else "exp1"
        result, _ = run_memory(gym_config(env_id, preset, kwargs, sets, sparsity=sparsity, seed=seed))
        out.append(result.total_steps)
    return np.array(out)


def test_an_expert_speeds_learning_on_frozen_lake_8x8():
    seeds = range(5)
    alone = _steps_to_converge("FrozenLake-v1", FROZEN_8X8, ["train.max_episodes=1500"], None, seeds)
    taught = _steps_to_converge("FrozenLake-v1", FROZEN_8X8, ["train.max_episodes=1500"], 0.6, seeds)
    assert np.median(taught) * 2 < np.median(alone), (taught, alone)
    assert (taught < alone).sum() >= 4, (taught, alone)


def test_an_expert_speeds_learning_on_cliff_walking():
    """Early episodes: the expert walks the agent to the goal while it alone bumps around (or stays
    trapped, as seed 0 does without a teacher)."""
    def first_episodes(sparsity):
        out = []
        for seed in range(6):
            preset = "none" if sparsity is None else "exp1"
            cfg = gym_config("CliffWalking-v1", preset, None, CLIFF + ["train.max_episodes=10", "train.episodes=10"],
                             sparsity=sparsity, seed=seed)
            out.append(run_memory(cfg)[0].total_steps)
        return np.array(out)
    alone, taught = first_episodes(None), first_episodes(0.6)
    assert np.median(taught) < 0.8 * np.median(alone), (taught, alone)
    assert (taught < alone).sum() >= 5, (taught, alone)


def _trust_in_and_out(env_id, kwargs, sets, seeds):
    """Per seed: the trust the agent had in the teacher at the steps it took inside / outside the
    teacher's zone during the last 50 episodes (what decides whether it follows)."""
    inside, outside = [], []
    for seed in seeds:
        cfg = gym_config(env_id, "exp3", kwargs, sets + ["train.episodes=300", "train.max_episodes=300"],
                         sparsity=0.6, seed=seed)
        result, sink = run_memory(cfg)
        st = sink.steps
        late = st["episode"] >= result.episodes - 50
        zone = st["in_zone_t0"]
        assert (late & zone).sum() > 20, "the agent must still cross the zone"
        inside.append(float(st["trust_t0"][late & zone].mean()))
        outside.append(float(st["trust_t0"][late & ~zone].mean()))
    return np.array(inside), np.array(outside)


def test_trust_falls_below_the_threshold_in_the_erroneous_zone_on_frozen_lake_8x8():
    tthr = load_config("exp3").agent.trust_threshold
    inside, outside = _trust_in_and_out("FrozenLake-v1", FROZEN_8X8, [FROZEN_ZONE], range(4))
    assert inside.mean() < tthr < outside.mean(), (inside, outside)
    assert (inside < outside).all(), (inside, outside)


def test_trust_falls_below_the_threshold_in_the_erroneous_zone_on_cliff_walking():
    tthr = load_config("exp3").agent.trust_threshold
    inside, outside = _trust_in_and_out("CliffWalking-v1", None, CLIFF + [CLIFF_ZONE], range(1, 4))
    assert inside.mean() < tthr < outside.mean(), (inside, outside)
    assert (inside < tthr).all(), (inside, outside)
