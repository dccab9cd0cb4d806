"""The shared belief: per-cell target probabilities (the PMF), priors, sensors and Bayes' rule.

``p[c] = P(a target is in cell c)``, independent per cell, so the expected number of targets in
a set of cells is the sum of their ``p``. A sensor reading of a cell is positive with
probability ``pd`` if a target is there and ``pfa`` otherwise. The update of one cell
(DESIGN.md section 3)::

    positive:  p' = pd p / (pd p + pfa (1 - p))
    negative:  p' = (1 - pd) p / ((1 - pd) p + (1 - pfa) (1 - p))

Entropies are in nats. These kernels are the only implementation of the formulas: they take
numpy arrays or torch tensors alike (elementwise arithmetic only; ``where``/``log`` come from
the array's own library), so the simulator, the planners and the renderers share them.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from hmars_rl.errors import ConfigError

Array = Any  # numpy.ndarray or torch.Tensor


def _xp(x: Array) -> Any:
    """The array library of ``x`` (numpy or torch) without importing torch for numpy users."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def check_sensor(pd: float, pfa: float, where: str = "sensor") -> None:
    """ConfigError unless 0 <= pfa, pd <= 1 (pd == pfa makes readings uninformative, allowed)."""
    for name, value in (("pd", pd), ("pfa", pfa)):
        if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
            raise ConfigError(f"{where}.{name}: must lie in [0, 1], got {value!r}")


def p_positive(p: Array, pd: float, pfa: float) -> Array:
    """Probability that a reading of a cell with belief ``p`` is positive."""
    return pd * p + pfa * (1 - p)


def _safe_log(x: float) -> float:
    return math.log(x) if x > 0 else -math.inf


def reading_log_odds(positive: Array, pd: float, pfa: float) -> Array:
    """Log-likelihood ratio ``log P(reading | mine) / P(reading | no mine)`` of each reading."""
    xp = _xp(positive)
    pos = _safe_log(pd) - _safe_log(pfa)  # NaN where the reading is impossible either way
    neg = _safe_log(1 - pd) - _safe_log(1 - pfa)
    if xp is np:
        return np.where(positive, pos, neg)
    return xp.where(positive, xp.full_like(positive, pos, dtype=xp.float32), xp.full_like(positive, neg, dtype=xp.float32))


#: Finite (noisy) evidence saturates at this log-odds, about p = 1 - 1e-6: in float32 a few
#: strong readings would otherwise round p to exactly 1 and the cell could never recover.
NOISY_LOGIT_LIMIT = 13.8


def update_odds(p: Array, log_odds: Array, limit: float | None = NOISY_LOGIT_LIMIT) -> Array:
    """Bayes' rule in odds form for *finite* evidence: ``p' = p L / (p L + 1 - p)``, ``L = e^log_odds``.

    Certain cells (p = 0 or 1) stay certain; an uncertain cell moves at most to
    ``logit = +-limit`` (None: no limit). The lean kernel of :func:`apply_log_odds`, which the
    simulator calls directly because its evidence is finite by construction.
    """
    xp = _xp(p)
    # e^80 still fits float32: clipping keeps huge-but-finite evidence out of inf / inf.
    num = p * xp.exp(xp.clip(log_odds, -80.0, 80.0))
    out = num / (num + (1 - p))
    if limit is None:
        return out
    lo = 1.0 / (1.0 + math.exp(limit))
    return xp.where((p > 0) & (p < 1), xp.clip(out, lo, 1.0 - lo), p)


def apply_log_odds(p: Array, log_odds: Array, limit: float | None = NOISY_LOGIT_LIMIT) -> Array:
    """Belief after evidence of total log-likelihood ratio ``log_odds``: Bayes' rule in odds form.

    Independent readings of one cell add their log-likelihood ratios, so several readings
    (from several agents, in any order) are one call. Certain cells (p = 0 or 1) stay certain;
    finite evidence moves an uncertain cell at most to ``logit = +-limit`` (None: no limit);
    infinite evidence (a sensor with pd = 1 or pfa = 0) makes it certain. A reading the model
    calls impossible (e.g. a negative reading when ``pd == 1`` of a cell with ``p == 1``) keeps ``p``.
    The odds form needs no log of p (slow at p = 0, where many cells are).
    """
    xp = _xp(p)
    finite = ~xp.isinf(log_odds) & (log_odds == log_odds)
    safe = xp.where(finite, log_odds, 0.0)
    out = update_odds(p, safe, limit)
    # Infinite evidence: certain presence or absence, unless it contradicts a certain p.
    certain = xp.where(log_odds > 0, 1.0, 0.0) * xp.ones_like(p)
    contradicts = ((p == 0) & (log_odds > 0)) | ((p == 1) & (log_odds < 0)) | (log_odds != log_odds)
    return xp.where(finite, out, xp.where(contradicts, p, certain))


