"""The two wall models side by side on Exp 3 (docs/readings.md, point 7): why thin walls are the default.

Usage: python bench/maze_models.py [N_SEEDS] [SPARSITY ...]
Per model and sparsity, over seeds 0..N-1 of the 60x60 default maze (Table I, paper reading), with
a trapped guard of 3 consecutive cut episodes (a wall-cell run is then bounded): runs converged / trapped, cut
episodes, mean total steps, and trust on the last trajectory inside the zone, plus the maze's own
numbers (free cells, corridor share, zone path cells and detour cost).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.env.maze_generators import build_maze

from tirl_core.engine.runner import MemorySink, run  # noqa: E402
from tirl_core.env.tabular import TabularEnv  # noqa: E402
from tirl_core.teachers.behaviours import build_teachers  # noqa: E402

MODELS = {"thin": ["maze.model=thin"], "cells": ["maze.model=cells"]}
# Tighter than tirl reproduce's guard: a trapped wall-cell run stops after ~1 M steps.
GUARD_SETS = ["train.stop_after_cut_episodes=3"]


def maze_facts(sets: list[str]) -> str:
    cfg = load_config("exp3", sets=sets)
    maze = build_maze(cfg.maze)
    free = ~maze.walls.ravel()
    here = np.arange(maze.n_states)[:, None]
    exits = (maze.transitions() != here).sum(axis=1)
    env = TabularEnv.from_maze(maze, cfg.train.step_cut_factor)
    report = maze.zone_report(build_teachers(cfg.teachers, env, 0).zone[0])
    return (f"{int(free.sum())} free cells, {np.mean(exits[free] <= 2):.0%} with at most two exits, optimal path "
            f"{report['optimal_length']} moves; zone: {report['path_cells']} path cells, detour cost "
            f"{report['detour_cost']}")


def measure(sets: list[str], sparsity: float, seeds: range) -> dict:
    out = {"converged": 0, "trapped": 0, "cut": 0, "steps": [], "inside": [], "wall": 0.0}
    for seed in seeds:
        sink = MemorySink()
        t0 = time.perf_counter()
        result = run(load_config("exp3", sets=sets + GUARD_SETS, sparsity=sparsity, seed=seed), sink)
        out["wall"] += time.perf_counter() - t0
        out["converged"] += result.status == "converged"
        out["trapped"] += result.status == "trapped"
        out["cut"] += sum(not e.reached_goal for e in sink.episodes)
        out["steps"].append(result.total_steps)
        steps = sink.steps
        last = steps["episode"] == steps["episode"].max()
        in_zone = steps["in_zone_t0"][last]
        if in_zone.any():
            out["inside"].append(float(steps["trust_t0"][last][in_zone].mean()))
    return out


def main() -> None:
    n_seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    sparsities = [float(v) for v in sys.argv[2:]] or [0.2, 0.6, 1.0]
    print(f"exp3, 60x60, paper reading, seeds 0..{n_seeds - 1}, guard {GUARD_SETS[0]}")
    for model, sets in MODELS.items():
        print(f"{model:6} maze: {maze_facts(sets)}")
    print(f"{'model':6} {'sparsity':>8} {'converged':>10} {'trapped':>8} {'cut eps':>8} {'mean steps':>12} "
          f"{'trust in zone':>14} {'wall s':>7}")
    for sparsity in sparsities:
        for model, sets in MODELS.items():
            m = measure(sets, sparsity, range(n_seeds))
            inside = f"{np.mean(m['inside']):.2f}" if m["inside"] else "–"
            print(f"{model:6} {sparsity:8g} {m['converged']:>5}/{n_seeds:<4} {m['trapped']:>8} {m['cut']:>8} "
                  f"{np.mean(m['steps']):12,.0f} {inside:>14} {m['wall']:7.1f}", flush=True)


if __name__ == "__main__":
    main()
