"""What the ``tirl`` command prints about a run, a maze's zones, a run in flight and a sweep's grid.

Text for a person at a terminal (or JSON for a script, ``tirl sweep --dry-run``); the documents these
lines read (``progress.json``, the run result, a zone report) are defined in the rooms below.
"""

from __future__ import annotations

import json
from pathlib import Path


def run_summary(result, cfg, run_dir) -> str:
    """``tirl run``'s summary: status, episodes, steps, speed and where the run is stored (``run_dir``:
    the run's folder, None when nothing was stored)."""
    lines = [
        f"run        {result.run_id}",
        f"experiment {cfg.experiment}   seed {cfg.seed}   teachers {len(cfg.teachers)}"
        + (f"   sparsity {cfg.teachers[0].sparsity:g}" if cfg.teachers else ""),
        f"status     {result.status}" + (f"  ({result.diverged}: the learned values overflowed)" if result.diverged
                                          else "" if result.converged else
                                          f"  (not converged: final streak {result.final_streak}/{cfg.train.success_streak})"),
        f"episodes   {result.episodes}",
        f"steps      {result.total_steps:,}",
        f"wall time  {result.wall_time_s:.2f} s   ({result.steps_per_s / 1e6:.2f} M steps/s)",
    ]
    if run_dir is not None:
        from tirl_logging.layout import RECORDING  # deferred: a command that stores nothing loads no store
        lines.append(f"stored in  {run_dir}")
        if (Path(run_dir) / RECORDING).exists():
            lines.append(f"replay     tirl open {result.run_id} --out {Path(run_dir).parent.parent}")
    return "\n".join(lines)


def zone_line(name: str, report: dict) -> str:
    """One line per teacher zone: its size, the optimal-path cells it covers, the cost of avoiding it."""
    detour = (f"avoiding it costs {report['detour_cost']:+d} moves ({report['avoiding_length']} vs "
              f"{report['optimal_length']})" if report["detour_cost"] is not None else "no route avoids it")
    return f"zone of {name}: {report['cells']} cells, {report['path_cells']} on the optimal path; {detour}"


def progress_line(run_id: str, doc: dict | None) -> str:
    """One line of ``tirl runs`` for a run in flight, from its ``progress.json`` (None: none yet)."""
    doc = doc or {}
    lengths, live = doc.get("lengths") or [], doc.get("live") or {}
    return (f"running {run_id}: episode {doc.get('episodes', 0)}/{doc.get('episode_budget', '?')}, "
            f"{doc.get('total_steps', 0):,} steps in {doc.get('wall_time_s', 0):.1f} s"
            + (f", last episode {lengths[-1]} steps" if lengths else "")
            + (f", live at {live.get('web') or live.get('grpc')}" if live else ""))


def grid_json(points, store) -> str:
    """``tirl sweep --dry-run``: a sweep's grid points (run id, key values, already complete in
    ``store`` or not; None: a store not made yet, the shared trajectory it reads or None) as one JSON
    document, with the number of trajectories the grid computes (``sweep.work_units``)."""
    from tirl_core.experiments.sweep import SharedGroup, work_units
    units = work_units(points, True)
    shared = {p.run_id: u.run_id for u in units if isinstance(u, SharedGroup) for p in u.points}
    rows = [{"run_id": p.run_id, "experiment": p.experiment, "seed": p.seed, "maze_size": p.config.maze.size,
             "n_teachers": len(p.config.teachers),
             "sparsity": p.config.teachers[0].sparsity if p.config.teachers else None,
             "episodes": p.config.train.episodes, "max_episodes": p.config.train.max_episodes,
             "shared": shared.get(p.run_id),
             "complete": bool(store is not None and store.is_complete(p.run_id, p.experiment))} for p in points]
    return json.dumps({"runs": rows, "total": len(rows), "trajectories": len(units),
                       "complete": sum(r["complete"] for r in rows)})