def posterior(p: Array, positive: Array, pd: float, pfa: float, limit: float | None = NOISY_LOGIT_LIMIT) -> Array:
    """Bayes' rule for one reading per cell (the closed forms of the module docstring)."""
    return apply_log_odds(p, reading_log_odds(positive, pd, pfa), limit)



def binary_entropy(p: Array) -> Array:
    """Per-cell binary entropy in nats, with 0 log 0 = 0 (``xlogy`` and ``entr`` are 0 at 0)."""
    if _xp(p) is np:
        from scipy.special import xlogy

        q = 1 - p
        return -(xlogy(p, p) + xlogy(q, q))
    from torch.special import entr  # -x log x: the xlogy form's numbers bit for bit, and faster in torch

    return entr(p) + entr(1 - p)


def expected_entropy_reduction(p: Array, pd: float, pfa: float) -> Array:
    """Expected drop of binary entropy from one reading of each cell (MARS's robot reward).

    ``H(p) - P(+) H(p+) - (1 - P(+)) H(p-)``, the mutual information of the cell and its reading,
    computed as the reading's entropy minus its noise, ``H(P(+)) - p H(pd) - (1 - p) H(pfa)``: one
    entropy per cell instead of three and no posteriors. Never negative beyond rounding (H is
    concave), and exactly 0 where p is 0 or 1.
    """
    h_pd, h_pfa = binary_entropy(_scalar_like(pd, p)), binary_entropy(_scalar_like(pfa, p))
    return binary_entropy(p_positive(p, pd, pfa)) - p * h_pd - (1 - p) * h_pfa


def _scalar_like(x: float, p: Array) -> Array:
    """``x`` as a 0-d array of ``p``'s library and dtype, so it rounds as ``p``'s arithmetic does."""
    if _xp(p) is np:
        return np.asarray(x, dtype=np.asarray(p).dtype)
    import torch

    return torch.as_tensor(x, dtype=p.dtype, device=p.device)


@lru_cache(maxsize=64)
def footprint_offsets(radius: float) -> np.ndarray:
    """(F, 2) int64 offsets (d_row, d_col) of the cells within Euclidean ``radius``, (0, 0) first."""
    if radius < 0:
        raise ConfigError(f"sensor radius must be >= 0, got {radius!r}")
    r = int(math.floor(radius))
    dr, dc = np.mgrid[-r : r + 1, -r : r + 1]
    keep = dr**2 + dc**2 <= radius**2 + 1e-9
    offs = np.stack([dr[keep], dc[keep]], axis=1).astype(np.int64)
    order = np.lexsort((offs[:, 1], offs[:, 0], (offs**2).sum(1)))
    out = offs[order]
    out.setflags(write=False)
    return out


def footprint_cells(cell: tuple[int, int], radius: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of the footprint of ``radius`` around ``cell`` (row, col) that lie on a map of
    ``shape``, in :func:`footprint_offsets` order (obstacles included: callers that want free
    cells only filter them)."""
    offs = footprint_offsets(radius)
    r, c = offs[:, 0] + int(cell[0]), offs[:, 1] + int(cell[1])
    ok = (r >= 0) & (r < shape[0]) & (c >= 0) & (c < shape[1])
    return r[ok], c[ok]


@lru_cache(maxsize=64)
def sight_lines(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells strictly between the sensor and each footprint cell, for line of sight.

    Returns ``(between, valid)``: (F, L, 2) offsets sampled along the segment from the centre of
    (0, 0) to the centre of each footprint cell, and an (F, L) mask of the real entries. A cell
    is visible when none of its ``between`` cells is blocked.
    """
    offs = footprint_offsets(radius)
    lines = []
    for dr, dc in offs:
        n = int(max(abs(dr), abs(dc)))
        pts = {
            (int(round(dr * t / n)), int(round(dc * t / n))) for t in range(1, n)
        } if n > 1 else set()
        pts.discard((0, 0))
        pts.discard((int(dr), int(dc)))
        lines.append(sorted(pts))
    width = max(1, max(len(l) for l in lines))
    between = np.zeros((len(offs), width, 2), dtype=np.int64)
    valid = np.zeros((len(offs), width), dtype=bool)
    for i, pts in enumerate(lines):
        if pts:
            between[i, : len(pts)] = pts
            valid[i, : len(pts)] = True
    between.setflags(write=False)
    valid.setflags(write=False)
    return between, valid


def footprint_visibility(free: np.ndarray, rows: np.ndarray, cols: np.ndarray, radius: float,
                         line_of_sight: bool) -> np.ndarray:
    """(K, F) bool: which cells of the footprint (``footprint_offsets(radius)``) around each of the
    K origins (rows, cols) lie on the map, are free and, with ``line_of_sight``, are seen (no
    blocked cell strictly in between). Origins may be blocked cells (a drone over a building).
    """
    h, w = free.shape
    rows, cols = np.asarray(rows)[:, None], np.asarray(cols)[:, None]
    offs = footprint_offsets(radius)
    r, c = rows + offs[:, 0], cols + offs[:, 1]
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    ok &= free[np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)]
    if line_of_sight:
        between, valid = sight_lines(radius)
        for j in range(between.shape[1]):
            br = np.clip(rows + between[:, j, 0], 0, h - 1)
            bc = np.clip(cols + between[:, j, 1], 0, w - 1)
            ok &= ~(valid[:, j] & ~free[br, bc])
    return ok


