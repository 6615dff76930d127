"""How a simulated teacher is wrong: the error models of the simulated-teacher literature as tables.

A teacher in an ``erroneous`` schedule phase hands each signal to its error model
(``config.ErrorConfig``). Every model is reduced to per-state tables the kernel reads:

- ``p_wrong_instruction[s]`` / ``p_wrong_feedback[s]``: the probability that the model takes charge
  of an instruction / a feedback given at s (drawn per signal; no random draw at 0 or 1, so the
  zone model and every model's p = 0 limit consume the expert's random stream exactly);
- what a signal in the model's charge is: an instruction from the reading's wrong action (fixed per
  state or random), from a table (the worst action, the preferred action) or from softmax(beta Q*);
  a feedback flipped, drawn from sigmoid(beta advantage), favouring one action, or about an earlier
  action;
- ``correctness[s]``: the probability that an instruction at s is optimal. It is the teacher's true
  reliability: the ``trust=oracle`` baseline uses it as trust, the run store keeps it (maze.json) and
  the teachers suite scores the trust model against it.

Every model reads the environment as a ``TabularEnv``: its states, optimal actions and Q*
(``TabularEnv.optimal_q``: on the maze in steps, so ``beta`` is per step; on a Gymnasium env in its
rewards at agent.gamma). Numpy only: the kernel (numba) reads the tables, ``tirl_logging`` stores them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tirl_core.env.tabular import TabularEnv
from tirl_core.spec.error_config import ErrorConfig


@dataclass(frozen=True)
class ErrorModel:
    """One error model: where it comes from and what its signals are (docs/teachers.md expands it)."""

    source: str
    instructions: str
    feedback: str


MODELS: dict[str, ErrorModel] = {
    "zone": ErrorModel("Rutard et al. (TIRL), the paper's non-expert teacher",
                       "inside its zones a non-optimal action (reading.wrong_instruction), optimal outside",
                       "flipped inside its zones, right outside"),
    "regional": ErrorModel("CLUE-style region-dependent unreliable experts; zone = regional(1, 0)",
                           "erroneous with probability p_in inside its zones, p_out outside",
                           "flipped with probability p_in inside its zones, p_out outside"),
    "mistake": ErrorModel("B-Pref (Lee et al. 2021) 'mistake' teacher; Advise's consistency C = 1 - eps "
                          "(Griffith et al. 2013)",
                          "erroneous with probability eps", "flipped with probability eps"),
    "boltzmann": ErrorModel("B-Pref 'stochastic' (Boltzmann-rational) teacher; beta -> infinity is the oracle",
                            "drawn from softmax(beta Q*(s, .))",
                            "+1 with probability sigmoid(beta (Q*(s, a) - m(s))), m(s) halfway between the best "
                            "and the best non-optimal action value"),
    "drift": ErrorModel("a tiring (or learning) human: reliability that changes over the run",
                        "erroneous with probability start + (end - start) min(episode / episodes, 1)",
                        "flipped with the same probability"),
    "biased": ErrorModel("a systematic action preference (cf. B-Pref's 'myopic' teacher: a structured, not "
                         "random, error)",
                         "the preferred action with probability p, else an optimal one",
                         "with probability p: +1 for the preferred action, right for the others"),
    "adversarial": ErrorModel("a worst-case teacher (upper bound of harm)",
                              "the worst action: the largest distance to the goal after the move",
                              "flipped"),
    "delayed": ErrorModel("a human's reaction lag (credit assignment of delayed feedback, cf. COACH / TAMER)",
                          "unchanged (optimal)",
                          "judges the action `delay` steps earlier (no feedback in an episode's first steps)"),
}

# What a signal in the model's charge is (runner.CHOICES maps these names onto kernel codes).
INSTRUCTION_MODES = ("reading", "fixed", "random", "softmax")   # reading: reading.wrong_instruction decides
FEEDBACK_MODES = ("flip", "sigmoid", "favour", "delay")


# ----------------------------------------------------------------------------- tables from Q*

def boltzmann_tables(q: np.ndarray, opt: np.ndarray, beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(instruction probabilities (S, A), P(feedback +1) (S, A), P(instruction optimal) (S,)).

    Instructions: softmax(beta Q*(s, .)). Feedback: sigmoid(beta (Q*(s, a) - m(s))) with m(s) halfway
    between the optimal and the best non-optimal value, so at beta -> infinity an optimal action gets +1
    and any other -1 (the expert), and at beta = 0 every feedback is a coin flip. Where every action is
    optimal (the goal) feedback is always +1.
    """
    best = q.max(axis=1, keepdims=True)
    logits = beta * (q - best)
    e = np.exp(logits)
    probs = e / e.sum(axis=1, keepdims=True)
    second = np.where(opt, -np.inf, q).max(axis=1, keepdims=True)
    mid = np.where(np.isfinite(second), (best + second) / 2.0, -np.inf)
    with np.errstate(over="ignore", invalid="ignore"):
        x = beta * (q - mid)
        # a stable logistic: exp of a large negative number underflows to exactly 0
        fb_pos = np.where(x >= 0, 1.0 / (1.0 + np.exp(-np.abs(x))), np.exp(-np.abs(x)) / (1.0 + np.exp(-np.abs(x))))
    fb_pos = np.where(np.isfinite(mid), fb_pos, 1.0)
    has_opt = opt.any(axis=1)
    correct = np.where(has_opt, np.where(opt, probs, 0.0).sum(axis=1), 1.0)
    return probs, fb_pos, correct


