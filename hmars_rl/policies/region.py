"""The region policy: phase 2 of H-MARS as a learned choice (DESIGN.md section 6).

A fully convolutional encoder turns the PMF images of one agent (``global`` and ``regional``
stacked, plus a computed distance-from-self channel) into one logit per pixel of the G x G
image. Pixel logits are pooled per region into one logit per finest region by a *pooling
matrix* ``P`` (R, G*G): ``P[k, j]`` is the share of region ``k``'s cells that lie in pixel
``j`` (:func:`region_pool_matrix`), so ``P @ logits`` is the segment mean over the region's
cells of the nearest-upsampled pixel logits. The same weights therefore serve any map size and
any region count; the map enters only through ``P`` and the mask. A stride-2 convolution and
dilated ones give the encoder a receptive field of nearly the whole 32 x 32 image (G must be even).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from hmars_rl.world import World

#: The logit given to masked choices: exp() of it is exactly 0 in float32.
MASKED_LOGIT = -1e9


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``logits`` where ``mask > 0.5`` and :data:`MASKED_LOGIT` elsewhere (float or bool masks)."""
    keep = mask > 0.5 if mask.dtype != torch.bool else mask
    return torch.where(keep, logits, torch.full_like(logits, MASKED_LOGIT))


def region_pool_matrix(world: World, global_size: int, max_regions: int | None = None) -> np.ndarray:
    """(R, G*G) float32: ``P[k, j]`` = share of region ``k``'s cells in pixel ``j``.

    Pixels follow the simulator's pooling (``pixel = cell * G // size`` per axis), so
    ``P @ pixel_logits`` is the mean over the region's cells of their pixel's logit. Rows past
    the world's own regions (padding up to ``max_regions``) are zero.
    """
    grid, g = world.grid, int(global_size)
    h, w = grid.shape
    regions = world.finest.region_of_cell
    r = max_regions or world.finest.n_regions
    if r < world.finest.n_regions:
        raise ValueError(f"max_regions {r} is below the map's {world.finest.n_regions} regions")
    pixel = (grid.cells[:, 0] * g // h) * g + grid.cells[:, 1] * g // w
    out = np.zeros((r, g * g), dtype=np.float64)
    np.add.at(out, (regions, pixel), 1.0)
    out /= np.maximum(out.sum(1, keepdims=True), 1.0)
    return out.astype(np.float32)


def self_distance(self_map: torch.Tensor) -> torch.Tensor:
    """(N, 1, G, G) Euclidean distance of every pixel from the agent's pixel, in image widths.

    The agent's pixel is the centroid of its ``self`` channel (one pixel in practice).
    """
    n, g, w = self_map.shape[0], self_map.shape[-2], self_map.shape[-1]
    rows = torch.arange(g, dtype=self_map.dtype, device=self_map.device).view(1, g, 1)
    cols = torch.arange(w, dtype=self_map.dtype, device=self_map.device).view(1, 1, w)
    mass = self_map.sum((-2, -1)).clamp_min(1e-6)
    r0 = (self_map * rows).sum((-2, -1)) / mass
    c0 = (self_map * cols).sum((-2, -1)) / mass
    d = torch.sqrt((rows - r0.view(n, 1, 1)) ** 2 + (cols - c0.view(n, 1, 1)) ** 2) / float(max(g, w))
    return d[:, None]


class RegionPolicy(nn.Module):
    """Pixel logits from the PMF images, pooled per region into a masked categorical.

    :param in_channels: channels of the stacked ``global`` + ``regional`` images (5 + 4).
    :param hidden: channels of the dilated convolutions.
    """

    def __init__(self, in_channels: int = 9, hidden: int = 16):
        super().__init__()
        # Half resolution first (dilated convolutions are slow on CPUs at full size), then
        # dilations 1, 2, 4: a receptive field of 31 pixels of the 32 x 32 image, back up by 2.
        layers: list[nn.Module] = [nn.Conv2d(in_channels + 1, hidden, 3, stride=2, padding=1), nn.ReLU()]
        for dilation in (2, 4):
            layers += [nn.Conv2d(hidden, hidden, 3, padding=dilation, dilation=dilation), nn.ReLU()]
        layers += [nn.Conv2d(hidden, 1, 1), nn.Upsample(scale_factor=2, mode="nearest")]
        self.encoder = nn.Sequential(*layers)
        # A per-pixel linear path beside the deep one: the teacher's rule, a region's expected
        # targets minus a travel penalty, is linear in the regional and distance channels.
        self.linear = nn.Conv2d(in_channels + 1, 1, 1)
        self.in_channels = in_channels

    def pixel_logits(self, images: torch.Tensor) -> torch.Tensor:
        """(N, C, G, G) images (the ``self`` channel last of ``global``, index 4) -> (N, G*G)."""
        # Channels-last: oneDNN's convolutions over these few channels (10 in, 16, 1 out) take
        # 0.4-0.65 of their NCHW time, forward and backward (benchmarks/bench_memory_format.py).
        x = torch.cat([images, self_distance(images[:, 4])], 1).contiguous(memory_format=torch.channels_last)
        return (self.encoder(x) + self.linear(x)).flatten(1)

    def logits(self, images: torch.Tensor, mask: torch.Tensor, pools: torch.Tensor,
               world: torch.Tensor | None = None) -> torch.Tensor:
        """Masked region logits (N, R): the one definition the controller, cloning, MAPPO's loss
        and the ONNX export all call.

        :param images: (N, C, G, G) float images.
        :param mask: (N, R) the regions each row may choose (bool or float).
        :param pools: one map's pooling matrix (R, G*G) for every row, or with ``world`` several
            maps' (M, R, G*G).
        :param world: (N,) the map of each row (an index into ``pools``); None: one map.
        """
        pixels = self.pixel_logits(images)
        pooled = pixels @ pools.t() if world is None else pool_by_world(pixels, world, pools)
        return masked_logits(pooled, mask)

    def forward(self, images: torch.Tensor, pool: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Masked region logits (N, R) for images (N, C, G, G), one map's pool (R, G*G), mask (N, R)."""
        return self.logits(images, mask, pool)


def pool_by_world(pixel_logits: torch.Tensor, world: torch.Tensor, pools: torch.Tensor) -> torch.Tensor:
    """(N, R) region logits for samples from several maps: ``pools[world[n]] @ pixel_logits[n]``.

    One matrix product per map present (no (N, R, G*G) gather), on one slice of the samples
    sorted by map. The sort is stable, so each product gets the rows that selecting the map's
    samples by a mask gives, in their order: the same numbers, with fewer small operations.
    """
    order = torch.argsort(world, stable=True)
    maps, counts = torch.unique_consecutive(world[order], return_counts=True)
    rows = pixel_logits[order]
    parts, start = [], 0
    for w, n in zip(maps.tolist(), counts.tolist()):
        parts.append(rows[start : start + n] @ pools[w].t())
        start += n
    if not parts:
        return pixel_logits.new_zeros(0, pools.shape[1])
    back = torch.empty_like(order)
    back[order] = torch.arange(len(order), device=order.device)
    return torch.cat(parts)[back]
