"""Simulated teachers, measured from real kernel runs (runner.run + MemorySink): sparsity rates,
erroneous zones (wrong instructions, flipped feedback), both wrong-instruction readings, behaviour
schedules, zone geometry and zone validation."""

from __future__ import annotations

import numpy as np
import pytest
from core_support import RATE_SEEDS, binomial_message, maze_env, run_memory, within_binomial

from tirl_core.spec.config import MazeConfig, ZoneConfig, load_config
from tirl_core.spec.text import ConfigError
from tirl_core.env.maze import Maze
from tirl_core.env.maze_generators import build_maze
from tirl_core.engine.runner import Engine
from tirl_core.teachers.behaviours import build_teachers, fixed_wrong_actions
from tirl_core.teachers.zones import zone_mask

MAZE_11 = ["maze.size=11", "maze.loops=0.2", "maze.seed=1"]


def teacher_cfg(teacher: str, sets=(), seed: int = 0):
    """One teacher given as an inline TOML table, on the 11x11 maze."""
    return load_config(sets=MAZE_11 + [f"teachers=[{teacher}]", *sets], seed=seed)


# ----------------------------------------------------------------------------- sparsity rates

RATE_CASES = [
    # (sparsity, instruction_sparsity, feedback_sparsity) -> expected (p_instruction, p_feedback)
    ((0.3, -1.0, -1.0), (0.3, 0.3)),
    ((0.6, -1.0, -1.0), (0.6, 0.6)),
    ((0.5, 0.2, 0.9), (0.2, 0.9)),
    ((0.5, 0.8, -1.0), (0.8, 0.5)),
    ((0.5, -1.0, 0.1), (0.5, 0.1)),
    ((0.0, -1.0, -1.0), (0.0, 0.0)),
    ((1.0, -1.0, -1.0), (1.0, 1.0)),
    ((0.7, 1.0, 0.0), (1.0, 0.0)),
]


@pytest.mark.parametrize("case, expected", RATE_CASES, ids=[str(c) for c, _ in RATE_CASES])
@pytest.mark.parametrize("seed", RATE_SEEDS)
def test_measured_rates_match_sparsity(case, expected, seed):
    sparsity, p_i, p_f = case
    # ifr 0: the agent never follows, so it wanders (long episodes, many steps to count).
    cfg = teacher_cfg(f"{{sparsity={sparsity}, instruction_sparsity={p_i}, feedback_sparsity={p_f}}}",
                      ["agent.ifr=0.0", "train.episodes=20", "train.step_cut_factor=4"], seed=seed)
    _, sink = run_memory(cfg)
    steps = sink.steps
    n = len(steps["state"])
    assert n > 1000                                # enough steps for the binomial bound to bite
    instructed = int((steps["instruction_t0"] >= 0).sum())
    fed = int((steps["feedback_t0"] != 0).sum())
    exp_i, exp_f = expected
    for count, p, what in ((instructed, exp_i, "instructions"), (fed, exp_f, "feedback")):
        if p in (0.0, 1.0):
            assert count == n * p, what
        else:
            assert within_binomial(count, n, p), f"{what}: {binomial_message(count, n, p)}"
    assert set(np.unique(steps["feedback_t0"])) <= {-1, 0, 1}
    assert set(np.unique(steps["instruction_t0"])) <= {-1, 0, 1, 2, 3}
    assert (steps["chooser"] == -1).all()          # ifr 0: never followed
    # The per-episode counters agree with the step records.
    assert sum(int(e.counters[0, 0]) for e in sink.episodes) == instructed
    assert sum(int(e.counters[0, 3] + e.counters[0, 4]) for e in sink.episodes) == fed


# ----------------------------------------------------------------------------- erroneous zones

ZONE_TEACHER = ("{sparsity=1.0, zones=[{kind='square', row=2, col=2, edge=6}]}")


def _zone_run(wrong: str, seed: int = 0):
    # trust off + ifr 0.5: half the steps follow the (possibly wrong) instruction, half the actor,
    # so inside the zone both optimal and non-optimal actions are played and judged.
    cfg = teacher_cfg(ZONE_TEACHER, [f"reading.wrong_instruction={wrong}", "reading.trust=off",
                                     "agent.ifr=0.5", "train.episodes=15", "train.step_cut_factor=3"],
                      seed=seed)
    _, sink = run_memory(cfg)
    maze = sink.meta.env.maze
    return sink.steps, maze.optimal_actions(), sink.meta.teachers