def worst_actions(q: np.ndarray) -> np.ndarray:
    """The adversary's action per state: the lowest Q* (on the maze, the largest distance to the goal
    after the move); ties go to the first action in action order."""
    return np.argmin(q, axis=1).astype(np.int8)


# ----------------------------------------------------------------------------- one teacher's tables

@dataclass
class ErrorTables:
    """One teacher's error model as the kernel's per-state tables (S states)."""

    label: str
    instruction_mode: str          # INSTRUCTION_MODES
    feedback_mode: str             # FEEDBACK_MODES
    delay: int
    wrong_action: np.ndarray       # (S,) int8: the erroneous instruction of the fixed modes
    instruction_probs: np.ndarray  # (S, A): boltzmann's softmax, else zeros
    feedback_pos: np.ndarray       # (S, A): boltzmann's P(+1), else zeros
    charge_instruction: np.ndarray  # (S,) where the model handles instructions (1) or not (0), at level 1
    charge_feedback: np.ndarray     # (S,) the same for feedback
    wrong_if_charged: np.ndarray    # (S,) P(an instruction in the model's charge is not optimal)
    drift: tuple | None = None      # (start, end, episodes): the charge probability moves over episodes
    level: float = 1.0              # static charge probability (eps, p, 1 for the deterministic models)

    def level_at(self, episode: int) -> float:
        if self.drift is None:
            return self.level
        start, end, episodes = self.drift
        return float(start + (end - start) * min(episode / episodes, 1.0))

    def at_episode(self, episode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p_wrong_instruction, p_wrong_feedback, correctness) in force at ``episode``."""
        lv = self.level_at(episode)
        p_i = np.clip(self.charge_instruction * lv, 0.0, 1.0)
        p_f = np.clip(self.charge_feedback * lv, 0.0, 1.0)
        return p_i, p_f, 1.0 - p_i * self.wrong_if_charged

    @property
    def changes_over_episodes(self) -> bool:
        return self.drift is not None and self.drift[0] != self.drift[1]


def error_tables(error: ErrorConfig, env: TabularEnv, zone: np.ndarray, fixed_wrong: np.ndarray) -> ErrorTables:
    """Resolve one teacher's ErrorConfig against the environment: ``zone`` (S,) bool is the union of
    its zones, ``fixed_wrong`` (S,) its per-state wrong action (behaviours.fixed_wrong_actions)."""
    from tirl_core.spec.records import error_label
    n_s = env.n_states
    opt = env.opt
    has_opt = opt.any(axis=1)
    zone_f = zone.astype(np.float64)
    scope = zone_f if error.scope == "zones" else np.ones(n_s)
    model = error.model
    wrong_action = fixed_wrong.copy()
    probs = np.zeros(opt.shape)
    fb_pos = np.zeros(opt.shape)
    instruction_mode, feedback_mode, delay, level, drift = "reading", "flip", 0, 1.0, None
    # An instruction in the model's charge is a non-optimal action (the reading's fixed or random one)
    # unless the model says otherwise below. (Where every action is optimal the teacher says nothing;
    # such states are rare and count as wrong, as the paper's oracle has always treated them.)
    wrong_if = np.ones(n_s)
    if model == "zone":
        charge = zone_f
    elif model == "regional":
        charge = np.where(zone, error.p_in, error.p_out)
    elif model == "mistake":
        charge, level = scope, error.eps
    elif model == "drift":
        charge, drift = scope, (error.start, error.end, error.episodes)
    elif model == "boltzmann":
        probs, fb_pos, correct = boltzmann_tables(env.optimal_q(), opt, error.beta)
        charge, instruction_mode, feedback_mode = scope, "softmax", "sigmoid"
        wrong_if = 1.0 - correct
    elif model == "biased":
        charge, level = scope, error.p
        wrong_action = np.full(n_s, error.action, dtype=np.int8)
        instruction_mode, feedback_mode = "fixed", "favour"
        wrong_if = np.where(has_opt & ~opt[:, error.action], 1.0, 0.0)
    elif model == "adversarial":
        charge, instruction_mode = scope, "fixed"
        wrong_action = worst_actions(env.optimal_q())
        wrong_if = np.where(has_opt & ~opt[np.arange(n_s), wrong_action], 1.0, 0.0)
    elif model == "delayed":
        charge, feedback_mode, delay = scope, "delay", error.delay
    else:  # config validation lists the models; a new one needs a branch here
        raise AssertionError(f"error model {model!r} has no tables")
    charge_i = np.zeros(n_s) if (error.channels == "feedback" or model == "delayed") else charge.astype(np.float64)
    charge_f = np.zeros(n_s) if error.channels == "instructions" else charge.astype(np.float64)
    return ErrorTables(label=error_label(error), instruction_mode=instruction_mode, feedback_mode=feedback_mode,
                       delay=int(delay), wrong_action=wrong_action, instruction_probs=probs, feedback_pos=fb_pos,
                       charge_instruction=charge_i, charge_feedback=charge_f, wrong_if_charged=wrong_if,
                       drift=drift, level=float(level))


def correctness_segments(tables: ErrorTables, phase_starts: list[int], erroneous: list[bool],
                         horizon: int) -> list[tuple[int, np.ndarray]]:
    """[(first episode, correctness (S,))] for the whole run: 1 in expert and silent phases, the
    model's in erroneous ones (per episode while a drift moves). Consecutive equal maps are merged.

    ``horizon``: the last episode the run may reach (train.max_episodes or train.episodes)."""
    n_s = tables.charge_instruction.shape[0]
    out: list[tuple[int, np.ndarray]] = []

    def add(episode: int, values: np.ndarray) -> None:
        if out and np.array_equal(out[-1][1], values):
            return
        out.append((int(episode), values))

    for i, start in enumerate(phase_starts):
        stop = phase_starts[i + 1] if i + 1 < len(phase_starts) else horizon
        if not erroneous[i]:
            add(start, np.ones(n_s))
            continue
        if tables.changes_over_episodes:
            last = min(stop, max(start, tables.drift[2]) + 1)
            for episode in range(start, max(last, start + 1)):
                add(episode, tables.at_episode(episode)[2])
        else:
            add(start, tables.at_episode(start)[2])
    return out
