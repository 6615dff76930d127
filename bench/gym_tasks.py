"""TIRL on Gymnasium's tabular tasks: the numbers of docs/gymnasium.md, side by side.

Usage: python bench/gym_tasks.py [N_SEEDS]
Per task: steps to convergence (or of the first 10 episodes, or reached-goal rate) without a
teacher and with an expert, over seeds 0..N-1; and, with an erroneous teacher whose zone the agent
cannot route around, the trust the agent had in it at its steps inside / outside the zone during
the last 50 of 300 episodes (Tthr = 0.6). Table I agent unless the task's settings say otherwise.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.env.gym_tasks import for_env  # noqa: E402
from tirl_core.engine.runner import MemorySink, run  # noqa: E402

FROZEN = ("FrozenLake-v1", {"map_name": "8x8", "is_slippery": False}, [])
SLIPPERY = ("FrozenLake-v1", {"map_name": "4x4", "is_slippery": True}, [])
CLIFF = ("CliffWalking-v1", None, ["env.reward_scale=0.01", "agent.alpha_actor=0.3"])
TAXI = ("Taxi-v4", None, ["env.reward_scale=0.05", "agent.alpha_actor=0.3"])
ZONES = {"FrozenLake-v1": 'teachers.0.zones=[{kind="mask", cells=[[4,6],[4,7],[5,5],[5,7],[6,5],[6,7],[7,5],[7,6]]}]',
         "CliffWalking-v1": 'teachers.0.zones=[{kind="mask", cells=[[0,5],[1,5],[2,5],[0,6],[1,6],[2,6]]}]'}


def one(task, preset: str, sparsity, seed: int, sets=()) -> tuple:
    env_id, kwargs, base = task
    cfg = for_env(load_config(preset, sets=[f'env.id="gym:{env_id}"', *base, *sets], sparsity=sparsity, seed=seed),
                  kwargs=kwargs)
    sink = MemorySink()
    return run(cfg, sink), sink


def learning(task, name: str, seeds, sets=(), measure="total") -> None:
    for label, preset, sp in (("no teacher", "none", None), ("expert 0.3", "exp1", 0.3), ("expert 0.6", "exp1", 0.6)):
        values, converged = [], 0
        for seed in seeds:
            result, sink = one(task, preset, sp, seed, sets)
            converged += result.status == "converged"
            if measure == "first10":
                values.append(sum(e.length for e in sink.episodes[:10]))
            elif measure == "reached":
                values.append(np.mean([e.reached_goal for e in sink.episodes[-200:]]))
            else:
                values.append(result.total_steps)
        v = np.array(values, dtype=float)
        print(f"| {name} | {label} | {measure} | {np.median(v):,.3g} | {v.min():,.3g} .. {v.max():,.3g} | "
              f"{converged}/{len(seeds)} |", flush=True)


def trust(task, seeds) -> None:
    inside, outside = [], []
    for seed in seeds:
        result, sink = one(task, "exp3", 0.6, seed, [ZONES[task[0]], "train.episodes=300", "train.max_episodes=300"])
        st = sink.steps
        late, zone = st["episode"] >= result.episodes - 50, st["in_zone_t0"]
        inside.append(float(st["trust_t0"][late & zone].mean()) if (late & zone).any() else float("nan"))
        outside.append(float(st["trust_t0"][late & ~zone].mean()))
    print(f"| {task[0]} | seeds {list(seeds)} | " + ", ".join(f"{v:.2f}" for v in inside) + " | "
          + ", ".join(f"{v:.2f}" for v in outside) + " |", flush=True)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    seeds = range(n)
    print("| task | teacher | measure | median | range | converged |\n|---|---|---|---|---|---|")
    learning(FROZEN, "FrozenLake 8x8", seeds, ["train.max_episodes=1500"])
    learning(CLIFF, "CliffWalking", seeds, ["train.episodes=10", "train.max_episodes=10"], measure="first10")
    learning(CLIFF, "CliffWalking", seeds, ["train.max_episodes=300"])
    learning(SLIPPERY, "FrozenLake 4x4 slippery", seeds, ["train.episodes=600", "train.max_episodes=600"],
             measure="reached")
    learning(TAXI, "Taxi-v4", seeds, ["train.max_episodes=200"])
    print("\n| task | seeds | trust in zone (last 50 episodes) | trust outside |\n|---|---|---|---|")
    trust(FROZEN, seeds)
    trust(CLIFF, seeds)


if __name__ == "__main__":
    main()