@pytest.mark.parametrize("wrong", ["fixed", "random"])
@pytest.mark.parametrize("seed", [0, 3])
def test_zone_instructions_never_optimal_and_feedback_flipped(wrong, seed):
    steps, opt, tt = _zone_run(wrong, seed)
    s, a = steps["state"].astype(int), steps["action"].astype(int)
    instr, fb, in_zone = steps["instruction_t0"].astype(int), steps["feedback_t0"], steps["in_zone_t0"]
    np.testing.assert_array_equal(in_zone, tt.zone[0, s])
    assert in_zone.sum() > 200 and (~in_zone).sum() > 200
    # sparsity 1: an instruction and a feedback at every step
    assert (instr >= 0).all() and (fb != 0).all()
    played_opt = opt[s, a]
    instr_opt = opt[s, instr]
    # Inside the zone: never an optimal instruction; feedback +1 exactly when the action is not optimal.
    assert not instr_opt[in_zone].any()
    np.testing.assert_array_equal(fb[in_zone] == 1, ~played_opt[in_zone])
    # Outside: always optimal and correct.
    assert instr_opt[~in_zone].all()
    np.testing.assert_array_equal(fb[~in_zone] == 1, played_opt[~in_zone])
    # Not vacuous: inside the zone both kinds of action were judged.
    assert played_opt[in_zone].sum() > 20 and (~played_opt[in_zone]).sum() > 20


def test_fixed_wrong_instruction_is_the_same_at_a_state():
    steps, _, tt = _zone_run("fixed")
    s, instr, in_zone = steps["state"], steps["instruction_t0"], steps["in_zone_t0"]
    states = np.unique(s[in_zone])
    assert len(states) >= 5
    for st in states:
        given = set(instr[(s == st)].tolist())
        assert given == {int(tt.wrong_action[0, st])}, f"state {st}: {given}"


def test_random_wrong_instruction_varies_at_a_state():
    steps, opt, _ = _zone_run("random")
    s, instr, in_zone = steps["state"], steps["instruction_t0"], steps["in_zone_t0"]
    varied = 0
    for st in np.unique(s[in_zone]):
        given = set(instr[s == st].tolist())
        n_wrong = int((~opt[st]).sum())
        visits = int((s == st).sum())
        assert len(given) <= n_wrong
        if visits >= 10 and n_wrong >= 2:
            # 10 visits all giving the same of >= 2 candidates: probability <= 2 * 0.5**9 per state;
            # require variation at most such states and at least one.
            varied += len(given) >= 2
    assert varied >= 3


def test_wrong_action_tables():
    maze = build_maze(MazeConfig(size=11, loops=0.2, seed=1))
    opt = maze.optimal_actions()
    wrong = fixed_wrong_actions(maze_env(maze), np.random.default_rng(0))
    free = ~maze.walls.ravel()
    free[maze.goal_state] = False
    assert not opt[np.arange(maze.n_states)[free], wrong[free]].any()
    # Seeded per (run seed, teacher): same seed -> same table, other teacher -> another table.
    cfg = load_config("exp4", sets=MAZE_11 + ["teachers.0.zones.0.edge=3", "teachers.1.zones.0.edge=3"])
    t1 = build_teachers(cfg.teachers, maze_env(maze), seed=5)
    t2 = build_teachers(cfg.teachers, maze_env(maze), seed=5)
    np.testing.assert_array_equal(t1.wrong_action, t2.wrong_action)
    assert not np.array_equal(t1.wrong_action[0], t1.wrong_action[1])



@pytest.mark.parametrize("seed", range(5))
def test_wrong_actions_draw_as_one_call_per_state(seed):
    # the table is one draw per state with a wrong action, in state order, among its non-optimal
    # actions in action order (what every stored run was made with); the generator is left where
    # those calls leave it, so what the teacher draws next is unchanged too
    env = maze_env(build_maze(MazeConfig(size=15, loops=0.3, seed=seed)))
    ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
    expected = np.full(env.n_states, -1, np.int8)
    for s in range(env.n_states):
        candidates = np.flatnonzero(~env.opt[s])
        if len(candidates):
            expected[s] = candidates[theirs.integers(len(candidates))]
    np.testing.assert_array_equal(fixed_wrong_actions(env, ours), expected)
    assert ours.integers(1 << 62) == theirs.integers(1 << 62)


