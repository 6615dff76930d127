"""The compiled step loop (Algorithms 1-6) and the small update rules it is made of. Nothing else.

Every function is ``@njit(cache=True)``. The update rules are separate functions so tests can
check each against hand-computed values; the kernel inlines them. The kernel fills preallocated
column buffers and returns when the chunk is full or an episode ended: Python never runs per step.

Randomness comes from a splitmix64 generator whose state lives in a uint64 array owned by the run,
so results depend only on (config, seed), never on chunk size, process or other numba code.

Inside run_chunk a row of pi or h_dist is computed when it is read, not after every update ("rows
computed when read" below): code added to run_chunk that reads pi[s] or h_dist[k, s] calls
``fresh_pi`` / ``fresh_h_dist`` first, and code that rewrites prefs[s] or h[k, s] calls ``mark_stale``
(or computes the row itself, as ``coach_update`` does).
Between calls every row is current.
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple

import numpy as np
from numba import njit

from tirl_core.spec import follow_rule
from tirl_core.spec.config import ADVICE_MODELS, RunConfig
from tirl_core.spec.records import ACTOR, STEP_COLUMNS, TEACHER_COLUMNS
# The random stream and the teachers' signals live in their own modules, compiled into run_chunk.
from . import splitmix, teacher_signals
from .splitmix import rng_below, rng_uniform, sample_index
from .teacher_signals import BEH_ERRONEOUS, remember_for_delay, teacher_feedback, teacher_instruction

# Option codes (runner.CHOICES maps the config strings onto them).
GATE_SIGNED, GATE_ABS, GATE_NONE = 0, 1, 2
NOFB_SKIP, NOFB_ZERO = 0, 1
TRUST_AT_S, TRUST_AT_SPREV = 0, 1
SAMPLE_WITH, SAMPLE_WITHOUT = 0, 1
APPLY_SEQUENTIAL, APPLY_BATCH = 0, 1
TRUST_MODEL, TRUST_OFF, TRUST_ORACLE = 0, 1, 2
# agent.advice: how the teachers' signals are used (the rules below, "advice models"; docs/advice-models.md).
ADVICE_TIRL, ADVICE_ADVISE, ADVICE_ADVISE_ONLINE, ADVICE_BAYES, ADVICE_BAYES_THRESHOLD, ADVICE_COACH = range(6)
ADVICE_CODES = dict(zip(ADVICE_MODELS, range(len(ADVICE_MODELS))))
if ADVICE_CODES["coach"] != ADVICE_COACH or ADVICE_CODES["tirl"] != ADVICE_TIRL:
    raise AssertionError("kernel ADVICE_* codes and config.ADVICE_MODELS disagree")
EXT_SIMULATED = -2  # Context.ext_instr[k]: no caller instruction for teacher k (session.Session), the draw stands

# The kernel's parameter vectors, slot by slot with the config field each holds: ``hp`` (float64) and
# ``opts`` (int64; a reading's choice as its code above). The one definition of their layout:
# runner.Engine fills them by these field names, tests/reference.py reads them by name (by_name);
# _check_layout holds every slot to one field of the config, when this module is built.
(HP_GAMMA, HP_TAU, HP_A_ACTOR, HP_A_CRITIC, HP_A_TEACHER, HP_G_TEACHER, HP_IFR, HP_TTHR, HP_DA_THR, HP_DT_THR,
 HP_ADVICE_C) = range(11)
HP_LAYOUT = {HP_GAMMA: "agent.gamma", HP_TAU: "agent.tau", HP_A_ACTOR: "agent.alpha_actor",
             HP_A_CRITIC: "agent.alpha_critic", HP_A_TEACHER: "agent.alpha_teacher",
             HP_G_TEACHER: "agent.gamma_teacher", HP_IFR: "agent.ifr", HP_TTHR: "agent.trust_threshold",
             HP_DA_THR: "agent.delta_agent_threshold", HP_DT_THR: "agent.delta_teacher_threshold",
             HP_ADVICE_C: "agent.advice_c"}
OPT_BATCH, OPT_BUFFER, OPT_GATE, OPT_NOFB, OPT_TRUST_STATE, OPT_WRONG, OPT_SAMPLING, OPT_APPLY, OPT_TRUST, OPT_ADVICE = range(10)
OPT_LAYOUT = {OPT_BATCH: "agent.batch_size", OPT_BUFFER: "agent.buffer_size", OPT_GATE: "reading.td_gate",
              OPT_NOFB: "reading.no_feedback", OPT_TRUST_STATE: "reading.trust_state",
              OPT_WRONG: "reading.wrong_instruction", OPT_SAMPLING: "reading.replay_sampling",
              OPT_APPLY: "reading.replay_apply", OPT_TRUST: "reading.trust", OPT_ADVICE: "agent.advice"}


def _check_layout(layout: dict, vector: str) -> None:
    """Every slot of ``vector`` from 0 on named once, each name a field of the config."""
    if sorted(layout) != list(range(len(layout))):
        raise AssertionError(f"kernel {vector} layout: slots {sorted(layout)} are not 0..{len(layout) - 1}, each once")
    defaults = RunConfig()
    for slot, field in layout.items():
        section, _, name = field.partition(".")
        part = getattr(defaults, section, None)
        if not (dataclasses.is_dataclass(part) and name in {f.name for f in dataclasses.fields(part)}):
            raise AssertionError(f"kernel {vector}[{slot}]: {field!r} is not a field of the config")


def by_name(vector: np.ndarray, layout: dict) -> dict:
    """A parameter vector as {config field: value} (``layout``: HP_LAYOUT or OPT_LAYOUT)."""
    return {field: vector[slot] for slot, field in layout.items()}


_check_layout(HP_LAYOUT, "hp")
_check_layout(OPT_LAYOUT, "opts")

# Indexes into the kernel's small context vectors.
ENV_START, ENV_CUT = range(2)
CTX_STATE, CTX_STEP, CTX_GLOBAL, CTX_EPISODE, CTX_HAS_PREV, CTX_SPREV, CTX_APREV, CTX_COUNT, CTX_WRITE = range(9)
CNT_INSTR, CNT_FOLLOWED, CNT_IGNORED, CNT_FB_POS, CNT_FB_NEG, CNT_TRUST_UPD = range(6)
RB_HAS_PREV, RB_SPREV, RB_APREV, RB_S, RB_A, RB_S2, RB_DONE = range(7)

# The kernel's arguments, grouped and named (numba passes a namedtuple of arrays as one argument).
# The output buffers are named after records.STEP_COLUMNS / TEACHER_COLUMNS and written by name,
# so a column can never receive another column's values.
Env = namedtuple("Env", ["nxt", "p_cum", "n_out", "rew", "term", "opt", "env_i", "hp", "opts"])  # tabular.TabularEnv
# Teachers' error models (error_models.py): per-state probabilities that the model takes charge of an
# instruction / a feedback, the correctness the oracle uses, per-teacher modes (ERR_*), boltzmann's
# tables, and the (state, action) history of the episode that delayed feedback judges.
TeacherArrays = namedtuple("TeacherArrays", ["zone", "wrong", "p_instr", "p_fb", "behaviour", "p_wrong_i",
                                             "p_wrong_f", "correct", "err_mode", "instr_probs", "fb_pos", "lag_sa"])
# labels, beta, agree: the advice models' own tables (advise's label counts, bayes' Beta(alpha, beta) per
# teacher and state, the pooled agreement counts behind advise_online's C); TIRL never reads them.
Learned = namedtuple("Learned", ["prefs", "pi", "v", "h", "h_dist", "trust", "labels", "beta", "agree"])
Replay = namedtuple("Replay", ["rb_i", "rb_r", "rb_f", "rb_fg"])
Context = namedtuple("Context", ["ctx", "ctx_f", "ctx_fg", "ep_f", "counters", "rng", "ext_instr"])
ARRAY_GROUPS = (Env, TeacherArrays, Learned, Replay, Context)
StepBuffers = namedtuple("StepBuffers", [c[0] for c in STEP_COLUMNS])
TeacherBuffers = namedtuple("TeacherBuffers", [c[0] for c in TEACHER_COLUMNS])

# ----------------------------------------------------------------------------- update rules

@njit(cache=True)
def softmax_row(prefs, temperature, out):
    """out = softmax(prefs / temperature), numerically stable."""
    m = prefs[0]
    for a in range(1, prefs.shape[0]):
        if prefs[a] > m:
            m = prefs[a]
    total = 0.0
    for a in range(prefs.shape[0]):
        out[a] = np.exp((prefs[a] - m) / temperature)
        total += out[a]
    for a in range(prefs.shape[0]):
        out[a] /= total


@njit(cache=True)
def softmax_at(prefs, row, temperature, out):
    """out[row] = softmax(prefs[row] / temperature) for 2-D tables (no slice views in the hot loop)."""
    n = prefs.shape[1]
    m = prefs[row, 0]
    for a in range(1, n):
        if prefs[row, a] > m:
            m = prefs[row, a]
    total = 0.0
    for a in range(n):
        e = np.exp((prefs[row, a] - m) / temperature)
        out[row, a] = e
        total += e
    for a in range(n):
        out[row, a] /= total


@njit(cache=True)
def softmax_at3(h, k, row, out):
    """out[k, row] = softmax(h[k, row]) for the per-teacher 3-D tables."""
    n = h.shape[2]
    m = h[k, row, 0]
    for a in range(1, n):
        if h[k, row, a] > m:
            m = h[k, row, a]
    total = 0.0
    for a in range(n):
        e = np.exp(h[k, row, a] - m)
        out[k, row, a] = e
        total += e
    for a in range(n):
        out[k, row, a] /= total


@njit(cache=True)
def trust_at(h_dist, k, pi, st):
    """trust_value(h_dist[k, st], pi[st]) without slice views."""
    total = 0.0
    for a in range(pi.shape[1]):
        total += np.sqrt(h_dist[k, st, a] * pi[st, a])
    return total


@njit(cache=True)
def critic_td(r, v_s, v_next, gamma, done):
    """delta_agent = r + gamma * V(s') - V(s); V(s') = 0 where the episode terminates (the goal)."""
    return r + (0.0 if done else gamma * v_next) - v_s


@njit(cache=True)
def safsa_td(f_prev, h_s_a, h_prev, gamma_teacher):
    """delta_H = f_prev + gamma_teacher * H(s, a) - H(s_prev, a_prev) (Algorithm 3)."""
    return f_prev + gamma_teacher * h_s_a - h_prev


@njit(cache=True)
def trust_value(h_dist, pi):
    """exp(-Bhattacharyya distance) = sum_k sqrt(Hdist(k) * pi(k)) (Section III-E)."""
    total = 0.0
    for a in range(h_dist.shape[0]):
        total += np.sqrt(h_dist[a] * pi[a])
    return total


@njit(cache=True)
def gate_passes(gate, delta_agent, delta_teacher, agent_thr, teacher_thr):
    """The TD-error gate of Algorithm 4 in the chosen reading."""
    if gate == GATE_NONE:
        return True
    if gate == GATE_ABS:
        return abs(delta_agent) <= agent_thr and abs(delta_teacher) <= teacher_thr
    return delta_agent <= agent_thr and delta_teacher <= teacher_thr


# The follow rule (spec.follow_rule, plain Python): compiled here, asked for one teacher and for MTIS alike.
trusted = njit(cache=True, inline="always")(follow_rule.trusted)


@njit(cache=True)
def mtis_probabilities(instructed, trust, threshold, trust_off, out):
    """Algorithm 5: softmax of trust over validated teachers (instructed and ``trusted``, or any
    instructed teacher with ``trust_off``).

    Writes the selection probability of every teacher into ``out`` and returns the number of
    validated teachers (0: none validated, the actor acts).
    """
    n_valid = 0
    m = -1e300
    for k in range(trust.shape[0]):
        out[k] = 0.0
        if instructed[k] and (trust_off or trusted(trust[k], threshold)):
            n_valid += 1
            if trust[k] > m:
                m = trust[k]
    if n_valid == 0:
        return 0
    total = 0.0
    for k in range(trust.shape[0]):
        if instructed[k] and (trust_off or trusted(trust[k], threshold)):
            out[k] = np.exp(trust[k] - m)
            total += out[k]
    for k in range(trust.shape[0]):
        out[k] /= total
    return n_valid


# ----------------------------------------------------------------------------- rows computed when read
#
# pi(s, .) = softmax(prefs(s, .) / tau) and Hdist_k(s, .) = softmax(H_k(s, .)) are each a function of
# one row of a table. The replay rewrites up to batch rows of each a step and the step reads one or two
# (the state acted in, the states whose trust is rewritten), so run_chunk marks a rewritten row stale
# and computes its softmax when the row is read, and every stale row before it returns. A value read
# is the one the rule "softmax after every update" holds (the same function of the same row), so the
# results are bitwise those of computing it after every update, with ~batch times fewer exp calls.
# ``rows``: one flag per row (ROW_*) then, after them, the list of rows marked since the last flush and
# its length in the last slot: (n_rows flags, n_rows list entries, 1 count), int64.
ROW_FRESH, ROW_STALE, ROW_LISTED = 0, 1, 2   # ROW_LISTED: fresh again, still in the list


@njit(cache=True)
def new_stale_rows(n_rows):
    """The bookkeeping of ``n_rows`` rows, all fresh."""
    return np.zeros(2 * n_rows + 1, dtype=np.int64)


@njit(cache=True)
def mark_stale(rows, i):
    """Row i was rewritten: its softmax is computed when read (``fresh_pi`` / ``fresh_h_dist``) or flushed."""
    if rows[i] == ROW_FRESH:
        n = (rows.shape[0] - 1) // 2
        rows[n + rows[2 * n]] = i
        rows[2 * n] += 1
    rows[i] = ROW_STALE


@njit(cache=True)
def fresh_pi(prefs, s, tau, pi, rows):
    """pi[s] = softmax(prefs[s] / tau) if prefs[s] changed since it was last computed."""
    if rows[s] == ROW_STALE:
        softmax_at(prefs, s, tau, pi)
        rows[s] = ROW_LISTED


@njit(cache=True)
def fresh_h_dist(h, k, s, h_dist, rows):
    """h_dist[k, s] = softmax(h[k, s]) if h[k, s] changed since it was last computed (row k * S + s)."""
    i = k * h.shape[1] + s
    if rows[i] == ROW_STALE:
        softmax_at3(h, k, s, h_dist)
        rows[i] = ROW_LISTED


@njit(cache=True)
def flush_stale(prefs, tau, pi, pi_rows, h, h_dist, h_rows):
    """Every stale row of pi and h_dist computed, the bookkeeping emptied: the tables as the eager rule
    leaves them, for whoever reads them after run_chunk (the runner's summaries, a Session, tests)."""
    n = (pi_rows.shape[0] - 1) // 2
    for j in range(pi_rows[2 * n]):
        s = pi_rows[n + j]
        fresh_pi(prefs, s, tau, pi, pi_rows)
        pi_rows[s] = ROW_FRESH
    pi_rows[2 * n] = 0
    n = (h_rows.shape[0] - 1) // 2
    n_s = h.shape[1]
    for j in range(h_rows[2 * n]):
        i = h_rows[n + j]
        fresh_h_dist(h, i // n_s, i % n_s, h_dist, h_rows)
        h_rows[i] = ROW_FRESH
    h_rows[2 * n] = 0


# ----------------------------------------------------------------------------- advice models (agent.advice)
#
# TIRL's rule is the one above (H by SAFSA, trust_value, gate_passes, trusted). The others are below,
# one function per update; run_chunk branches on opts[OPT_ADVICE]. What each keeps in the trust map
# (trust[k, s], the trust_t* columns): initial_trust's docstring.

ADVISE_C_MAX = 1.0 - 1e-12   # C = 1 is the limit C -> 1: a finite log-odds (27.6) that no label count overflows


def initial_trust(advice: int, n_actions: int) -> float:
    """The trust map's value before any signal, per advice model. What the map holds:

    - tirl: T(s) = exp(-Bhattacharyya distance) of softmax H(s, .) and pi(s, .) (Section III-E); 1 at first.
    - advise, advise_online: max_a P_k(a | s), the probability the teacher's policy (``advise_policy``)
      gives the action its labels favour at s: how sure the labels make Advise; 1/|A| at first.
    - bayes, bayes_threshold: the posterior mean alpha / (alpha + beta) of the Beta reliability
      (``beta_update``); 1/2 at first (Beta(1, 1)).
    - coach: NaN, it holds no trust (records.NO_TRUST_CODE when stored as codes).
    """
    if advice == ADVICE_TIRL:
        return 1.0
    if advice in (ADVICE_ADVISE, ADVICE_ADVISE_ONLINE):
        return 1.0 / n_actions
    if advice in (ADVICE_BAYES, ADVICE_BAYES_THRESHOLD):
        return 0.5
    return np.nan


@njit(cache=True)
def advise_log_odds(c):
    """log(C / (1 - C)): the weight of one net label in Advise's teacher policy (C clipped below 1)."""
    c = min(c, ADVISE_C_MAX)
    return np.log(c) - np.log(1.0 - c)


@njit(cache=True)
def advise_policy(labels, k, s, log_odds, out):
    """Advise / policy shaping (Griffith, Subramanian, Scholz, Isbell, Thomaz, NeurIPS 2013), the teacher's
    policy at s from its labels:

        P_k(a | s) = C^D(s,a) (1 - C)^-D(s,a) / sum_b C^D(s,b) (1 - C)^-D(s,b)
                   = softmax_a( D(s, a) log(C / (1 - C)) )

    D(s, a) = labels[k, s, a]: positive minus negative labels teacher k gave (s, a) (a feedback +1 / -1
    on (s, a); an instruction a* at s counts as a positive label on (s, a*)). Writes ``out`` (|A|) and
    returns max_a P_k(a | s), what the trust map keeps for Advise.
    """
    n = labels.shape[2]
    m = labels[k, s, 0] * log_odds
    for a in range(1, n):
        m = max(m, labels[k, s, a] * log_odds)
    total = 0.0
    for a in range(n):
        out[a] = np.exp(labels[k, s, a] * log_odds - m)
        total += out[a]
    best = 0.0
    for a in range(n):
        out[a] /= total
        best = max(best, out[a])
    return best


@njit(cache=True)
def advise_combine(pi, labels, s, log_odds, out):
    """Advise's action distribution at s: the agent's policy times every teacher's (``advise_policy``),
    normalised, pi_c(a) proportional to pi(a | s) prod_k P_k(a | s) (Griffith et al. 2013, Section 4).

    In logs, log pi(a | s) + sum_k D_k(s, a) log(C_k / (1 - C_k)); each teacher's normaliser cancels.
    ``log_odds``: per teacher. Writes ``out`` (|A|).
    """
    n = pi.shape[1]
    m = -np.inf
    for a in range(n):
        w = np.log(pi[s, a])
        for k in range(labels.shape[0]):
            w += labels[k, s, a] * log_odds[k]
        out[a] = w
        m = max(m, w)
    total = 0.0
    for a in range(n):
        out[a] = np.exp(out[a] - m)
        total += out[a]
    for a in range(n):
        out[a] /= total


@njit(cache=True)
def td_evidence(prefs, s, a):
    """The agent's own TD evidence that a is better than the other actions at s: its actor preference
    relative to the state's mean, e(s, a) = p(s, a) - mean_b p(s, b). The actor's preferences are the
    sums of alpha_actor delta over the replayed transitions from (s, a) (Algorithm 2), so e > 0 says the
    TD errors after a were above those after the others. 0 where the agent has no evidence (s unvisited)."""
    n = prefs.shape[1]
    mean = 0.0
    for b in range(n):
        mean += prefs[s, b]
    return prefs[s, a] - mean / n


@njit(cache=True)
def agreement(label, evidence):
    """Whether a label (+1: the teacher says a is good at s; -1: bad) agrees with the agent's evidence
    e(s, a) (``td_evidence``): +1 agrees (same sign), -1 disagrees, 0 no evidence (e = 0)."""
    if evidence == 0.0:
        return 0
    return 1 if (label > 0) == (evidence > 0.0) else -1


@njit(cache=True)
def beta_update(beta, k, s, agrees):
    """The Bayesian per-state reliability of teacher k (Beta-Bernoulli, in the spirit of CLUE's Beta
    trust, Scherf et al. 2022): Beta(alpha, beta)(s), prior Beta(1, 1), one count per signal judged by
    ``agreement``:

        agrees = +1: alpha(s) += 1;   agrees = -1: beta(s) += 1;   agrees = 0: unchanged

    Returns the posterior mean alpha / (alpha + beta), what the trust map keeps."""
    if agrees > 0:
        beta[k, s, 0] += 1.0
    elif agrees < 0:
        beta[k, s, 1] += 1.0
    return beta[k, s, 0] / (beta[k, s, 0] + beta[k, s, 1])


@njit(cache=True)
def estimated_c(agree, k):
    """advise_online's consistency of teacher k: the posterior mean of a Beta(1, 1) over all its judged
    labels, C = (agreeing + 1) / (agreeing + disagreeing + 2) (``agreement``, pooled over states)."""
    return (agree[k, 0] + 1.0) / (agree[k, 0] + agree[k, 1] + 2.0)


@njit(cache=True)
def coach_update(prefs, pi, s, a, f, alpha, tau):
    """COACH (MacGlashan, Ho, Loftin, Peng, Wang, Roberts, Taylor, Littman, ICML 2017): the human's
    feedback is the advantage in the actor's update. The actor's update here is Algorithm 2's,
    p(s, a) += alpha_actor delta; COACH's replaces delta by the feedback f (+1 / -1) on (s, a):

        p(s, a) += alpha_actor f,   pi(s, .) = softmax(p(s, .) / tau)

    applied when the feedback arrives (no eligibility trace: the paper's lambda = 0). No trust model;
    the critic and the TD actor update go on as without a teacher, so f = 0 everywhere is the plain
    actor-critic."""
    prefs[s, a] += alpha * f
    softmax_at(prefs, s, tau, pi)


@njit(cache=True)
def teacher_c(advice, agree, k, advice_c):
    """Advise's C for teacher k: agent.advice_c (advise), or estimated online (advise_online)."""
    return estimated_c(agree, k) if advice == ADVICE_ADVISE_ONLINE else advice_c


@njit(cache=True)
def absorb_label(advice, prefs, labels, beta, agree, trust, k, s, a, label, advice_c, row):
    """Teacher k's label (+1 / -1) on (s, a) into the tables of an advise or bayes model, its trust map
    at s rewritten; returns the trust-map writes (0 or 1). tirl and coach keep no labels: 0.

    advise: D(s, a) += label. advise_online: the label is first judged (``agreement`` with
    ``td_evidence``, before this step's updates) into the pooled counts behind ``estimated_c``.
    bayes: judged into Beta(alpha, beta)(s) (``beta_update``); a label without evidence changes nothing.
    """
    if advice == ADVICE_ADVISE or advice == ADVICE_ADVISE_ONLINE:
        if advice == ADVICE_ADVISE_ONLINE:
            judged = agreement(label, td_evidence(prefs, s, a))
            if judged > 0:
                agree[k, 0] += 1.0
            elif judged < 0:
                agree[k, 1] += 1.0
        labels[k, s, a] += label
        trust[k, s] = advise_policy(labels, k, s, advise_log_odds(teacher_c(advice, agree, k, advice_c)), row)
        return 1
    if advice == ADVICE_BAYES or advice == ADVICE_BAYES_THRESHOLD:
        judged = agreement(label, td_evidence(prefs, s, a))
        if judged == 0:
            return 0
        trust[k, s] = beta_update(beta, k, s, judged)
        return 1
    return 0


# ----------------------------------------------------------------------------- the step loop

@njit(cache=True, nogil=True)  # only arrays inside: the sinks' writer threads run beside it
def run_chunk(env, teachers, learned, replay, context, out, tout, max_steps):
    """Run steps until ``max_steps`` records are written or the current episode ends.

    Arguments are the named groups above (``Env``, ``TeacherArrays``, ``Learned``, ``Replay``,
    ``Context``, ``StepBuffers``, ``TeacherBuffers``). Returns (records written, episode ended). All
    learned state, the replay buffer, the episode context and the RNG live in the arrays passed in,
    so calling again continues exactly.
    """
    nxt, p_cum, n_out, rew, term, opt = env.nxt, env.p_cum, env.n_out, env.rew, env.term, env.opt
    env_i, hp, opts = env.env_i, env.hp, env.opts
    zone, behaviour, correct = teachers.zone, teachers.behaviour, teachers.correct
    prefs, pi, v, h, h_dist, trust = learned.prefs, learned.pi, learned.v, learned.h, learned.h_dist, learned.trust
    labels, beta, agree = learned.labels, learned.beta, learned.agree
    rb_i, rb_r, rb_f, rb_fg = replay.rb_i, replay.rb_r, replay.rb_f, replay.rb_fg
    ctx, ctx_f, ctx_fg, ep_f, counters, rng, ext_instr = (context.ctx, context.ctx_f, context.ctx_fg, context.ep_f,
                                                          context.counters, context.rng, context.ext_instr)
    o_episode, o_step, o_global, o_state, o_action = out.episode, out.step, out.global_step, out.state, out.action
    o_reward, o_next, o_terminal, o_chooser, o_td_agent = (out.reward, out.next_state, out.terminal, out.chooser,
                                                           out.td_agent)
    o_instr, o_fb, o_trust, o_in_zone, o_td_teacher, o_trust_upd = (tout.instruction, tout.feedback, tout.trust,
                                                                    tout.in_zone, tout.td_teacher, tout.trust_updates)
    n_teachers = zone.shape[0]
    gamma, tau = hp[HP_GAMMA], hp[HP_TAU]
    a_actor, a_critic, a_teacher, g_teacher = hp[HP_A_ACTOR], hp[HP_A_CRITIC], hp[HP_A_TEACHER], hp[HP_G_TEACHER]
    ifr, tthr, da_thr, dt_thr = hp[HP_IFR], hp[HP_TTHR], hp[HP_DA_THR], hp[HP_DT_THR]
    batch, buf_size = opts[OPT_BATCH], opts[OPT_BUFFER]
    gate, nofb, trust_state, wrong_mode = opts[OPT_GATE], opts[OPT_NOFB], opts[OPT_TRUST_STATE], opts[OPT_WRONG]
    sampling, apply_mode, trust_mode = opts[OPT_SAMPLING], opts[OPT_APPLY], opts[OPT_TRUST]
    advice, advice_c = opts[OPT_ADVICE], hp[HP_ADVICE_C]
    start, cut = env_i[ENV_START], env_i[ENV_CUT]

    instr = np.empty(n_teachers, dtype=np.int64)
    instructed = np.zeros(n_teachers, dtype=np.bool_)
    trust_now = np.empty(n_teachers, dtype=np.float64)
    sel_probs = np.empty(n_teachers, dtype=np.float64)
    idx = np.empty(batch, dtype=np.int64)
    d_agent = np.empty(batch, dtype=np.float64)
    d_teacher = np.empty(batch, dtype=np.float64)
    usable = np.empty(batch, dtype=np.bool_)
    row = np.empty(pi.shape[1], dtype=np.float64)          # advise: a policy row
    log_odds = np.empty(n_teachers, dtype=np.float64)      # advise: log(C / (1 - C)) per teacher
    valid = np.zeros(n_teachers, dtype=np.bool_)           # bayes: instructions its coins let through
    absorbed = np.zeros(n_teachers, dtype=np.int64)        # advise, bayes: trust-map writes of this step
    pi_rows = new_stale_rows(pi.shape[0])                   # pi and h_dist rows computed when read
    h_rows = new_stale_rows(h.shape[0] * h.shape[1])

    written = 0
    while written < max_steps:
        s = ctx[CTX_STATE]
        # ---- teachers' instructions (Algorithm 1, first loop)
        for k in range(n_teachers):
            instr[k] = teacher_instruction(teachers, opt, k, s, wrong_mode, rng)
            instructed[k] = instr[k] >= 0
            if ext_instr[k] != EXT_SIMULATED:  # a caller's word replaces the draw (the draws stay in order)
                instr[k], instructed[k] = ext_instr[k], ext_instr[k] >= 0
            if advice != ADVICE_TIRL:   # an instruction a* is a positive label on (s, a*), before the choice
                absorbed[k] = 0
                if instructed[k]:
                    absorbed[k] += absorb_label(advice, prefs, labels, beta, agree, trust, k, s, instr[k], 1,
                                                advice_c, row)
            if trust_mode == TRUST_MODEL:
                trust_now[k] = trust[k, s]
            elif trust_mode == TRUST_ORACLE:  # the teacher's true correctness at s
                trust_now[k] = correct[k, s] if behaviour[k] == BEH_ERRONEOUS else 1.0
            else:
                trust_now[k] = 1.0
        # ---- action selection (Algorithms 5 and 6; the advice models' own rules)
        chosen = ACTOR
        if advice == ADVICE_TIRL or advice == ADVICE_BAYES_THRESHOLD:   # T(s) >= Tthr, then the ifr coin
            if n_teachers == 1:
                if instructed[0] and (trust_mode == TRUST_OFF or trusted(trust_now[0], tthr)):
                    chosen = 0
            elif n_teachers > 1:
                if mtis_probabilities(instructed, trust_now, tthr, trust_mode == TRUST_OFF, sel_probs) > 0:
                    chosen = sample_index(sel_probs, rng_uniform(rng))
            x = rng_uniform(rng)
            if chosen != ACTOR and x <= ifr:
                a = instr[chosen]
            else:
                chosen = ACTOR
                fresh_pi(prefs, s, tau, pi, pi_rows)
                a = sample_index(pi[s], rng_uniform(rng))
        elif advice == ADVICE_BAYES:   # an instruction followed with probability its posterior mean
            for k in range(n_teachers):
                valid[k] = False
                if instructed[k]:
                    valid[k] = rng_uniform(rng) < trust_now[k]
            if n_teachers == 1:
                if valid[0]:
                    chosen = 0
            elif n_teachers > 1:   # several let through: Algorithm 5's softmax of trust among them
                if mtis_probabilities(valid, trust_now, tthr, True, sel_probs) > 0:
                    chosen = sample_index(sel_probs, rng_uniform(rng))
            if chosen != ACTOR:
                a = instr[chosen]
            else:
                fresh_pi(prefs, s, tau, pi, pi_rows)
                a = sample_index(pi[s], rng_uniform(rng))
        elif advice == ADVICE_COACH:   # instructions unused; the plain actor's draws in its order
            x = rng_uniform(rng)
            fresh_pi(prefs, s, tau, pi, pi_rows)
            a = sample_index(pi[s], rng_uniform(rng))
        else:   # advise, advise_online: a draw from pi times the teachers' policies
            for k in range(n_teachers):
                log_odds[k] = advise_log_odds(teacher_c(advice, agree, k, advice_c))
            fresh_pi(prefs, s, tau, pi, pi_rows)
            advise_combine(pi, labels, s, log_odds, row)
            a = sample_index(row, rng_uniform(rng))
            for k in range(n_teachers):   # the action an instruction named counts as followed
                if instructed[k] and instr[k] == a:
                    chosen = k
                    break
        # ---- environment
        m, u = 0, (rng_uniform(rng) if n_out[s, a] > 1 else 0.0)  # a draw only where there are several outcomes
        while m < n_out[s, a] - 1 and u >= p_cum[s, a, m]:
            m += 1
        s2, done, r = nxt[s, a, m], term[s, a, m], rew[s, a, m]
        # ---- the record (TD errors seen at step time, before this step's updates)
        o_episode[written] = ctx[CTX_EPISODE]
        o_step[written] = ctx[CTX_STEP]
        o_global[written] = ctx[CTX_GLOBAL]
        o_state[written] = s
        o_action[written] = a
        o_reward[written] = r
        o_next[written] = s2
        o_terminal[written] = done
        o_chooser[written] = chosen
        o_td_agent[written] = critic_td(r, v[s], v[s2], gamma, done)
        # ---- teachers' evaluative feedback on (s, a)
        remember_for_delay(teachers.lag_sa, ctx[CTX_STEP], s, a)
        for k in range(n_teachers):
            f = teacher_feedback(teachers, opt, k, s, a, ctx[CTX_STEP], rng)
            if f != 0:
                counters[k, CNT_FB_POS if f > 0 else CNT_FB_NEG] += 1
                if advice == ADVICE_COACH:
                    coach_update(prefs, pi, s, a, f, a_actor, tau)
                elif advice != ADVICE_TIRL:
                    absorbed[k] += absorb_label(advice, prefs, labels, beta, agree, trust, k, s, a, f, advice_c, row)
            o_instr[k, written] = instr[k]
            o_fb[k, written] = f
            o_trust[k, written] = trust_now[k]
            o_in_zone[k, written] = zone[k, s]
            if advice == ADVICE_TIRL and ctx[CTX_HAS_PREV] == 1 and (ctx_fg[k] or nofb == NOFB_ZERO):
                o_td_teacher[k, written] = safsa_td(ctx_f[k], h[k, s, a], h[k, ctx[CTX_SPREV], ctx[CTX_APREV]], g_teacher)
            else:
                o_td_teacher[k, written] = np.nan
            if instructed[k]:
                counters[k, CNT_INSTR] += 1
                if chosen == k:
                    counters[k, CNT_FOLLOWED] += 1
                else:
                    counters[k, CNT_IGNORED] += 1
            # feedback of this step becomes f_prev of the next stored transition
        # ---- store (s_prev, a_prev, f_prev, s, a, r, s') in the replay buffer
        pos = ctx[CTX_WRITE]
        rb_i[pos, RB_HAS_PREV] = ctx[CTX_HAS_PREV]
        rb_i[pos, RB_SPREV] = ctx[CTX_SPREV]
        rb_i[pos, RB_APREV] = ctx[CTX_APREV]
        rb_i[pos, RB_S] = s
        rb_i[pos, RB_A] = a
        rb_i[pos, RB_S2] = s2
        rb_i[pos, RB_DONE] = 1 if done else 0
        rb_r[pos] = r
        for k in range(n_teachers):
            rb_f[k, pos] = ctx_f[k]
            rb_fg[k, pos] = ctx_fg[k]
            ctx_f[k] = o_fb[k, written]
            ctx_fg[k] = o_fb[k, written] != 0
        ctx[CTX_WRITE] = (pos + 1) % buf_size
        if ctx[CTX_COUNT] < buf_size:
            ctx[CTX_COUNT] += 1
        ctx[CTX_SPREV] = s
        ctx[CTX_APREV] = a
        ctx[CTX_HAS_PREV] = 1
        ep_f[0] += r

        # ---- sample the mini-batch
        count = ctx[CTX_COUNT]
        n_batch = batch
        if sampling == SAMPLE_WITH:
            for j in range(n_batch):
                idx[j] = rng_below(rng, count)
        else:
            n_batch = min(batch, count)
            for j in range(n_batch):  # rejection: batch << buffer, so this ends at once
                while True:
                    cand = rng_below(rng, count)
                    fresh = True
                    for i in range(j):
                        if idx[i] == cand:
                            fresh = False
                            break
                    if fresh:
                        idx[j] = cand
                        break

        # ---- Algorithm 2: critic and actor
        for j in range(n_batch):
            b = idx[j]
            sj = rb_i[b, RB_S]
            d_agent[j] = critic_td(rb_r[b], v[sj], v[rb_i[b, RB_S2]], gamma, rb_i[b, RB_DONE] == 1)
            if apply_mode == APPLY_SEQUENTIAL:
                v[sj] += a_critic * d_agent[j]
                prefs[sj, rb_i[b, RB_A]] += a_actor * d_agent[j]
                mark_stale(pi_rows, sj)
        if apply_mode == APPLY_BATCH:
            for j in range(n_batch):
                b = idx[j]
                sj = rb_i[b, RB_S]
                v[sj] += a_critic * d_agent[j]
                prefs[sj, rb_i[b, RB_A]] += a_actor * d_agent[j]
            for j in range(n_batch):
                mark_stale(pi_rows, rb_i[idx[j], RB_S])

        # ---- Algorithms 3 and 4, per teacher: H by SAFSA, then trust (TIRL only)
        for k in range(n_teachers if advice == ADVICE_TIRL else 0):
            for j in range(n_batch):
                b = idx[j]
                usable[j] = rb_i[b, RB_HAS_PREV] == 1 and (rb_fg[k, b] or nofb == NOFB_ZERO)
                if not usable[j]:
                    continue
                sp, ap = rb_i[b, RB_SPREV], rb_i[b, RB_APREV]
                d_teacher[j] = safsa_td(rb_f[k, b], h[k, rb_i[b, RB_S], rb_i[b, RB_A]], h[k, sp, ap], g_teacher)
                if apply_mode == APPLY_SEQUENTIAL:
                    h[k, sp, ap] += a_teacher * d_teacher[j]
                    mark_stale(h_rows, k * h.shape[1] + sp)
            if apply_mode == APPLY_BATCH:
                for j in range(n_batch):
                    if usable[j]:
                        b = idx[j]
                        h[k, rb_i[b, RB_SPREV], rb_i[b, RB_APREV]] += a_teacher * d_teacher[j]
                for j in range(n_batch):
                    if usable[j]:
                        mark_stale(h_rows, k * h.shape[1] + rb_i[idx[j], RB_SPREV])
            fired = 0
            for j in range(n_batch):
                if not usable[j]:
                    continue
                if gate_passes(gate, d_agent[j], d_teacher[j], da_thr, dt_thr):
                    b = idx[j]
                    st = rb_i[b, RB_S] if trust_state == TRUST_AT_S else rb_i[b, RB_SPREV]
                    fresh_pi(prefs, st, tau, pi, pi_rows)
                    fresh_h_dist(h, k, st, h_dist, h_rows)
                    trust[k, st] = trust_at(h_dist, k, pi, st)
                    fired += 1
            o_trust_upd[k, written] = fired
            counters[k, CNT_TRUST_UPD] += fired
        for k in range(0 if advice == ADVICE_TIRL else n_teachers):   # the advice models wrote at step time
            o_trust_upd[k, written] = absorbed[k]
            counters[k, CNT_TRUST_UPD] += absorbed[k]

        written += 1
        ctx[CTX_GLOBAL] += 1
        ctx[CTX_STEP] += 1
        if done or ctx[CTX_STEP] >= cut:
            ctx[CTX_STATE] = start  # runner.Engine.step draws another one where the env has several
            ctx[CTX_STEP] = 0
            ctx[CTX_EPISODE] += 1
            ctx[CTX_HAS_PREV] = 0
            for k in range(n_teachers):
                ctx_f[k] = 0
                ctx_fg[k] = False
            flush_stale(prefs, tau, pi, pi_rows, h, h_dist, h_rows)
            return written, True
        ctx[CTX_STATE] = s2
    flush_stale(prefs, tau, pi, pi_rows, h, h_dist, h_rows)
    return written, False


# ----------------------------------------------------------------------------- the cache of run_chunk

COMPILED_IN = (splitmix, teacher_signals, follow_rule)   # modules whose functions run_chunk compiles in


def _drop_stale_cache() -> None:
    """numba's cache keys on this file only, yet run_chunk carries the compiled functions of
    COMPILED_IN: when their source changes, its cached code is dropped (their digest is kept beside
    the cache), so an edit there is never run stale."""
    import hashlib
    import os
    from pathlib import Path
    digest = hashlib.sha256(b"".join(Path(module.__file__).read_bytes() for module in COMPILED_IN)).hexdigest()
    cache = getattr(run_chunk, "_cache", None)
    if cache is None or not hasattr(cache, "flush"):   # caching off (NUMBA_DISABLE_JIT) or another numba
        return
    stamp = Path(cache._cache_path) / "kernel.run_chunk.compiled_in"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        cache.flush()
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")
        tmp.write_text(digest)
        os.replace(tmp, stamp)
    except OSError:   # a read-only cache folder: numba does not cache there either
        pass


_drop_stale_cache()
