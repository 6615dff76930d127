"""Minigrid tasks through their enumerated models (env.id = minigrid:<ID>, tirl_core/env/minigrid_tasks.py):
the model against Minigrid's own env step by step, hand-counted states, the expert's way, zones drawn on
cells as state sets, tirl/Tabular-v0 under check_env, a stored run that converges with an expert, and
the one-line errors through tirl.cli.main."""

from __future__ import annotations

import json

import gymnasium
import minigrid  # noqa: F401  (registers the tasks)
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tirl_core  # noqa: F401  (registers tirl/Tabular-v0)
import tirl_logging
from tirl.cli import main
from tirl_core.engine.runner import MemorySink, run
from tirl_core.env.gym_tasks import for_env, minigrid_model, tabular_env
from tirl_core.env.minigrid_tasks import MAX_STATES, MinigridModel, enumerate_env
from tirl_core.spec.config import load_config
from tirl_core.spec.text import ConfigError

TASKS = ["MiniGrid-Empty-8x8-v0", "MiniGrid-FourRooms-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-LavaGapS5-v0"]


def minigrid_config(task: str, preset: str = "none", sets=(), sparsity=None, seed=0):
    return for_env(load_config(preset, sets=[f'env.id="minigrid:{task}"', *sets], sparsity=sparsity, seed=seed))


def drawing(u) -> str:
    """Minigrid's env drawn by hand: # wall, G goal, ~ lava, K key, door L locked / D closed / '/' open,
    the agent as an arrow (> east, v south, < west, ^ north)."""
    rows = []
    for y in range(u.height):
        row = ""
        for x in range(u.width):
            o = u.grid.get(x, y)
            if (x, y) == tuple(int(v) for v in u.agent_pos):
                row += ">v<^"[u.agent_dir]
            elif o is None:
                row += "."
            elif o.type == "door":
                row += "/" if o.is_open else "L" if o.is_locked else "D"
            else:
                row += {"wall": "#", "goal": "G", "lava": "~", "key": "K"}[o.type]
        rows.append(row)
    return "\n".join(rows)


# ----------------------------------------------------------------------------- the model

@pytest.mark.parametrize("task", TASKS)
def test_the_model_steps_as_minigrid_does(task):
    """Walk Minigrid's own env (half expert, half random actions) beside the model: every step the
    model's state draws as the env does, carries what the env carries, ends when it ends, and pays
    what Minigrid pays at step count 1 (its goal reward is 1 - 0.9 t / max_steps)."""
    model, env = minigrid_model(task), gymnasium.make(task)
    expert = tabular_env(minigrid_config(task)).opt
    u, rng = env.unwrapped, np.random.default_rng(0)
    goals = 0
    for episode in range(12):
        env.reset(seed=0)
        s = int(np.argmax(model.initial))
        for t in range(1, 200):
            assert model.render_text(s) == drawing(u), (task, episode, t)
            assert ("carrying" in model.layers[model.layer[s]]) == (u.carrying is not None)
            a = int(np.flatnonzero(expert[s])[0]) if rng.random() < 0.5 else int(rng.integers(len(model.actions)))
            _, reward, terminated, _, _ = env.step(model.actions[a])
            (p, s2, model_reward, model_end), = model.P[s][a]
            assert (p, model_end) == (1.0, terminated)
            assert model_reward == (1 - 0.9 / u.max_steps if reward > 0 else 0.0)
            if reward > 0:
                assert reward == pytest.approx(1 - 0.9 * t / u.max_steps)
            s = s2
            if terminated:
                goals += reward > 0
                assert model.terminal[s] and model.render_text(s) == drawing(u)
                break
    assert goals >= 3, goals


def test_state_counts_by_hand_and_the_expert_takes_a_shortest_way():
    # Empty-8x8: a 6x6 floor, the goal in a corner: 35 cells x 4 directions, and the goal entered
    # facing east (from the west) or south (from the north)
    empty = minigrid_model("MiniGrid-Empty-8x8-v0")
    assert empty.n_states == 35 * 4 + 2 and empty.terminal.sum() == 2 and len(empty.layers) == 1
    assert empty.action_names == ("left", "right", "forward") and empty.actions == (0, 1, 2)
    env = tabular_env(minigrid_config("MiniGrid-Empty-8x8-v0"))
    assert len(env.path) - 1 == 5 + 1 + 5         # east along the top row, turn right, south to the goal
    # LavaGapS5 with seed 0: lava at [1, 2] and [2, 2], the gap at [3, 2]; the agent reaches 4 cells
    # ([1, 1], [2, 1], [3, 1], [3, 2]) before the goal, and ends 4 ways: the goal from [3, 2] facing
    # east, the lava from [1, 1] or [2, 1] facing east, or from [3, 2] facing north
    lava = minigrid_model("MiniGrid-LavaGapS5-v0")
    assert lava.maps[0] == ("#####", "#.~.#", "#.~.#", "#..G#", "#####")
    assert lava.n_states == 4 * 4 + 4 and lava.terminal.sum() == 4
    # DoorKey: it keeps the object actions; the key can be dropped, so there are more layers than
    # (key on the floor, carried) x (door locked, closed, open)
    doorkey = minigrid_model("MiniGrid-DoorKey-5x5-v0")
    assert doorkey.action_names == ("left", "right", "forward", "pickup", "drop", "toggle")
    assert doorkey.layers[0] == "yellow door at [1, 2] locked; yellow key at [2, 1]" and len(doorkey.layers) > 6
    assert "carrying yellow key; yellow door at [1, 2] open" in doorkey.layers
    # the state index: sorted by (layer, row, col, direction)
    for m in (empty, lava, doorkey):
        order = np.lexsort((m.direction, m.cell[:, 1], m.cell[:, 0], m.layer))
        assert (order == np.arange(m.n_states)).all()


