"""Compare the named readings of the paper's open points on one preset (the figures in docs/readings.md).

Usage: python bench/readings.py PRESET SPARSITY N_SEEDS
Per reading: mean total steps, and the trust on the last episode's trajectory inside vs outside the
teacher-0 zone (the paper's Fig 5c/6 view); for exp2 the episode length before and after the swap.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tirl_core.spec.config import load_config  # noqa: E402
from tirl_core.spec.records import PAPER, VARIANTS as READINGS  # noqa: E402
from tirl_core.engine.runner import MemorySink, run  # noqa: E402

# The paper default first, then every named reading and baseline of the contract.
VARIANTS = {PAPER: [], **READINGS}


def measure(preset: str, sparsity: float, seeds: range, sets: list[str]) -> dict:
    total, inside, outside, before, after = [], [], [], [], []
    for seed in seeds:
        sink = MemorySink()
        result = run(load_config(preset, sets=sets, sparsity=sparsity, seed=seed), sink)
        steps = sink.steps
        last = steps["episode"] == steps["episode"].max()
        in_zone, trust = steps["in_zone_t0"][last], steps["trust_t0"][last]
        inside.append(trust[in_zone].mean() if in_zone.any() else np.nan)
        outside.append(trust[~in_zone].mean())
        total.append(result.total_steps)
        lengths = np.array([e.length for e in sink.episodes])
        if preset == "exp2":
            before.append(lengths[110:120].mean())
            after.append(lengths[120:130].mean())
    return {"steps": np.mean(total), "in": np.nanmean(inside), "out": np.mean(outside),
            "before": np.mean(before) if before else np.nan, "after": np.mean(after) if after else np.nan}


def main() -> None:
    preset, sparsity, n_seeds = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    print(f"{preset}, sparsity {sparsity}, seeds 0..{n_seeds - 1}")
    print(f"{'reading':34} {'total steps':>12} {'trust in zone':>14} {'outside':>8}"
          + ("  len 110-119 -> 120-129" if preset == "exp2" else ""))
    for name, sets in VARIANTS.items():
        m = measure(preset, sparsity, range(n_seeds), sets)
        extra = f"  {m['before']:8.0f} -> {m['after']:.0f}" if preset == "exp2" else ""
        print(f"{name:34} {m['steps']:12,.0f} {m['in']:14.2f} {m['out']:8.2f}{extra}")


if __name__ == "__main__":
    main()
