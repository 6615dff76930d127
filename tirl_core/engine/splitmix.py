"""The kernel's random stream: splitmix64 with its state in a uint64[1] array owned by the run, and
sampling from a probability vector. Compiled into ``kernel.run_chunk`` and the teachers' signals, so
results depend only on (config, seed), never on chunk size, process or other numba code.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


# ----------------------------------------------------------------------------- randomness

@njit(cache=True)
def rng_seed(state, seed):
    """Seed a splitmix64 state (uint64[1]) from a non-negative integer seed."""
    state[0] = np.uint64(seed) ^ np.uint64(0x5DEECE66D)
    rng_next(state)


@njit(cache=True)
def rng_next(state):
    state[0] = state[0] + _GOLDEN
    z = state[0]
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@njit(cache=True)
def rng_uniform(state):
    """Uniform float in [0, 1) with 53 random bits."""
    return np.float64(rng_next(state) >> _S11) * _INV53


@njit(cache=True)
def rng_below(state, n):
    """Uniform integer in [0, n)."""
    return min(int(rng_uniform(state) * n), n - 1)


@njit(cache=True)
def sample_index(probs, u):
    """Index drawn from a probability vector with the uniform number u."""
    acc = 0.0
    last = 0
    for i in range(probs.shape[0]):
        if probs[i] > 0.0:
            last = i
            acc += probs[i]
            if u < acc:
                return i
    return last
