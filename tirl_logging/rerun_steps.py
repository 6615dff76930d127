"""Which episodes keep step-level data in a recording: the selection rule and its channels.

Used by ``rerun_sink``: trajectories and per-step agent points each have a budget in steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass
class EpisodeSteps:
    episode: int
    first_step: int            # global step of the episode's first step
    states: np.ndarray         # int32, the states where actions were chosen (possibly cut)
    chooser: np.ndarray        # int8
    last_state: int            # s' of the episode's last step (the goal when reached)
    length: int                # full length of the episode
    @property
    def kept(self) -> int:
        return len(self.states)


@dataclass
class StepSelection:
    """Which episodes keep step-level data in the recording, decided while the run streams.

    Head: episodes from 0 on, while they fit in half the budget (episode 0 always, cut to half the
    budget if longer). Tail: the most recent episodes that fit in what the head left. A run within
    the budget keeps every step. Memory stays bounded by about 1.5 budgets of int32 states.
    """

    budget: int
    head_open: bool = True
    head_steps: int = 0
    head_episodes: list = field(default_factory=list)
    tail: deque = field(default_factory=deque)
    tail_steps: int = 0
    dropped: list = field(default_factory=list)
    cut: list = field(default_factory=list)

    @property
    def episode_cap(self) -> int:
        return max(1, self.budget // 2)

    def add(self, ep: EpisodeSteps) -> EpisodeSteps | None:
        """Returns the episode if it goes to the head (send it now); tail episodes wait for the end."""
        if ep.kept < ep.length:
            self.cut.append(ep.episode)
        if self.head_open and (ep.episode == 0 or self.head_steps + ep.kept <= self.budget // 2):
            self.head_steps += ep.kept
            self.head_episodes.append(ep.episode)
            return ep
        self.head_open = False
        self.tail.append(ep)
        self.tail_steps += ep.kept
        while self.tail_steps > self.budget - self.head_steps and len(self.tail) > 1:
            old = self.tail.popleft()
            self.tail_steps -= old.kept
            self.dropped.append(old.episode)
        return None

    def kept_episodes(self) -> list[int]:
        return self.head_episodes + [ep.episode for ep in self.tail]

    def cut_kept(self) -> list[int]:
        """Episodes whose step data is recorded but cut to episode_cap steps."""
        kept = set(self.kept_episodes())
        return [e for e in self.cut if e in kept]


def ranges_text(values: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0-2, 5, 7-8'."""
    if not values:
        return "none"
    out, start, prev = [], values[0], values[0]
    for v in values[1:] + [None]:
        if v is not None and v == prev + 1:
            prev = v
            continue
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
        if v is not None:
            start = prev = v
    return ", ".join(out)


class StepChannel:
    """One kind of step-level data (trajectories or agent points): its selection and the head
    episodes not sent yet."""

    def __init__(self, budget: int, send) -> None:
        self.selection = StepSelection(budget)
        self.send = send
        self.block: list[EpisodeSteps] = []
        self.block_steps = 0

    def add(self, ep: EpisodeSteps, block_steps: int, submit) -> None:
        if self.selection.budget and self.selection.add(ep) is not None:
            self.block.append(ep)
            self.block_steps += ep.kept
            if self.block_steps >= block_steps:
                self.flush(submit)

    def flush(self, submit) -> None:
        if self.block:
            submit(self.send, self.block)
        self.block, self.block_steps = [], 0

    def finish(self, submit) -> None:
        self.flush(submit)
        if self.selection.tail:
            submit(self.send, list(self.selection.tail))


def cut(ep: EpisodeSteps, cap: int) -> EpisodeSteps:
    """The episode's step data cut to ``cap`` steps (the channels have different caps)."""
    if ep.kept <= cap:
        return ep
    return EpisodeSteps(ep.episode, ep.first_step, ep.states[:cap], ep.chooser[:cap], ep.last_state, ep.length)
