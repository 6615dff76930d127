"""What the trust player sends per frame, computed once per run: which frames to send (each map goes
as one byte per cell, ``records.trust_codes``), the cells visited in each episode with the trust at
the visit, Plain numpy: the player's HTML is built from these in ``trust_player``; the first visits and the
zone means over the visited cells are the metric registry's (``tirl_report.metrics``).
"""

from __future__ import annotations

import numpy as np

MAX_FRAMES = 600               # ~2 MB of base64 for a 60x60 maze; longer runs are subsampled


def frame_indices(episodes: np.ndarray, keep_episodes: list[int], max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Indices of the frames to send: all of them, or an even subsample that keeps the episodes
    around each ``keep_episodes`` entry (the swap) at full resolution."""
    n = len(episodes)
    if n <= max_frames:
        return np.arange(n)
    picked = set(np.linspace(0, n - 1, max_frames - 40).round().astype(int).tolist())
    for e in keep_episodes:
        i = int(np.searchsorted(episodes, e))
        picked.update(range(max(0, i - 5), min(n, i + 15)))
    return np.array(sorted(picked))


def visited_cells(episode_of_step: np.ndarray, state_of_step: np.ndarray, value_of_step: np.ndarray,
                  episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per episode in ``episodes``: the distinct visited states and the value at their last visit.

    Returns (offsets (E+1,), cells, values) in CSR layout: episode i owns cells[offsets[i]:offsets[i+1]].
    """
    wanted = np.isin(episode_of_step, episodes)
    ep, st, val = episode_of_step[wanted], state_of_step[wanted], value_of_step[wanted]
    order = np.lexsort((np.arange(len(ep)), ep))       # by episode, then step order
    ep, st, val = ep[order], st[order], val[order]
    key = ep.astype(np.int64) * (int(st.max(initial=0)) + 1) + st
    # the last visit of a (episode, state): first occurrence in the reversed sequence
    _, first_rev = np.unique(key[::-1], return_index=True)
    last = len(key) - 1 - first_rev
    last.sort()
    ep, st, val = ep[last], st[last], val[last]
    pos = {int(e): i for i, e in enumerate(episodes)}
    counts = np.zeros(len(episodes), dtype=np.int64)
    idx, n_per = np.unique(ep, return_counts=True)
    for e, c in zip(idx.tolist(), n_per.tolist()):
        counts[pos[e]] = c
    offsets = np.concatenate([[0], np.cumsum(counts)])
    return offsets, st, val
