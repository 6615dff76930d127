"""The paper's reproduction grid as data: Exp 1-4, the baselines, and every named reading.

``reproduction_blocks(quick)`` lists sweep blocks; ``tirl reproduce`` runs them into one store and
then builds the report from that store (``tirl_report.build``). Block names are the reading
variants of the contract (``records.VARIANTS``); a run's ``variant`` label is derived from its
resolved config by ``records.variant_of`` (nothing is stored twice).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tirl_core.spec.records import PLACEMENT_EXPERIMENT, PLACEMENT_FRACTIONS, PLACEMENT_SPARSITY, VARIANTS

PAPER_SPARSITIES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
PAPER_SEEDS = 20
PAPER_PRESETS = ("exp1", "exp2", "exp3", "exp4")
# Experiments with an erroneous teacher: where readings and baselines can differ from each other.
# At sparsity 0 the teacher is silent and every reading gives the same run, so variants skip it.
VARIANT_PRESETS = ("exp2", "exp3", "exp4")
VARIANT_SPARSITIES = (0.2, 0.6, 1.0)

# Why runs carry a trapped guard (measured on the 60x60 maze, Table I; docs/readings.md, point 7):
# - On the first wave's wall-cell maze, Exp 3 agents at high sparsity were *trapped*: in one-cell
#   corridors a wrong instruction can only mean "go back" or "bump", trust stayed ~0.9 and every
#   episode was cut after 100 * size^2 = 360,000 steps (1.1 G steps for one run under the engine's
#   3000-episode guard). On the thin-wall maze (the default now) no paper-reading run is trapped.
# - A run may still be trapped under another reading, a zone on a bottleneck (bench/avoidance.py:
#   Exp 3 with the zone at 0.8 of the path, where no route avoids it, traps 5/5 runs) or a custom
#   maze, so every run of the grid stops after TRAPPED_AFTER consecutive cut episodes (outcome
#   ``trapped``; a trapped run then costs at most ~9 M steps). Not fewer: without a teacher (and at
#   sparsity 0) the first episodes of a 60x60 run are often cut while the agent still learns; a
#   guard of 3 stopped 9 of 20 such runs, which without it all converge, after up to 12 cuts in a
#   row (seed 0, 13.9 M steps; measured with the guard off, seeds 0-19 of Exp 3 at sparsity 0), and
#   the one Exp 3 run it stopped at sparsity 1.0 (seed 6) converges after 11 cuts, 8 in a row.
#   A trapped run is reported as such (never averaged in as converged); its steps are a lower bound.
TRAPPED_AFTER = 25
GUARD_SETS = [f"train.stop_after_cut_episodes={TRAPPED_AFTER}"]
VARIANT_SEEDS = 10
TRAP_CELL = ("exp3", 1.0)
TRAP_CELL_SEEDS = 3
# E3.avoids ("the agent's policy avoided the teacher's erroneous zone"): where the zone sits sets what
# avoiding it costs (its detour) and whether a run can pass it at all: the placement blocks run Exp 3
# with the zone centred at other fractions of the optimal path (the preset: 0.5; records.PLACEMENT_*).

@dataclass
class Block:
    name: str                      # "paper", "no-teacher", or a VARIANTS key
    presets: tuple
    sparsities: tuple
    seeds: int
    sets: list = field(default_factory=list)
    rerun: bool = False            # write .rrd recordings (paper runs only: the viewer's use case)


def reproduction_blocks(quick: bool = False) -> list[Block]:
    """The full grid (480 paper runs + baselines + readings + zone placements) or a quick one.

    A logical block (``paper``, ``no-teacher``, a VARIANTS key) is split into one Block per preset and
    sparsity of the same name (the trap cell runs fewer seeds, see above)."""
    seeds = 3 if quick else PAPER_SEEDS
    sparsities = (0.0, 0.6, 1.0) if quick else PAPER_SPARSITIES
    variant_sparsities = (0.6,) if quick else VARIANT_SPARSITIES
    variant_seeds = 3 if quick else VARIANT_SEEDS
    trap_seeds = min(variant_seeds, TRAP_CELL_SEEDS)

    def split(name, presets, sps, n_seeds, sets=(), rerun=False, trap_seeds=None):
        out = []
        for preset in presets:
            for s in sps:
                n = trap_seeds if trap_seeds is not None and (preset, s) == TRAP_CELL else n_seeds
                out.append(Block(name, (preset,), (s,), n, GUARD_SETS + list(sets), rerun))
        return out

    blocks = split("paper", PAPER_PRESETS, sparsities, seeds, rerun=True)
    blocks.append(Block("no-teacher", ("none",), (None,), seeds, list(GUARD_SETS)))
    for name, sets in VARIANTS.items():
        blocks += split(name, VARIANT_PRESETS, variant_sparsities, variant_seeds, sets, trap_seeds=trap_seeds)
    for fraction in PLACEMENT_FRACTIONS:
        blocks += split("paper", ("exp3",), (PLACEMENT_SPARSITY,), variant_seeds,
                        [f"experiment={PLACEMENT_EXPERIMENT}", f"teachers.0.zones.0.path_fraction={fraction}"])
    return blocks


def reproduction_points(quick: bool = False, sets: list[str] | tuple = (), rerun: bool = True) -> list:
    """Every grid point of every block, resolved, each once; recordings only where the block wants them."""
    from .sweep import expand_grid
    points, seen = [], set()
    for block in reproduction_blocks(quick):
        for p in expand_grid(block.presets, block.sparsities, range(block.seeds), (), list(block.sets) + list(sets)):
            if p.run_id in seen:
                continue
            seen.add(p.run_id)
            p.sink_options = {"rerun": block.rerun and rerun}
            points.append(p)
    return points


def teacher_suite_points(quick: bool = False, sets: list[str] | tuple = (), rerun: bool = False) -> list:
    """Every run of the teachers suite (``teacher_suite``), resolved: models x levels x sparsities x
    trust sources x seeds, the advice models on their cells, then the no-teacher baseline. ``sets``
    apply to every run."""
    from . import teacher_suite as T
    from .sweep import expand_grid
    seeds = range(T.QUICK_SEEDS if quick else T.SEEDS)
    points, seen = [], set()
    blocks = [(T.suite_sets(level, trust), T.SPARSITIES) for m in T.MODELS for level in m.levels
              for trust in T.TRUST_SOURCES]
    blocks += [(T.suite_sets(level, "model", advice), sparsities) for level, sparsities in T.advice_cells(quick)
               for advice in T.ADVICE]
    # The baseline has no teacher: --set teachers.* (e.g. a smaller zone) does not apply to it.
    blocks.append((["teachers=[]"], (None,)))
    for fixed, sparsities in blocks:
        extra = [s for s in sets if not (fixed == ["teachers=[]"] and s.startswith("teachers"))]
        for p in expand_grid([T.PRESET], sparsities, seeds, (), list(fixed) + extra):
            if p.run_id in seen:
                continue
            seen.add(p.run_id)
            p.sink_options = {"rerun": rerun}
            points.append(p)
    return points
