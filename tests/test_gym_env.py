"""tirl/Maze-v0: registered on import, Gymnasium's env checker, every generator and maze file, the
paper's rewards and termination, ansi/rgb_array drawings with thin walls, and the TeacherSignals
wrapper that hands any agent the simulated teachers' signals."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tirl_core  # noqa: F401  (registers tirl/Maze-v0)
from tirl_core.spec.config import MazeConfig, PhaseConfig, TeacherConfig, ZoneConfig, load_config
from tirl_core.spec.text import ConfigError
from tirl_core.engine.gym_env import MazeEnv, TeacherSignals
from tirl_core.engine.runner import MemorySink, run
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.tabular import TabularEnv
from tirl_core.env import maze_formats


def test_importing_tirl_core_registers_the_maze():
    assert "tirl/Maze-v0" in gymnasium.registry
    env = gymnasium.make("tirl/Maze-v0", size=7)
    assert isinstance(env.unwrapped, MazeEnv) and env.unwrapped.maze.size == 7


@pytest.mark.parametrize("kwargs", [dict(size=7), dict(size=9, observation="cell"), dict(size=6, model="cells")])
@pytest.mark.parametrize("render_mode", ["ansi", "rgb_array"])
def test_gymnasium_env_checker_passes(kwargs, render_mode):
    env = gymnasium.make("tirl/Maze-v0", render_mode=render_mode, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # a checker warning is a failure too
        check_env(env.unwrapped, skip_render_check=False)


def _maze_file(tmp_path):
    path = tmp_path / "m.txt"
    maze_formats.save(build_maze(MazeConfig(size=5, seed=3)), path)
    return str(path)


@pytest.mark.parametrize("kwargs", [
    dict(size=9, generator="dfs", loops=0.2, maze_seed=4), dict(size=9, generator="walls", model="cells"),
    dict(size=6, generator="open"), dict(generator="file", file=None), dict(preset="exp1")])
def test_make_builds_every_generator_and_a_maze_file(tmp_path, kwargs):
    if kwargs.get("generator") == "file":
        kwargs = {**kwargs, "file": _maze_file(tmp_path)}
    env = gymnasium.make("tirl/Maze-v0", **kwargs)
    maze = env.unwrapped.maze
    cfg = MazeConfig(**{("seed" if k == "maze_seed" else k): v for k, v in kwargs.items() if k != "preset"})
    expected = load_config("exp1").maze if "preset" in kwargs else cfg
    reference = build_maze(expected)
    assert np.array_equal(maze.walls, reference.walls) and np.array_equal(maze.east, reference.east)
    assert env.observation_space.n == maze.n_states and env.action_space.n == 4
    obs, info = env.reset(seed=0)
    assert obs == maze.start_state == info["state"]


def test_steps_rewards_termination_and_truncation_are_the_engines():
    env = gymnasium.make("tirl/Maze-v0", size=7, maze_seed=2, step_cut_factor=1, max_episode_steps=None)
    maze = env.unwrapped.maze
    table = TabularEnv.from_maze(maze, 1)
    obs, _ = env.reset(seed=0)
    # follow the optimal path: -0.1/49 per step, +1 on the step into the goal, terminated there
    path = maze.optimal_path()
    for i, (r, c) in enumerate(path[1:]):
        a = int(np.flatnonzero(maze.optimal_actions()[obs])[0])
        obs, reward, terminated, truncated, _ = env.step(a)
        last = i == len(path) - 2
        assert reward == (1.0 if last else -0.1 / 49) == table.reward[maze.state(*path[i]), a, 0]
        assert terminated == last and not truncated
    assert obs == maze.goal_state
    # bump into a wall until the cut: size^2 steps, truncated, never terminated
    obs, _ = env.reset()
    blocked = int(np.flatnonzero(maze.transitions()[obs] == obs)[0])
    flags = [env.step(blocked)[2:4] for _ in range(49)]
    assert flags[-1] == (False, True) and not any(t or u for t, u in flags[:-1])


def test_cell_observations_are_row_and_column():
    env = gymnasium.make("tirl/Maze-v0", size=5, observation="cell", model="cells")
    obs, _ = env.reset()
    assert obs.tolist() == [0, 0] and env.observation_space.contains(obs)
    obs, *_ = env.step(2)  # down: free in a cells maze's first column
    assert obs.tolist() == list(env.unwrapped.maze.cell(env.unwrapped.state))


def test_drawings_show_the_thin_walls_and_the_agent():
    env = gymnasium.make("tirl/Maze-v0", size=6, maze_seed=1, render_mode="rgb_array")
    env.reset()
    maze = env.unwrapped.maze
    img = env.render()
    px = (img.shape[0] - 1) // 6
    assert img.shape == (6 * px + 1, 6 * px + 1, 3) and img.dtype == np.uint8
    # a wall between two cells is a dark line on their shared edge, an open edge is floor
    walled = [(r, c) for r in range(6) for c in range(5) if maze.east[r, c]]
    open_ = [(r, c) for r in range(6) for c in range(5) if not maze.east[r, c]]
    for (r, c), dark in ((walled[0], True), (open_[-1], False)):
        pixel = img[r * px + px // 2, (c + 1) * px]
        assert (pixel.max() < 60) == dark, ((r, c), pixel)
    r, c = maze.cell(env.unwrapped.state)
    assert tuple(img[r * px + px // 2, c * px + px // 2]) == (230, 40, 40)      # the agent
    text = gymnasium.make("tirl/Maze-v0", size=6, maze_seed=1, render_mode="ansi")
    text.reset()
    drawing = text.render()
    assert drawing.startswith("+--+") and " A" in drawing and " G" in drawing and len(drawing.splitlines()) == 13


@pytest.mark.parametrize("kwargs, words", [
    (dict(size=2), ("maze.size",)), (dict(generator="maybe"), ("maze.generator",)),
    (dict(observation="pixels"), ("observation",)), (dict(render_mode="svg"), ("render_mode",)),
    (dict(bogus=1), ("unknown maze option", "bogus")), (dict(step_cut_factor=0), ("step_cut_factor",))])
def test_bad_options_are_one_line_errors(kwargs, words):
    with pytest.raises(ConfigError) as err:
        gymnasium.make("tirl/Maze-v0", **kwargs)
    assert len(str(err.value).splitlines()) == 1 and all(w in str(err.value) for w in words)


# ----------------------------------------------------------------------------- the teacher wrapper

def _walk(env, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(None, None, obs, info)]
    for _ in range(steps):
        a = int(rng.integers(env.action_space.n))
        obs, _, term, trunc, info = env.step(a)
        out.append((out[-1][2], a, obs, info))
        if term or trunc:
            obs, info = env.reset()
            out.append((None, None, obs, info))
    return out


def test_an_expert_instructs_optimal_actions_and_judges_every_action():
    base = gymnasium.make("tirl/Maze-v0", size=9, maze_seed=5)
    env = TeacherSignals(base, [TeacherConfig(name="expert", sparsity=1.0, schedule=[PhaseConfig(behaviour="expert")])],
                         seed=3)
    opt = base.unwrapped.maze.optimal_actions()
    walk = _walk(env, 300)
    assert walk[0][3]["teachers"][0]["zone_states"] == []
    for s, a, obs, info in walk:
        signal = info["teachers"][0]
        assert signal["name"] == "expert" and signal["behaviour"] == "expert" and not signal["in_zone"]
        assert opt[obs, signal["instruction"]]
        if a is not None:
            assert signal["feedback"] == (1 if opt[s, a] else -1)


def test_an_erroneous_teacher_misleads_inside_its_zone_only():
    base = gymnasium.make("tirl/Maze-v0", size=9, maze_seed=5, model="cells", generator="open")
    zone = ZoneConfig(kind="square", row=0, col=0, edge=5)
    env = TeacherSignals(base, [TeacherConfig(name="bad", sparsity=1.0, zones=[zone])], seed=1)
    opt = base.unwrapped.maze.optimal_actions()
    walk = _walk(env, 400, seed=2)
    zone_states = set(walk[0][3]["teachers"][0]["zone_states"])
    assert len(zone_states) == 25
    seen_in = seen_out = 0
    for s, a, obs, info in walk:
        signal = info["teachers"][0]
        assert signal["in_zone"] == (obs in zone_states)
        if signal["instruction"] >= 0:
            assert opt[obs, signal["instruction"]] != signal["in_zone"]
        if a is not None:
            assert signal["feedback"] == (1 if opt[s, a] != (s in zone_states) else -1)
            seen_in += s in zone_states
            seen_out += s not in zone_states
    assert seen_in > 20 and seen_out > 20


def test_the_wrapper_gives_a_presets_teachers_on_frozen_lake():
    base = gymnasium.make("FrozenLake-v1", map_name="8x8", is_slippery=False)
    cfg = load_config("exp4")
    for t in cfg.teachers:   # the preset's zones, fitted to 8x8 as tirl run --env does
        t.zones[0].edge = 4
    env = TeacherSignals(base, cfg, seed=0)
    walk = _walk(env, 200)
    assert [t["name"] for t in walk[0][3]["teachers"]] == ["teacher A", "teacher B"]
    sizes = [len(t["zone_states"]) for t in walk[0][3]["teachers"]]
    assert sizes == [16, 16]
    given = np.array([[t["instruction"] >= 0 for t in info["teachers"]] for *_, info in walk])
    assert 0.45 < given.mean() < 0.75          # sparsity 0.6 each


def test_the_wrapper_gives_the_kernels_signals_on_a_seeded_run():
    """A `tirl run`'s actions replayed through the wrapper get that run's instructions and feedback, step
    for step: the wrapper makes them with the kernel's own signal functions. The teachers signal at every
    step on a perfect maze (one optimal action per state), so no signal depends on a random number and the
    two RNG streams (the kernel's also draws the agent's moves) need not agree; what is compared is the
    teacher model itself: the schedule swap, the fixed wrong instruction and flipped feedback in the zone,
    feedback judging the action three steps earlier, nothing instructed where an episode terminated."""
    swap = ("{name='swap', sparsity=1.0, zones=[{kind='square', row=0, col=0, edge=5}], "
            "schedule=[{start_episode=0, behaviour='expert'}, {start_episode=2, behaviour='erroneous'}]}")
    late = "{name='late', sparsity=1.0, error={model='delayed', delay=3}}"
    cfg = load_config(sets=["maze.size=9", "maze.loops=0", f"teachers=[{swap}, {late}]", "train.episodes=4"], seed=3)
    ref = MemorySink()
    run(cfg, ref)
    maze, st = ref.meta.env.maze, ref.steps
    opt, free = maze.optimal_actions(), ~maze.walls.ravel()
    free[maze.goal_state] = False
    assert (opt[free].sum(axis=1) == 1).all()                # one optimal action: the expert draws nothing
    env = TeacherSignals(MazeEnv(maze=maze, step_cut_factor=cfg.train.step_cut_factor), cfg, seed=cfg.seed)
    n_k, compared, wrong_given, late_judged = len(cfg.teachers), 0, 0, 0
    for episode in range(cfg.train.episodes):
        rows = np.flatnonzero(st["episode"] == episode)
        _, info = env.reset()
        for i, row in enumerate(rows):
            expected = [int(st[f"instruction_t{k}"][row]) for k in range(n_k)]
            assert [t["instruction"] for t in info["teachers"]] == expected, (episode, i)
            assert info["teachers"][0]["behaviour"] == ("expert" if episode < 2 else "erroneous")
            _, _, terminated, truncated, info = env.step(int(st["action"][row]))
            assert env.unwrapped.state == st["next_state"][row]
            assert [t["feedback"] for t in info["teachers"]] == [int(st[f"feedback_t{k}"][row]) for k in range(n_k)]
            compared += 1
            wrong_given += expected[0] >= 0 and not opt[st["state"][row], expected[0]]
            late_judged += i >= 3 and st["feedback_t1"][row] != (1 if opt[st["state"][row], st["action"][row]] else -1)
        assert terminated or truncated
        assert not terminated or all(t["instruction"] == -1 for t in info["teachers"])
    assert compared == len(st["episode"]) and wrong_given > 0 and late_judged > 0
