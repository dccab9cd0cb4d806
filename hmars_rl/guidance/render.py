"""Static pictures of a map's regions and of the team's belief (paper Fig. 1 and Fig. 2).

* :func:`render_partition` (Fig. 1): every region of one hierarchy level in its own colour,
  obstacles white, thin dark lines on the region borders.
* :func:`render_belief` (Fig. 2): left the per-cell PMF (viridis), right the same belief summed
  per region (each cell painted with its region's expected number of targets), with the agents
  (drones triangles, humans circles), confirmed mines (red x) and defused mines (green plus).
* :func:`render_belief_from_view`: the same from a :class:`~hmars_rl.envs.view.PlannerView`.

Axes are in metres: x = column * cell size, y = row * cell size, with row 0 at the top (so y
grows downwards, as the rows of the grid do); cell (row, col) covers
``[col, col + 1) x [row, row + 1)`` cells. Everything is drawn on a bare
:class:`matplotlib.figure.Figure` with the Agg canvas, never through ``pyplot``, so rendering
touches no global state (safe in tests, threads and headless runs). The ``*_figure`` functions
return the figure for further editing; the ``render_*`` ones save a PNG (or any format
matplotlib knows from the suffix) and return its path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmars_rl.world import World

__all__ = [
    "BELIEF_OBSTACLE_RGB",
    "MIN_NEIGHBOUR_DELTA_E",
    "OBSTACLE_RGB",
    "GROUP_STYLE",
    "belief_figure",
    "belief_grid",
    "boundary_segments",
    "colour_distance",
    "partition_figure",
    "partition_image",
    "region_colours",
    "render_belief",
    "render_belief_from_view",
    "render_partition",
]

#: Obstacles (and cells outside the searchable component) in the partition picture.
OBSTACLE_RGB = (1.0, 1.0, 1.0)
#: Obstacles in the belief panels: light grey, far from every viridis colour.
BELIEF_OBSTACLE_RGB = (0.86, 0.86, 0.86)
#: Marker style of each agent group: (marker, face colour, legend label).
GROUP_STYLE = {
    "drones": ("^", "#ff2bd6", "drone"),
    "humans": ("o", "#ff8c00", "human"),
    "agents": ("s", "#ffffff", "agent"),
}
_GROUP_ALIASES = {"drone": "drones", "drones": "drones", "human": "humans", "humans": "humans"}
_MINE_COLOUR = "#e41a1c"
_DEFUSED_COLOUR = "#22dd22"

# A qualitative palette for the regions: distinct hues at a few lightness levels (tab20 and
# Set2/Set3-like colours), none close to white (the obstacles) or black (the borders).
_PALETTE_HEX = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22",
    "#17becf", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2",
    "#dbdb8d", "#9edae5", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#e6ab02",
    "#66c2a5", "#fc8d62", "#8da0cb", "#a6d854", "#b15928", "#6a3d9a",
)


def _hex_to_rgb(h: str) -> tuple[float, float, float]:
    return tuple(int(h[i : i + 2], 16) / 255.0 for i in (1, 3, 5))  # type: ignore[return-value]


_PALETTE = np.array([_hex_to_rgb(h) for h in _PALETTE_HEX])


def _rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIE L*a*b* (D65) of sRGB colours in [0, 1], shape (..., 3)."""
    rgb = np.asarray(rgb, dtype=np.float64)[..., :3]
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array([
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def colour_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Perceptual difference (CIE76 Delta E in L*a*b*) of sRGB colours, broadcasting."""
    return np.linalg.norm(_rgb_to_lab(a) - _rgb_to_lab(b), axis=-1)


#: Smallest Delta E the colouring aims for between adjacent regions.
MIN_NEIGHBOUR_DELTA_E = 25.0


def _level_of(world: World, level: int):
    levels = world.hierarchy.levels
    if not -len(levels) <= level < len(levels):
        raise IndexError(f"level {level} out of range for a hierarchy of {len(levels)} region level(s)")
    return levels[level]


def region_colours(level, *, seed: int = 0, palette: np.ndarray | None = None) -> np.ndarray:
    """(K, 3) RGB in [0, 1] of each region: adjacent regions get clearly different colours.

    A greedy colouring of the region adjacency graph in DSATUR order (most distinctly coloured
    neighbours first, then highest degree): each region takes, among the palette colours at
    least :data:`MIN_NEIGHBOUR_DELTA_E` away from every coloured neighbour, the least used one
    (ties broken by a generator seeded with ``seed``), so the colours spread evenly over the
    map. Should no colour be far enough, the one farthest from the neighbours is taken (still
    never a neighbour's colour while the palette has more colours than the degree).
    Deterministic for a given level and seed.
    """
    pal = _PALETTE if palette is None else np.asarray(palette, dtype=np.float64)[:, :3]
    n_pal = pal.shape[0]
    k = int(level.n_regions)
    adj = level.adjacency.tocsr()
    indptr, indices = adj.indptr, adj.indices
    degree = np.diff(indptr)
    lab = _rgb_to_lab(pal)
    delta = np.linalg.norm(lab[:, None] - lab[None], axis=-1)  # (P, P)
    rng = np.random.default_rng(seed)
    jitter = rng.random((k, n_pal))  # tie breaks, fixed per seed
    colour = np.full(k, -1, dtype=np.int64)
    used = np.zeros(n_pal, dtype=np.int64)
    saturation = np.zeros(k, dtype=np.int64)  # distinct colours among coloured neighbours
    for _ in range(k):
        cand = np.flatnonzero(colour < 0)
        # DSATUR: most saturated, then highest degree, then lowest id.
        order = np.lexsort((cand, -degree[cand], -saturation[cand]))
        r = int(cand[order[0]])
        nb = indices[indptr[r] : indptr[r + 1]]
        nb_col = np.unique(colour[nb][colour[nb] >= 0])
        if nb_col.size:
            sep = delta[:, nb_col].min(axis=1)  # each palette colour's distance to the neighbours
        else:
            sep = np.full(n_pal, np.inf)
        ok = sep >= MIN_NEIGHBOUR_DELTA_E
        if ok.any():
            score = np.where(ok, used + jitter[r], np.inf)
            c = int(np.argmin(score))
        else:
            c = int(np.argmax(sep + 1e-3 * jitter[r]))
        colour[r] = c
        used[c] += 1
        for j in nb:
            if colour[j] < 0:
                nj = colour[indices[indptr[j] : indptr[j + 1]]]
                saturation[j] = np.unique(nj[nj >= 0]).size
    return pal[colour].copy()


def partition_image(world: World, *, level: int = -1, colours: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """(H, W, 3) float RGB of the partition: each free cell its region's colour, others white.

    :param colours: (K, 3 or 4) region colours; default :func:`region_colours` of the level.
    """
    lv = _level_of(world, level)
    regions = lv.region_grid(world.grid)
    if colours is None:
        colours = region_colours(lv, seed=seed)
    colours = np.asarray(colours, dtype=np.float64)[:, :3]
    if colours.shape[0] != lv.n_regions:
        raise ValueError(f"colours must have one row per region ({lv.n_regions}), got {colours.shape[0]}")
    img = np.empty(regions.shape + (3,), dtype=np.float64)
    img[:] = OBSTACLE_RGB
    free = regions >= 0
    img[free] = colours[regions[free]]
    return img


def boundary_segments(regions: np.ndarray) -> np.ndarray:
    """(S, 2, 2) cell-edge segments ``[(x0, y0), (x1, y1)]`` (in cells) between two regions.

    ``regions`` is an (H, W) int grid, -1 off the free cells; only edges between two different
    regions (both >= 0) are returned, with collinear runs merged so a 256x256 map gives a few
    thousand segments.
    """
    regions = np.asarray(regions)
    segs: list[np.ndarray] = []
    # Vertical edges: between (r, c) and (r, c+1), at x = c + 1, spanning y in [r, r + 1].
    v = (regions[:, :-1] != regions[:, 1:]) & (regions[:, :-1] >= 0) & (regions[:, 1:] >= 0)
    # Horizontal edges: between (r, c) and (r+1, c), at y = r + 1, spanning x in [c, c + 1].
    h = (regions[:-1, :] != regions[1:, :]) & (regions[:-1, :] >= 0) & (regions[1:, :] >= 0)
    for mask, vertical in ((v, True), (h, False)):
        # Merge runs along the edge direction: runs along rows for vertical edges.
        m = mask.T if vertical else mask  # each row of m: a line of edges to merge
        padded = np.zeros((m.shape[0], m.shape[1] + 2), dtype=np.int8)
        padded[:, 1:-1] = m
        d = np.diff(padded, axis=1)
        line, start = np.nonzero(d == 1)
        _, stop = np.nonzero(d == -1)
        if line.size == 0:
            continue
        # line: column c for vertical edges (x = c + 1), row r for horizontal (y = r + 1).
        fixed = line + 1.0
        if vertical:
            s = np.stack([np.stack([fixed, start], -1), np.stack([fixed, stop], -1)], 1)
        else:
            s = np.stack([np.stack([start, fixed], -1), np.stack([stop, fixed], -1)], 1)
        segs.append(s.astype(np.float64))
    if not segs:
        return np.zeros((0, 2, 2))
    return np.concatenate(segs)


# --------------------------------------------------------------------------------------
# Figures


def new_figure(figsize: tuple[float, float]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | Path, dpi: float) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def _extent(grid) -> tuple[float, float, float, float]:
    s = grid.cell_size_m
    return (0.0, grid.width * s, grid.height * s, 0.0)


def _style_map_axes(ax, grid) -> None:
    ax.set_xlim(0, grid.width * grid.cell_size_m)
    ax.set_ylim(grid.height * grid.cell_size_m, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.tick_params(labelsize=8)
    for spine in ax.spines.values():
        spine.set_linewidth(0.6)
        spine.set_color("0.3")


def _figsize_for(grid, n_panels: int, panel_in: float, extra_w: float, extra_h: float) -> tuple[float, float]:
    aspect = grid.height / grid.width
    w = panel_in if aspect <= 1 else panel_in / aspect
    h = w * aspect
    # A tall map still gets room for its title and axis labels.
    return (max(n_panels * (w + extra_w), 4.8 * n_panels), h + extra_h)


def _draw_boundaries(ax, grid, regions: np.ndarray, *, colour, linewidth: float, alpha: float = 1.0) -> None:
    from matplotlib.collections import LineCollection

    segs = boundary_segments(regions) * grid.cell_size_m
    if len(segs):
        ax.add_collection(LineCollection(segs, colors=colour, linewidths=linewidth, alpha=alpha, capstyle="butt"))


def _fmt_m(x: float) -> str:
    return f"{x:g}"


def partition_figure(
    world: World,
    *,
    level: int = -1,
    title: str | None = None,
    boundaries: bool = True,
    seed: int = 0,
    panel_in: float = 6.0,
):
    """The Fig. 1 picture of one region level as a :class:`matplotlib.figure.Figure`."""
    grid = world.grid
    lv = _level_of(world, level)
    img = partition_image(world, level=level, seed=seed)
    fig = new_figure(_figsize_for(grid, 1, panel_in, 1.0, 1.1))
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(img, extent=_extent(grid), interpolation="nearest", origin="upper")
    if boundaries:
        lw = float(np.clip(60.0 / max(grid.shape), 0.25, 1.0))
        _draw_boundaries(ax, grid, lv.region_grid(grid), colour="0.15", linewidth=lw, alpha=0.8)
    _style_map_axes(ax, grid)
    if title is None:
        n_levels = len(world.hierarchy.levels)
        lvl_txt = "" if n_levels == 1 else f", level {level % n_levels + 1}/{n_levels}"
        s = grid.cell_size_m
        title = (
            f"{grid.name}: {grid.n_free:,} cells ({_fmt_m(s)} m x {_fmt_m(s)} m) in {lv.n_regions} regions{lvl_txt}\n"
            f"{_fmt_m(grid.width * s)} m x {_fmt_m(grid.height * s)} m, obstacles in white"
        )
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def render_partition(
    world: World,
    path: str | Path,
    *,
    level: int = -1,
    title: str | None = None,
    dpi: float = 150,
    boundaries: bool = True,
    seed: int = 0,
) -> Path:
    """Save the paper's Fig. 1 for ``world``: regions of hierarchy ``level`` (default the finest).

    Each region is filled with a colour from :func:`region_colours` (adjacent regions clearly
    different), obstacles white, region borders as thin dark lines (``boundaries``). The title
    gives the free-cell count, the cell size and the region count. Axes in metres, row 0 at the
    top. Returns ``path``.
    """
    fig = partition_figure(world, level=level, title=title, boundaries=boundaries, seed=seed)
    return save_figure(fig, path, dpi)


def belief_grid(world: World, belief: np.ndarray) -> np.ndarray:
    """(H, W) float64 belief with NaN off the free cells, from an (H, W) grid or an (N,) vector."""
    grid = world.grid
    b = np.asarray(belief, dtype=np.float64)
    out = np.full(grid.shape, np.nan)
    if b.shape == grid.shape:
        out[grid.free] = b[grid.free]
    elif b.shape == (grid.n_free,):
        out[grid.free] = b
    elif b.shape == (grid.height * grid.width,):
        out[grid.free] = b.reshape(grid.shape)[grid.free]
    else:
        raise ValueError(
            f"belief must have shape {grid.shape} (a grid), ({grid.n_free},) (free cells) or "
            f"({grid.height * grid.width},) (flat), got {b.shape}"
        )
    return out


def _cells_rc(world: World, cells, what: str) -> np.ndarray:
    """(M, 2) (row, col) from (M, 2) rows/cols or (M,) flat indices ``row * W + col``."""
    if cells is None:
        return np.zeros((0, 2), dtype=np.int64)
    a = np.asarray(cells)
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    w = world.grid.width
    if a.ndim == 1:
        a = np.stack([a // w, a % w], 1)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be (M, 2) (row, col) or (M,) flat cells, got shape {a.shape}")
    a = a.astype(np.int64)
    h = world.grid.height
    off = (a[:, 0] < 0) | (a[:, 0] >= h) | (a[:, 1] < 0) | (a[:, 1] >= w)
    if off.any():
        r, c = a[np.argmax(off)]
        raise ValueError(f"{what}: cell (row={r}, col={c}) is off the {h}x{w} map")
    return a


def _group_key(g: str) -> str:
    return _GROUP_ALIASES.get(str(g).lower(), "agents")


def _draw_markers(ax, world, positions, groups, mines, defused, sizes) -> list:
    """Agents and mines on one panel; returns legend handles (one per kind drawn)."""
    import matplotlib.patheffects as pe

    s = world.grid.cell_size_m
    handles = []
    agent_ms, mine_ms = sizes
    if len(positions):
        keys = np.array([_group_key(g) for g in groups])
        for key in ("drones", "humans", "agents"):
            sel = keys == key
            if not sel.any():
                continue
            marker, colour, label = GROUP_STYLE[key]
            p = positions[sel]
            handles.append(
                ax.scatter((p[:, 1] + 0.5) * s, (p[:, 0] + 0.5) * s, marker=marker, s=agent_ms**2, c=colour,
                           edgecolors="black", linewidths=0.9, zorder=7, clip_on=False,
                           label=f"{label} ({int(sel.sum())})")
            )
    if len(mines):
        # A red x with a white halo: visible on yellow, purple and grey alike.
        h = ax.scatter((mines[:, 1] + 0.5) * s, (mines[:, 0] + 0.5) * s, marker="x", s=mine_ms**2,
                       c=_MINE_COLOUR, linewidths=2.0, zorder=6, clip_on=False, label=f"confirmed mine ({len(mines)})")
        h.set_path_effects([pe.Stroke(linewidth=3.6, foreground="white"), pe.Normal()])
        handles.append(h)
    if len(defused):
        handles.append(
            ax.scatter((defused[:, 1] + 0.5) * s, (defused[:, 0] + 0.5) * s, marker="P", s=mine_ms**2,
                       c=_DEFUSED_COLOUR, edgecolors="black", linewidths=0.6, zorder=5, clip_on=False,
                       label=f"defused mine ({len(defused)})")
        )
    return handles


def belief_figure(
    world: World,
    belief: np.ndarray,
    *,
    positions: np.ndarray | None = None,
    groups: Sequence[str] | None = None,
    mines=None,
    defused=None,
    title: str | None = None,
    level: int = -1,
    log_pmf: bool = False,
    boundaries: bool = True,
    panel_in: float = 5.2,
    pmf_vmax: float | None = None,
):
    """The Fig. 2 picture (PMF | expected targets per region) as a Figure; see :func:`render_belief`."""
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm, Normalize

    grid = world.grid
    lv = _level_of(world, level)
    pmf = belief_grid(world, belief)
    p_free = pmf[grid.free]
    if not np.isfinite(p_free).all():
        raise ValueError("belief has a NaN or infinite value on a free cell")
    per_region = lv.expected_targets(p_free)
    regions = lv.region_grid(grid)
    region_img = np.full(grid.shape, np.nan)
    region_img[grid.free] = per_region[lv.region_of_cell]

    positions = _cells_rc(world, positions, "positions")
    if groups is None:
        groups = ["agents"] * len(positions)
    if len(groups) != len(positions):
        raise ValueError(f"groups has {len(groups)} entries for {len(positions)} positions")
    mines_rc = _cells_rc(world, mines, "mines")
    defused_rc = _cells_rc(world, defused, "defused")

    cmap = colormaps["viridis"].with_extremes(bad=BELIEF_OBSTACLE_RGB)
    fig = new_figure(_figsize_for(grid, 2, panel_in, 1.6, 1.6))
    axes = fig.subplots(1, 2)
    extent = _extent(grid)
    # Marker sizes in points: a panel of panel_in inches for max(H, W) cells.
    agent_ms = float(np.clip(panel_in * 72 / max(grid.shape) * 3.0, 8.5, 11.0))
    mine_ms = agent_ms * 0.9

    if log_pmf:
        pos = p_free[p_free > 0]
        lo = float(pos.min()) if pos.size else 1e-6
        hi = float(p_free.max()) if p_free.max() > 0 else 1.0
        norm_l = LogNorm(vmin=max(lo, hi * 1e-6), vmax=hi)
        pmf_show = np.where(pmf > 0, pmf, norm_l.vmin)  # zeros shown as the lowest colour
        pmf_show[~grid.free] = np.nan
    else:
        hi = float(p_free.max()) if pmf_vmax is None else float(pmf_vmax)
        norm_l = Normalize(vmin=0.0, vmax=hi if hi > 0 else 1.0)
        pmf_show = pmf
    hi_r = float(per_region.max())
    norm_r = Normalize(vmin=0.0, vmax=hi_r if hi_r > 0 else 1.0)

    panels = (
        (axes[0], pmf_show, norm_l, "Per-cell PMF", "P(target in cell)"),
        (axes[1], region_img, norm_r, f"Expected targets per region ({lv.n_regions} regions)",
         "expected number of targets in region"),
    )
    handles = []
    for ax, data, norm, subtitle, cb_label in panels:
        im = ax.imshow(np.ma.masked_invalid(data), cmap=cmap, norm=norm, extent=extent, interpolation="nearest",
                       origin="upper")
        if boundaries and ax is axes[1]:
            lw = float(np.clip(50.0 / max(grid.shape), 0.2, 0.8))
            _draw_boundaries(ax, grid, regions, colour="white", linewidth=lw, alpha=0.55)
        handles = _draw_markers(ax, world, positions, groups, mines_rc, defused_rc, (agent_ms, mine_ms))
        _style_map_axes(ax, grid)
        ax.set_title(subtitle, fontsize=10)
        # The bar in an inset beside the map, as high as the map whatever its aspect.
        cax = ax.inset_axes((1.03, 0.0, 0.045, 1.0))
        clipped = ax is axes[0] and not log_pmf and pmf_vmax is not None and float(p_free.max()) > norm_l.vmax
        cb = fig.colorbar(im, cax=cax, extend="max" if clipped else "neither")
        cb.set_label(cb_label, fontsize=9)
        cb.ax.tick_params(labelsize=8)
    if title is None:
        s = grid.cell_size_m
        title = (f"{grid.name}: belief over {grid.n_free:,} cells ({_fmt_m(s)} m x {_fmt_m(s)} m), "
                 f"expected targets {float(p_free.sum()):.3g}")
    fig.suptitle(title, fontsize=11)
    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False,
                   handletextpad=0.3, columnspacing=1.5)
        fig.tight_layout(rect=(0, 0.06, 1, 1))
    else:
        fig.tight_layout()
    return fig


def render_belief(world: World, belief: np.ndarray, path: str | Path, *, dpi: float = 150, **figure: Any) -> Path:
    """Save the paper's Fig. 2 for ``belief`` on ``world`` and return ``path``.

    Left: the per-cell PMF in viridis (dark purple = 0 to bright yellow = the maximum; or a log
    scale with ``log_pmf``), obstacles light grey. Right: every cell painted with its region's
    expected number of targets, ``level.expected_targets(belief[grid.free])``, region borders
    as faint white lines. Both panels have a labelled colour bar and show the agents (drones as
    magenta triangles, humans as orange circles, anything else as white squares), confirmed
    mines (red x) and defused mines (green plus), with a legend below.

    :param belief: (H, W) grid (values off the free cells ignored), (N,) free-cell vector or
        (H*W,) flat vector.
    :param positions: (A, 2) (row, col) of the agents.
    :param groups: (A,) group of each agent, ``"drones"``/``"humans"`` (singular accepted), as
        :attr:`PlannerView.agent_groups`; default: all plain agents.
    :param mines, defused: (M, 2) (row, col) or (M,) flat cells of confirmed-open / defused mines.
    :param level: the hierarchy level summed on the right panel (default the finest).
    :param pmf_vmax: the PMF value drawn in the top colour (linear scale; higher values are
        drawn in it too, the colour bar then ends in an arrow); default the largest value.
    :param figure: the keyword options of :func:`belief_figure` (``positions``, ``groups``,
        ``mines``, ``defused``, ``title``, ``level``, ``log_pmf``, ``boundaries``, ``pmf_vmax``).
    """
    return save_figure(belief_figure(world, belief, **figure), path, dpi)


def render_belief_from_view(view, path: str | Path, **kw) -> Path:
    """:func:`render_belief` of a :class:`~hmars_rl.envs.view.PlannerView`.

    Uses its world, belief, agent positions and groups, confirmed-open mines and defused mines;
    the title defaults to the step counter. Keyword arguments override or add to those.
    """
    defused_cells = np.asarray(view.mine_cells)[np.asarray(view.mine_defused, dtype=bool)]
    w = view.belief.shape[1]
    args = dict(
        positions=np.asarray(view.positions),
        groups=tuple(view.agent_groups),
        mines=np.asarray(view.confirmed_open_mines),
        defused=np.stack([defused_cells // w, defused_cells % w], 1) if defused_cells.size else None,
    )
    if "title" not in kw:
        g = view.world.grid
        t = int(np.asarray(view.t).reshape(-1)[0])
        total = float(np.asarray(view.belief)[g.free].sum())
        args["title"] = f"{g.name}, step {t}: belief, expected targets {total:.3g}"
    args.update(kw)
    return render_belief(view.world, np.asarray(view.belief), path, **args)
