"""The teachers suite as data: error models x parameter levels x sparsities x trust sources x seeds, and
the advice models (``agent.advice``) beside TIRL's trust on the same teachers.

``tirl reproduce --suite teachers`` runs these points (``reproduce.teacher_suite_points``) into one
store (experiment ``teachers``, the ``teachers`` preset) and builds ``tirl_report.teachers_report``'s
report from it; both read this module (config and records only: no engine). Each model level is
run with the trust model, with ``trust=off`` (instructions always followed) and ``trust=oracle``
(trust = the teacher's true correctness), so the report can say what trust buys; a no-teacher
baseline on the same maze gives the third reference.

The advice axis: every other advice model (``ADVICE``, config.ADVICE_MODELS) runs on the cells of
``advice_cells`` (the quick grid: each model's first level at sparsity 0.6, so it stays a few minutes),
with the trust source left to the model (``reading.trust = model``). TIRL's runs of those cells are the
trust-model runs above (no ``agent.advice`` set: the same run ids), so the leaderboard compares every
advice model with TIRL, trust=off, trust=oracle and no teacher on the same cells and seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

from tirl_core.spec.config import ADVICE_MODELS

PRESET = "teachers"
SPARSITIES = (0.2, 0.6, 1.0)
SEEDS, QUICK_SEEDS = 10, 3
TRUST_SOURCES = ("model", "off", "oracle")
TIRL = ADVICE_MODELS[0]
ADVICE = ADVICE_MODELS[1:]             # the advice models run beside TIRL's trust
QUICK_ADVICE_SPARSITIES = (0.6,)


@dataclass(frozen=True)
class SuiteModel:
    """One row of the report: a name, what it tests, and its levels (each a teachers.0.error table)."""

    name: str
    about: str
    levels: tuple[str, ...]


MODELS: tuple[SuiteModel, ...] = (
    SuiteModel("zone", "the paper's teacher: always wrong in its zone, right elsewhere", ("{model='zone'}",)),
    SuiteModel("regional", "less reliable in its zone than outside (CLUE)",
               ("{model='regional', p_in=0.8, p_out=0.05}", "{model='regional', p_in=0.5, p_out=0.2}")),
    SuiteModel("mistake", "uniform random mistakes everywhere (B-Pref)",
               tuple(f"{{model='mistake', eps={e}}}" for e in (0.1, 0.3, 0.5))),
    SuiteModel("boltzmann", "Boltzmann-rational: errors where actions are close in value (B-Pref stochastic)",
               tuple(f"{{model='boltzmann', beta={b}}}" for b in (0.5, 1.0, 2.0))),
    SuiteModel("drift", "reliability that changes over the first 50 episodes: tiring, learning",
               ("{model='drift', start=0.0, end=0.5, episodes=50}", "{model='drift', start=0.5, end=0.0, episodes=50}")),
    SuiteModel("biased", "prefers 'left' (rarely optimal towards a bottom-right goal)",
               tuple(f"{{model='biased', action=3, p={p}}}" for p in (0.3, 0.6))),
    SuiteModel("adversarial", "the worst action and inverted feedback in its zone",
               ("{model='adversarial', scope='zones'}",)),
    SuiteModel("delayed", "feedback about an earlier action (reaction lag), instructions right",
               tuple(f"{{model='delayed', delay={d}}}" for d in (1, 5))),
    SuiteModel("wrong feedback", "right instructions, flipped feedback in its zone",
               ("{model='zone', channels='feedback'}",)),
    SuiteModel("wrong instructions", "wrong instructions in its zone, right feedback",
               ("{model='zone', channels='instructions'}",)),
)


def suite_sets(level: str, trust: str, advice: str = TIRL) -> list[str]:
    """The --set list of one suite cell (TIRL's runs set no agent.advice: their run ids stay the same)."""
    return [f"teachers.0.error={level}", f"reading.trust={trust}"] + ([] if advice == TIRL else
                                                                     [f"agent.advice={advice}"])


def advice_cells(quick: bool) -> list[tuple[str, tuple[float, ...]]]:
    """(level, sparsities) the advice models run on: every level and sparsity, or with ``quick`` each
    model's first level at QUICK_ADVICE_SPARSITIES."""
    if quick:
        return [(m.levels[0], QUICK_ADVICE_SPARSITIES) for m in MODELS]
    return [(level, SPARSITIES) for m in MODELS for level in m.levels]


def model_of(error_setup: str) -> str | None:
    """The suite model a run belongs to, from its error_setup key column (None: not a suite level)."""
    from tirl_core.spec.config import from_dict
    from tirl_core.spec.error_config import ErrorConfig
    from tirl_core.spec.text import parse_value
    from tirl_core.spec.records import error_label
    for m in MODELS:
        for level in m.levels:
            if error_label(from_dict(ErrorConfig, parse_value(level))) == error_setup:
                return m.name
    return None
