"""The paper's maze as a Gymnasium environment (``tirl/Maze-v0``) and a wrapper that adds the
simulated teachers' signals to ``info``, so any agent can learn with them.

>>> import gymnasium, tirl_core                      # importing tirl_core registers tirl/Maze-v0
>>> env = gymnasium.make("tirl/Maze-v0", size=11, render_mode="ansi")

Observations are the state index ``row * size + col`` (``Discrete(S)``), or the cell ``(row, col)``
with ``observation="cell"`` (``MultiDiscrete([size, size])``). Actions ``Discrete(4)``: 0 up,
1 right, 2 down, 3 left. Rewards as in the paper: ``-0.1 / size**2`` per step, ``+1`` on the step
into the goal; ``terminated`` at the goal, ``truncated`` at the step cut
(``step_cut_factor * size**2`` steps). The moves, rewards and cut are the engine's own tables
(``tabular.TabularEnv.from_maze``), so this env is the maze ``tirl run`` trains on.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from tirl_core.spec.config import MazeConfig, ReadingConfig, RunConfig, TeacherConfig, from_dict, load_config, validate
from tirl_core.spec.text import ConfigError
from tirl_core.env.maze import Maze
from tirl_core.env.maze_generators import build_maze
from tirl_core.spec.records import BEHAVIOUR_NAMES
from tirl_core.env.tabular import TabularEnv

ENV_ID = "tirl/Maze-v0"
OBSERVATIONS = ("index", "cell")
# rgb_array colours
_FLOOR, _WALL, _LINE = (250, 250, 250), (60, 60, 60), (20, 20, 20)
_START, _GOAL, _AGENT = (120, 170, 255), (90, 200, 110), (230, 40, 40)


def maze_config(preset: str | None = None, **fields) -> MazeConfig:
    """A validated MazeConfig: a preset's maze (default: the paper's) with ``fields`` replaced."""
    base = load_config(preset).maze if preset else MazeConfig()
    data = {k: getattr(base, k) for k in MazeConfig.__dataclass_fields__}
    unknown = sorted(set(fields) - set(data))
    if unknown:
        raise ConfigError(f"{ENV_ID}: unknown maze option(s) {', '.join(unknown)} (known: {', '.join(sorted(data))}, "
                          "maze_seed for the maze's seed)")
    data.update({k: v for k, v in fields.items() if v is not None})
    return validate(from_dict(RunConfig, {"maze": data})).maze


class MazeEnv(gymnasium.Env):
    """The TIRL maze. Keyword arguments: ``preset`` (take its maze), the [maze] fields ``size``,
    ``model`` (thin, cells), ``generator`` (dfs, walls, open, file), ``loops``, ``wall_ratio``,
    ``maze_seed``, ``file``;
    ``observation`` (index or cell), ``step_cut_factor``, ``render_mode`` (ansi or rgb_array)."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 8}

    def __init__(self, render_mode: str | None = None, *, preset: str | None = None, observation: str = "index",
                 step_cut_factor: int = 100, maze_seed: int | None = None, maze: Maze | None = None, **maze_fields):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"{ENV_ID}: render_mode={render_mode!r} is not one of ansi, rgb_array")
        if observation not in OBSERVATIONS:
            raise ConfigError(f"{ENV_ID}: observation={observation!r} is not one of {', '.join(OBSERVATIONS)}")
        if not (isinstance(step_cut_factor, int) and step_cut_factor >= 1):
            raise ConfigError(f"{ENV_ID}: step_cut_factor={step_cut_factor!r} must be an integer >= 1")
        self.maze = maze if maze is not None else build_maze(maze_config(preset, seed=maze_seed, **maze_fields))
        self.tabular = TabularEnv.from_maze(self.maze, step_cut_factor)
        self.render_mode, self.observation = render_mode, observation
        n = self.maze.size
        self.observation_space = (spaces.Discrete(self.maze.n_states) if observation == "index"
                                  else spaces.MultiDiscrete([n, n]))
        self.action_space = spaces.Discrete(self.tabular.n_actions)
        self.state, self.steps = self.maze.start_state, 0
        self._P = None

    # ------------------------------------------------------------------ the Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state, self.steps = self.maze.start_state, 0
        return self._obs(self.state), {"state": self.state}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"{ENV_ID}: action {action!r} is not in {self.action_space}")
        t, s, a = self.tabular, self.state, int(action)
        self.state = int(t.next_state[s, a, 0])
        self.steps += 1
        terminated = bool(t.terminal[s, a, 0])
        truncated = not terminated and self.steps >= t.cut_steps
        return self._obs(self.state), float(t.reward[s, a, 0]), terminated, truncated, {"state": self.state}

    def render(self):
        if self.render_mode == "ansi":
            return render_text(self.maze, self.state)
        if self.render_mode == "rgb_array":
            return render_rgb(self.maze, self.state)
        return None

    # ------------------------------------------------------------------ the model, for planners and TIRL
    @property
    def P(self) -> dict:
        """The model in the toy-text convention: P[s][a] = [(1.0, next_state, reward, terminated)]."""
        if self._P is None:
            t = self.tabular
            self._P = {s: {a: [(1.0, int(t.next_state[s, a, 0]), float(t.reward[s, a, 0]), bool(t.terminal[s, a, 0]))]
                           for a in range(t.n_actions)} for s in range(t.n_states)}
        return self._P

    @property
    def initial_state_distrib(self) -> np.ndarray:
        out = np.zeros(self.maze.n_states)
        out[self.maze.start_state] = 1.0
        return out

    @property
    def shape(self) -> tuple[int, int]:
        return (self.maze.size, self.maze.size)

    def state_of(self, obs) -> int:
        """The state index of an observation."""
        if self.observation == "cell":
            return self.maze.state(int(obs[0]), int(obs[1]))
        return int(obs)

    def _obs(self, s: int):
        if self.observation == "cell":
            return np.array(self.maze.cell(s), dtype=np.int64)
        return int(s)


