"""TIRL on Gymnasium's tabular tasks: ``env.id = "gym:<ID>"`` (``tirl run --env gym:FrozenLake-v1``), and
Minigrid's (``env.id = "minigrid:<ID>"``) through the model ``minigrid_tasks`` enumerates.

An env qualifies when its observations and actions are ``Discrete`` and its model
``env.unwrapped.P[s][a] = [(probability, next_state, reward, terminated), ...]`` is known (the
toy-text envs: FrozenLake, CliffWalking, Taxi): the simulated teachers need the optimal actions,
derived here by value iteration. Stochastic transitions (slippery FrozenLake) run as they are: the
kernel draws an outcome from the model's probabilities, and the expert's actions are greedy in Q*.

The grid of an env (FrozenLake's ``nrow x ncol``, CliffWalking's ``shape``) is used for zones and
drawings when its cells are exactly the states; otherwise (Taxi) zones are state sets. A Minigrid
task's states are cells x directions x object layers: a zone drawn on its cells becomes the set of
every state at those cells (``for_env``).
"""

from __future__ import annotations

import copy
import functools
import json

import numpy as np

from tirl_core.spec.config import (GYM_PREFIX, MINIGRID_PREFIX, RunConfig, TeacherConfig, ZoneConfig,
                                   check_registered_id, env_kwargs, validate)
from tirl_core.spec.text import ConfigError
from . import minigrid_tasks
from .layouts import layout_of_gym
from .tabular import TabularEnv

# Action names of the toy-text envs (their docs); any other env's actions are a0, a1, ...
ACTION_NAMES = {
    "FrozenLakeEnv": ("left", "down", "right", "up"),
    "CliffWalkingEnv": ("up", "right", "down", "left"),
    "TaxiEnv": ("south", "north", "east", "west", "pickup", "dropoff"),
    "MazeEnv": ("up", "right", "down", "left"),
}


def make(env_id: str, kwargs: dict | None = None, prefix: str = GYM_PREFIX):
    """gymnasium.make(env_id, **kwargs), every failure as a one-line ConfigError."""
    import gymnasium  # importing tirl_core registered tirl/Maze-v0
    check_registered_id(env_id, prefix + env_id)
    if prefix == GYM_PREFIX and env_id.startswith(minigrid_tasks.ID_STARTS):
        raise ConfigError(f"env.id={prefix}{env_id}: a Minigrid task has no model P; run it as "
                          f"{MINIGRID_PREFIX}{env_id} (its enumerated model)")
    try:
        return gymnasium.make(env_id, **(kwargs or {}))
    except Exception as exc:  # gymnasium raises Error, TypeError, ValueError... for a bad id or kwargs
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"env.id={prefix}{env_id}: gymnasium.make failed: {first}") from None