def test_a_task_whose_step_reads_its_own_objects_is_enumerated_on_whole_copies():
    """Unlock ends when its own door opens (self.door): its model has that ending."""
    model = minigrid_model("MiniGrid-Unlock-v0")
    ends = [s for s in range(model.n_states) if model.terminal[s]]
    assert ends and all("door at [4, 5] open" in model.layers[model.layer[s]] for s in ends)


def test_the_layout_is_the_seeded_reset_and_not_the_run_seed():
    a = minigrid_config("MiniGrid-FourRooms-v0", seed=0)
    b = minigrid_config("MiniGrid-FourRooms-v0", seed=3)
    assert json.loads(a.env.kwargs) == {"seed": 0} and tabular_env(a).n_states == tabular_env(b).n_states
    other = for_env(load_config("none"), "minigrid:MiniGrid-FourRooms-v0", {"seed": 1})
    assert minigrid_model("MiniGrid-FourRooms-v0", '{"seed": 1}').maps != minigrid_model("MiniGrid-FourRooms-v0").maps
    assert other.env.kwargs == '{"seed": 1}'


def test_check_env_passes_on_the_model_as_tirl_tabular():
    for task in ("MiniGrid-Empty-8x8-v0", "MiniGrid-DoorKey-5x5-v0"):
        for mode in (None, "ansi"):
            env = gymnasium.make("tirl/Tabular-v0", model=minigrid_model(task), render_mode=mode)
            check_env(env.unwrapped, skip_render_check=mode is None)
    env = gymnasium.make("tirl/Tabular-v0", model=minigrid_model("MiniGrid-Empty-8x8-v0"), render_mode="ansi")
    assert env.reset(seed=0)[0] == 0 and env.render().splitlines()[1] == "#>.....#"
    assert env.step(2)[:3] == (4, 0.0, False) and env.render().splitlines()[1] == "#.>....#"


def test_the_search_stops_at_its_bound():
    env = gymnasium.make("MiniGrid-DoorKey-5x5-v0")
    with pytest.raises(ConfigError, match="more than 100 reachable states"):
        enumerate_env(env, "MiniGrid-DoorKey-5x5-v0", max_states=100)
    assert isinstance(enumerate_env(env, "MiniGrid-DoorKey-5x5-v0", max_states=270), MinigridModel)


# ----------------------------------------------------------------------------- zones

def test_a_zone_on_cells_covers_every_state_at_those_cells():
    model = minigrid_model("MiniGrid-DoorKey-5x5-v0")
    cells = [[1, 1], [2, 1]]
    cfg = minigrid_config("MiniGrid-DoorKey-5x5-v0", "exp3", [f'teachers.0.zones=[{{kind="mask", cells={cells}}}]',
                                                             "train.max_episodes=20"], sparsity=0.6)
    zone = cfg.teachers[0].zones[0]
    at = [s for s in range(model.n_states) if model.cell[s].tolist() in cells]
    assert zone.kind == "states" and zone.states == at and len({model.layer[s] for s in at}) > 1
    # the run's in-zone flags are exactly the agent standing on those cells
    sink = MemorySink()
    run(cfg, sink)
    st = sink.steps
    on = np.isin(st["state"], at)
    assert (st["in_zone_t0"] == on).all() and on.any() and not on.all()


def test_a_preset_square_is_fitted_and_drawn_around_the_optimal_path():
    cfg = minigrid_config("MiniGrid-Empty-8x8-v0", "exp3", sparsity=0.6)
    model = minigrid_model("MiniGrid-Empty-8x8-v0")
    cells = {tuple(model.cell[s]) for s in cfg.teachers[0].zones[0].states}
    # the preset's edge 10 fitted to 8 // 2 = 4, centred on the path's middle cell [1, 6] and pushed
    # inside the grid: rows 0-3, cols 4-7, of which rows 1-3 x cols 4-6 are floor
    assert cells == {(r, c) for r in range(1, 4) for c in range(4, 7)}
    assert for_env(cfg).teachers[0].zones == cfg.teachers[0].zones       # applying it again changes nothing


