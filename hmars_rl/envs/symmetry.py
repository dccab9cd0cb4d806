"""The eight symmetries of the square acting on the cell policy's egocentric window and, in
step, on its actions; and on the region policy's images with its pooling matrices: the data
augmentation of cloning.

The window (:meth:`SearchCore.observe_windows`) is a square centred on the agent whose every
channel is a field over cells (belief, obstacles, searched, mates, goal region, goal progress).
Rotating or mirroring the map rotates or mirrors the window the same way and maps each move to
the rotated move (north becomes west under a quarter turn counter-clockwise); "stay" and
"defuse" are fixed. The search task has no preferred direction (sensors are discs, line of sight
is symmetric, legality is per cell), so a teacher's move in a window is also a right move in the
transformed window: eight labelled samples for one.

Symmetry ``s`` (0..7) is ``s % 4`` quarter turns counter-clockwise (``torch.rot90`` on the
(row, col) axes), after a left-right mirror when ``s >= 4``. Identity is ``s = 0``.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from hmars_rl.world.grid import MOVES

N_SYMMETRIES = 8


def transform_window(x: torch.Tensor, s: int) -> torch.Tensor:
    """Symmetry ``s`` of (..., K, K) windows."""
    if s >= 4:
        x = x.flip(-1)
    return torch.rot90(x, s % 4, dims=(-2, -1))


def transform_each(x: torch.Tensor, sym: torch.Tensor) -> torch.Tensor:
    """(N, ..., K, K) samples, sample ``n`` under symmetry ``sym[n]``."""
    out = torch.empty_like(x)
    for s in range(N_SYMMETRIES):
        rows = torch.nonzero(sym == s)[:, 0]
        if rows.numel():
            out[rows] = transform_window(x[rows], s)
    return out


@functools.lru_cache(maxsize=None)
def action_permutations(n_actions: int, n_moves: int) -> torch.Tensor:
    """(8, n_actions) long: ``perm[s, a]`` is the action that symmetry ``s`` maps action ``a`` to.

    Computed by moving a marker one step in each direction on a 3 x 3 image and transforming the
    image, so it follows :func:`transform_window` by construction. Actions past the moves
    (defuse) map to themselves. Cached: treat the result as read-only.
    """
    moves = [tuple(int(v) for v in m) for m in MOVES[:n_moves]]
    perm = np.tile(np.arange(n_actions), (N_SYMMETRIES, 1))
    for s in range(N_SYMMETRIES):
        for a, (dr, dc) in enumerate(moves):
            img = torch.zeros(3, 3)
            img[1 + dr, 1 + dc] = 1.0
            r, c = (int(v) for v in torch.nonzero(transform_window(img, s))[0])
            perm[s, a] = moves.index((r - 1, c - 1))
    return torch.from_numpy(perm)


def augment_cells(window: torch.Tensor, mask: torch.Tensor, action: torch.Tensor, n_moves: int,
                  gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A random symmetry per sample of (N, C, K, K) windows, (N, n_actions) masks and (N,) actions."""
    n_actions = mask.shape[1]
    sym = torch.randint(N_SYMMETRIES, (window.shape[0],), generator=gen)
    out = transform_each(window, sym)
    perm = action_permutations(n_actions, n_moves)[sym]  # (N, n_actions)
    new_mask = torch.zeros_like(mask).scatter_(1, perm, mask)  # new_mask[n, perm[n, a]] = mask[n, a]
    new_action = perm.gather(1, action.long()[:, None])[:, 0]
    return out, new_mask, new_action


def transform_pools(pools: torch.Tensor) -> torch.Tensor:
    """(n_worlds, R, G*G) region pooling matrices -> (8 * n_worlds, R, G*G): row ``s * n_worlds + w``
    pools the pixel logits of map ``w``'s images under symmetry ``s``.

    A region's label does not change with the symmetry: its cells move, and so does its row of
    the pooling matrix, pixel for pixel with the images.
    """
    n, r, gg = pools.shape
    g = int(round(gg ** 0.5))
    if g * g != gg:
        raise ValueError(f"pools: expected square G x G pixels, got {gg}")
    grids = pools.reshape(n, r, g, g)
    return torch.cat([transform_window(grids, s).reshape(n, r, gg) for s in range(N_SYMMETRIES)])


def augment_regions(images: torch.Tensor, world: torch.Tensor, n_worlds: int, gen: torch.Generator
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """A random symmetry per sample of (N, C, G, G) images; returns them and the row of
    :func:`transform_pools` each sample pools with (its symmetry and map)."""
    sym = torch.randint(N_SYMMETRIES, (images.shape[0],), generator=gen)
    return transform_each(images, sym), sym * n_worlds + world.long()
