"""State layouts (tirl_core/spec/state_layout.py, tirl_core/env/layouts.py): every env says how its
states are drawn, the cells agree with the env's own encoding, shared cells are means, and the
document round-trips."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from tirl_core.env.gym_tasks import for_env, minigrid_model, tabular_env
from tirl_core.env.maze_generators import build_maze
from tirl_core.env.tabular import TabularEnv
from tirl_core.spec.config import MazeConfig, load_config
from tirl_core.spec.state_layout import (KIND_CODES, factored_layout, from_document, grid_layout, strip_layout,
                                         to_document)


def _env(env_id: str, kwargs=None) -> TabularEnv:
    return tabular_env(for_env(load_config("exp1", sets=[f'env.id="{env_id}"']), kwargs=kwargs))


def test_the_maze_is_a_grid_with_its_walls():
    maze = build_maze(MazeConfig(size=12))
    layout = TabularEnv.from_maze(maze, step_cut_factor=100).layout
    assert layout.kind == "grid" and layout.shape == (12, 12) and layout.one_state_per_cell
    assert (layout.wall_cells() == maze.walls).all() and (layout.east == maze.east).all()
    assert layout.start == tuple(maze.start) and layout.goals == (tuple(maze.goal),)


def test_frozen_lake_and_cliff_walking_draw_holes_and_the_cliff():
    frozen = _env("gym:FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}).layout
    desc = np.asarray(gymnasium.make("FrozenLake-v1", map_name="8x8").unwrapped.desc).astype(str)
    assert ((frozen.kinds == KIND_CODES["hole"]) == (desc == "H")).all()
    assert frozen.goals == ((7, 7),) and frozen.start == (0, 0)
    cliff = _env("gym:CliffWalking-v1").layout
    assert cliff.shape == (4, 12) and (cliff.kinds[3, 1:11] == KIND_CODES["cliff"]).all()


def test_taxi_cells_follow_gymnasiums_encoding():
    env = _env("gym:Taxi-v4")
    layout = env.layout
    taxi = gymnasium.make("Taxi-v4").unwrapped
    for s in (0, 17, 123, 499):
        row, col, passenger, dest = taxi.decode(s)
        assert divmod(int(layout.cell[s]), 5) == (row, col)
        assert tuple(layout.coords[s]) == (passenger, dest)
    # Taxi's map has walls between cells (its '|'): on the east edge of (0, 1), not of (0, 0)
    assert layout.east[0, 1] and not layout.east[0, 0] and layout.east[:, -1].all()


def test_minigrid_states_sit_on_the_agents_cell():
    env = _env("minigrid:MiniGrid-DoorKey-5x5-v0")
    model = minigrid_model("MiniGrid-DoorKey-5x5-v0")
    layout = env.layout
    assert layout.kind == "factored" and layout.shape == model.shape
    rows, cols = np.divmod(layout.cell, layout.cols)
    assert (rows == model.cell[:, 0]).all() and (cols == model.cell[:, 1]).all()
    assert (layout.coords[:, 0] == model.direction).all() and len(layout.dims[1][1]) == len(model.layers)
    assert {label for _, label in layout.marks} >= {"K"}


def test_a_shared_cell_shows_the_mean_over_its_weighted_states():
    layout = factored_layout(np.zeros((1, 2), np.uint8), np.array([0, 0, 1]), (("d", ("a", "b")),),
                             np.array([[0], [1], [0]]))
    values = np.array([0.2, 0.6, 1.0])
    assert layout.to_cells(values).tolist() == [[pytest.approx(0.4), 1.0]]
    assert layout.to_cells(values, np.array([False, True, False])).tolist()[0][0] == pytest.approx(0.6)
    assert np.isnan(layout.to_cells(values, np.array([False, True, False]))[0, 1])
    assert layout.selected({"d": 1}).tolist() == [False, True, False]


def test_a_model_without_a_grid_is_a_strip_with_padding():
    layout = strip_layout(10, start=0, goals=[9])
    assert layout.shape == (3, 4) and (layout.kinds.ravel()[10:] == KIND_CODES["none"]).all()
    assert layout.goals == ((2, 1),)


@pytest.mark.parametrize("layout", [
    grid_layout(np.array([[0, 2], [1, 0]], np.uint8), start=(0, 0), goals=[(1, 1)]),
    strip_layout(7, start=2),
    factored_layout(np.zeros((2, 2), np.uint8), np.array([0, 1, 2, 3, 3]), (("x", ("p", "q")),),
                    np.array([[0], [1], [0], [0], [1]]), marks=[((1, 1), "R")],
                    east=np.ones((2, 2), bool), south=np.zeros((2, 2), bool)),
])
def test_the_document_round_trips(layout):
    back = from_document(to_document(layout))
    assert to_document(back) == to_document(layout)
    assert (back.cell == layout.cell).all() and (back.kinds == layout.kinds).all()
