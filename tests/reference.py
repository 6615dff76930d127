"""The TIRL step written plainly in Python/numpy: the test oracle, the benchmark baseline, an executable spec.

It consumes the same splitmix64 stream in the same order as ``kernel.run_chunk``, so on the same
engine state it plays the same actions; the tests compare the two step for step. Not engine code:
it lives beside the tests and on purpose shares nothing with the kernel but the layout of the
engine's arrays (the index and option constants; the parameter vectors read by config field name
through ``kernel.by_name``) and the contract's codes (the actor, behaviours, the wrong instruction).
Its RNG, softmax, sampling, teacher signals, follow rule and update rules are written again here, so
a slip in a kernel helper cannot hide in both.
"""

from __future__ import annotations

import math

import numpy as np

from tirl_core.engine import kernel as K  # array layout and option codes only, no kernel function
from tirl_core.engine.teacher_signals import BEH_ERRONEOUS, BEH_SILENT, WRONG_FIXED  # codes only
from tirl_core.spec.records import ACTOR

_MASK = (1 << 64) - 1


class PyRng:
    """splitmix64, bit-identical to ``splitmix.rng_next`` (state shared through the same uint64[1])."""

    def __init__(self, state: np.ndarray) -> None:
        self.state = state

    def next(self) -> int:
        x = (int(self.state[0]) + 0x9E3779B97F4A7C15) & _MASK
        self.state[0] = np.uint64(x)
        z = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        return z ^ (z >> 31)

    def uniform(self) -> float:
        return (self.next() >> 11) * (1.0 / 9007199254740992.0)

    def below(self, n: int) -> int:
        return min(int(self.uniform() * n), n - 1)


def _softmax(row: np.ndarray, temperature: float) -> np.ndarray:
    e = np.exp((row - row.max()) / temperature)
    return e / e.sum()


def _sample(probs: np.ndarray, u: float) -> int:
    acc, last = 0.0, 0
    for i, p in enumerate(probs):
        if p > 0.0:
            last = i
            acc += p
            if u < acc:
                return i
    return last


def _start(eng, rng: PyRng) -> int:
    """The next episode's first state: the only start, or drawn from the start distribution."""
    starts, cum = eng.env.starts, eng.env.start_cum
    if len(starts) == 1:
        return int(starts[0])
    u = rng.uniform()
    return int(next((starts[i] for i in range(len(starts) - 1) if u < cum[i]), starts[-1]))


