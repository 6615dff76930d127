"""tirl_core: the TIRL engine (maze, simulated teachers, actor-critic with replay, H, trust).

Importing the package loads nothing heavy: ``tirl_core.spec.records`` (the contract) and
``tirl_core.spec.config`` import without numba; the runner (and numba with it) loads on first use of
``run``, ``MemorySink``, ``Session``... through the lazy attributes below. It registers the
Gymnasium envs ``tirl/Maze-v0`` (``gymnasium.make("tirl/Maze-v0")``, docs/gymnasium.md) and
``tirl/Tabular-v0`` (any tabular model: ``gymnasium.make("tirl/Tabular-v0", model=...)``); the env
modules themselves load on the first ``make``.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["ConfigError", "RunConfig", "load_config", "MemorySink", "NullSink", "RunResult", "run", "run_id_for",
           "Session"]
_LAZY = {"ConfigError": "spec.text", "RunConfig": "spec.config", "load_config": "spec.config",
         "MemorySink": "engine.runner", "NullSink": "engine.runner", "RunResult": "engine.runner",
         "run": "engine.runner", "run_id_for": "engine.runner", "Session": "engine.session"}


def _register_gym_env() -> None:
    try:
        import gymnasium
    except ImportError:  # gymnasium is a dependency; a stripped install still runs the maze
        return
    if "tirl/Maze-v0" not in gymnasium.registry:
        gymnasium.register("tirl/Maze-v0", entry_point="tirl_core.engine.gym_env:MazeEnv")
    if "tirl/Tabular-v0" not in gymnasium.registry:   # a tabular model, e.g. an enumerated Minigrid task
        gymnasium.register("tirl/Tabular-v0", entry_point="tirl_core.env.model_env:TabularModelEnv")


_register_gym_env()


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
