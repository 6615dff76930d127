"""Statistics over seeds: mean or IQM with 95% bootstrap bands, CIs of per-run numbers, rank
correlations. Pure numpy/polars; the dashboard's bands and the report's CIs are this code.

One bootstrap family: every interval resamples *runs* (seeds, the unit the paper repeats 20 times)
with ``resample_indices`` — ``N_BOOT`` resamples from a generator seeded with ``BOOT_SEED``, one
(n_boot, n) draw per group of n runs, groups in order — and takes the percentile interval at
``CI``. ``bootstrap_band`` (a band per episode), ``bootstrap_band_fast`` (the same draws, reduced
faster, for the dashboard), ``mean_ci`` and ``stratified_bootstrap`` (any statistic of several
groups, e.g. a ratio or a Spearman rho) all draw them, and so does ``argmin_distribution`` (how often
each level has the lowest mean). ``permutation_p`` is the one test that is no bootstrap: a one-sided
two-group permutation test (every relabelling of the runs, or ``N_PERM`` random ones).
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import polars as pl

CI = 0.95
N_BOOT = 1000        # bootstrap resamples of runs (seeds) for every band and CI
BOOT_SEED = 0
PAD_LAST = "last"
PAD_NONE = "none"


def resample_indices(sizes: list[int], n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> list[np.ndarray]:
    """The bootstrap's draws: per group of n runs, (n_boot, n) run indices drawn with replacement,
    groups drawn in order from one generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, n, size=(n_boot, n)) for n in sizes]


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean (mean of the middle 50%) along ``axis``, ignoring NaN."""
    sorted_vals = np.sort(values, axis=axis)  # NaN sort last
    n_valid = np.sum(~np.isnan(values), axis=axis, keepdims=True)
    ranks = np.arange(values.shape[axis]).reshape([-1 if i == (axis % values.ndim) else 1 for i in range(values.ndim)])
    lo, hi = np.floor(n_valid * 0.25), np.ceil(n_valid * 0.75)
    keep = (ranks >= lo) & (ranks < np.maximum(hi, lo + 1)) & (ranks < n_valid)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nansum(np.where(keep, sorted_vals, 0.0), axis=axis) / np.sum(keep, axis=axis)


ESTIMATORS = ("mean", "median", "iqm")   # centres of a band: a stuck seed moves the mean, not the median


def _estimate(m: np.ndarray, estimator: str) -> np.ndarray:
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r} (one of {', '.join(ESTIMATORS)})")
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: no run reached that episode
        if estimator == "iqm":
            return iqm(m, axis=-2)
        return np.nanmedian(m, axis=-2) if estimator == "median" else np.nanmean(m, axis=-2)


def bootstrap_band(matrix: np.ndarray, estimator: str = "mean", ci: float = CI, n_boot: int = N_BOOT,
                   seed: int = BOOT_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(center, low, high) per column of a runs x episodes matrix (NaN = no data), resampling rows."""
    n_runs = matrix.shape[0]
    center = _estimate(matrix, estimator)
    if n_runs < 2:
        return center, center.copy(), center.copy()
    idx = resample_indices([n_runs], n_boot, seed)[0]
    boots = _estimate(matrix[idx], estimator)  # (n_boot, episodes)
    alpha = (1.0 - ci) / 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanquantile(boots, [alpha, 1.0 - alpha], axis=0)
    return center, lo, hi


