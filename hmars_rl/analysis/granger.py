"""Granger leadership between two teammates (King et al. 2023; DESIGN.md section 7).

In sliding windows over two velocity series ``a`` and ``b``: does one teammate's past movement
predict the other's beyond the other's own past? For each window and each direction ``x -> y``
(``a -> b`` and ``b -> a``):

1. Lag order ``p`` in ``1..max_lag``: the one minimising the AIC or BIC of the full model
   ``y_t ~ const + y_{t-1..t-p} + x_{t-1..t-p}``. Every order is fitted on one common sample,
   the window less its first ``max_lag`` samples, so that the criteria compare like with like:
   ``AIC = m ln(RSS/m) + 2k``, ``BIC = m ln(RSS/m) + k ln m`` with ``k = 2p + 1`` coefficients
   and ``m = n - max_lag`` samples. Ties go to the smaller order. The order is picked on the
   fit that includes x's lags, so the F-test that follows rejects a little more often than its
   nominal ``alpha`` under independence, with AIC's light penalty much more: in 60-sample
   windows of white noise at ``max_lag`` 5 and ``alpha`` 0.05, about 0.064 per direction with
   BIC and 0.11 with AIC: with the plain test (``null='f'``) use BIC. The ``shift`` null (3)
   puts the selection into the surrogates too, so it holds with either; there AIC's longer
   orders find a lag-5 follower in 60-sample windows far more often (0.99 of the windows
   against BIC's 0.93 for a white-noise leader with noise of its own scale). Hence AIC by default.
2. At that order, on the window less its first ``p`` samples (the sample
   ``statsmodels.tsa.stattools.grangercausalitytests`` uses for both models), the restricted
   model ``y_t ~ const + y lags`` and the full model are fitted by least squares and compared
   with ``F = ((RSS_r - RSS_f) / p) / (RSS_f / (m - 2p - 1))`` on ``(p, m - 2p - 1)`` degrees of
   freedom, ``m = n - p``: statsmodels' ``ssr_ftest``. GC strength is ``ln(RSS_r / RSS_f)``.
3. The null (``null``). ``f`` (the plain test): the p-value of that F statistic. In short windows
   of persistent series it rejects far more often than ``alpha`` under independence (spurious
   regression; the order picked with x's lags adds to it): 60-sample windows of two
   independent AR(1) series with phi 0.95 get a leader in about a quarter of the windows.
   ``shift`` (default): a surrogate test per window. The candidate cause ``x`` is shifted
   circularly over the whole series by ``S`` offsets, evenly spaced in ``[n, T - n]`` (``T``
   samples, ``n`` per window): every shift is at least a window, so a window of ``y`` meets a
   segment of ``x`` from another time, whose coupling with ``y`` is gone while both keep their own
   autocorrelation, level and spread. Each surrogate pair goes through steps 1-2 unchanged (the
   lag order chosen again, so the selection's bias is in the null too), and the window's p-value
   is the rank of its F-test p-value among the valid surrogates'
   ``(1 + #{p_s <= p}) / (1 + #valid)``. Under independence it rejects at about ``alpha``
   whatever the persistence; its smallest value is ``1 / (1 + S)``, hence ``S >= 1 / alpha``
   shifts, which needs ``T >= 2n + 1 / alpha - 1`` samples (:func:`series_samples_needed`). A
   window with fewer valid surrogates than that (a teammate standing still elsewhere in the
   series) gets no decision. The offsets are fixed (no random state): the same series always
   gets the same p-values.
4. Leader of the window: ``'a'`` when only ``a -> b`` is significant (p-value < ``alpha``),
   ``'b'`` when only ``b -> a`` is, the direction with the larger GC strength when both are,
   and None when neither is (or both are, equally strong). Leadership shares are shares of
   windows; with ``step_s == window_s`` the windows tile the series and this is a share of time.

All windows (and, under ``shift``, all of their surrogates) are solved at once for one lag order at a time: a batched QR decomposition of
``[design | target]`` gives the full model's RSS as ``R[k, k]^2``, and adding the squares of the
x-lag rows of the last column gives the restricted model's RSS (the same fit with the x lags
left out), so one factorisation serves both models. For the order selection the lags are
interleaved (y lag 1, x lag 1, y lag 2, ...), making every order's design a column prefix of the
largest: one QR per window gives the RSS of every order. No Python loop runs over time steps or
single windows; windows go through in chunks that bound the memory.

The series tested is the teammate's speed by default (``velocity='speed'``: the norm of the
finite-difference velocity ``(x_{t+1} - x_t) / dt``, T - 1 samples from T positions), as who
sets off and stops first is what leading means here whatever the heading; ``axis0``/``axis1``
test one signed velocity component instead, ``as_given`` the inputs themselves. Window ``k``
covers velocity samples ``k * step .. k * step + n - 1``, i.e. seconds
``[k * step * dt, (k * step + n) * dt]`` of the trajectory.

Degenerate windows get no leader and NaN statistics, never an error: a window in which either
velocity series is constant (zero variance, e.g. a teammate standing still), a direction whose
design has collinear columns at the chosen order (e.g. a strictly periodic series) or whose
target its own past already predicts exactly (``RSS_r`` is zero). A constant series thus yields
``leader`` None in every window. An exact full fit (a noiseless delayed copy) is no degenerate
case: its RSS, zero to round-off, is taken as ``eps`` times the target's centred sum of squares,
which keeps F and the strength finite and very large (statsmodels refuses such a window).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal, Optional, Sequence

import numpy as np
from scipy import stats

from hmars_rl.config import check, fld
from hmars_rl.errors import ConfigError
from hmars_rl.stats import mean_ci

VelocityMode = Literal["speed", "axis0", "axis1", "as_given"]
NullMode = Literal["shift", "f"]
LEADERS = ("a", "b", "none")

# A design column this much shorter than its norm once the earlier columns are projected out
# is collinear with them: far above round-off (1e-16), far below any real signal.
_RANK_TOL = 1e-9
# Windows per batched QR: bounds the design's memory to about 16 MB whatever the series length.
_CHUNK_ELEMENTS = 2 ** 21
# Residual sums under this share of the target's variation are round-off, i.e. an exact fit.
_EPS = np.finfo(float).eps


def min_window_samples(max_lag: int) -> int:
    """Fewest samples a window needs at ``max_lag``: one residual degree of freedom left.

    :param max_lag: largest lag order tried.
    :return: ``3 * max_lag + 2`` (the common sample drops ``max_lag`` samples and the full
        model has ``2 * max_lag + 1`` coefficients), statsmodels' own lower bound.
    """
    return 3 * max_lag + 2


def min_surrogates(alpha: float) -> int:
    """Fewest surrogates whose rank p-value ``1 / (1 + S)`` can fall under ``alpha``: ``floor(1 / alpha)``."""
    return math.floor(1.0 / alpha + 1e-9)


@dataclasses.dataclass
class GrangerConfig:
    """Sliding-window Granger leadership: windows, lag selection, significance, velocity."""

    window_s: float = fld(30.0, "sliding-window length, seconds (rounded to whole samples)")
    step_s: float = fld(5.0, "shift between consecutive window starts, seconds (rounded to whole samples)")
    max_lag: int = fld(5, "largest lag order tried, in samples")
    ic: Literal["aic", "bic"] = fld("aic", "information criterion choosing the lag order (with null f: bic, "
                                           "whose fewer lags keep the plain test nearer alpha)")
    alpha: float = fld(0.05, "significance level of each direction's F-test")
    velocity: VelocityMode = fld("speed", "speed: |finite-difference velocity|; axis0/axis1: one signed component; "
                                          "as_given: the inputs are already the series to test")
    null: NullMode = fld("shift", "shift: each window's F-test ranked against circular shifts of the cause by at "
                                  "least a window (holds under persistence); f: the F distribution (the plain test)")
    surrogates: int = fld(199, "shift null: circular shifts per window, at most (fewer when the series is short)")

    def validate(self, dt: Optional[float] = None) -> None:
        """Raise ConfigError naming the values that conflict; the window is checked when ``dt`` is given.

        :param dt: sample period in seconds, needed to turn ``window_s``/``step_s`` into samples.
        """
        check(self.window_s > 0, f"window_s: must be > 0, got {self.window_s!r}")
        check(self.step_s > 0, f"step_s: must be > 0, got {self.step_s!r}")
        check(self.max_lag >= 1, f"max_lag: must be >= 1, got {self.max_lag!r}")
        check(0 < self.alpha < 1, f"alpha: must lie in (0, 1), got {self.alpha!r}")
        check(self.null in ("shift", "f"), f"null: unknown null {self.null!r} (known: shift, f)")
        need = min_surrogates(self.alpha)
        check(self.null == "f" or self.surrogates >= need,
              f"surrogates ({self.surrogates}) cannot give a p-value under alpha ({self.alpha}): need at least {need}")
        if dt is None:
            return
        check(math.isfinite(dt) and dt > 0, f"dt: must be a positive number of seconds, got {dt!r}")
        check(self.step_samples(dt) >= 1, f"step_s ({self.step_s} s) is under half a sample at dt {dt} s")
        n, need = self.window_samples(dt), min_window_samples(self.max_lag)
        check(n >= need, f"window_s ({self.window_s} s = {n} samples at dt {dt} s) is too short for max_lag "
                         f"({self.max_lag}): the largest model needs 3 * max_lag + 2 = {need} samples")

    def window_samples(self, dt: float) -> int:
        """Samples per window at sample period ``dt`` seconds."""
        return int(round(self.window_s / dt))

    def step_samples(self, dt: float) -> int:
        """Samples between window starts at sample period ``dt`` seconds."""
        return int(round(self.step_s / dt))


def series_samples_needed(config: GrangerConfig, dt: float) -> int:
    """Fewest samples of the tested series (velocity: positions less one) the config can test.

    :return: one window under ``null='f'``; under ``shift`` also ``1 / alpha`` shifts of at
        least a window each, i.e. ``2n + floor(1 / alpha) - 1``.
    """
    n = config.window_samples(dt)
    return n if config.null == "f" else 2 * n + min_surrogates(config.alpha) - 1


def shift_offsets(total: int, n: int, surrogates: int) -> np.ndarray:
    """Circular shifts of the cause for the ``shift`` null: up to ``surrogates`` distinct offsets
    evenly spaced in ``[n, total - n]``, so that no shifted window overlaps its own time.

    :param total: samples in the series.
    :param n: samples per window.
    :param surrogates: shifts wanted.
    :return: (S,) int offsets, ``S = min(surrogates, total - 2n + 1)`` (empty when ``total < 2n``).
    """
    available = total - 2 * n + 1
    if available <= 0:
        return np.zeros(0, dtype=int)
    if available <= surrogates:
        return np.arange(n, total - n + 1)
    return np.unique(np.round(np.linspace(n, total - n, surrogates)).astype(int))


@dataclasses.dataclass
class DirectionStats:
    """One direction ``x -> y`` in every window; NaN statistics where the window is degenerate."""

    lag: np.ndarray  # (W,) int: chosen lag order, also the F-test's numerator degrees of freedom
    f: np.ndarray  # (W,) F statistic (statsmodels' ssr_ftest)
    p_value: np.ndarray  # (W,) p-value under the config's null: the one the leader is decided on
    strength: np.ndarray  # (W,) ln(RSS_restricted / RSS_full)
    df_denom: np.ndarray  # (W,) int: residual degrees of freedom of the full model
    valid: np.ndarray  # (W,) bool: False for a degenerate window (or, under shift, one without enough surrogates)
    f_p_value: Optional[np.ndarray] = None  # (W,) the F-test's p-value; p_value is the decision's (the null's)

    def significant(self, alpha: float) -> np.ndarray:
        """(W,) bool: the window's test rejects "x does not Granger-cause y" at ``alpha``."""
        return self.valid & (np.nan_to_num(self.p_value, nan=1.0) < alpha)


