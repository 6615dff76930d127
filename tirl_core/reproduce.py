"""The paper's reproduction grid as data: Exp 1-4, the baselines, and every named reading.

``reproduction_blocks(quick)`` lists sweep blocks; ``tirl reproduce`` runs them into one store and
then builds the report from that store (dashboard.report). Block names become the ``variant``
label of their runs in the report, through the run's resolved config (nothing is stored twice).
"""

from __future__ import annotations

from dataclasses import dataclass, field

PAPER_SPARSITIES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
PAPER_SEEDS = 20
PAPER_PRESETS = ("exp1", "exp2", "exp3", "exp4")
# Experiments with an erroneous teacher: where readings and baselines can differ from each other.
# At sparsity 0 the teacher is silent and every reading gives the same run, so variants skip it.
VARIANT_PRESETS = ("exp2", "exp3", "exp4")
VARIANT_SPARSITIES = (0.2, 0.6, 1.0)

# One change from the default reading at a time, plus the fully literal reading and the baselines.
VARIANTS: dict[str, list[str]] = {
    "literal": ["reading.td_gate=abs", "reading.no_feedback=zero", "reading.trust_state=s",
                "reading.wrong_instruction=random"],
    "td_gate=abs": ["reading.td_gate=abs"],
    "td_gate=none": ["reading.td_gate=none"],
    "no_feedback=zero": ["reading.no_feedback=zero"],
    "trust_state=s_prev": ["reading.trust_state=s_prev"],
    "wrong_instruction=random": ["reading.wrong_instruction=random"],
    "replay_sampling=without": ["reading.replay_sampling=without_replacement"],
    "replay_apply=batch": ["reading.replay_apply=batch"],
    "trust=off": ["reading.trust=off"],
    "trust=oracle": ["reading.trust=oracle"],
}


@dataclass
class Block:
    name: str                      # "paper", "no-teacher", or a VARIANTS key
    presets: tuple
    sparsities: tuple
    seeds: int
    sets: list = field(default_factory=list)
    rerun: bool = False            # write .rrd recordings (paper runs only: the viewer's use case)


def reproduction_blocks(quick: bool = False) -> list[Block]:
    """The full grid (480 paper runs + baselines + readings) or a quick one for a first look / CI."""
    seeds = 3 if quick else PAPER_SEEDS
    sparsities = (0.0, 0.6, 1.0) if quick else PAPER_SPARSITIES
    variant_sparsities = (0.6,) if quick else VARIANT_SPARSITIES
    blocks = [Block("paper", PAPER_PRESETS, sparsities, seeds, rerun=True),
              Block("no-teacher", ("none",), (None,), seeds)]
    for name, sets in VARIANTS.items():
        blocks.append(Block(name, VARIANT_PRESETS, variant_sparsities, seeds, list(sets)))
    return blocks


def variant_of(reading: dict, n_teachers: int) -> str:
    """The reproduction label of a run from its resolved ``reading`` table: paper default, a VARIANTS
    key, 'no-teacher', or 'custom' for any other combination."""
    from .config import ReadingConfig, to_dict
    if n_teachers == 0:
        return "no-teacher"
    default = to_dict(ReadingConfig())
    changed = {k: v for k, v in reading.items() if default.get(k) != v}
    if not changed:
        return "paper"
    for name, sets in VARIANTS.items():
        wanted = dict(s.removeprefix("reading.").split("=", 1) for s in sets)
        expected = {k: v for k, v in {**default, **wanted}.items() if default.get(k) != v}
        if changed == expected:
            return name
    return "custom"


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