# ----------------------------------------------------------------------------- schedules

SWAP = 3
SWAP_TEACHER = ("{sparsity=1.0, zones=[{kind='square', edge=4, path_fraction=0.3}], "
                f"schedule=[{{start_episode=0, behaviour='expert'}}, {{start_episode={SWAP}, behaviour='erroneous'}}]}}")


def test_schedule_switches_at_the_given_episode():
    cfg = teacher_cfg(SWAP_TEACHER, ["reading.trust=off", "agent.ifr=0.5", "train.episodes=7",
                                     "train.step_cut_factor=3"])
    _, sink = run_memory(cfg)
    steps = sink.steps
    opt = sink.meta.env.maze.optimal_actions()
    s, a = steps["state"].astype(int), steps["action"].astype(int)
    instr, fb, zone, ep = steps["instruction_t0"].astype(int), steps["feedback_t0"], steps["in_zone_t0"], steps["episode"]
    for e in range(7):
        here = (ep == e) & zone
        assert here.sum() > 0, f"episode {e} never entered the zone"
        instr_opt, played_opt = opt[s[here], instr[here]], opt[s[here], a[here]]
        if e < SWAP:     # expert phase: no erroneous signal in the zone
            assert instr_opt.all(), e
            np.testing.assert_array_equal(fb[here] == 1, played_opt)
        else:            # from the swap on: every in-zone signal is erroneous
            assert not instr_opt.any(), e
            np.testing.assert_array_equal(fb[here] == 1, ~played_opt)
    assert [x.behaviour for x in sink.episodes] == [["expert"]] * SWAP + [["erroneous"]] * (7 - SWAP)
    assert [int(x.phase[0]) for x in sink.episodes] == [0] * SWAP + [1] * (7 - SWAP)


def test_silent_phase_gives_no_signal():
    teacher = ("{sparsity=1.0, schedule=[{start_episode=0, behaviour='expert'}, "
               "{start_episode=2, behaviour='silent'}, {start_episode=4, behaviour='expert'}]}")
    cfg = teacher_cfg(teacher, ["train.episodes=5", "train.step_cut_factor=2"])
    _, sink = run_memory(cfg)
    st = sink.steps
    silent = (st["episode"] >= 2) & (st["episode"] < 4)
    assert silent.any() and (~silent).any()
    assert (st["instruction_t0"][silent] == -1).all() and (st["feedback_t0"][silent] == 0).all()
    assert (st["instruction_t0"][~silent] >= 0).all() and (st["feedback_t0"][~silent] != 0).all()
    assert (st["chooser"][silent] == -1).all()


def test_phase_index_lookup():
    cfg = teacher_cfg(SWAP_TEACHER)
    tt = Engine.build(cfg).teachers
    assert [tt.phase_index(0, e) for e in (0, 1, SWAP - 1, SWAP, SWAP + 100)] == [0, 0, 0, 1, 1]
    assert tt.behaviours(SWAP - 1).tolist() == [0] and tt.behaviours(SWAP).tolist() == [1]


# ----------------------------------------------------------------------------- zone geometry

def test_square_zone_placed_on_the_path():
    # Open 11x11: the optimal path goes right along row 0 to (0, 10), then down (ties: up, right, ...).
    # 21 cells; path_fraction 0.5 -> index 10 = (0, 10); an edge-3 square centred there, clipped into
    # the maze: rows 0-2, cols 8-10. path_fraction 0.75 -> index 15 = (5, 10) -> rows 4-6, cols 8-10.
    maze = maze_env(build_maze(MazeConfig(size=11, generator="open")))
    mask, geo = zone_mask(ZoneConfig(edge=3, path_fraction=0.5), maze)
    assert geo == {"kind": "square", "row": 0, "col": 8, "edge": 3}
    assert mask.sum() == 9 and mask[0:3, 8:11].all()
    _, geo = zone_mask(ZoneConfig(edge=3, path_fraction=0.75), maze)
    assert (geo["row"], geo["col"]) == (4, 8)
    _, geo = zone_mask(ZoneConfig(edge=4, path_fraction=0.0), maze)
    assert (geo["row"], geo["col"]) == (0, 0)
    # Explicit position.
    mask, geo = zone_mask(ZoneConfig(row=5, col=1, edge=2), maze)
    assert geo["row"] == 5 and geo["col"] == 1 and np.argwhere(mask).tolist() == [[5, 1], [5, 2], [6, 1], [6, 2]]