def python_steps(eng, n_steps: int) -> list[int]:
    """Advance ``eng`` (a runner.Engine) by up to n_steps plain-Python steps; returns the actions.

    Single-teacher or no-teacher engines, sequential replay with replacement (the defaults).
    Stops early at an episode end, like the kernel.
    """
    a = eng.arrays
    ctx = a["ctx"]
    hp = {field: float(x) for field, x in K.by_name(a["hp"], K.HP_LAYOUT).items()}
    opts = {field: int(x) for field, x in K.by_name(a["opts"], K.OPT_LAYOUT).items()}
    gamma, tau, ifr, tthr = hp["agent.gamma"], hp["agent.tau"], hp["agent.ifr"], hp["agent.trust_threshold"]
    a_actor, a_critic = hp["agent.alpha_actor"], hp["agent.alpha_critic"]
    a_teacher, g_teacher = hp["agent.alpha_teacher"], hp["agent.gamma_teacher"]
    da_thr, dt_thr = hp["agent.delta_agent_threshold"], hp["agent.delta_teacher_threshold"]
    batch, buf_size = opts["agent.batch_size"], opts["agent.buffer_size"]
    gate, nofb, trust_state = opts["reading.td_gate"], opts["reading.no_feedback"], opts["reading.trust_state"]
    wrong_mode = opts["reading.wrong_instruction"]
    assert opts["reading.replay_sampling"] == K.SAMPLE_WITH and opts["reading.replay_apply"] == K.APPLY_SEQUENTIAL
    assert opts["reading.trust"] == K.TRUST_MODEL and a["zone"].shape[0] <= 1
    nxt, p_cum, n_out, rew, term = a["nxt"], a["p_cum"], a["n_out"], a["rew"], a["term"]
    opt, zone, wrong = a["opt"], a["zone"], a["wrong"]
    prefs, pi, v, h, h_dist, trust = a["prefs"], a["pi"], a["v"], a["h"], a["h_dist"], a["trust"]
    rb_i, rb_r, rb_f, rb_fg = a["rb_i"], a["rb_r"], a["rb_f"], a["rb_fg"]
    beh, p_instr, p_fb = a["behaviour"], a["p_instr"], a["p_fb"]
    cut = int(a["env_i"][K.ENV_CUT])
    rng = PyRng(a["rng"])
    n_teachers = zone.shape[0]
    actions = []
    for _ in range(n_steps):
        s = int(ctx[K.CTX_STATE])
        instr, chosen = -1, ACTOR
        if n_teachers:
            if beh[0] != BEH_SILENT and p_instr[0] > 0 and rng.uniform() < p_instr[0]:
                erroneous = beh[0] == BEH_ERRONEOUS and zone[0, s]
                if not erroneous:
                    optimal = np.flatnonzero(opt[s])
                    instr = int(optimal[rng.below(len(optimal))])
                elif wrong_mode == WRONG_FIXED:
                    instr = int(wrong[0, s])
                else:
                    wrongs = np.flatnonzero(~opt[s])
                    instr = int(wrongs[rng.below(len(wrongs))]) if len(wrongs) else -1
            if instr >= 0 and trust[0, s] >= tthr and trust[0, s] > 0.0:   # the follow rule, written again
                chosen = 0
        x = rng.uniform()
        if chosen != ACTOR and x <= ifr:
            act = instr
        else:
            chosen = ACTOR
            act = _sample(pi[s], rng.uniform())
        actions.append(act)
        m = 0  # a deterministic outcome draws nothing; otherwise the first cumulative probability above u
        if n_out[s, act] > 1:
            u = rng.uniform()
            m = next((i for i in range(n_out[s, act] - 1) if u < p_cum[s, act, i]), n_out[s, act] - 1)
        s2, done, r = int(nxt[s, act, m]), bool(term[s, act, m]), float(rew[s, act, m])
        f = 0
        if n_teachers and beh[0] != BEH_SILENT and p_fb[0] > 0 and rng.uniform() < p_fb[0]:
            good = bool(opt[s, act])
            if beh[0] == BEH_ERRONEOUS and zone[0, s]:
                good = not good
            f = 1 if good else -1
        # store the transition
        pos = int(ctx[K.CTX_WRITE])
        rb_i[pos] = (ctx[K.CTX_HAS_PREV], ctx[K.CTX_SPREV], ctx[K.CTX_APREV], s, act, s2, int(done))
        rb_r[pos] = r
        if n_teachers:
            rb_f[0, pos], rb_fg[0, pos] = a["ctx_f"][0], a["ctx_fg"][0]
            a["ctx_f"][0], a["ctx_fg"][0] = f, f != 0
        ctx[K.CTX_WRITE] = (pos + 1) % buf_size
        ctx[K.CTX_COUNT] = min(ctx[K.CTX_COUNT] + 1, buf_size)
        ctx[K.CTX_SPREV], ctx[K.CTX_APREV], ctx[K.CTX_HAS_PREV] = s, act, 1
        count = int(ctx[K.CTX_COUNT])
        idx = [rng.below(count) for _ in range(batch)]
        # Algorithm 2
        d_agent = []
        for b in idx:
            sj, aj, s2j = int(rb_i[b, K.RB_S]), int(rb_i[b, K.RB_A]), int(rb_i[b, K.RB_S2])
            delta = rb_r[b] + (0.0 if rb_i[b, K.RB_DONE] else gamma * v[s2j]) - v[sj]
            v[sj] += a_critic * delta
            prefs[sj, aj] += a_actor * delta
            pi[sj] = _softmax(prefs[sj], tau)
            d_agent.append(delta)
        # Algorithms 3 and 4
        for k in range(n_teachers):
            d_teacher, usable = [], []
            for b in idx:
                ok = rb_i[b, K.RB_HAS_PREV] == 1 and (rb_fg[k, b] or nofb == K.NOFB_ZERO)
                usable.append(ok)
                if not ok:
                    d_teacher.append(math.nan)
                    continue
                sp, ap = int(rb_i[b, K.RB_SPREV]), int(rb_i[b, K.RB_APREV])
                dh = rb_f[k, b] + g_teacher * h[k, rb_i[b, K.RB_S], rb_i[b, K.RB_A]] - h[k, sp, ap]
                h[k, sp, ap] += a_teacher * dh
                h_dist[k, sp] = _softmax(h[k, sp], 1.0)
                d_teacher.append(dh)
            for j, b in enumerate(idx):
                if not usable[j]:
                    continue
                if gate == K.GATE_NONE:
                    passes = True
                elif gate == K.GATE_ABS:
                    passes = abs(d_agent[j]) <= da_thr and abs(d_teacher[j]) <= dt_thr
                else:
                    passes = d_agent[j] <= da_thr and d_teacher[j] <= dt_thr
                if passes:
                    st = int(rb_i[b, K.RB_S] if trust_state == K.TRUST_AT_S else rb_i[b, K.RB_SPREV])
                    trust[k, st] = float(np.sum(np.sqrt(h_dist[k, st] * pi[st])))
        ctx[K.CTX_GLOBAL] += 1
        ctx[K.CTX_STEP] += 1
        if done or ctx[K.CTX_STEP] >= cut:
            ctx[K.CTX_STATE], ctx[K.CTX_STEP], ctx[K.CTX_HAS_PREV] = _start(eng, rng), 0, 0
            ctx[K.CTX_EPISODE] += 1
            if n_teachers:
                a["ctx_f"][0], a["ctx_fg"][0] = 0, False
            break
        ctx[K.CTX_STATE] = s2
    return actions


def assert_kernel_matches_reference(cfg, episodes: int, tables: tuple[str, ...]) -> None:
    """Run ``episodes`` episodes of ``cfg`` in the compiled kernel and in ``python_steps`` side by side
    (each episode's teacher behaviours set as the runner sets them): the same actions, step for step,
    and the same ``tables`` after (1e-12)."""
    from tirl_core.engine.runner import Engine
    compiled, plain = Engine.build(cfg), Engine.build(cfg)
    actions_compiled, actions_plain = [], []
    for episode in range(episodes):
        for eng in (compiled, plain):
            eng.arrays["behaviour"][:] = eng.teachers.behaviours(episode)
        written, ended = compiled.step()
        assert ended
        actions_compiled += compiled.out["action"][:written].tolist()
        actions_plain += python_steps(plain, 10**7)
    assert actions_compiled == actions_plain
    for name in tables:
        np.testing.assert_allclose(compiled.arrays[name].astype(float), plain.arrays[name].astype(float),
                                   rtol=0, atol=1e-12, err_msg=name)
