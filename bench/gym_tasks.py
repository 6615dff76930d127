"""TIRL on Gymnasium's and Minigrid's tabular tasks: the numbers of docs/gymnasium.md, side by side.

Usage: python bench/gym_tasks.py [N_SEEDS]
First, per task (FrozenLake 8x8, CliffWalking, Taxi, and the Minigrid tasks through their enumerated
models): its states (and how long the enumeration took), its layout, the expert's way from the start,
and the steps to convergence without a teacher and with an expert at sparsity 0.3 and 0.6 (medians
over seeds 0..N-1, how many converged). Then steps of the first 10 episodes and reached-goal rates
where convergence says little, and, with an erroneous teacher whose zone the agent cannot route
around, the trust the agent had in it at its steps inside / outside the zone during the last 50 of
300 episodes (Tthr = 0.6). Table I agent unless the task's settings say otherwise.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tirl_core.spec.config import ConfigError, load_config  # noqa: E402
from tirl_core.env.gym_tasks import for_env, minigrid_model, tabular_env  # noqa: E402
from tirl_core.engine.runner import MemorySink, run  # noqa: E402

FROZEN = ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}, [])
SLIPPERY = ("FrozenLake-v1", {"map_name": "4x4", "is_slippery": True}, [])
CLIFF = ("CliffWalking-v1", None, ["env.reward_scale=0.01", "agent.alpha_actor=0.3"])
TAXI = ("Taxi-v4", None, ["env.reward_scale=0.05", "agent.alpha_actor=0.3"])
MINIGRID = [(f"minigrid:{task}", None, []) for task in ("MiniGrid-Empty-8x8-v0", "MiniGrid-FourRooms-v0",
                                                       "MiniGrid-DoorKey-5x5-v0", "MiniGrid-LavaGapS5-v0")]
# (task, name, the longest run: max_episodes)
SUMMARY = [(FROZEN, "FrozenLake 8x8", 1500), (CLIFF, "CliffWalking", 300), (TAXI, "Taxi-v4", 200)] + [
    (task, task[0].split(":")[1], 2000) for task in MINIGRID]
# more Minigrid tasks, for their models only: how large, how long, which are refused
ENUMERATED = ("MiniGrid-Empty-16x16-v0", "MiniGrid-Unlock-v0", "MiniGrid-DoorKey-8x8-v0", "MiniGrid-DoorKey-16x16-v0",
              "MiniGrid-Dynamic-Obstacles-5x5-v0")
TEACHERS = (("no teacher", "none", None), ("expert 0.3", "exp1", 0.3), ("expert 0.6", "exp1", 0.6))
ZONES = {"FrozenLake-v1": 'teachers.0.zones=[{kind="mask", cells=[[4,6],[4,7],[5,5],[5,7],[6,5],[6,7],[7,5],[7,6]]}]',
         "CliffWalking-v1": 'teachers.0.zones=[{kind="mask", cells=[[0,5],[1,5],[2,5],[0,6],[1,6],[2,6]]}]'}


def one_config(task, preset: str = "none", sparsity=None, seed: int = 0, sets=()):
    env_id, kwargs, base = task
    full_id = env_id if env_id.startswith("minigrid:") else f"gym:{env_id}"
    return for_env(load_config(preset, sets=[f'env.id="{full_id}"', *base, *sets], sparsity=sparsity, seed=seed),
                   kwargs=kwargs)


def one(task, preset: str, sparsity, seed: int, sets=()) -> tuple:
    sink = MemorySink()
    return run(one_config(task, preset, sparsity, seed, sets), sink), sink


def summary(task, name: str, max_episodes: int, seeds) -> None:
    """One row: states, layout, the expert's way, steps to converge per teacher (median, converged)."""
    cfg = one_config(task)
    env = tabular_env(cfg)
    if cfg.env.is_minigrid:
        model = minigrid_model(cfg.env.gym_id, cfg.env.kwargs)
        rows, cols = model.shape
        states = f"{env.n_states:,} (enumerated in {model.seconds:.2f} s)"
        layout = f"{rows}x{cols} grid x 4 directions x {len(model.layers)} layer{'s' * (len(model.layers) > 1)}"
    else:
        states = f"{env.n_states:,}"
        layout = f"{env.shape[0]}x{env.shape[1]} grid" if env.has_grid else "none (state index)"
    cells = []
    for _, preset, sp in TEACHERS:
        results = [one(task, preset, sp, seed, [f"train.max_episodes={max_episodes}"])[0] for seed in seeds]
        converged = sum(r.status == "converged" for r in results)
        cells.append(f"{np.median([r.total_steps for r in results]):,.0f} ({converged}/{len(results)})")
    print(f"| {name} | {states} | {layout} | {len(env.path) - 1} steps, {len(env.action_names)} actions | "
          + " | ".join(cells) + " |", flush=True)


