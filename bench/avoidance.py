"""Why does (or doesn't) Exp 3's final policy avoid the teacher's zone? Zone placements side by side.

Usage: python bench/avoidance.py [N_SEEDS] [SPARSITY]
Per placement of the 10x10 zone along the optimal path (``path_fraction``), over seeds 0..N-1 of
the 60x60 default maze (paper reading, Table I): the zone's optimal-path cells and detour cost,
the steps the agent spent inside the zone in its first 10 episodes (how long it was held there),
the critic's V inside the zone against V on the optimal path outside it at the end, and the share
of the final greedy path that lies in the zone against the optimal path's share ("avoids" when it
is at most half of it, the report's criterion).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.experiments.reproduce import GUARD_SETS  # noqa: E402
from tirl_core.engine.runner import MemorySink, run  # noqa: E402

PLACEMENTS = (0.2, 0.35, 0.5, 0.65, 0.8)


def greedy_cells(policy: np.ndarray, nxt: np.ndarray, start: int, goal: int) -> tuple[list, bool]:
    s, seen, path = start, set(), []
    while s not in seen:
        seen.add(s)
        path.append(s)
        if s == goal:
            return path, True
        s = int(nxt[s, int(np.argmax(policy[s]))])
    return path, False


def measure(fraction: float, sparsity: float, seeds: range) -> dict:
    rows = []
    for seed in seeds:
        sets = GUARD_SETS + [f"teachers.0.zones.0.path_fraction={fraction}"]
        sink = MemorySink()
        result = run(load_config("exp3", sets=sets, sparsity=sparsity, seed=seed), sink)
        maze, zone = sink.meta.env.maze, sink.meta.teachers.zone[0]
        report = maze.zone_report(zone)
        steps = sink.steps
        early = steps["episode"] < 10
        held = int(steps["in_zone_t0"][early].sum())
        last = sink.episodes[-1]
        path_states = np.array([maze.state(r, c) for r, c in sink.meta.env.path])
        v_in = float(last.v[zone].mean())
        v_out = float(last.v[path_states[~zone[path_states]]].mean())
        cells, reached = greedy_cells(last.policy, maze.transitions(), maze.start_state, maze.goal_state)
        share = float(np.mean(zone[cells])) if reached else np.nan
        rows.append({"status": result.status, "path_cells": report["path_cells"], "detour": report["detour_cost"],
                     "optimal_share": float(np.mean(zone[path_states])), "held": held, "v_in": v_in,
                     "v_out": v_out, "share": share, "reached": reached, "steps": result.total_steps})
    return rows


def main() -> None:
    n_seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    sparsity = float(sys.argv[2]) if len(sys.argv) > 2 else 0.6
    print(f"exp3, 60x60, sparsity {sparsity}, seeds 0..{n_seeds - 1}, 10x10 zone at path_fraction")
    print(f"{'fraction':>8} {'path cells':>10} {'detour':>6} {'held (ep 0-9)':>14} {'V in zone':>10} "
          f"{'V path out':>10} {'greedy share':>12} {'optimal share':>13} {'avoids':>7} {'reaches':>8}")
    for fraction in PLACEMENTS:
        rows = measure(fraction, sparsity, range(n_seeds))
        share = np.array([r["share"] for r in rows])
        opt = rows[0]["optimal_share"]
        avoids = int(np.sum(share[~np.isnan(share)] <= opt / 2))
        print(f"{fraction:8.2f} {rows[0]['path_cells']:10d} {str(rows[0]['detour']):>6} "
              f"{np.mean([r['held'] for r in rows]):14,.0f} {np.mean([r['v_in'] for r in rows]):10.3f} "
              f"{np.mean([r['v_out'] for r in rows]):10.3f} {np.nanmean(share) if (~np.isnan(share)).any() else float('nan'):12.3f} "
              f"{opt:13.3f} {avoids:>3}/{n_seeds:<3} {sum(r['reached'] for r in rows):>4}/{n_seeds}", flush=True)


if __name__ == "__main__":
    main()