@functools.lru_cache(maxsize=8)
def minigrid_model(env_id: str, kwargs_json: str = "{}") -> minigrid_tasks.MinigridModel:
    """The enumerated model of the task ``minigrid:<env_id>`` made with ``kwargs_json`` (its ``seed``:
    the layout's reset seed). Cached: ``for_env`` and the engine's build both ask for it."""
    kwargs = json.loads(kwargs_json)
    seed = kwargs.pop("seed", minigrid_tasks.LAYOUT_SEED)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**32):
        raise ConfigError(f"env.kwargs seed={seed!r}: the layout's reset seed is an integer in 0..2**32-1")
    minigrid_tasks.check_task(env_id)
    env = make(env_id, kwargs, MINIGRID_PREFIX)
    try:
        return minigrid_tasks.enumerate_env(env, env_id, seed)
    finally:
        env.close()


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
                     reward_scale: float = 1.0, prefix: str = GYM_PREFIX) -> TabularEnv:
    """The TabularEnv of a Gymnasium env with a known model, or a one-line ConfigError saying why not."""
    from gymnasium import spaces
    where = f"env.id={prefix}{name}"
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
                                     action_names=ACTION_NAMES.get(type(u).__name__, getattr(u, "action_names", None)),
                                     reward_scale=reward_scale, layout_of=functools.partial(layout_of_gym, u))
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: env.unwrapped.P is not a model P[s][a] = [(p, s', r, terminated), ...] "
                          f"({type(exc).__name__}: {exc})") from None


def tabular_env(cfg: RunConfig) -> TabularEnv:
    """The environment of a config whose env.id is gym:<ID> or minigrid:<ID> (its model as tirl/Tabular-v0)."""
    if cfg.env.is_minigrid:
        from .model_env import TabularModelEnv
        env, prefix = TabularModelEnv(_model_of(cfg)), MINIGRID_PREFIX
    else:
        env, prefix = make(cfg.env.gym_id, env_kwargs(cfg.env)), GYM_PREFIX
    try:
        return tabular_from_gym(env, name=cfg.env.gym_id, gamma=cfg.agent.gamma,
                                step_cut_factor=cfg.train.step_cut_factor, seed=cfg.seed,
                                reward_scale=cfg.env.reward_scale, prefix=prefix)
    finally:
        env.close()


def _model_of(cfg: RunConfig) -> minigrid_tasks.MinigridModel:
    return minigrid_model(cfg.env.gym_id, json.dumps(env_kwargs(cfg.env), sort_keys=True))


def for_env(cfg: RunConfig, env_id: str | None = None, kwargs: dict | str | None = None,
            reward_scale: float | None = None) -> RunConfig:
    """``cfg`` (a preset's, say) moved onto a Gymnasium env, what ``tirl run --env gym:<ID>`` (or
    ``minigrid:<ID>``) does.

    ``env_id`` (``gym:`` is assumed without a prefix), ``kwargs``, ``reward_scale`` replace cfg.env's
    (give none when cfg.env.id is already the env's). The experiment becomes ``<experiment>-<ID>``
    (runs of another env never share the maze's experiment folder), and a preset's zones are fitted
    to a small grid: a square edge or diagonal width is at most half the grid's shorter side (the
    paper's 10-cell zone on a 60x60 maze would cover a whole 8x8 FrozenLake). On a Minigrid task the
    grid is Minigrid's, and each zone drawn on it becomes ``kind = "states"``: every state at its
    cells; a Minigrid config's kwargs name the layout's ``seed``. The returned config says what ran;
    ``cfg`` is not changed.
    """
    out = copy.deepcopy(cfg)
    if env_id is not None:
        out.env.id = env_id if env_id.startswith((GYM_PREFIX, MINIGRID_PREFIX)) else GYM_PREFIX + env_id
    if kwargs is not None:
        out.env.kwargs = kwargs if isinstance(kwargs, str) else json.dumps(kwargs, sort_keys=True)
    if reward_scale is not None:
        out.env.reward_scale = float(reward_scale)
    validate(out)
    if not out.env.is_gym:
        raise ConfigError(f"env.id={out.env.id!r}: for_env moves a config onto a {GYM_PREFIX}<ID> or "
                          f"{MINIGRID_PREFIX}<ID> env")
    kwargs = env_kwargs(out.env)
    if out.env.is_minigrid:
        kwargs.setdefault("seed", minigrid_tasks.LAYOUT_SEED)
    out.env.kwargs = json.dumps(kwargs, sort_keys=True)   # one spelling, one run id
    suffix = "-" + out.env.gym_id.replace("/", "_")
    if not out.experiment.endswith(suffix):
        out.experiment += suffix
    env = tabular_env(out)
    if out.env.is_minigrid:
        model = _model_of(out)
        path = [s for _, s in env.path]
        for k, teacher in enumerate(out.teachers):
            _fit_zones(teacher, min(model.shape))
            teacher.zones = [ZoneConfig(kind="states", states=minigrid_tasks.zone_states(
                zone, model, path, f"teachers.{k}.zones.{i}")) for i, zone in enumerate(teacher.zones)]
    elif env.has_grid:
        for teacher in out.teachers:
            _fit_zones(teacher, min(env.shape))
    return validate(out)


def _fit_zones(teacher: TeacherConfig, side: int) -> None:
    """A square edge or diagonal width at most half the grid's shorter side ``side``."""
    limit = max(1, side // 2)
    for zone in teacher.zones:
        if zone.kind == "square":
            zone.edge = min(zone.edge, limit)
        elif zone.kind == "diagonal":
            zone.width = min(zone.width, limit)