def visible_cells(free: np.ndarray, row: int, col: int, radius: float, line_of_sight: bool) -> np.ndarray:
    """(K, 2) cells of the footprint at (row, col) that lie on the map, are free and are seen."""
    seen = footprint_visibility(free, np.array([row]), np.array([col]), radius, line_of_sight)[0]
    return footprint_offsets(radius)[seen] + (row, col)


# ---------------------------------------------------------------------------------- priors


def scale_to_expected(weights: np.ndarray, n_targets: float) -> np.ndarray:
    """``p = min(1, c * weights)`` with ``c`` chosen so that ``sum(p) == n_targets``.

    Exact water-filling: a plain rescale would push hot cells above 1, so the k hottest cells
    saturate at 1 and the rest share ``n_targets - k``; k is the smallest count for which the
    hottest unsaturated cell stays at or below 1.
    """
    w = np.asarray(weights, dtype=np.float64)
    support = int((w > 0).sum())
    if n_targets < 0 or n_targets > support:
        raise ConfigError(f"n_targets: {n_targets!r} does not fit the prior's {support} possible cells")
    if n_targets == 0:
        return np.zeros_like(w)
    c0 = n_targets / w.sum()
    if c0 * w.max() <= 1.0:  # the common case: nothing saturates, a plain rescale is exact
        return c0 * w
    ws = np.sort(w[w > 0])[::-1]
    rest = np.cumsum(ws[::-1])[::-1]  # rest[k] = sum of ws[k:]
    k = np.arange(min(len(ws), int(math.floor(n_targets)) + 1))
    c = (n_targets - k) / rest[k]
    k_sat = int(k[np.argmax(c * ws[k] <= 1.0 + 1e-12)])
    return np.minimum(1.0, c[k_sat] * w)


def uniform_prior(free: np.ndarray, n_targets: float) -> np.ndarray:
    """(H, W) prior with the same ``p`` on every free cell, summing to ``n_targets``."""
    return scale_to_expected(free.astype(np.float64), n_targets)


def hotspot_prior(
    free: np.ndarray,
    n_targets: float,
    *,
    n_hotspots: int,
    sigma: float,
    floor: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """(H, W) prior from a mixture of Gaussian blobs centred on random free cells.

    :param sigma: blob standard deviation in cells.
    :param floor: share of the mass spread uniformly (so no free cell has ``p = 0``).
    """
    if n_hotspots < 1 or sigma <= 0 or not 0.0 <= floor < 1.0:
        raise ConfigError(
            f"targets: hotspot prior needs n_hotspots >= 1, sigma > 0, 0 <= floor < 1; got "
            f"n_hotspots={n_hotspots!r}, sigma={sigma!r}, floor={floor!r}"
        )
    cells = np.argwhere(free)
    centres = cells[rng.choice(len(cells), size=n_hotspots, replace=len(cells) < n_hotspots)]
    rows, cols = np.arange(free.shape[0]), np.arange(free.shape[1])
    blobs = np.zeros(free.shape)
    for r, c in centres:
        # A Gaussian is separable: an outer product of two 1-D profiles, no (H, W) exp.
        blobs += np.outer(np.exp(-((rows - r) ** 2) / (2 * sigma**2)), np.exp(-((cols - c) ** 2) / (2 * sigma**2)))
    blobs = blobs / blobs[free].sum()
    weights = ((1 - floor) * blobs + floor / free.sum()) * free
    return scale_to_expected(weights, n_targets)


def image_prior(free: np.ndarray, image: np.ndarray, n_targets: float) -> np.ndarray:
    """(H, W) prior proportional to a non-negative image of the map's shape (0 on obstacles)."""
    image = np.asarray(image, dtype=np.float64)
    if image.shape != free.shape:
        raise ConfigError(f"targets.prior_image: shape {image.shape} differs from the map's {free.shape}")
    if (image < 0).any() or not np.isfinite(image).all():
        raise ConfigError("targets.prior_image: values must be finite and non-negative")
    return scale_to_expected(image * free, n_targets)