# ----------------------------------------------------------------------------- drawing

def render_text(maze: Maze, agent: int | None = None) -> str:
    """The maze in the thin-wall text style: '+--+' walls between cells, '##' wall cells, S G, A the agent."""
    east, south = maze.east, maze.south   # the border is always closed
    n = maze.size
    lines = ["+" + "--+" * n]
    for r in range(n):
        row, below = "|", "+"
        for c in range(n):
            s = maze.state(r, c)
            mark = ("##" if maze.walls[r, c] else " A" if s == agent else
                    " S" if (r, c) == maze.start else " G" if (r, c) == maze.goal else "  ")
            row += mark + ("|" if east[r, c] else " ")
            below += ("--" if south[r, c] else "  ") + "+"
        lines += [row, below]
    return "\n".join(lines) + "\n"


def render_rgb(maze: Maze, agent: int | None = None, cell: int | None = None) -> np.ndarray:
    """(H, W, 3) uint8 picture: floor, wall cells, start and goal, walls between cells as dark lines, the agent."""
    n = maze.size
    px = cell or int(np.clip(480 // n, 4, 32))
    side = n * px + 1
    img = np.empty((side, side, 3), dtype=np.uint8)
    img[:] = _FLOOR
    for (r, c), colour in ((maze.start, _START), (maze.goal, _GOAL)):
        img[r * px:(r + 1) * px, c * px:(c + 1) * px] = colour
    for r, c in np.argwhere(maze.walls):
        img[r * px:(r + 1) * px + 1, c * px:(c + 1) * px + 1] = _WALL
    east, south = maze.east, maze.south   # the border is always closed
    for r, c in np.argwhere(east):
        img[r * px:(r + 1) * px + 1, (c + 1) * px] = _LINE
    for r, c in np.argwhere(south):
        img[(r + 1) * px, c * px:(c + 1) * px + 1] = _LINE
    img[0, :] = img[:, 0] = _LINE
    if agent is not None:
        r, c = maze.cell(agent)
        m = max(1, px // 4)
        img[r * px + m:(r + 1) * px - m + 1, c * px + m:(c + 1) * px - m + 1] = _AGENT
    return img


# ----------------------------------------------------------------------------- simulated teachers for any agent

class TeacherSignals(gymnasium.Wrapper):
    """Adds every configured teacher's signals to ``info["teachers"]`` (one dict per teacher).

    After ``reset`` and after each ``step``: ``instruction`` for the state now observed (an action,
    -1 when the teacher says nothing or the episode terminated) and ``in_zone`` (that state lies in the teacher's erroneous
    zones); after a ``step`` also ``feedback`` on the action just taken (+1, -1, 0 for none).
    ``behaviour`` is the schedule phase in force (episodes count resets). ``reset`` also reports
    each teacher's ``zone_states``. The signals are made by the kernel's own compiled teacher model
    (``teacher_signals.teacher_feedback`` and ``teacher_instruction``, with the run's
    ``reading.wrong_instruction``) on the tables a run of this env has, drawn from an RNG of the engine's kind.

    ``teachers``: TeacherConfig list, a RunConfig, or a preset name; ``env``: tirl/Maze-v0 or any
    Gymnasium env with a known model (FrozenLake, CliffWalking, Taxi).
    """

    def __init__(self, env, teachers: list | RunConfig | str, *, seed: int = 0, wrong_instruction: str = "fixed",
                 gamma: float = 0.99):
        super().__init__(env)
        # numba loads with the wrapper, not with MazeEnv (gymnasium.make("tirl/Maze-v0") stays light)
        from . import kernel as K
        from . import splitmix, teacher_signals
        from .runner import Engine
        if isinstance(teachers, str):
            teachers = load_config(teachers).teachers
        elif isinstance(teachers, RunConfig):
            wrong_instruction, gamma = teachers.reading.wrong_instruction, teachers.agent.gamma
            teachers = teachers.teachers
        teachers = [t if isinstance(t, TeacherConfig) else from_dict(TeacherConfig, t, f"teachers.{i}")
                    for i, t in enumerate(teachers)]
        cfg = validate(RunConfig(seed=seed, teachers=teachers, reading=ReadingConfig(wrong_instruction=wrong_instruction)))
        base = env.unwrapped
        if isinstance(base, MazeEnv):
            self.model = base.tabular
        else:
            from tirl_core.env.gym_tasks import tabular_from_gym
            name = env.spec.id if env.spec is not None else type(base).__name__
            self.model = tabular_from_gym(env, name=name, gamma=gamma, step_cut_factor=1, seed=seed)
        # The teacher tables a run of this env would have (teachers.build_teachers through the engine),
        # grouped as the kernel reads them (the same arrays: begin_episode updates them in place).
        engine = Engine.build(cfg, env=self.model, capacity=1)
        self._engine, self.tables, self._opt = engine, engine.teachers, engine.arrays["opt"]
        self._teachers = K.TeacherArrays(**{name: engine.arrays[name] for name in K.TeacherArrays._fields})
        self._wrong_mode = int(engine.arrays["opts"][K.OPT_WRONG])
        self._signal, self._seed = teacher_signals, splitmix.rng_seed
        self._rng = np.zeros(1, dtype=np.uint64)
        self._seed(self._rng, seed)
        self.episode, self._state = -1, 0

    def _state_of(self, obs) -> int:
        base = self.env.unwrapped
        return base.state_of(obs) if isinstance(base, MazeEnv) else int(obs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._seed(self._rng, seed)
        self.episode += 1
        self._engine.begin_episode(self.episode)   # the schedule and a drifting error model's probabilities
        self._step = 0
        self._state = self._state_of(obs)
        info = dict(info)
        info["teachers"] = self._signals(self._state, None)
        for k, entry in enumerate(info["teachers"]):
            entry["zone_states"] = np.flatnonzero(self.tables.zone[k]).tolist()
        return obs, info

    def step(self, action):
        s, a = self._state, int(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._state = self._state_of(obs)
        info = dict(info)
        info["teachers"] = self._signals(self._state, (s, a), instruct=not terminated)
        return obs, reward, terminated, truncated, info

    def _signals(self, s: int, acted: tuple[int, int] | None, instruct: bool = True) -> list[dict]:
        """Per teacher: its feedback on ``acted`` (s, a), then its instruction at ``s`` (none, and no
        draw, where the episode terminated: the kernel draws nothing there either)."""
        tt, teachers, opt, rng, signal = self.tables, self._teachers, self._opt, self._rng, self._signal
        if acted is not None:
            signal.remember_for_delay(teachers.lag_sa, self._step, *acted)
        out = []
        for k in range(tt.n_teachers):
            entry = {"name": tt.names[k], "behaviour": BEHAVIOUR_NAMES[int(teachers.behaviour[k])]}
            if acted is not None:
                entry["feedback"] = int(signal.teacher_feedback(teachers, opt, k, *acted, self._step, rng))
            entry["instruction"] = (int(signal.teacher_instruction(teachers, opt, k, s, self._wrong_mode, rng))
                                    if instruct else -1)
            entry["in_zone"] = bool(tt.zone[k, s])
            out.append(entry)
        if acted is not None:
            self._step += 1
        return out