@dataclasses.dataclass
class GrangerResult:
    """Granger leadership of ``a`` and ``b`` in every window."""

    start_s: np.ndarray  # (W,) window start, seconds from the first sample
    end_s: np.ndarray  # (W,) window end, seconds
    a_to_b: DirectionStats  # a's past predicts b: evidence that a leads
    b_to_a: DirectionStats  # b's past predicts a: evidence that b leads
    leader: list[Optional[str]]  # per window: 'a', 'b' or None
    constant: np.ndarray  # (W,) bool: a velocity series is constant in the window

    @property
    def share(self) -> dict[str, float]:
        """Share of windows that ``'a'`` leads, that ``'b'`` leads and that nobody does (``'none'``)."""
        labels = np.array([x or "none" for x in self.leader])
        return {k: float(np.mean(labels == k)) for k in LEADERS}


def velocity_series(traj: np.ndarray, dt: float, mode: VelocityMode = "speed") -> np.ndarray:
    """The 1-D series a trajectory is tested on: finite-difference velocity (T - 1 samples).

    :param traj: (T,) or (T, D) positions (``as_given``: a (T,) series, returned as it is).
    :param dt: sample period, seconds.
    :param mode: ``speed`` = ``|x_{t+1} - x_t| / dt``; ``axis0``/``axis1`` = one signed
        component of it; ``as_given`` = no differencing.
    :return: (T - 1,) float series (T for ``as_given``).
    """
    traj = np.asarray(traj, dtype=float)
    if mode == "as_given":
        if traj.ndim != 1:
            raise ValueError(f"velocity 'as_given' needs (T,) series, got shape {traj.shape}")
        return traj
    vel = np.diff(traj, axis=0) / dt
    if mode == "speed":
        return np.abs(vel) if vel.ndim == 1 else np.linalg.norm(vel, axis=1)
    axis = int(mode[-1])
    dims = 1 if traj.ndim == 1 else traj.shape[1]
    if axis >= dims:
        raise ValueError(f"velocity {mode!r} needs positions with at least {axis + 1} columns, got shape {traj.shape}")
    return vel if vel.ndim == 1 else vel[:, axis]


