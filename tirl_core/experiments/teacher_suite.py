"""The teachers suite as data: error models x parameter levels x sparsities x trust sources x seeds.

``tirl reproduce --suite teachers`` runs these points (``reproduce.teacher_suite_points``) into one
store (experiment ``teachers``, the ``teachers`` preset) and builds ``tirl_report.teachers_suite``'s
report from it; both read this module (config and records only: no engine). Each model level is
run with the trust model, with ``trust=off`` (instructions always followed) and ``trust=oracle``
(trust = the teacher's true correctness), so the report can say what trust buys; a no-teacher
baseline on the same maze gives the third reference.
"""

from __future__ import annotations

from dataclasses import dataclass

PRESET = "teachers"
SPARSITIES = (0.2, 0.6, 1.0)
SEEDS, QUICK_SEEDS = 10, 3
TRUST_SOURCES = ("model", "off", "oracle")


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


def suite_sets(level: str, trust: str) -> list[str]:
    return [f"teachers.0.error={level}", f"reading.trust={trust}"]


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
