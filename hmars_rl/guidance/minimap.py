"""Minimap frames per human: what one human's display shows at one step (PIL, no pyplot).

A frame is the whole map, north up, row 0 at the top:

* **heatmap** of the human's descriptive type in viridis (dark purple = 0 to yellow = the
  largest shown value): every free cell (type 1), every region painted with its expected
  targets and faint white region borders (type 2), or the cells within the horizon, circled
  in white (type 3). Free cells not shown are mid grey, obstacles light grey
  (:data:`~hmars_rl.guidance.render.BELIEF_OBSTACLE_RGB`), so streets and buildings stay
  readable where no belief is drawn;
* **prescriptive** guidance (when shown): the path as a white line with a dark outline, a
  hollow ring on the target, and a large arrow at the human along the path's first
  ``arrow_cells`` cells, legible down to 256 x 256 pixels;
* the human (large orange disc, white ring), teammates (small orange discs), drones (magenta
  triangles), confirmed mines (red crosses, white halo) and defused mines (green plus signs);
* a caption (human, step, phase, modality, type) above and a colour bar with its unit below.

Frames are drawn at about twice the requested size and downsampled (anti-aliased lines).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Optional

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hmars_rl.envs.view import PlannerView
from hmars_rl.guidance.heatmap import Heatmap
from hmars_rl.guidance.render import BELIEF_OBSTACLE_RGB

HIDDEN_RGB = (0.47, 0.47, 0.47)  # free cells whose belief is not shown
_OBSTACLE = tuple(int(round(255 * x)) for x in BELIEF_OBSTACLE_RGB)
_HIDDEN = tuple(int(round(255 * x)) for x in HIDDEN_RGB)
_HUMAN = (255, 140, 0)
_DRONE = (255, 43, 214)
_MINE = (228, 26, 28)
_DEFUSED = (34, 221, 34)
_WHITE, _BLACK, _INK = (255, 255, 255), (0, 0, 0), (20, 20, 20)
_BAR_BG = (28, 28, 30)

SHOWN_NAMES = {1: "state PMF, whole map", 2: "regional, whole map", 3: "state PMF, limited horizon"}


@lru_cache(maxsize=1)
def _viridis() -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["viridis"](np.linspace(0, 1, 256))[:, :3] * 255).round().astype(np.uint8)


@lru_cache(maxsize=16)
def _font(size: int):
    return ImageFont.load_default(size=size)


#: Cell heatmaps put their top colour at this quantile of the shown unconfirmed values.
CELL_SCALE_QUANTILE = 0.995


def pmf_scale(p: np.ndarray) -> float:
    """The top colour of a cell heatmap: the :data:`CELL_SCALE_QUANTILE` quantile of the values
    below 0.999. A confirmed mine (p = 1, marked anyway) or a few cells drones have nearly
    confirmed would otherwise darken every other cell of a whole-map PMF."""
    v = np.asarray(p, dtype=np.float64)
    below = v[v < 0.999]
    if below.size and below.max() > 0:
        return float(np.quantile(below, CELL_SCALE_QUANTILE)) or float(below.max())
    return float(v.max()) if v.size and v.max() > 0 else 1.0


def colour_scale(heatmap: Heatmap) -> float:
    """The value drawn in the top colour (higher ones are drawn in it too): :func:`pmf_scale`
    for cells, the largest shown value for regions."""
    if heatmap.kind == "cells":
        return pmf_scale(heatmap.values)
    return heatmap.max if heatmap.max > 0 else 1.0


def heatmap_rgb(world, heatmap: Optional[Heatmap], vmax: Optional[float] = None) -> np.ndarray:
    """(H, W, 3) uint8: the heatmap in viridis, hidden free cells grey, obstacles light grey."""
    grid = world.grid
    img = np.empty(grid.shape + (3,), dtype=np.uint8)
    img[:] = _OBSTACLE
    img[grid.free] = _HIDDEN
    if heatmap is None or heatmap.n_items == 0:
        return img
    top = vmax if vmax is not None else colour_scale(heatmap)
    lut = _viridis()

    def colour(v: np.ndarray) -> np.ndarray:
        return lut[np.clip((v / top * 255).round().astype(int), 0, 255)]

    if heatmap.kind == "regions":
        region = world.hierarchy.levels[heatmap.level].region_of_cell
        per_region = np.zeros(int(region.max()) + 1)
        per_region[heatmap.items] = heatmap.values
        img[grid.free] = colour(per_region[region])
    else:
        cells = grid.cells[heatmap.items]
        img[cells[:, 0], cells[:, 1]] = colour(heatmap.values)
    return img


def crop_window(shape: tuple[int, int], centre: tuple[int, int], half: int) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)``: a square of side ``2 half + 1`` around ``centre``, moved inside the map."""
    h, w = shape
    side_r, side_c = min(h, 2 * half + 1), min(w, 2 * half + 1)
    r0 = int(np.clip(centre[0] - half, 0, h - side_r))
    c0 = int(np.clip(centre[1] - half, 0, w - side_c))
    return r0, r0 + side_r, c0, c0 + side_c