def _lag_design(y: np.ndarray, x: np.ndarray, lag: int, trim: int) -> np.ndarray:
    """(W, n - trim, 2 lag + 2): columns const, y lags 1..lag, x lags 1..lag, then the target y_t."""
    w, n = y.shape
    cols = [np.ones((w, n - trim))]
    cols += [y[:, trim - j:n - j] for j in range(1, lag + 1)]
    cols += [x[:, trim - j:n - j] for j in range(1, lag + 1)]
    cols.append(y[:, trim:])
    return np.stack(cols, axis=-1)


def residual_sums(y: np.ndarray, x: np.ndarray, lag: int, trim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares residual sums of the restricted and full models in every window.

    :param y: (W, n) windows of the predicted series.
    :param x: (W, n) windows of the candidate cause.
    :param lag: lag order ``p``.
    :param trim: samples dropped at the start of each window (``>= lag``); ``n - trim`` are fitted.
    :return: ``(rss_restricted, rss_full, full_rank)``, each (W,); ``full_rank`` is False where
        the full design's columns are collinear.
    """
    k = 2 * lag + 1  # coefficients of the full model; column k of the design is the target
    rows = max(1, _CHUNK_ELEMENTS // ((y.shape[1] - trim) * (k + 1)))
    rss_r, rss_f = np.empty(len(y)), np.empty(len(y))
    full_rank = np.empty(len(y), dtype=bool)
    for lo in range(0, len(y), rows):
        design = _lag_design(y[lo:lo + rows], x[lo:lo + rows], lag, trim)
        r = np.linalg.qr(design, mode="r")
        rss_f[lo:lo + rows] = r[:, k, k] ** 2
        rss_r[lo:lo + rows] = rss_f[lo:lo + rows] + np.sum(r[:, lag + 1:k, k] ** 2, axis=1)
        diag = np.abs(np.diagonal(r, axis1=1, axis2=2)[:, :k])
        full_rank[lo:lo + rows] = np.all(diag > _RANK_TOL * np.linalg.norm(design[..., :k], axis=1), axis=1)
    return rss_r, rss_f, full_rank


def information_criterion(rss: np.ndarray, n_obs: int, n_coef: np.ndarray | int, ic: str) -> np.ndarray:
    """AIC or BIC of a Gaussian linear model, constants dropped (only differences matter).

    :param rss: residual sums of squares.
    :param n_obs: samples fitted.
    :param n_coef: coefficients estimated.
    :param ic: ``aic`` or ``bic``.
    """
    penalty = 2.0 if ic == "aic" else math.log(n_obs)
    with np.errstate(divide="ignore"):  # an exact fit gives -inf: the best order, fine
        return n_obs * np.log(rss / n_obs) + penalty * n_coef


def _interleaved_design(y: np.ndarray, x: np.ndarray, max_lag: int) -> np.ndarray:
    """(W, n - max_lag, 2 max_lag + 2): const, y lag 1, x lag 1, y lag 2, x lag 2, ..., target."""
    n = y.shape[1]
    cols = [np.ones((len(y), n - max_lag))]
    for j in range(1, max_lag + 1):
        cols += [y[:, max_lag - j:n - j], x[:, max_lag - j:n - j]]
    cols.append(y[:, max_lag:])
    return np.stack(cols, axis=-1)


def full_rss_by_lag(y: np.ndarray, x: np.ndarray, max_lag: int) -> np.ndarray:
    """(max_lag, W): the full model's RSS at every lag order, all on the common sample.

    With the lags interleaved, the order-``p`` design is the first ``2p + 1`` columns, and the
    target's residual on a column prefix is the tail of the last column of R: one QR per window
    serves every order. Sums below round-off (``eps`` times the target's centred sum of squares)
    are raised to it, so that exact fits tie and the smallest exact order wins.
    """
    k = 2 * max_lag + 1
    rows = max(1, _CHUNK_ELEMENTS // ((y.shape[1] - max_lag) * (k + 1)))
    out = np.empty((max_lag, len(y)))
    for lo in range(0, len(y), rows):
        r = np.linalg.qr(_interleaved_design(y[lo:lo + rows], x[lo:lo + rows], max_lag), mode="r")
        tail = np.cumsum(r[:, ::-1, k] ** 2, axis=1)[:, ::-1]  # tail[:, j] = sum of rows j..k
        floor = _EPS * tail[:, 1:2]  # rows 1..k: the residual on the constant alone, i.e. centred
        out[:, lo:lo + rows] = np.maximum(tail[:, 3:k + 1:2], floor).T  # order p keeps rows 2p + 1 .. k
    return out


def select_lag(y: np.ndarray, x: np.ndarray, max_lag: int, ic: str) -> np.ndarray:
    """(W,) lag order minimising ``ic`` of the full model, all orders on the common sample."""
    n_common = y.shape[1] - max_lag
    orders = np.arange(1, max_lag + 1)[:, None]
    crit = information_criterion(full_rss_by_lag(y, x, max_lag), n_common, 2 * orders + 1, ic)
    return np.argmin(crit, axis=0) + 1


def granger_direction(y: np.ndarray, x: np.ndarray, max_lag: int, ic: str = "bic",
                      skip: Optional[np.ndarray] = None) -> DirectionStats:
    """Does ``x`` Granger-cause ``y``, window by window (lag by ``ic``, then the F-test).

    :param y: (W, n) windows of the predicted series.
    :param x: (W, n) windows of the candidate cause.
    :param max_lag: largest lag order tried; ``n >= 3 * max_lag + 2``.
    :param ic: ``aic`` or ``bic``.
    :param skip: (W,) bool: windows to mark degenerate whatever their fit (constant series).
    """
    n = y.shape[1]
    if n < min_window_samples(max_lag):
        raise ConfigError(f"max_lag ({max_lag}) needs windows of {min_window_samples(max_lag)} samples, got {n}")
    lag = select_lag(y, x, max_lag, ic)
    f, strength = np.full(len(y), np.nan), np.full(len(y), np.nan)
    valid = np.zeros(len(y), dtype=bool)
    keep = np.ones(len(y), dtype=bool) if skip is None else ~skip
    df_denom = n - 3 * lag - 1  # (n - p) samples less (2p + 1) coefficients
    for p in np.unique(lag):
        sel = lag == p
        rss_r, rss_f, full_rank = residual_sums(y[sel], x[sel], int(p), int(p))
        target = y[sel, p:]
        tss = np.sum((target - target.mean(axis=1, keepdims=True)) ** 2, axis=1)
        # An exact full fit keeps a finite, very large F: x's past explains y, to round-off.
        rss_f = np.maximum(rss_f, _EPS * tss)
        ok = keep[sel] & full_rank & (rss_r > _EPS * tss)
        with np.errstate(divide="ignore", invalid="ignore"):  # 0 / 0 in windows that ok drops
            f[sel] = np.where(ok, (rss_r - rss_f) / p / (rss_f / df_denom[sel]), np.nan)
            strength[sel] = np.where(ok, np.log(rss_r / rss_f), np.nan)
        valid[sel] = ok
    p_value = np.where(valid, stats.f.sf(f, lag, df_denom), np.nan)
    return DirectionStats(lag, f, p_value, strength, df_denom, valid, p_value)


def _constant_rows(*windows: np.ndarray) -> np.ndarray:
    return np.any([np.ptp(w, axis=-1) == 0 for w in windows], axis=0)


def shift_null(observed: DirectionStats, y: np.ndarray, x: np.ndarray, starts: np.ndarray, n: int,
               config: GrangerConfig) -> DirectionStats:
    """``observed`` (x -> y) with its p-values ranked against circular shifts of ``x`` (module docstring, 3).

    :param observed: the F-test of every window of ``y`` on the same windows of ``x``.
    :param y: (T,) the predicted series.
    :param x: (T,) the candidate cause, shifted by :func:`shift_offsets`.
    :param starts: (W,) first sample of every window.
    :param n: samples per window.
    :param config: ``max_lag``, ``ic``, ``surrogates``, ``alpha`` (the fewest valid surrogates).
    :return: the same statistics with ``p_value`` the surrogate rank p-value, ``f_p_value`` the
        F-test's; windows with fewer than ``1 / alpha`` valid surrogates invalid.
    """
    shifts = shift_offsets(len(x), n, config.surrogates)
    if len(shifts) < min_surrogates(config.alpha):
        need = 2 * n + min_surrogates(config.alpha) - 1
        raise ValueError(f"the shift null needs at least {need} samples ({min_surrogates(config.alpha)} shifts of "
                         f"at least a window of {n}), got {len(x)}")
    span = starts[:, None] + np.arange(n)  # (W, n)
    wy = y[span]
    # Surrogates in blocks of shifts: the designs stay within a few times the QR chunk.
    per_block = max(1, (8 * _CHUNK_ELEMENTS) // (len(starts) * n * (2 * config.max_lag + 2)))
    below = np.zeros(len(starts), dtype=int)
    counted = np.zeros(len(starts), dtype=int)
    p_obs = np.nan_to_num(observed.f_p_value, nan=np.inf)
    for lo in range(0, len(shifts), per_block):
        sh = shifts[lo:lo + per_block]
        wx = x[(span[None] + sh[:, None, None]) % len(x)]  # (s, W, n)
        wyy = np.broadcast_to(wy, wx.shape)
        flat_y, flat_x = wyy.reshape(-1, n), wx.reshape(-1, n)
        sur = granger_direction(flat_y, flat_x, config.max_lag, config.ic, skip=_constant_rows(flat_y, flat_x))
        ok = sur.valid.reshape(len(sh), -1)
        p_sur = sur.p_value.reshape(len(sh), -1)
        below += np.sum(ok & (p_sur <= p_obs), axis=0)
        counted += ok.sum(axis=0)
    valid = observed.valid & (counted >= min_surrogates(config.alpha))
    p_value = np.where(valid, (1.0 + below) / (1.0 + counted), np.nan)
    return dataclasses.replace(observed, p_value=p_value, valid=valid)


def leader_labels(a_to_b: DirectionStats, b_to_a: DirectionStats, alpha: float) -> list[Optional[str]]:
    """Per window: the significant direction's source, the stronger if both, else None."""
    sig_ab, sig_ba = a_to_b.significant(alpha), b_to_a.significant(alpha)
    a_stronger = np.nan_to_num(a_to_b.strength, nan=-np.inf) > np.nan_to_num(b_to_a.strength, nan=-np.inf)
    b_stronger = np.nan_to_num(b_to_a.strength, nan=-np.inf) > np.nan_to_num(a_to_b.strength, nan=-np.inf)
    a_leads = sig_ab & (~sig_ba | a_stronger)
    b_leads = sig_ba & (~sig_ab | b_stronger)
    return ["a" if a else "b" if b else None for a, b in zip(a_leads, b_leads)]


def _checked_pair(traj_a: np.ndarray, traj_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The trajectories as float arrays; ValueError naming the problem for unusable input."""
    a, b = np.asarray(traj_a, dtype=float), np.asarray(traj_b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"traj_a and traj_b differ in shape: {a.shape} vs {b.shape}")
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise ValueError(f"trajectories must be (T,) series or (T, D) positions, got shape {a.shape}")
    for name, arr in (("traj_a", a), ("traj_b", b)):
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        if bad.any():
            raise ValueError(f"{name} has NaN or inf at step {int(np.flatnonzero(bad)[0])} (of {len(arr)})")
    return a, b


def granger_leadership(traj_a: np.ndarray, traj_b: np.ndarray, dt: float,
                       config: Optional[GrangerConfig] = None) -> GrangerResult:
    """Granger leadership of two teammates in sliding windows (module docstring: the method).

    :param traj_a: (T, 2) positions of teammate a, or a (T,) series (see ``config.velocity``).
    :param traj_b: the same for teammate b, same shape.
    :param dt: sample period, seconds.
    :param config: windows, lags, significance and velocity mode; defaults when None.
    :return: per-window statistics for both directions and the leader labels.
    """
    config = config or GrangerConfig()
    config.validate(dt)
    a, b = _checked_pair(traj_a, traj_b)
    va, vb = velocity_series(a, dt, config.velocity), velocity_series(b, dt, config.velocity)
    n, step = config.window_samples(dt), config.step_samples(dt)
    if len(va) < n:
        raise ValueError(f"trajectories give {len(va)} samples of {config.velocity}, fewer than one window "
                         f"(window_s {config.window_s} s = {n} samples at dt {dt} s)")
    if config.null == "shift" and len(va) < series_samples_needed(config, dt):
        raise ValueError(f"trajectories give {len(va)} samples of {config.velocity}, fewer than the shift null needs "
                         f"({series_samples_needed(config, dt)}: two windows of {n} and {min_surrogates(config.alpha) - 1} "
                         f"more for 1 / alpha shifts); use a longer series or null 'f'")
    wa = np.lib.stride_tricks.sliding_window_view(va, n)[::step]
    wb = np.lib.stride_tricks.sliding_window_view(vb, n)[::step]
    constant = _constant_rows(wa, wb)
    # Constant windows are skipped explicitly rather than left to the rank test to catch.
    a_to_b = granger_direction(wb, wa, config.max_lag, config.ic, skip=constant)
    b_to_a = granger_direction(wa, wb, config.max_lag, config.ic, skip=constant)
    if config.null == "shift":
        starts = np.arange(len(wa)) * step
        a_to_b = shift_null(a_to_b, vb, va, starts, n, config)
        b_to_a = shift_null(b_to_a, va, vb, starts, n, config)
    start = np.arange(len(wa)) * step * dt
    return GrangerResult(start, start + n * dt, a_to_b, b_to_a, leader_labels(a_to_b, b_to_a, config.alpha), constant)


def summarise_leadership(results: Sequence[GrangerResult]) -> dict[str, dict]:
    """Mean and 95% Student-t CI, over runs, of the share each teammate leads (and nobody does).

    :param results: one result per run (e.g. per seed or episode).
    :return: ``{'a' | 'b' | 'none': {'mean': m, 'ci95': [lo, hi]}}``.
    """
    if not results:
        raise ValueError("summarise_leadership: no results given")
    out = {}
    for key in LEADERS:
        m, lo, hi = mean_ci([r.share[key] for r in results])
        out[key] = {"mean": m, "ci95": [lo, hi]}
    return out