def learning(task, name: str, seeds, sets, measure: str) -> None:
    """Steps of the first 10 episodes (first10) or the share of the last 200 that reached the goal (reached)."""
    for label, preset, sp in TEACHERS:
        values = []
        for seed in seeds:
            _, sink = one(task, preset, sp, seed, sets)
            if measure == "first10":
                values.append(sum(e.length for e in sink.episodes[:10]))
            else:
                values.append(np.mean([e.reached_goal for e in sink.episodes[-200:]]))
        v = np.array(values, dtype=float)
        print(f"| {name} | {label} | {measure} | {np.median(v):,.3g} | {v.min():,.3g} .. {v.max():,.3g} |", flush=True)


def trust(task, name: str, seeds) -> None:
    inside, outside = [], []
    for seed in seeds:
        result, sink = one(task, "exp3", 0.6, seed, [ZONES[task[0]], "train.episodes=300", "train.max_episodes=300"])
        st = sink.steps
        late, zone = st["episode"] >= result.episodes - 50, st["in_zone_t0"]
        inside.append(float(st["trust_t0"][late & zone].mean()) if (late & zone).any() else float("nan"))
        outside.append(float(st["trust_t0"][late & ~zone].mean()))
    shown = [", ".join("–" if np.isnan(v) else f"{v:.2f}" for v in values) for values in (inside, outside)]
    print(f"| {name} | {seeds[0]}-{seeds[-1]} | {shown[0]} | {shown[1]} |", flush=True)


def enumeration(task: str) -> None:
    """A Minigrid task's model: its states, layers, actions and enumeration time, or why it is refused."""
    began = time.perf_counter()
    try:
        model = minigrid_model(task)
    except ConfigError as exc:
        print(f"| {task} | – | – | – | refused after {time.perf_counter() - began:.2f} s: {str(exc).split(': ', 1)[1]} |")
        return
    print(f"| {task} | {model.n_states:,} | {len(model.layers)} | {', '.join(model.action_names)} | "
          f"{model.seconds:.2f} s |", flush=True)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    seeds = list(range(n))
    print("| task | states | layout | expert's way, actions | steps to converge: no teacher | expert 0.3 | expert 0.6 |"
          "\n|---|---|---|---|---|---|---|")
    for task, name, max_episodes in SUMMARY:
        summary(task, name, max_episodes, seeds)
    print("\n| Minigrid task | states | layers | actions | enumeration |\n|---|---|---|---|---|")
    for task in ENUMERATED:
        enumeration(task)
    print("\n| task | teacher | measure | median | range |\n|---|---|---|---|---|")
    learning(CLIFF, "CliffWalking", seeds, ["train.episodes=10", "train.max_episodes=10"], "first10")
    learning(SLIPPERY, "FrozenLake 4x4 slippery", seeds, ["train.episodes=600", "train.max_episodes=600"], "reached")
    print("\n| task | seeds | trust in zone (last 50 episodes) | trust outside |\n|---|---|---|---|")
    trust(FROZEN, "FrozenLake 8x8", seeds)
    trust(CLIFF, "CliffWalking", seeds)


if __name__ == "__main__":
    main()
