"""The teachers' signals: teacher k's instruction at a state (``teacher_instruction``) and its feedback
on an action (``teacher_feedback``), each made of whether the teacher speaks and whether the signal is
in its error model's charge (``teacher_behaviour``), its sparsity draw, and the signal itself
(``_teacher_action`` / ``_teacher_feedback``).

The one implementation of the teacher model: compiled into ``kernel.run_chunk``, and called as they are
by the Gymnasium wrapper (``gym_env.TeacherSignals``). They read the run's ``kernel.TeacherArrays``,
whose tables ``teachers.error_models`` builds (numpy).
"""

from __future__ import annotations

from numba import njit

from tirl_core.spec.records import BEHAVIOUR_CODES
from .splitmix import rng_below, rng_uniform, sample_index

# numba freezes globals at compile time and its cache keys on each file only: the behaviour codes are
# contract values (records.BEHAVIOUR_CODES) that never change meaning; a change of these functions
# reaches run_chunk's cached code through kernel._drop_stale_cache.
BEH_EXPERT, BEH_ERRONEOUS, BEH_SILENT = (BEHAVIOUR_CODES[b] for b in ("expert", "erroneous", "silent"))
WRONG_FIXED, WRONG_RANDOM, WRONG_SOFTMAX = 0, 1, 2   # an erroneous instruction (WRONG_READING: the reading's)
WRONG_READING = -1
FB_FLIP, FB_SIGMOID, FB_FAVOUR, FB_DELAY = 0, 1, 2, 3  # an erroneous feedback (error_models.FEEDBACK_MODES)
ERR_INSTR, ERR_FB, ERR_DELAY = range(3)   # columns of TeacherArrays.err_mode


@njit(cache=True)
def draw(rng, p):
    """True with probability p; no random number is used at p <= 0 or p >= 1, so deterministic
    tables (the zone model, any model's p = 0 limit) leave the random stream as the expert's."""
    if p <= 0.0:
        return False
    if p >= 1.0:
        return True
    return rng_uniform(rng) < p


@njit(cache=True)
def teacher_behaviour(code, p_wrong, rng):
    """What a teacher in behaviour ``code`` does with one signal at a state: (speaks, erroneous).

    The one place a behaviour's meaning is coded (described in ``teachers.BEHAVIOURS``). A teacher
    that speaks draws an instruction and a feedback with its sparsities; in an erroneous phase its
    error model takes charge of the signal with probability ``p_wrong`` (the zone model: 1 inside its
    zones, 0 outside). Such a signal is made by ``_teacher_action`` / ``_teacher_feedback``.
    """
    if code == BEH_SILENT:
        return False, False
    if code == BEH_ERRONEOUS:
        return True, draw(rng, p_wrong)
    return True, False


@njit(cache=True)
def _teacher_action(rng, opt_row, wrong_fixed, erroneous, wrong_mode, probs, k, s):
    """The instruction a teacher gives at a state: an optimal action, or the error model's.

    ``wrong_mode``: WRONG_FIXED (the state's ``wrong_fixed``), WRONG_RANDOM (a fresh non-optimal
    action) or WRONG_SOFTMAX (drawn from ``probs[k, s]``, boltzmann). Returns -1 (no instruction)
    where an erroneous teacher cannot be wrong: every action optimal.
    """
    n_act = opt_row.shape[0]
    if erroneous and wrong_mode == WRONG_SOFTMAX:
        return sample_index(probs[k, s], rng_uniform(rng))
    if not erroneous:
        n_opt = 0
        for a in range(n_act):
            if opt_row[a]:
                n_opt += 1
        pick = rng_below(rng, n_opt)
        for a in range(n_act):
            if opt_row[a]:
                if pick == 0:
                    return a
                pick -= 1
        return 0
    if wrong_mode == WRONG_FIXED:
        return wrong_fixed
    # A fresh wrong action each time, from the same candidates as the fixed table (non-optimal).
    n_wrong = 0
    for a in range(n_act):
        if not opt_row[a]:
            n_wrong += 1
    if n_wrong == 0:
        return -1
    pick = rng_below(rng, n_wrong)
    for a in range(n_act):
        if not opt_row[a]:
            if pick == 0:
                return a
            pick -= 1
    return -1


