"""The follow rule: when the trust in a teacher lets its instruction through (Algorithms 5 and 6).

Plain Python on purpose (spec imports no numba): the kernel compiles this very function into its step
loop (``kernel.trusted``, for one teacher and for MTIS's validated teachers alike) and
``signal_log.explain`` calls it to say why an instruction was followed or ignored.
"""

from __future__ import annotations


def trusted(trust: float, threshold: float) -> bool:
    """An instruction's teacher is trusted at a state when the trust there is at least Tthr,
    T(s) >= Tthr, and above zero.

    The paper writes the comparison two ways: ``valid = T(s) >= Tthr`` in Algorithm 6 (one teacher) and
    ``VT = Teach(T > Tthr)`` in Algorithm 5 (several); its prose says "above" / "greater than". We take
    Algorithm 6's, for any number of teachers: it is the action-selection rule itself, and ties are
    real where trust is set rather than learned (``reading.trust = oracle`` gives T(s) = c(s), e.g.
    exactly 0.6 for a drift teacher at one episode; an unvisited state's trust is exactly 1.0, which
    ``Tthr = 1`` lets through). Under the trust model, T(s) = Tthr exactly has probability zero.

    Zero trust is never trust: the oracle's 0 (the teacher is wrong at s) blocks even with Tthr = 0.
    With ``reading.trust = off`` the rule is not asked: every instruction is a candidate.
    """
    return trust >= threshold and trust > 0.0
