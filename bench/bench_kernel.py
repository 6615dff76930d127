"""Kernel benchmark (issue 26): steps/s of the compiled step loop on the paper's 60x60 maze.

Runs whole Exp 3 runs (seed 0) at sparsity 0 (~6.5 M steps, no teaching signal) and 0.6 with the
null sink, ``--repeats`` times each, and prints the kernel's steps/s (time inside ``run_chunk`` only)
and the whole run's, min / median / max over the repeats, with the load average before and after.
Absolute figures on a shared machine: run it with ``nice -n 0`` when the load is lowest, and compare
commits by running this script on each under the same load. Figures, not assertions.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tirl_core.engine.runner import Engine, NullSink, _train  # noqa: E402
from tirl_core.spec.config import load_config  # noqa: E402


def one_run(cfg) -> tuple[int, float, float, float]:
    """(steps, wall seconds inside the kernel, CPU seconds of this thread inside it, wall seconds of the
    whole run) of one run of ``cfg``. The CPU time leaves out the time the thread waited for a core."""
    eng = Engine.build(cfg)
    kernel_step, inside = eng.step, [0.0, 0.0]

    def timed_step():
        t, c = time.perf_counter(), time.thread_time()
        out = kernel_step()
        inside[0] += time.perf_counter() - t
        inside[1] += time.thread_time() - c
        return out

    eng.step = timed_step
    t0 = time.perf_counter()
    result = _train(cfg, eng, NullSink(), None, "bench", t0)
    return result.total_steps, inside[0], inside[1], time.perf_counter() - t0


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5, help="runs per case")
    ap.add_argument("--sparsity", type=float, nargs="*", default=[0.0, 0.6])
    args = ap.parse_args()
    one_run(load_config("exp3", sparsity=0.6, sets=["train.max_episodes=1"]))   # compile / load the cache
    print(f"kernel benchmark: exp3 preset, 60x60 thin dfs maze, seed 0, null sink; {os.cpu_count()} cores; "
          f"load before {load()}")
    print("M steps/s, min / median / max over the repeats: of the kernel (wall time inside run_chunk), of the "
          "kernel per CPU second of its thread, and of the whole run (wall)")
    print(f"{'case':14} {'steps':>10} {'kernel (wall)':>24} {'kernel (thread CPU)':>24} {'whole run (wall)':>24}")
    for sp in args.sparsity:
        cfg = load_config("exp3", sparsity=sp)
        figures = []
        for _ in range(args.repeats):
            steps, inside, cpu, wall = one_run(cfg)
            figures.append((steps / inside / 1e6, steps / cpu / 1e6, steps / wall / 1e6))
        cells = [f"{min(f):.3f} / {statistics.median(f):.3f} / {max(f):.3f}" for f in zip(*figures)]
        print(f"sparsity {sp:<5g} {steps:>10,} {cells[0]:>24} {cells[1]:>24} {cells[2]:>24}", flush=True)
    print(f"load after {load()}")


if __name__ == "__main__":
    main()