# The three functions below are inlined into run_chunk (numba IR): its step loop reads the teachers'
# arrays as it did when this code was written there (valgrind: +1.7 % instructions per Exp 4 step).
@njit(cache=True, inline="always")
def teacher_instruction(teachers, opt, k, s, reading_wrong, rng):
    """Teacher k's instruction at state s: an action, or -1 (it says nothing).

    ``teachers``: the run's ``kernel.TeacherArrays``; ``opt``: the optimal actions (S, A);
    ``reading_wrong``: the reading's erroneous instruction (WRONG_FIXED or WRONG_RANDOM) for an error
    model that leaves it to the reading (WRONG_READING). The sparsity is drawn only for a teacher that
    speaks, the instruction only for one that instructs; a teacher whose sparsity is 0 draws nothing
    at all (not even its error model's), so a sparsity-0 run is bitwise the run without the teacher
    (``shared_runs``: such runs are computed once).
    """
    if teachers.p_instr[k] <= 0.0:   # silent: no draw, so the run is the run without this teacher
        return -1
    speaks, erroneous = teacher_behaviour(teachers.behaviour[k], teachers.p_wrong_i[k, s], rng)
    if not (speaks and rng_uniform(rng) < teachers.p_instr[k]):
        return -1
    mode = teachers.err_mode[k, ERR_INSTR]
    if mode == WRONG_READING:
        mode = reading_wrong
    return _teacher_action(rng, opt[s], teachers.wrong[k, s], erroneous, mode, teachers.instr_probs, k, s)


@njit(cache=True, inline="always")
def teacher_feedback(teachers, opt, k, s, a, step, rng):
    """Teacher k's feedback on action a at state s, played at episode step ``step``: +1, -1 or 0 (none).

    Delayed feedback judges what ``remember_for_delay`` kept ``delay`` steps earlier in the episode.
    """
    if teachers.p_fb[k] <= 0.0:   # silent: no draw (as teacher_instruction)
        return 0
    speaks, erroneous = teacher_behaviour(teachers.behaviour[k], teachers.p_wrong_f[k, s], rng)
    if not (speaks and rng_uniform(rng) < teachers.p_fb[k]):
        return 0
    return _teacher_feedback(rng, opt, s, a, erroneous, teachers.err_mode[k, ERR_FB], teachers.wrong[k, s],
                             teachers.fb_pos, k, teachers.lag_sa, step, teachers.err_mode[k, ERR_DELAY])


@njit(cache=True, inline="always")
def remember_for_delay(lag_sa, step, s, a):
    """Keep (s, a), played at episode step ``step``, for the delayed feedback of later steps (before
    this step's feedback: a delay of 0 would judge it)."""
    row = step % lag_sa.shape[0]
    lag_sa[row, 0] = s
    lag_sa[row, 1] = a


@njit(cache=True)
def _teacher_feedback(rng, opt, s, a, erroneous, fb_mode, favourite, fb_pos, k, lag_sa, step, delay):
    """The feedback on (s, a): +1 or -1, or 0 (none: delayed feedback before ``delay`` steps).

    Right: +1 iff a is optimal. In the error model's charge: FB_FLIP flipped, FB_SIGMOID +1 with
    probability ``fb_pos[k, s, a]``, FB_FAVOUR +1 for the ``favourite`` action and right otherwise,
    FB_DELAY right about the (state, action) ``delay`` steps earlier in the episode.
    """
    if not erroneous:
        return 1 if opt[s, a] else -1
    if fb_mode == FB_SIGMOID:
        return 1 if draw(rng, fb_pos[k, s, a]) else -1
    if fb_mode == FB_FAVOUR:
        return 1 if (a == favourite or opt[s, a]) else -1
    if fb_mode == FB_DELAY:
        if step < delay:
            return 0
        j = (step - delay) % lag_sa.shape[0]
        return 1 if opt[lag_sa[j, 0], lag_sa[j, 1]] else -1
    return -1 if opt[s, a] else 1