# ----------------------------------------------------------------------------- runs through the command

def test_an_empty_8x8_run_with_an_expert_converges_and_is_stored(tmp_path):
    assert main(["run", "--quiet", "--env", "minigrid:MiniGrid-Empty-8x8-v0", "--preset", "exp1", "--sparsity", "0.6",
                 "--set", "train.max_episodes=300", "--out", str(tmp_path)]) == 0
    store = tirl_logging.open_store(tmp_path)
    runs = store.runs()
    assert runs["experiment"].to_list() == ["exp1-MiniGrid-Empty-8x8-v0"] and runs["status"].to_list() == ["complete"]
    rid = runs["run_id"][0]
    run_dir = tmp_path / "exp1-MiniGrid-Empty-8x8-v0" / rid
    manifest = json.loads((run_dir / "run.json").read_text())
    assert manifest["config"]["env"] == {"id": "minigrid:MiniGrid-Empty-8x8-v0", "kwargs": '{"seed": 0}',
                                         "reward_scale": 1.0}
    assert manifest["outcome"] == "converged", manifest["outcome"]
    assert (run_dir / "steps.parquet").exists() and (run_dir / "recording.rrd").is_file()
    doc = store.maze(rid)
    assert doc["env"]["n_states"] == 142 and doc["env"]["action_names"] == ["left", "right", "forward"]
    assert doc["layout"].describe() == "8x8 grid x direction (4) x layer (1)"
    episodes, maps = store.trust_maps(rid, 0)
    assert maps.shape == (len(episodes), 1, 142)


def test_a_sweep_on_a_minigrid_task(tmp_path):
    assert main(["sweep", "--quiet", "--env", "minigrid:MiniGrid-LavaGapS5-v0", "--preset", "exp3",
                 "--sparsity", "0,0.6", "--seeds", "1", "--jobs", "1", "--set", "train.max_episodes=20",
                 "--out", str(tmp_path)]) == 0
    runs = tirl_logging.open_store(tmp_path).runs()
    assert runs.height == 2 and set(runs["experiment"]) == {"exp3-MiniGrid-LavaGapS5-v0"}


@pytest.mark.parametrize("case, env, words", [
    ("unknown id", "minigrid:MiniGrid-Empty-9x9-v0", ("not a task Minigrid registers", "MiniGrid-Empty-8x8-v0")),
    ("a gym id", "minigrid:FrozenLake-v1", ("not a task Minigrid registers",)),
    ("module:Name", "minigrid:os:getcwd", ("registered id", "never module:Name")),
    ("stochastic", "minigrid:MiniGrid-Dynamic-Obstacles-5x5-v0", ("stochastic",)),
    ("over the bound", "minigrid:MiniGrid-DoorKey-16x16-v0", (f"more than {MAX_STATES:,} reachable states",)),
    ("no id", "minigrid:", ("minigrid:<ID>",)),
    ("a Minigrid id as gym:", "gym:MiniGrid-Empty-8x8-v0", ("run it as minigrid:MiniGrid-Empty-8x8-v0",)),
    ("a task Minigrid cannot make here", "minigrid:MiniGrid-WFC-MazeSimple-v0", ("gymnasium.make failed", "wfc")),
])
def test_a_task_tirl_cannot_enumerate_is_one_error_line(capsys, case, env, words):
    code = main(["run", "--quiet", "--no-parquet", "--env", env])
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("tirl: error:"), (case, code, err)
    for w in words:
        assert w in lines[0], (case, w, lines[0])


@pytest.mark.parametrize("kwargs, words", [('{"seed": -1}', ("layout's reset seed",)),
                                            ('{"bogus": 1}', ("gymnasium.make failed", "bogus"))])
def test_bad_minigrid_kwargs_are_one_error_line(capsys, kwargs, words):
    code = main(["run", "--quiet", "--no-parquet", "--env", "minigrid:MiniGrid-Empty-8x8-v0", "--env-kwargs", kwargs])
    lines = capsys.readouterr().err.splitlines()
    assert code == 2 and len(lines) == 1 and all(w in lines[0] for w in words), lines


def test_a_zone_off_the_grid_is_one_error_line(capsys):
    code = main(["run", "--quiet", "--no-parquet", "--env", "minigrid:MiniGrid-Empty-8x8-v0", "--set",
                 'teachers=[{sparsity=0.5, zones=[{kind="mask", cells=[[8,1]]}]}]'])
    lines = capsys.readouterr().err.splitlines()
    assert code == 2 and len(lines) == 1 and "outside the 8x8 grid of MiniGrid-Empty-8x8-v0" in lines[0], lines
