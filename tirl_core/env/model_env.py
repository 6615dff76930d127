"""``tirl/Tabular-v0``: a tabular model as a Gymnasium env (``gymnasium.make("tirl/Tabular-v0", model=...)``).

``model`` is anything with ``P`` in the toy-text convention (``P[s][a] = [(probability, next_state,
reward, terminated), ...]``), ``initial_state_distrib`` (S,) and ``action_names``; optionally
``render_text(s)`` for the ``"ansi"`` drawing. An enumerated Minigrid task
(``minigrid_tasks.MinigridModel``) is one. Observations and actions are ``Discrete``; ``reset`` draws
the start and ``step`` the outcome from the env's random generator, ``terminated`` as the model says,
never ``truncated`` (give ``max_episode_steps`` to ``gymnasium.make`` for a time limit). The env
exposes ``P`` and ``initial_state_distrib``, so ``gym:tirl/Tabular-v0`` planners, and
``gym_tasks.tabular_from_gym``, read the model back.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium
import numpy as np
from gymnasium import spaces


class TabularModel(Protocol):
    P: dict
    initial_state_distrib: np.ndarray
    action_names: tuple


class TabularModelEnv(gymnasium.Env):
    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, model: TabularModel | None = None, render_mode: str | None = None) -> None:
        if model is None or not isinstance(getattr(model, "P", None), dict):
            raise ValueError("tirl/Tabular-v0 needs model=, an object with P[s][a] = [(p, s', r, terminated), ...], "
                             "initial_state_distrib and action_names (e.g. a minigrid_tasks.MinigridModel)")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}: tirl/Tabular-v0 renders 'ansi' or nothing")
        self.model = model
        self.P = model.P
        self.initial_state_distrib = np.asarray(model.initial_state_distrib, dtype=np.float64)
        self.action_names = tuple(model.action_names)
        self.observation_space = spaces.Discrete(len(self.P))
        self.action_space = spaces.Discrete(len(self.action_names))
        self.render_mode = render_mode
        self.s = int(np.argmax(self.initial_state_distrib))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self.s = int(self.np_random.choice(len(self.initial_state_distrib), p=self.initial_state_distrib))
        return self.s, {"prob": 1.0}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        outcomes = self.P[self.s][int(action)]
        m = 0 if len(outcomes) == 1 else int(self.np_random.choice(len(outcomes), p=[o[0] for o in outcomes]))
        p, s2, reward, terminated = outcomes[m]
        self.s = int(s2)
        return self.s, float(reward), bool(terminated), False, {"prob": float(p)}

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        draw = getattr(self.model, "render_text", None)
        return draw(self.s) if draw is not None else f"state {self.s}"
