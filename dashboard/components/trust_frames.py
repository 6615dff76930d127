"""What the trust player sends per frame, computed once per run: which frames to send (each map goes
as one byte per cell, ``records.trust_codes``), the cells visited in each episode with the trust at
the visit, the episode each cell was first visited in, and zone means over the visited cells. Plain
numpy: the player's HTML is built from these in ``trust_player``.
"""

from __future__ import annotations

import numpy as np

MAX_FRAMES = 600               # ~2 MB of base64 for a 60x60 maze; longer runs are subsampled
NEVER = np.iinfo(np.int32).max  # first-visit episode of a cell never visited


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


def first_visits(episode_of_step: np.ndarray, state_of_step: np.ndarray, n_cells: int) -> np.ndarray:
    """(n_cells,) int32: the first episode each cell was visited in (as the state of a step, or the
    state reached by the last one), NEVER for cells never visited."""
    first = np.full(n_cells, NEVER, dtype=np.int64)
    np.minimum.at(first, np.asarray(state_of_step, dtype=np.int64), np.asarray(episode_of_step, dtype=np.int64))
    return first.astype(np.int32)


def visited_means(maps: np.ndarray, episodes: np.ndarray, first: np.ndarray, mask: np.ndarray,
                  free: np.ndarray) -> np.ndarray:
    """Per map, the mean over the cells of ``mask`` (and free) visited at or before its episode; NaN
    when none was. The stored trust_in_zone averages every zone cell, visited or not, which reads
    high while the visited zone cells are red."""
    cells = (mask & free).ravel()
    if not cells.any():
        return np.full(len(episodes), np.nan)
    seen = first[cells][None, :] <= np.asarray(episodes)[:, None]          # (E, cells)
    vals = maps.reshape(len(maps), -1)[:, cells]
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.where(seen & ~np.isnan(vals), vals, 0.0).sum(axis=1)
        count = (seen & ~np.isnan(vals)).sum(axis=1)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)
