"""A teacher's error-model table (``teachers.N.error``): the model, its parameters and ranges, and the
rule that a parameter set under a model that does not use it is a config error. What each model
does: ``error_models`` (the tables) and docs/teachers.md (the literature)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .fields import MAX_EPISODES, param
from .text import ConfigError

# How an erroneous teacher is wrong (ErrorConfig.model). What each does, its parameters and its
# source in the literature: tirl_core/teachers/error_models.py (MODELS) and docs/teachers.md.
ERROR_MODELS = ("zone", "regional", "mistake", "boltzmann", "drift", "biased", "adversarial", "delayed")
ERROR_CHANNELS = ("both", "instructions", "feedback")
ERROR_SCOPES = ("everywhere", "zones")


@dataclass
class ErrorConfig:
    """How the teacher is wrong while a schedule phase makes it ``erroneous`` (docs/teachers.md).

    One table per teacher: the model and its parameters. A parameter belongs to the models named in
    its doc; giving it a non-default value under another model is a config error (a typo guard).
    """

    model: str = param("zone", "error model: zone (wrong inside its zones, the paper's), regional, mistake, boltzmann, "
                       "drift, biased, adversarial, delayed (docs/teachers.md)", choices=ERROR_MODELS)
    channels: str = param("both", "signals the model corrupts: both, instructions (feedback stays right) or feedback "
                          "(instructions stay right)", choices=ERROR_CHANNELS)
    scope: str = param("everywhere", "where a model other than zone/regional applies: everywhere, or zones (inside "
                       "the teacher's zones only, an expert outside)", choices=ERROR_SCOPES,
                       models=("mistake", "boltzmann", "drift", "biased", "adversarial", "delayed"))
    p_in: float = param(1.0, "regional: probability of an erroneous signal inside the zones", ge=0, le=1,
                        models=("regional",))
    p_out: float = param(0.0, "regional: probability of an erroneous signal outside the zones", ge=0, le=1,
                         models=("regional",))
    eps: float = param(0.1, "mistake: probability of an erroneous signal", ge=0, le=1, models=("mistake",))
    beta: float = param(1.0, "boltzmann: rationality in 1/steps: instructions ~ softmax(beta Q*), feedback +1 with "
                        "probability sigmoid(beta advantage); >= 1500 is the expert exactly", ge=0, le=1e12,
                        models=("boltzmann",))
    start: float = param(0.0, "drift: probability of an erroneous signal at episode 0", ge=0, le=1, models=("drift",))
    end: float = param(0.5, "drift: probability of an erroneous signal from episode `episodes` on", ge=0, le=1,
                       models=("drift",))
    episodes: int = param(100, "drift: episodes over which the probability moves linearly from start to end (at "
                               "most the episode bound)", ge=1, le=MAX_EPISODES, models=("drift",))
    action: int = param(1, "biased: the preferred action (0 up, 1 right, 2 down, 3 left)", ge=0, le=3,
                        models=("biased",))
    p: float = param(0.5, "biased: probability that an instruction is the preferred action and that the preferred "
                     "action gets +1", ge=0, le=1, models=("biased",))
    delay: int = param(3, "delayed: feedback judges the action this many steps earlier (none in an episode's first "
                       "steps)", ge=0, le=1000, models=("delayed",))


def check_error(error: ErrorConfig, path: str) -> None:
    """A parameter set away from its default under a model that does not use it is a mistake."""
    defaults = ErrorConfig()
    for f in dataclasses.fields(ErrorConfig):
        models = f.metadata.get("models")
        value = getattr(error, f.name)
        if models and error.model not in models and value != getattr(defaults, f.name):
            raise ConfigError(f"{path}.{f.name}={value!r} applies to model {' or '.join(models)}, "
                              f"not {error.model!r}")
