"""Statistics shared by the evaluation, the benchmarks, the analysis and the study: means with
Student-t intervals, paired bootstrap ratios and paired differences."""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import scipy.stats


def mean_ci(xs: Sequence[float]) -> tuple[float, float, float]:
    """Mean and the 95% Student-t confidence interval of ``xs``."""
    x = np.asarray(xs, dtype=float)
    m = float(x.mean())
    if len(x) < 2:
        return m, m, m
    h = float(scipy.stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return m, m - h, m + h


def paired_ratio(num: Sequence[float], den: Sequence[float], *, groups: Optional[Sequence] = None,
                 strata: Optional[Sequence] = None, seed: int = 0, n_boot: int = 2000) -> dict:
    """sum(num) / sum(den) with a 95% paired-bootstrap CI.

    The bootstrap resamples pairs, or with ``groups`` (each pair's map) whole maps with all
    their episodes: episodes on one map are not independent of each other (``repeats``). With
    ``strata`` (each pair's, constant within a group) it resamples within each stratum, as many
    groups as the stratum holds: the named maps of ``hmars eval --map`` are the question asked,
    not a sample of maps, so only their episodes are resampled."""
    a, b = np.asarray(num, float), np.asarray(den, float)
    s = np.zeros(len(a), int) if strata is None else np.unique(np.asarray(strata), return_inverse=True)[1]
    if groups is not None:
        _, first, which = np.unique(np.asarray(groups), return_index=True, return_inverse=True)
        a, b, s = np.bincount(which, weights=a), np.bincount(which, weights=b), s[first]
    if b.sum() <= 0:
        return {"ratio": float("nan"), "ci95": [float("nan"), float("nan")]}
    rng = np.random.default_rng(seed)
    idx = np.concatenate([rng.choice(np.flatnonzero(s == k), (n_boot, int((s == k).sum()))) for k in np.unique(s)], axis=1)
    boots = a[idx].sum(1) / np.maximum(b[idx].sum(1), 1e-12)
    return {"ratio": float(a.sum() / b.sum()), "ci95": [float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))]}


def paired_difference(a: Sequence[float], b: Sequence[float]) -> dict:
    """mean(a - b) over the same episodes, with its 95% paired Student-t CI (``n`` pairs)."""
    m, lo, hi = mean_ci(np.asarray(a, float) - np.asarray(b, float))
    return {"mean": m, "ci95": [lo, hi], "n": len(a)}
