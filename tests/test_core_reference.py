"""The compiled kernel against the plain-Python reference step (tests/reference.py), step for step."""

import pytest

from tirl_core.spec.config import load_config
from reference import assert_kernel_matches_reference

SMALL = ["maze.size=12", "teachers.0.zones.0.edge=4"]
READINGS = {
    "default": [],
    "literal": ["reading.td_gate=abs", "reading.no_feedback=zero", "reading.wrong_instruction=random"],
    "s_prev-nogate": ["reading.trust_state=s_prev", "reading.td_gate=none"],
    "no-teacher": ["teachers=[]"],
}


@pytest.mark.parametrize("reading", sorted(READINGS))
@pytest.mark.parametrize("seed", [0, 5])
def test_kernel_matches_python_reference(reading, seed):
    cfg = load_config("exp3", sets=SMALL + READINGS[reading], sparsity=0.6, seed=seed)
    assert_kernel_matches_reference(cfg, 15, ("v", "prefs", "pi", "h", "h_dist", "trust", "rb_i", "ctx", "rng"))


def test_erroneous_teacher_gives_no_instruction_where_every_action_is_optimal():
    import numpy as np

    from tirl_core.engine import splitmix, teacher_signals
    from tirl_core.spec.config import MazeConfig
    from tirl_core.env.maze_generators import build_maze
    from tirl_core.teachers.behaviours import fixed_wrong_actions
    from core_support import maze_env

    maze = build_maze(MazeConfig(model="cells", seed=12))  # state 1358 of this maze has four optimal moves
    opt = maze.optimal_actions()
    all_optimal = np.flatnonzero(opt.all(axis=1))
    assert 1358 in all_optimal
    wrong = fixed_wrong_actions(maze_env(maze), np.random.default_rng(0))
    assert (wrong[all_optimal] == -1).all() and (wrong[~opt.all(axis=1)] >= 0).all()
    rng = np.zeros(1, dtype=np.uint64)
    splitmix.rng_seed(rng, 1)
    for mode in (teacher_signals.WRONG_FIXED, teacher_signals.WRONG_RANDOM):
        assert teacher_signals._teacher_action(rng, opt[1358], wrong[1358], True, mode, np.zeros((1, 1, 4)), 0, 0) == -1


def test_oracle_blocks_the_zone_even_with_a_zero_threshold():
    from tirl_core.engine.runner import MemorySink, run

    cfg = load_config("exp3", sets=SMALL + ["reading.trust=oracle", "agent.trust_threshold=0",
                                            "train.max_episodes=20"], sparsity=1.0, seed=0)
    sink = MemorySink()
    run(cfg, sink)
    steps = sink.steps
    assert steps["in_zone_t0"].any()
    assert not (steps["followed_t0"] & steps["in_zone_t0"]).any()
    assert (steps["followed_t0"] & ~steps["in_zone_t0"]).any()
