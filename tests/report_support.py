"""A hand-built 6x6 maze and stores whose runs take routes chosen by hand (E3.avoids' tests).

The ring maze: the free cells are the border of a 6x6 grid, start (0, 0), goal (5, 4)::

    S . . . . .        the optimal route goes down column 0 and along row 5: 9 moves, 10 cells;
    . # # # # .        the other way round (row 0, column 5, one step left) is 11 moves, 12 cells.
    . # # # # .        The Exp 3 zone is the 2x2 square at rows 4-5, columns 0-1: on the optimal
    . # # # # .        route it holds (4, 0), (5, 0), (5, 1); the long way never enters it.
    . # # # # .
    . . . . G .

``scripted_run`` writes a real run folder (the engine's own run metadata, the store's own writer)
whose every episode walks a given route and whose stored maps are given: what a report reads,
chosen by hand, no engine training.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import tirl_logging
from tirl_core.engine.runner import Engine, EpisodeSummary, run_id_for
from tirl_core.spec.config import load_config
from tirl_core.spec.records import ACTION_DELTAS, ACTOR

RING = "S.....\n.####.\n.####.\n.####.\n.####.\n....G.\n"
N = 6
START, GOAL = (0, 0), (5, 4)
SHORT = [(0, 0), (1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (5, 1), (5, 2), (5, 3), (5, 4)]      # crosses the zone
LONG = [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (0, 5), (1, 5), (2, 5), (3, 5), (4, 5), (5, 5), (5, 4)]  # goes round
ZONE_CELLS = [(4, 0), (4, 1), (5, 0), (5, 1)]
ZONE_SETS = ["teachers.0.zones.0.row=4", "teachers.0.zones.0.col=0", "teachers.0.zones.0.edge=2"]


def ring_walls() -> np.ndarray:
    return np.array([[ch == "#" for ch in line] for line in RING.splitlines()], dtype=bool)


def zone_mask() -> np.ndarray:
    mask = np.zeros((N, N), dtype=bool)
    for rc in ZONE_CELLS:
        mask[rc] = True
    return mask


def state(rc) -> int:
    return rc[0] * N + rc[1]


def action(a, b) -> int:
    """The action that moves from cell ``a`` to the neighbouring cell ``b``."""
    return int(np.flatnonzero((ACTION_DELTAS == (b[0] - a[0], b[1] - a[1])).all(axis=1))[0])


def route_policy(route: list) -> np.ndarray:
    """(N*N, 4) pi: the route's move with probability 1 on its cells, uniform elsewhere."""
    pi = np.full((N * N, 4), 0.25, dtype=np.float32)
    for a, b in zip(route, route[1:]):
        pi[state(a)] = 0.0
        pi[state(a), action(a, b)] = 1.0
    return pi


def ring_config(maze_file: Path, preset: str, seed: int, sparsity: float):
    sets = ["maze.generator=file", f"maze.file={maze_file}"] + (ZONE_SETS if preset == "exp3" else [])
    return load_config(preset, sets=sets, sparsity=sparsity, seed=seed)


def scripted_run(root: Path, cfg, route: list, v: np.ndarray, trust: np.ndarray, episodes: int = 3) -> str:
    """Write one complete run under ``root``: ``episodes`` episodes, each walking ``route`` (every
    one a success), the actor's pi the route's moves, the critic ``v`` and the trust map ``trust``
    ((N, N) each) at the end of every episode. Returns its run id."""
    eng = Engine.build(cfg)
    rid = run_id_for(cfg)
    meta = eng.meta(rid)
    zone = meta.teachers.zone[0].astype(bool)
    free = ~ring_walls().ravel()          # the engine's zone means are over free cells
    sink = tirl_logging.make_run_sink(root, rerun=False, progress=False)
    sink.start(meta)
    states = np.array([state(rc) for rc in route[:-1]], dtype=np.int32)
    nxt = np.array([state(rc) for rc in route[1:]], dtype=np.int32)
    n = len(states)
    flat_trust = trust.ravel().astype(np.float32)
    total = 0
    for e in range(episodes):
        reward = np.full(n, -0.1 / N ** 2, dtype=np.float32)
        reward[-1] += 1.0
        sink.chunk({
            "episode": np.full(n, e, np.int32), "step": np.arange(n, dtype=np.int32),
            "global_step": np.arange(total, total + n, dtype=np.int64), "state": states,
            "action": np.array([action(a, b) for a, b in zip(route, route[1:])], dtype=np.int8), "reward": reward,
            "next_state": nxt, "terminal": np.arange(n) == n - 1, "chooser": np.full(n, ACTOR, np.int8),
            "td_agent": np.zeros(n, np.float32), "instruction_t0": np.full(n, -1, np.int8),
            "feedback_t0": np.zeros(n, np.int8), "trust_t0": flat_trust[states], "in_zone_t0": zone[states],
            "td_teacher_t0": np.full(n, np.nan, np.float32), "trust_updates_t0": np.zeros(n, np.uint8),
            "followed_t0": np.zeros(n, bool)})
        total += n
        sink.episode(EpisodeSummary(
            episode=e, length=n, success=True, reached_goal=True, episode_return=float(reward.sum()),
            wall_time_s=0.001, steps_total=total, counters=np.zeros((1, 6), np.int64), phase=np.zeros(1, np.int64),
            behaviour=[cfg.teachers[0].schedule[0].behaviour],
            trust_in_zone=np.array([flat_trust[zone & free].mean() if zone.any() else np.nan]),
            trust_out_zone=np.array([flat_trust[~zone & free].mean()]), trust=flat_trust[None, :],
            h=np.zeros((1, N * N, 4), np.float32), v=v.ravel().astype(np.float32), policy=route_policy(route)))
    sink.end("converged", {"episodes": episodes, "total_steps": total, "wall_time_s": 0.01, "converged": True,
                           "final_streak": episodes})
    return rid


def scripted_store(root: Path, exp3_route: list, *, seeds=(0, 1, 2), sparsity: float = 0.6) -> Path:
    """Exp 1 runs taking the short route and Exp 3 runs taking ``exp3_route``, on the ring maze.

    V at the end: Exp 1 learned the maze (0.4 on the zone's path cells, 0.2 on the cells before them),
    Exp 3 holds the zone low (0.05 there, 0.2 before). Trust: the expert's 0.9 everywhere; the Exp 3
    teacher's 0.2 inside the zone, 0.9 outside."""
    root.mkdir(parents=True, exist_ok=True)
    maze_file = root.parent / "ring.txt"
    maze_file.write_text(RING)
    zone = zone_mask()
    before = [(1, 0), (2, 0), (3, 0)]
    for preset, route, v_zone, t_zone in (("exp1", SHORT, 0.4, 0.9), ("exp3", exp3_route, 0.05, 0.2)):
        v = np.full((N, N), 0.1)
        for rc in before:
            v[rc] = 0.2
        v[zone] = v_zone
        trust = np.where(zone, t_zone, 0.9)
        for seed in seeds:
            scripted_run(root, ring_config(maze_file, preset, seed, sparsity), route, v, trust)
    return root