def test_diagonal_and_mask_zones():
    maze = maze_env(build_maze(MazeConfig(size=5, generator="open")))
    # width 3 around the main diagonal: col - row in {-1, 0, 1}: 5 + 4 + 4 = 13 cells
    mask, _ = zone_mask(ZoneConfig(kind="diagonal", width=3), maze)
    assert mask.sum() == 13 and mask[2, 1] and mask[2, 3] and not mask[2, 4]
    # width 2: col - row in {-1, 0}: 9 cells
    assert zone_mask(ZoneConfig(kind="diagonal", width=2), maze)[0].sum() == 9
    # width 1 shifted by 2: col - row = 2: (0,2) (1,3) (2,4)
    mask, _ = zone_mask(ZoneConfig(kind="diagonal", width=1, offset=2), maze)
    assert np.argwhere(mask).tolist() == [[0, 2], [1, 3], [2, 4]]
    mask, geo = zone_mask(ZoneConfig(kind="mask", cells=[[0, 1], [4, 3]]), maze)
    assert np.argwhere(mask).tolist() == [[0, 1], [4, 3]] and geo["cells"] == [[0, 1], [4, 3]]


def test_multiple_zones_union():
    teacher = "{sparsity=0.5, zones=[{kind='mask', cells=[[0, 0]]}, {kind='mask', cells=[[10, 10]]}]}"
    tt = Engine.build(teacher_cfg(teacher)).teachers
    assert np.flatnonzero(tt.zone[0]).tolist() == [0, 120]
    assert len(tt.geometries[0]) == 2


BAD_ZONES = {
    "square partly outside": ("{kind='square', row=9, col=0, edge=3}", "extends outside"),
    "square right of the maze": ("{kind='square', row=0, col=10, edge=2}", "extends outside"),
    "edge larger than maze": ("{kind='square', edge=12}", "larger than"),
    "mask only on walls": ("{kind='mask', cells=[[1, 1], [3, 3]]}", "only wall cells"),
    "mask cell outside": ("{kind='mask', cells=[[0, 0], [11, 0]]}", "outside"),
    "mask cell negative": ("{kind='mask', cells=[[-1, 0]]}", "outside"),
    "mask cell malformed": ("{kind='mask', cells=[[1]]}", r"\[row, col\]"),
    "mask cell not integers": ("{kind='mask', cells=[['a', 2]]}", r"\[row, col\]"),
    "diagonal off the grid": ("{kind='diagonal', width=1, offset=30}", "only wall cells"),
}


@pytest.mark.parametrize("case", sorted(BAD_ZONES))
def test_bad_zone_raises_config_error(case):
    zone, words = BAD_ZONES[case]
    # (1, 1) and (3, 3) are walls in every wall-cell dfs maze (odd, odd cells are never carved).
    sets = ["maze.model=cells"] if case == "mask only on walls" else []
    cfg = teacher_cfg(f"{{sparsity=0.5, zones=[{zone}]}}", sets=sets)
    with pytest.raises(ConfigError, match=words) as exc:
        Engine.build(cfg)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("teachers.0.zones.0")


def test_mask_zone_without_cells_rejected_by_validate():
    with pytest.raises(ConfigError, match="mask zone needs cells"):
        teacher_cfg("{sparsity=0.5, zones=[{kind='mask'}]}")


def test_dfs_odd_cells_are_walls():
    # The premise of the "mask only on walls" case above.
    maze = Maze(build_maze(MazeConfig(size=11, model="cells", loops=0.2, seed=1)).walls, (0, 0), (10, 10))
    assert maze.walls[1::2, 1::2].all()