def run_matrix(episodes: pl.DataFrame, value: str = "length", pad: str = PAD_LAST, smooth: int = 1,
               episode_range: tuple[int, int] | None = None,
               pad_runs: frozenset[str] | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Runs x episodes matrix of ``value`` (rows = run_id), optionally smoothed and padded.

    ``pad='last'``: a run that stopped (converged after 100 successes) keeps contributing its mean
    over its last 10 episodes, so the curve does not drift up when only slow seeds remain.
    ``pad_runs``: pad only these runs (the converged ones); a run stopped by the trapped guard is
    not a finished one and leaves the band where its episodes end.
    """
    runs = sorted(episodes["run_id"].unique().to_list())
    if not runs:
        return np.zeros((0, 0)), np.zeros(0, dtype=np.int64), []
    n_ep = int(episodes["episode"].max()) + 1
    m = np.full((len(runs), n_ep), np.nan)
    row = {r: i for i, r in enumerate(runs)}
    rows = np.array([row[r] for r in episodes["run_id"].to_list()], dtype=np.int64)
    m[rows, episodes["episode"].to_numpy()] = episodes[value].cast(pl.Float64).to_numpy()
    if smooth > 1:
        m = _rolling_mean(m, smooth)
    if pad == PAD_LAST:
        for i in range(len(runs)):
            if pad_runs is not None and runs[i] not in pad_runs:
                continue
            valid = np.flatnonzero(~np.isnan(m[i]))
            if len(valid) and valid[-1] < n_ep - 1:
                m[i, valid[-1] + 1:] = np.nanmean(m[i, valid[-10:]])
    episodes_idx = np.arange(n_ep)
    if episode_range is not None:
        lo, hi = episode_range
        keep = (episodes_idx >= lo) & (episodes_idx <= hi)
        m, episodes_idx = m[:, keep], episodes_idx[keep]
    return m, episodes_idx, runs


def _rolling_mean(m: np.ndarray, window: int) -> np.ndarray:
    """Trailing rolling mean along episodes, NaN-aware (a window of all-NaN stays NaN)."""
    filled = np.nan_to_num(m)
    counts = (~np.isnan(m)).astype(float)
    csum = np.cumsum(filled, axis=1)
    ccount = np.cumsum(counts, axis=1)
    csum[:, window:] = csum[:, window:] - csum[:, :-window]
    ccount[:, window:] = ccount[:, window:] - ccount[:, :-window]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = csum / ccount
    out[np.isnan(m)] = np.nan
    return out


def group_curves(episodes: pl.DataFrame, group: str, value: str = "length", estimator: str = "mean",
                 ci: float = CI, smooth: int = 1, pad: str = PAD_LAST,
                 episode_range: tuple[int, int] | None = None, n_boot: int = N_BOOT,
                 band=None, pad_runs: frozenset[str] | None = None) -> pl.DataFrame:
    """Per group and episode: center (mean, median or IQM), 95% bootstrap band over runs, number of
    runs (``pad_runs``: see run_matrix).

    ``band`` computes (center, lo, hi) of a runs x episodes matrix: bootstrap_band by default,
    bootstrap_band_fast in group_curves_fast (same draws, same numbers, interactive speed).
    """
    band = band or bootstrap_band
    frames = []
    parts = episodes.partition_by(group, as_dict=True, maintain_order=False)   # one pass, not a filter per group
    for g in episodes.select(group).unique().sort(group)[group].to_list():
        m, eps, runs = run_matrix(parts[(g,)], value, pad, smooth, episode_range, pad_runs)
        if not runs:
            continue
        center, lo, hi = band(m, estimator, ci, n_boot)
        frames.append(pl.DataFrame({
            group: [g] * len(eps), "episode": eps, "center": center, "lo": lo, "hi": hi,
            "n_runs": np.sum(~np.isnan(m), axis=0)}, schema_overrides={group: episodes.schema[group]}))
    if not frames:
        return pl.DataFrame(schema={group: episodes.schema.get(group, pl.Utf8), "episode": pl.Int64,
                                    "center": pl.Float64, "lo": pl.Float64, "hi": pl.Float64, "n_runs": pl.Int64})
    return pl.concat(frames).drop_nulls("center")


def mean_ci(values: np.ndarray, ci: float = CI, n_boot: int = N_BOOT, seed: int = BOOT_SEED,
            estimator: str = "mean") -> tuple[float, float, float]:
    """(center, low, high) of one number per run, bootstrap over runs; NaN-free input expected."""
    values = np.asarray(values, dtype=float)
    values = values[~np.isnan(values)]
    if len(values) == 0:
        return float("nan"), float("nan"), float("nan")
    center, lo, hi = bootstrap_band(values[:, None], estimator, ci, n_boot, seed)
    return float(center[0]), float(lo[0]), float(hi[0])


# ----------------------------------------------------------------------------- the same bands, faster (dashboard)
#
# ``bootstrap_band`` materialises every resample, (n_boot, runs, episodes), and reduces it with
# nanmean / nanquantile: ~1.4 s (mean) and ~4 s (IQM) for 500 runs, too slow for an interactive
# control. The functions below draw the very same resamples (same generator, same calls) but use
# only how often each run was drawn: the mean is a matrix product, the IQM a weighted mean over
# ranks, the quantiles np.quantile on NaN-free columns. Results equal bootstrap_band's up to
# floating-point summation order (tests/test_report_parts.py checks it).

_FAST_CHUNK = 2_000_000   # resample-by-run-by-episode cells handled at once by the IQM path


def _resample_counts(n_runs: int, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, n_runs) how often each run is drawn in each resample, from resample_indices' draws."""
    idx = resample_indices([n_runs], n_boot, seed)[0]
    flat = idx + (np.arange(n_boot) * n_runs)[:, None]
    return np.bincount(flat.ravel(), minlength=n_boot * n_runs).reshape(n_boot, n_runs)


def _weighted_mean(counts: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    valid = ~np.isnan(matrix)
    total = counts @ np.where(valid, matrix, 0.0)
    n = counts @ valid.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / n


def _weighted_iqm(counts: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """iqm() of every resample, from the sorted runs and their draw counts (ranks as in iqm)."""
    order = np.argsort(matrix, axis=0, kind="stable")                       # NaN last, like np.sort
    values = np.take_along_axis(matrix, order, axis=0)
    valid = ~np.isnan(values)
    clean = np.where(valid, values, 0.0)
    n_boot, n_runs = counts.shape
    n_ep = matrix.shape[1]
    small = np.int16 if n_runs < 2 ** 15 else np.int64                     # counts never exceed n_runs
    counts = counts.astype(small)
    gappy = not valid.all()
    out = np.empty((n_boot, n_ep))
    step = max(1, _FAST_CHUNK // max(1, n_runs * n_ep))
    for b0 in range(0, n_boot, step):
        w = counts[b0:b0 + step][:, order]                                   # (b, runs sorted, episodes)
        n_valid = (np.einsum("bje,je->be", w, valid.astype(small)) if gappy
                   else np.full((w.shape[0], n_ep), n_runs, dtype=small))
        lo = np.floor(n_valid * 0.25).astype(small)[:, None, :]
        hi = np.minimum(np.maximum(np.ceil(n_valid * 0.75).astype(small), lo[:, 0] + 1), n_valid)[:, None, :]
        upto = np.cumsum(w, axis=1, dtype=small)
        kept = np.minimum(upto, hi)
        np.subtract(upto, w, out=upto)                                       # ranks before each run
        np.maximum(upto, lo, out=upto)
        np.subtract(kept, upto, out=kept)
        np.maximum(kept, 0, out=kept)                                        # ranks of each run kept
        if gappy:
            kept *= valid
        with np.errstate(invalid="ignore", divide="ignore"):
            out[b0:b0 + step] = np.einsum("bje,je->be", kept, clean) / kept.sum(axis=1)
    return out


def _weighted_median(counts: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """np.nanmedian of every resample (mean of the two middle ranks when the count is even), from the
    sorted runs and their draw counts (episodes the inner axis, as in _weighted_iqm: numpy sums and
    accumulates along an outer axis row by row)."""
    order = np.argsort(matrix, axis=0, kind="stable")                       # NaN last
    values = np.take_along_axis(matrix, order, axis=0)                      # (runs sorted, episodes)
    valid = ~np.isnan(values)
    n_boot, n_runs = counts.shape
    n_ep = matrix.shape[1]
    # counts and their running sums never exceed n_runs: the narrowest integer that holds it
    small = np.int8 if n_runs < 2 ** 7 else np.int16 if n_runs < 2 ** 15 else np.int32
    counts = counts.astype(small)
    out = np.empty((n_boot, n_ep))
    step = max(1, _FAST_CHUNK // max(1, n_runs * n_ep))
    episode = np.arange(n_ep)[None, :]
    gappy = not valid.all()
    for b0 in range(0, n_boot, step):
        w = counts[b0:b0 + step][:, order]                                   # (b, runs sorted, episodes)
        if gappy:                                                            # NaN runs are never a median
            w *= valid
        upto = np.cumsum(w, axis=1, dtype=small)
        n_valid = upto[:, -1, :]
        picks = [values[np.minimum(np.count_nonzero(upto <= rank[:, None, :], axis=1), n_runs - 1), episode]
                 for rank in ((n_valid - 1) // 2, n_valid // 2)]                # the two middle ranks (0-based)
        with np.errstate(invalid="ignore"):
            out[b0:b0 + step] = np.where(n_valid > 0, (picks[0] + picks[1]) / 2.0, np.nan)
    return out


def bootstrap_band_fast(matrix: np.ndarray, estimator: str = "mean", ci: float = CI, n_boot: int = N_BOOT,
                        seed: int = BOOT_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """bootstrap_band's (center, low, high), computed from resample counts (see above)."""
    n_runs = matrix.shape[0]
    center = _estimate(matrix, estimator)
    if n_runs < 2:
        return center, center.copy(), center.copy()
    counts = _resample_counts(n_runs, n_boot, seed)
    boots = {"iqm": _weighted_iqm, "median": _weighted_median}.get(estimator, _weighted_mean)(counts, matrix)
    alpha = (1.0 - ci) / 2.0
    lo, hi = np.full(matrix.shape[1], np.nan), np.full(matrix.shape[1], np.nan)
    clean = ~np.isnan(boots).any(axis=0)
    if clean.any():
        lo[clean], hi[clean] = np.quantile(boots[:, clean], [alpha, 1.0 - alpha], axis=0)
    if (~clean).any():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lo[~clean], hi[~clean] = np.nanquantile(boots[:, ~clean], [alpha, 1.0 - alpha], axis=0)
    return center, lo, hi


def group_curves_fast(episodes: pl.DataFrame, group: str, value: str = "length", estimator: str = "mean",
                      ci: float = CI, smooth: int = 1, pad: str = PAD_LAST,
                      episode_range: tuple[int, int] | None = None, n_boot: int = N_BOOT,
                      pad_runs: frozenset[str] | None = None) -> pl.DataFrame:
    """group_curves with bootstrap_band_fast: the same frame, the same numbers, interactive speed."""
    return group_curves(episodes, group, value, estimator, ci, smooth, pad, episode_range, n_boot,
                        band=bootstrap_band_fast, pad_runs=pad_runs)


# ----------------------------------------------------------------------------- CIs of statistics of groups (report)

def rank_average(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n with ties given their average rank (what Spearman's rho needs)."""
    values = np.asarray(values, dtype=float)
    order = np.argsort(values, kind="mergesort")
    ranks = np.empty(len(values), dtype=float)
    ranks[order] = np.arange(1, len(values) + 1)
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return sums[inverse] / counts[inverse]


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (Pearson on average ranks); NaN when either side is constant."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = ~(np.isnan(x) | np.isnan(y))
    x, y = x[keep], y[keep]
    if len(x) < 2:
        return float("nan")
    rx, ry = rank_average(x), rank_average(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum())
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def spearman_rows(x: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Spearman's rho of a fixed x against each row of ys (NaN where a row is constant)."""
    rx = rank_average(np.asarray(x, dtype=float))
    rx = rx - rx.mean()
    ry = np.apply_along_axis(rank_average, -1, np.atleast_2d(ys))
    ry = ry - ry.mean(axis=1, keepdims=True)
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, (ry * rx).sum(axis=1) / den, np.nan)


def pooled_spearman(groups: dict) -> np.ndarray:
    """Spearman's rho between the level (e.g. a sparsity) and the per-run values pooled over the
    levels; ``groups``: level -> (n_boot, n_runs) resamples -> (n_boot,)."""
    xs = np.concatenate([np.full(np.shape(v)[-1], k, dtype=float) for k, v in groups.items()])
    ys = np.concatenate([np.asarray(v, dtype=float) for v in groups.values()], axis=-1)
    return spearman_rows(xs, ys)


def stratified_bootstrap(groups: dict, statistic, ci: float = CI, n_boot: int = N_BOOT,
                         seed: int = BOOT_SEED, vectorized: bool = False) -> tuple[float, float, float]:
    """(value, low, high) of ``statistic(groups)`` where ``groups`` maps a level (e.g. a sparsity) to
    the per-run values (1-D arrays, or 2-D runs x episodes); each resample draws runs with
    replacement *within* every level, independently. Percentile interval; NaN replicates dropped.

    ``vectorized``: the statistic takes every resample at once ({level: (n_boot, n_runs, ...)}) and
    returns (n_boot,) values; the point value is then ``statistic({level: values[None]})[0]``."""
    arrays = {k: np.asarray(v) for k, v in groups.items()}
    idx = dict(zip(arrays, resample_indices([len(v) for v in arrays.values()], n_boot, seed)))
    if vectorized:
        value = float(np.asarray(statistic({k: v[None] for k, v in arrays.items()}))[0])
        reps = np.asarray(statistic({k: v[idx[k]] for k, v in arrays.items()}), dtype=float)
    else:
        value = float(statistic(arrays))
        reps = np.array([statistic({k: v[idx[k][b]] for k, v in arrays.items()}) for b in range(n_boot)], dtype=float)
    reps = reps[~np.isnan(reps)]
    if len(reps) == 0:
        return value, float("nan"), float("nan")
    alpha = (1.0 - ci) / 2.0
    lo, hi = np.quantile(reps, [alpha, 1.0 - alpha])
    return value, float(lo), float(hi)


def _two_groups(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a[~np.isnan(a)], b[~np.isnan(b)]


def _centre(values: np.ndarray, estimator: str) -> np.ndarray:
    """The mean or the IQM (``iqm``) of the last axis."""
    if estimator == "iqm":
        return iqm(values, axis=-1)
    if estimator != "mean":
        raise ValueError(f"unknown estimator {estimator!r} (mean or iqm)")
    return values.mean(axis=-1)


def diff_ci(a: np.ndarray, b: np.ndarray, ci: float = CI, n_boot: int = N_BOOT,
            seed: int = BOOT_SEED, estimator: str = "mean") -> tuple[float, float, float]:
    """mean(a) - mean(b) (or the IQMs') with a bootstrap CI (a and b resampled independently)."""
    a, b = _two_groups(a, b)
    if not len(a) or not len(b):
        return float("nan"), float("nan"), float("nan")
    return stratified_bootstrap({0: a, 1: b}, lambda g: _centre(g[0], estimator) - _centre(g[1], estimator), ci,
                                n_boot, seed, vectorized=True)


def ratio_ci(a: np.ndarray, b: np.ndarray, ci: float = CI, n_boot: int = N_BOOT,
             seed: int = BOOT_SEED, estimator: str = "mean") -> tuple[float, float, float]:
    """mean(a) / mean(b) (or the IQMs') with a bootstrap CI (a and b resampled independently)."""
    a, b = _two_groups(a, b)
    if not len(a) or not len(b):
        return float("nan"), float("nan"), float("nan")
    return stratified_bootstrap({0: a, 1: b}, lambda g: _centre(g[0], estimator) / _centre(g[1], estimator), ci,
                                n_boot, seed, vectorized=True)


def argmin_distribution(groups: dict, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> dict:
    """level -> how often the level has the lowest mean when the runs of every level are resampled
    (stratified_bootstrap's draws); levels tied for the lowest mean share a resample equally."""
    levels = list(groups)
    if not levels:
        return {}
    arrays = [np.asarray(groups[k], dtype=float) for k in levels]
    idx = resample_indices([len(v) for v in arrays], n_boot, seed)
    means = np.stack([v[i].mean(axis=1) for v, i in zip(arrays, idx)], axis=1)        # (n_boot, levels)
    lowest = np.isclose(means, means.min(axis=1, keepdims=True), rtol=1e-12, atol=0.0)
    share = (lowest / lowest.sum(axis=1, keepdims=True)).mean(axis=0)
    return {k: float(p) for k, p in zip(levels, share)}


# ----------------------------------------------------------------------------- permutation tests (report)

N_PERM = 10_000      # relabellings of a two-group permutation test (every one when there are fewer)
ALPHA = 0.05         # a one-sided permutation test passes at p <= ALPHA
LESS, GREATER = "less", "greater"


def permutation_p(a: np.ndarray, b: np.ndarray, alternative: str = LESS, n_perm: int = N_PERM,
                  seed: int = BOOT_SEED) -> float:
    """One-sided p-value of mean(a) - mean(b) with the runs' group labels exchangeable: the share of
    relabellings whose difference is at least as far in the ``alternative``'s direction ('less': a
    below b) as the observed one. Every relabelling when there are at most ``n_perm`` (exact: with
    3 runs a side the smallest p is 1/20), otherwise ``n_perm`` random ones from a generator seeded
    with ``seed``, counted with the observed one ((1 + hits) / (1 + n_perm)). NaN when a side is empty."""
    if alternative not in (LESS, GREATER):
        raise ValueError(f"unknown alternative {alternative!r} ({LESS} or {GREATER})")
    a, b = _two_groups(a, b)
    if not len(a) or not len(b):
        return float("nan")
    pooled = np.concatenate([a, b])
    n, k = len(pooled), len(a)
    sign = 1.0 if alternative == LESS else -1.0
    observed = sign * (a.mean() - b.mean())
    total = pooled.sum()
    if math.comb(n, k) <= n_perm:
        members = np.array(list(itertools.combinations(range(n), k)), dtype=np.int64)
        extra = 0
    else:
        rng = np.random.default_rng(seed)
        members = np.argsort(rng.random((n_perm, n)), axis=1)[:, :k]
        extra = 1
    sums = pooled[members].sum(axis=1)
    diffs = sign * (sums / k - (total - sums) / (n - k))
    tol = 1e-12 * max(1.0, float(np.abs(pooled).max()))
    hits = int(np.count_nonzero(diffs <= observed + tol))
    return (hits + extra) / (len(members) + extra)
