"""TIRL on Gymnasium's tabular tasks: ``env.id = "gym:<ID>"`` (``tirl run --env gym:FrozenLake-v1``).

An env qualifies when its observations and actions are ``Discrete`` and its model
``env.unwrapped.P[s][a] = [(probability, next_state, reward, terminated), ...]`` is known (the
toy-text envs: FrozenLake, CliffWalking, Taxi): the simulated teachers need the optimal actions,
derived here by value iteration. Stochastic transitions (slippery FrozenLake) run as they are: the
kernel draws an outcome from the model's probabilities, and the expert's actions are greedy in Q*.

The grid of an env (FrozenLake's ``nrow x ncol``, CliffWalking's ``shape``) is used for zones and
drawings when its cells are exactly the states; otherwise (Taxi) zones are state sets.
"""

from __future__ import annotations

import copy
import json

import numpy as np

from tirl_core.spec.config import GYM_PREFIX, RunConfig, env_kwargs, validate
from tirl_core.spec.text import ConfigError
from .tabular import TabularEnv

# Action names of the toy-text envs (their docs); any other env's actions are a0, a1, ...
ACTION_NAMES = {
    "FrozenLakeEnv": ("left", "down", "right", "up"),
    "CliffWalkingEnv": ("up", "right", "down", "left"),
    "TaxiEnv": ("south", "north", "east", "west", "pickup", "dropoff"),
    "MazeEnv": ("up", "right", "down", "left"),
}


def make(env_id: str, kwargs: dict | None = None):
    """gymnasium.make(env_id, **kwargs), every failure as a one-line ConfigError."""
    import gymnasium  # importing tirl_core registered tirl/Maze-v0
    try:
        return gymnasium.make(env_id, **(kwargs or {}))
    except Exception as exc:  # gymnasium raises Error, TypeError, ValueError... for a bad id or kwargs
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"env.id={GYM_PREFIX}{env_id}: gymnasium.make failed: {first}") from None


def grid_of(unwrapped, n_states: int) -> tuple[int, int] | None:
    """(rows, cols) when the env's cells are its states (s = row * cols + col), else None."""
    shape = getattr(unwrapped, "shape", None)
    if isinstance(shape, tuple) and len(shape) == 2 and shape[0] * shape[1] == n_states:
        return int(shape[0]), int(shape[1])
    rows, cols = getattr(unwrapped, "nrow", None), getattr(unwrapped, "ncol", None)
    if isinstance(rows, int) and isinstance(cols, int) and rows * cols == n_states:
        return rows, cols
    return None


def tabular_from_gym(env, *, name: str, gamma: float, step_cut_factor: int, seed: int = 0,
                     reward_scale: float = 1.0) -> TabularEnv:
    """The TabularEnv of a Gymnasium env with a known model, or a one-line ConfigError saying why not."""
    from gymnasium import spaces
    where = f"env.id={GYM_PREFIX}{name}"
    if not isinstance(env.observation_space, spaces.Discrete) or not isinstance(env.action_space, spaces.Discrete):
        raise ConfigError(f"{where}: TIRL needs Discrete observations and actions, this env has "
                          f"{env.observation_space} and {env.action_space}")
    u = env.unwrapped
    n_s, n_a = int(env.observation_space.n), int(env.action_space.n)
    P = getattr(u, "P", None)
    if not isinstance(P, dict) or len(P) != n_s:
        raise ConfigError(f"{where}: its model env.unwrapped.P is not known, so no optimal teacher can be derived "
                          "(value iteration needs P[s][a] = [(probability, next_state, reward, terminated), ...])")
    initial = getattr(u, "initial_state_distrib", None)
    if initial is None or len(initial) != n_s:  # no start distribution: the start of a seeded reset
        first, _ = env.reset(seed=seed)
        initial = np.zeros(n_s)
        initial[int(first)] = 1.0
    try:
        return TabularEnv.from_model(name, P, n_s, n_a, np.asarray(initial, dtype=np.float64), gamma=gamma,
                                     step_cut_factor=step_cut_factor, grid=grid_of(u, n_s),
                                     action_names=ACTION_NAMES.get(type(u).__name__), reward_scale=reward_scale)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: env.unwrapped.P is not a model P[s][a] = [(p, s', r, terminated), ...] "
                          f"({type(exc).__name__}: {exc})") from None


def tabular_env(cfg: RunConfig) -> TabularEnv:
    """The environment of a config whose env.id is gym:<ID>."""
    env = make(cfg.env.gym_id, env_kwargs(cfg.env))
    try:
        return tabular_from_gym(env, name=cfg.env.gym_id, gamma=cfg.agent.gamma,
                                step_cut_factor=cfg.train.step_cut_factor, seed=cfg.seed,
                                reward_scale=cfg.env.reward_scale)
    finally:
        env.close()


def for_env(cfg: RunConfig, env_id: str | None = None, kwargs: dict | str | None = None,
            reward_scale: float | None = None) -> RunConfig:
    """``cfg`` (a preset's, say) moved onto a Gymnasium env, what ``tirl run --env gym:<ID>`` does.

    ``env_id``, ``kwargs``, ``reward_scale`` replace cfg.env's (give none when cfg.env.id is
    already gym:<ID>). The experiment becomes ``<experiment>-<ID>`` (runs of another env never
    share the maze's experiment folder), and a preset's zones are fitted to a small grid: a square
    edge or diagonal width is at most half the grid's shorter side (the paper's 10-cell zone on a
    60x60 maze would cover a whole 8x8 FrozenLake). The returned config says what ran; ``cfg`` is
    not changed.
    """
    out = copy.deepcopy(cfg)
    if env_id is not None:
        out.env.id = env_id if env_id.startswith(GYM_PREFIX) else GYM_PREFIX + env_id
    if kwargs is not None:
        out.env.kwargs = kwargs if isinstance(kwargs, str) else json.dumps(kwargs, sort_keys=True)
    if reward_scale is not None:
        out.env.reward_scale = float(reward_scale)
    validate(out)
    if not out.env.is_gym:
        raise ConfigError(f"env.id={out.env.id!r}: for_env moves a config onto a {GYM_PREFIX}<ID> env")
    out.env.kwargs = json.dumps(env_kwargs(out.env), sort_keys=True)   # one spelling, one run id
    suffix = "-" + out.env.gym_id.replace("/", "_")
    if not out.experiment.endswith(suffix):
        out.experiment += suffix
    env = tabular_env(out)
    if env.has_grid:
        limit = max(1, min(env.shape) // 2)
        for teacher in out.teachers:
            for zone in teacher.zones:
                if zone.kind == "square":
                    zone.edge = min(zone.edge, limit)
                elif zone.kind == "diagonal":
                    zone.width = min(zone.width, limit)
    return validate(out)