def _region_borders(world, level: int, s: int) -> np.ndarray:
    """(H*s, W*s) bool: pixels on the edge between two regions (one pixel wide per edge)."""
    reg = world.hierarchy.levels[level].region_grid(world.grid)
    big = np.repeat(np.repeat(reg, s, 0), s, 1)
    edge = np.zeros(big.shape, dtype=bool)
    lr = (big[:, 1:] != big[:, :-1]) & (big[:, 1:] >= 0) & (big[:, :-1] >= 0)
    ud = (big[1:, :] != big[:-1, :]) & (big[1:, :] >= 0) & (big[:-1, :] >= 0)
    edge[:, 1:] |= lr
    edge[1:, :] |= ud
    return edge


def _along(pts: np.ndarray, length: float) -> np.ndarray:
    """The polyline ``pts`` (M, 2) cut at arc length ``length`` (the whole of it when shorter)."""
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= length:
        return pts
    k = int(np.searchsorted(cum, length))
    f = (length - cum[k - 1]) / max(seg[k - 1], 1e-9)
    return np.vstack([pts[:k], pts[k - 1] + f * (pts[k] - pts[k - 1])])


def _arrow(draw: ImageDraw.ImageDraw, origin: tuple[float, float], toward: np.ndarray, start: float, length: float,
           width: float) -> None:
    """A straight, outlined arrow from ``start`` to ``start + length`` pixels out of ``origin``
    in the direction of the canvas point ``toward``."""
    d = np.asarray(toward, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    n = float(np.hypot(*d))
    if n < 1e-6:
        return
    ux, uy = d / n
    x, y = origin
    head_l, hw, half = width * 2.3, width * 1.5, width / 2
    sx, sy = x + ux * start, y + uy * start
    tx, ty = x + ux * (start + length), y + uy * (start + length)
    bx, by = tx - ux * head_l, ty - uy * head_l
    poly = [(sx - uy * half, sy + ux * half), (bx - uy * half, by + ux * half), (bx - uy * hw, by + ux * hw),
            (tx, ty), (bx + uy * hw, by - ux * hw), (bx + uy * half, by - ux * half), (sx + uy * half, sy - ux * half)]
    draw.polygon(poly, fill=_WHITE, outline=_BLACK, width=max(2, int(round(width * 0.3))))


def _cross(draw, x, y, r, colour, width, plus: bool) -> None:
    if plus:
        segs = [((x - r, y), (x + r, y)), ((x, y - r), (x, y + r))]
    else:
        segs = [((x - r, y - r), (x + r, y + r)), ((x - r, y + r), (x + r, y - r))]
    for a, b in segs:
        draw.line([a, b], fill=_WHITE, width=int(width * 2.2))
    for a, b in segs:
        draw.line([a, b], fill=colour, width=int(width))


def minimap(world, view: PlannerView, human: int, heatmap: Optional[Heatmap], *, path: Optional[np.ndarray] = None,
            target_cell: Optional[tuple[int, int]] = None, arrow_cells: int = 4, px: int = 512,
            zoom: str = "auto", caption: Optional[str] = None, colour_label: Optional[str] = None) -> Image.Image:
    """One human's minimap frame (see the module docstring).

    :param human: the agent index of the human whose display this is.
    :param heatmap: what the human's heatmap shows (``None``: no descriptive guidance).
    :param path: the shown path, (K, 2) cells (``None``: no prescriptive guidance).
    :param px: the width of the frame's map (its longer side), in pixels.
    :param zoom: ``"map"``: always the whole map; ``"auto"``: a local-horizon heatmap (type 3)
        is shown zoomed on the human, a square of side 3.2 horizons, the rest on the whole map.
    """
    if zoom not in ("auto", "map"):
        raise ValueError(f"zoom must be 'auto' or 'map', got {zoom!r}")
    grid = world.grid
    me = (int(view.positions[human][0]), int(view.positions[human][1]))
    if zoom == "auto" and heatmap is not None and heatmap.horizon_cells is not None:
        r0, r1, c0, c1 = crop_window(grid.shape, me, int(math.ceil(1.6 * heatmap.horizon_cells)))
    else:
        r0, r1, c0, c1 = 0, grid.height, 0, grid.width
    h, w = r1 - r0, c1 - c0
    longest = max(h, w)
    s = max(1, math.ceil(2 * px / longest))  # supersampled canvas pixels per cell
    vmax = colour_scale(heatmap) if heatmap is not None else 1.0
    big = np.repeat(np.repeat(heatmap_rgb(world, heatmap, vmax)[r0:r1, c0:c1], s, 0), s, 1)
    if heatmap is not None and heatmap.kind == "regions" and s >= 2:
        edge = _region_borders(world, heatmap.level, s)[r0 * s : r1 * s, c0 * s : c1 * s]
        big[edge] = (0.6 * big[edge] + 0.4 * 255).astype(np.uint8)
    img = Image.fromarray(big)
    draw = ImageDraw.Draw(img)
    unit = s * longest / 256.0  # one pixel of a 256-pixel frame, on the canvas

    def centre(rc) -> tuple[float, float]:
        return (rc[1] - c0 + 0.5) * s, (rc[0] - r0 + 0.5) * s

    if heatmap is not None and heatmap.centre is not None and heatmap.horizon_cells is not None:
        cx, cy = centre(heatmap.centre)
        rr = (heatmap.horizon_cells + 0.5) * s
        draw.ellipse([cx - rr, cy - rr, cx + rr, cy + rr], outline=_WHITE, width=max(2, int(1.2 * unit)))
    if path is not None and len(path) > 1:
        pts = [centre(rc) for rc in np.asarray(path).tolist()]
        draw.line(pts, fill=_INK, width=max(3, int(2.8 * unit)), joint="curve")
        draw.line(pts, fill=_WHITE, width=max(2, int(1.4 * unit)), joint="curve")
    if path is not None and target_cell is not None:
        tx, ty = centre(target_cell)
        r = max(6, 4.5 * unit)
        draw.ellipse([tx - r, ty - r, tx + r, ty + r], outline=_INK, width=max(4, int(3.0 * unit)))
        draw.ellipse([tx - r, ty - r, tx + r, ty + r], outline=_WHITE, width=max(2, int(1.6 * unit)))
    wd = view.belief.shape[1]
    for cell, done in zip(view.mine_cells[view.mine_confirmed].tolist(),
                          view.mine_defused[view.mine_confirmed].tolist()):
        x, y = centre((cell // wd, cell % wd))
        _cross(draw, x, y, max(5, 3.6 * unit), _DEFUSED if done else _MINE, max(3, 1.8 * unit), plus=done)
    r_agent = max(5, 3.6 * unit)
    for i, ((row, col), group) in enumerate(zip(view.positions.tolist(), view.agent_groups)):
        if i == human:
            continue  # teammates and drones first, the human last (on top)
        x, y = centre((row, col))
        if group == "drones":
            draw.polygon([(x, y - r_agent * 1.2), (x - r_agent, y + r_agent * 0.8), (x + r_agent, y + r_agent * 0.8)],
                         fill=_DRONE, outline=_BLACK, width=max(1, int(0.6 * unit)))
        else:
            q = r_agent * 0.9
            draw.ellipse([x - q, y - q, x + q, y + q], fill=_HUMAN, outline=_BLACK, width=max(1, int(0.7 * unit)))
    x, y = centre(me)
    r = r_agent * 1.45
    for extra, fill in ((2.0, _BLACK), (1.2, _WHITE)):
        e = extra * unit
        draw.ellipse([x - r - e, y - r - e, x + r + e, y + r + e], fill=fill)
    draw.ellipse([x - r, y - r, x + r, y + r], fill=_HUMAN, outline=_BLACK, width=max(1, int(0.6 * unit)))
    if path is not None and len(path) > 1:
        # Pointing at the path's point as far along it as the arrow is long (at least
        # ``arrow_cells`` cells): the way to go at the arrow's own scale, not a street's zigzag.
        length = 24 * unit
        pts = np.array([centre(rc) for rc in np.asarray(path).tolist()])
        ahead = _along(pts, max(arrow_cells * s, r + length))[-1]
        _arrow(draw, (x, y), ahead, start=r + 2.2 * unit, length=length, width=max(6, 4.4 * unit))
    frame = img.resize((int(round(w * px / longest)), int(round(h * px / longest))), Image.LANCZOS)
    return _decorate(frame, heatmap, vmax, caption, colour_label)


def _decorate(frame: Image.Image, heatmap: Optional[Heatmap], vmax: float, caption: Optional[str],
              colour_label: Optional[str]) -> Image.Image:
    """Add the caption strip (one or more lines) above and the colour bar strip below the map."""
    fw, fh = frame.size
    fs = max(10, min(18, fw // 26))
    lines = caption.split("\n") if caption else []
    top = len(lines) * (fs + 3) + 5 if lines else 0
    bottom = 2 * fs + 12
    out = Image.new("RGB", (fw, fh + top + bottom), _BAR_BG)
    out.paste(frame, (0, top))
    draw = ImageDraw.Draw(out)
    font = _font(fs)
    for i, line in enumerate(lines):
        draw.text((5, 3 + i * (fs + 3)), line, fill=_WHITE if i == 0 else (215, 215, 215), font=font)
    y0 = top + fh + 4
    if heatmap is None:
        draw.text((5, y0 + fs // 2), "no heatmap shown (prescriptive only)", fill=(200, 200, 200), font=font)
        return out
    bar_h = max(6, fs // 2 + 2)
    top_txt = f"{vmax:.2g}" + ("+" if vmax < heatmap.max - 1e-12 else "")
    x0, x1 = 5 + int(draw.textlength("0", font=font)) + 6, fw - 8 - int(draw.textlength(top_txt, font=font)) - 6
    grad = np.repeat(_viridis()[None, np.linspace(0, 255, max(2, x1 - x0)).astype(int)], bar_h, 0)
    out.paste(Image.fromarray(grad), (x0, y0))
    draw.rectangle([x0 - 1, y0 - 1, x1, y0 + bar_h], outline=(200, 200, 200))
    draw.text((5, y0 + bar_h / 2 - fs / 2 - 1), "0", fill=_WHITE, font=font)
    draw.text((x1 + 6, y0 + bar_h / 2 - fs / 2 - 1), top_txt, fill=_WHITE, font=font)
    label = colour_label or ("expected mines per region" if heatmap.kind == "regions" else "P(mine in cell)")
    draw.text((x0, y0 + bar_h + 2), label, fill=(220, 220, 220), font=font)
    return out


def stream_frame(team, view: PlannerView, human: str, *, px: int = 512, zoom: str = "auto") -> Image.Image:
    """The minimap of ``human``'s stream for the last :meth:`TeamGuidance.step`."""
    s = team.stream(human)
    rec = s.last
    if rec is None:
        raise ValueError(f"{human}: no guidance step yet")
    shown = rec.event.shown
    t = rec.t
    kind = SHOWN_NAMES[rec.heatmap.shown] if rec.show_heatmap else "no heatmap"
    typ = f"type {rec.heatmap.type}" + (" dynamic" if rec.heatmap.type == 4 else "")
    caption = (f"{human}  t={t} ({t * team.config.step_seconds:.0f} s)  phase {rec.phase}\n"
               f"{rec.modality}; {typ}: {kind}")
    return minimap(team.world, view, s.index, rec.heatmap if rec.show_heatmap else None,
                   path=shown.path if rec.show_path else None, target_cell=shown.target_cell,
                   arrow_cells=team.config.arrow_cells, px=px, zoom=zoom, caption=caption)


@lru_cache(maxsize=1)
def _palette_image() -> Image.Image:
    """A fixed 256-colour palette: the marker colours, 24 greys and 216 viridis levels."""
    fixed = [_HUMAN, _DRONE, _MINE, _DEFUSED, _WHITE, _BLACK, _INK, _BAR_BG, _OBSTACLE, _HIDDEN,
             (200, 200, 200), (215, 215, 215), (220, 220, 220), (255, 200, 120), (255, 170, 60), (120, 60, 0)]
    greys = [(g, g, g) for g in np.linspace(0, 255, 24).round().astype(int).tolist()]
    vir = [tuple(c) for c in _viridis()[np.linspace(0, 255, 256 - len(fixed) - len(greys)).round().astype(int)].tolist()]
    pal = Image.new("P", (1, 1))
    pal.putpalette([v for c in fixed + greys + vir for v in c])
    return pal


def for_gif(frame: Image.Image) -> Image.Image:
    """``frame`` on :func:`_palette_image`'s fixed palette, without dithering: an adaptive GIF
    palette per frame would shift the orange human towards the viridis yellow and flicker."""
    return frame.convert("RGB").quantize(palette=_palette_image(), dither=Image.Dither.NONE)


def legend_strip(width: int, font_size: int = 14) -> Image.Image:
    """A strip naming what the frames draw: the human, a teammate, a drone, confirmed and
    defused mines, the shown path with its arrow and target ring, in the frames' own shapes."""
    fs = font_size
    h = 2 * fs + 8
    out = Image.new("RGB", (width, h), _BAR_BG)
    draw = ImageDraw.Draw(out)
    font = _font(fs)
    y, r = h / 2, fs * 0.45
    x = 8.0

    def label(text: str) -> None:
        nonlocal x
        draw.text((x, y - fs / 2 - 1), text, fill=_WHITE, font=font)
        x += draw.textlength(text, font=font) + 16

    draw.ellipse([x - r * 1.3, y - r * 1.3, x + r * 1.3, y + r * 1.3], fill=_WHITE)
    draw.ellipse([x - r, y - r, x + r, y + r], fill=_HUMAN, outline=_BLACK)
    x += r + 6
    label("this human")
    draw.ellipse([x - r * 0.8, y - r * 0.8, x + r * 0.8, y + r * 0.8], fill=_HUMAN, outline=_BLACK)
    x += r + 4
    label("teammate")
    draw.polygon([(x, y - r * 1.2), (x - r, y + r * 0.8), (x + r, y + r * 0.8)], fill=_DRONE, outline=_BLACK)
    x += r + 4
    label("drone")
    _cross(draw, x, y, r, _MINE, max(2, fs / 6), plus=False)
    x += r + 4
    label("confirmed mine")
    _cross(draw, x, y, r, _DEFUSED, max(2, fs / 6), plus=True)
    x += r + 4
    label("defused")
    draw.line([(x, y), (x + 3 * r, y)], fill=_INK, width=max(3, fs // 4))
    draw.line([(x, y), (x + 3 * r, y)], fill=_WHITE, width=max(2, fs // 8))
    draw.ellipse([x + 3 * r - r * 0.8, y - r * 0.8, x + 3 * r + r * 0.8, y + r * 0.8], outline=_WHITE, width=2)
    x += 4 * r + 4
    label("path to the target (ring); the arrow at the human: the way to go")
    return out


def time_bar(width: int, t: int, steps: int, step_seconds: float, font_size: int = 14) -> Image.Image:
    """A strip with the episode's elapsed share as a bar and the step and time as text."""
    fs = font_size
    h = fs + 12
    out = Image.new("RGB", (width, h), _BAR_BG)
    draw = ImageDraw.Draw(out)
    font = _font(fs)
    text = f"step {t} / {steps}   {t * step_seconds:.0f} s of {steps * step_seconds:.0f} s"
    x0 = int(draw.textlength(text, font=font)) + 16
    draw.text((6, 5), text, fill=_WHITE, font=font)
    x1, y0, y1 = width - 8, 5, h - 5
    draw.rectangle([x0, y0, x1, y1], outline=(200, 200, 200))
    share = min(1.0, max(0.0, t / steps)) if steps > 0 else 0.0
    if share > 0:
        draw.rectangle([x0 + 1, y0 + 1, x0 + 1 + int(share * (x1 - x0 - 2)), y1 - 1], fill=(255, 170, 60))
    return out


def side_by_side(panels: list[Image.Image], t: int, steps: int, step_seconds: float,
                 title: str | None = None) -> Image.Image:
    """The panels (e.g. one per descriptive type, same step) in a row, each padded to the tallest,
    above a time bar and the legend; a title strip on top when given."""
    if not panels:
        raise ValueError("side_by_side: no panels")
    gap = 6
    width = sum(p.width for p in panels) + gap * (len(panels) + 1)
    tallest = max(p.height for p in panels)
    fs = max(12, min(18, width // 90))
    head = fs + 10 if title else 0
    bar, legend = time_bar(width, t, steps, step_seconds, fs), legend_strip(width, fs)
    out = Image.new("RGB", (width, head + tallest + gap + bar.height + legend.height), _BAR_BG)
    if title:
        ImageDraw.Draw(out).text((gap, 5), title, fill=_WHITE, font=_font(fs))
    x = gap
    for p in panels:
        out.paste(p, (x, head))
        x += p.width + gap
    out.paste(bar, (0, head + tallest + gap))
    out.paste(legend, (0, head + tallest + gap + bar.height))
    return out
