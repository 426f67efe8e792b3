"""Statistics of the paper's evaluation: IQM, standard deviation across seeds, stratified
bootstrap confidence intervals (Agarwal et al., 2021), and binned learning curves.

The estimators come from scipy: `scipy.stats.trim_mean` (the IQM is the 25 %-trimmed mean, as in
rliable) and `scipy.stats.bootstrap` (percentile intervals). A *stratified* bootstrap resamples
runs within each stratum (a task) independently and evaluates the statistic on the union, which is
what `scipy.stats.bootstrap` does when it is given one sample per stratum.

scipy is imported when a function needs it, so that importing this module (and `mate.report`)
costs no more than numpy: `mate report --help` must answer without scipy.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def _scipy_stats() -> Any:
    try:
        from scipy import stats
    except ModuleNotFoundError as err:
        from mate._extras import missing_extra

        raise missing_extra(str(err.name), "analysis") from None
    return stats


def iqm(x: np.ndarray | Sequence[float], axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50 % (scipy's 25 %-trimmed mean).

    With fewer than 4 values nothing is trimmed (as in scipy and rliable), so the IQM of 3 seeds is
    their mean.
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        raise ValueError("the IQM of no values is undefined")
    out = _scipy_stats().trim_mean(arr, 0.25, axis=axis)
    return float(out) if np.ndim(out) == 0 else np.asarray(out)


DEFAULT_DDOF = 0
"""The paper's Table 1 reports the population standard deviation across seeds (ddof = 0): its
BPUSH large Mix-MATE cell, 0.40, is the ddof-0 value of its five seeds (ddof 1 would print 0.45)."""


def seed_std(x: np.ndarray | Sequence[float], ddof: int = DEFAULT_DDOF) -> float:
    """Standard deviation across seeds with `ddof` delta degrees of freedom (default 0, the
    population std, as in the paper); 0 when there are no more than `ddof` seeds."""
    if isinstance(ddof, bool) or not isinstance(ddof, int) or ddof < 0:
        raise ValueError(f"ddof must be a non-negative integer, got {ddof!r}")
    arr = np.asarray(x, dtype=np.float64)
    if arr.size == 0:
        raise ValueError("the standard deviation of no values is undefined")
    return float(arr.std(ddof=ddof)) if arr.size > ddof else 0.0


def _iqm_of_union(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.asarray(_scipy_stats().trim_mean(np.concatenate(samples, axis=axis), 0.25, axis=axis))


def stratified_bootstrap_ci(
    strata: Sequence[np.ndarray | Sequence[float]],
    *,
    confidence: float = 0.95,
    n_resamples: int = 100_000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile CI of the IQM of the union of `strata`, resampling runs within each stratum.

    Each stratum is an array whose **last** axis is runs (seeds); leading axes (e.g. points of a
    learning curve) are kept and get one interval each. Strata with a single run cannot be
    resampled and contribute that run every time; when every stratum has one run the interval
    collapses onto the point estimate. Returns `(low, high)` shaped like the leading axes.
    """
    arrays = [np.asarray(s, dtype=np.float64) for s in strata]
    if not arrays or any(a.shape[-1] == 0 for a in arrays):
        raise ValueError("stratified bootstrap needs at least one run in every stratum")
    lead = arrays[0].shape[:-1]
    if any(a.shape[:-1] != lead for a in arrays):
        raise ValueError("all strata must have the same leading shape")
    fixed = [a for a in arrays if a.shape[-1] == 1]
    free = [a for a in arrays if a.shape[-1] > 1]
    if not free:
        point = np.asarray(_iqm_of_union(*arrays))
        return point.copy(), point.copy()

    def statistic(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        # resampled data arrive as (*lead, batch, runs); single-run strata are broadcast to that
        shape = (*samples[0].shape[:-1], 1)
        extra = tuple(np.broadcast_to(f if f.ndim == samples[0].ndim else f[..., None, :], shape) for f in fixed)
        return _iqm_of_union(*samples, *extra, axis=axis)

    res = _scipy_stats().bootstrap(
        tuple(free),
        statistic,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        vectorized=True,
        axis=-1,
        random_state=np.random.default_rng(seed),
        batch=max(1, min(n_resamples, 2_000_000 // max(1, int(np.prod(lead or (1,))) * sum(a.shape[-1] for a in free)))),
    )
    return np.asarray(res.confidence_interval.low), np.asarray(res.confidence_interval.high)


def bin_curve(steps: np.ndarray, values: np.ndarray, total_steps: int, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of `values` in `bins` equal windows of [0, total_steps] (by the step each value was
    logged at); x is the window's mean logging step (as the paper's curves; docs/evaluation.md, "Which returns"). Empty
    windows carry the previous window's value forward (NaN before the first value)."""
    steps = np.asarray(steps, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if bins < 1:
        raise ValueError("bins must be at least 1")
    edges = np.linspace(0.0, float(total_steps), bins + 1)
    idx = np.clip(np.searchsorted(edges, steps, side="left") - 1, 0, bins - 1)
    counts = np.bincount(idx, minlength=bins).astype(np.float64)
    sums = np.bincount(idx, weights=values, minlength=bins)
    xsum = np.bincount(idx, weights=steps, minlength=bins)
    centres = (edges[:-1] + edges[1:]) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        y = np.where(counts > 0, sums / counts, np.nan)
        x = np.where(counts > 0, xsum / counts, centres)
    last = np.nan
    for i in range(bins):
        if np.isnan(y[i]):
            y[i] = last
        else:
            last = y[i]
    return x, y
