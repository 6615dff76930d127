"""When training stops, and with which outcome: the one stopping rule of ``tirl run`` (``runner._train``)
and of a ``Session`` (``Session.done`` / ``Session.result``).

After every episode the run's ``Tally`` counts it; ``Tally.outcome`` then says whether to stop. In the
order they are checked:

- ``diverged``: a learned table (as the sinks store it) holds NaN or inf: an overflowed critic or
  actor cannot learn on;
- ``converged``: ``train.success_streak`` successful episodes in a row (only when ``train.episodes``
  is 0, i.e. training until success);
- ``trapped``: ``train.stop_after_cut_episodes`` episodes in a row that did not reach the goal (the
  guard: no single run may cost a billion steps; 0 switches it off);
- ``fixed_episodes`` / ``max_episodes``: the episode budget (``train.episodes`` when it is set, else
  the guard ``train.max_episodes``) is spent.

A Session closed before the rule says stop reports ``stopped`` (``STOPPED``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tirl_core.spec.config import TrainConfig

DIVERGED, CONVERGED, TRAPPED, FIXED_EPISODES, MAX_EPISODES = (
    "diverged", "converged", "trapped", "fixed_episodes", "max_episodes")
STOPPED = "stopped"   # a Session closed by its caller before the rule said stop
LEARNED_TABLES = ("v", "policy", "h", "trust")   # the EpisodeSummary tables divergence is read on


def divergence(summary) -> str | None:
    """The first learned table of an ``EpisodeSummary`` (float32, as the sinks store it) holding NaN
    or inf, and after which episode; None while every table is finite. A NaN trust is no trust, not a
    divergence (agent.advice = coach holds none; TIRL's trust is NaN only after its H, read first, is)."""
    for name in LEARNED_TABLES:
        values = getattr(summary, name)
        if not (np.isfinite(values) | (np.isnan(values) if name == "trust" else False)).all():
            return f"{name} is not finite after episode {summary.episode}"
    return None


@dataclass(frozen=True)
class Tally:
    """What the stopping rule reads, counted over the episodes that have ended."""

    episodes: int = 0            # episodes ended
    streak: int = 0              # successful episodes in a row, up to the last one
    cut_streak: int = 0          # episodes in a row that did not reach the goal
    diverged: str | None = None  # divergence() of the first diverged episode

    def after(self, summary) -> Tally:
        """The tally once the episode of ``summary`` (an ``EpisodeSummary``) is counted."""
        return replace(self, episodes=self.episodes + 1, streak=self.streak + 1 if summary.success else 0,
                       cut_streak=0 if summary.reached_goal else self.cut_streak + 1,
                       diverged=self.diverged or divergence(summary))

    def outcome(self, train: TrainConfig) -> str | None:
        """The outcome that ends training now (see the module docstring), or None: train on."""
        if self.diverged is not None:
            return DIVERGED
        if train.episodes == 0 and self.streak >= train.success_streak:
            return CONVERGED
        if 0 < train.stop_after_cut_episodes <= self.cut_streak:
            return TRAPPED
        if train.episodes > 0:
            return FIXED_EPISODES if self.episodes >= train.episodes else None
        return MAX_EPISODES if self.episodes >= train.max_episodes else None

    def converged(self, train: TrainConfig) -> bool:
        """The last ``train.success_streak`` episodes all succeeded (and nothing diverged)."""
        return self.diverged is None and self.streak >= train.success_streak
