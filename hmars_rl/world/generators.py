"""Seeded procedural maps: city blocks, random obstacles, rooms and corridors.

Every generator takes ``height, width, *, seed, cell_size_m=3.0, connectivity=4`` plus its own
parameters, draws only from ``np.random.default_rng(seed)`` (the same seed gives the same
map), works for any size (non-square and tiny ones included) and returns a
:class:`~hmars_rl.world.grid.GridMap` built by ``GridMap.from_occupancy``, so only the largest
connected free component under ``connectivity`` is searchable. :func:`generate` picks one by
name; bad names and values raise :class:`~hmars_rl.errors.MapError` on one line.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Callable

import numpy as np

from hmars_rl.errors import MapError
from hmars_rl.world.grid import GridMap


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


def _check_int(kind: str, name: str, value: Any, lo: int) -> None:
    """MapError unless ``value`` is an integer >= lo."""
    if not (_is_number(value) and isinstance(value, (int, np.integer)) and value >= lo):
        raise MapError(f"{kind}: {name} must be an integer >= {lo}, got {value!r}")


def _check_range(kind: str, name: str, value: Any, lo: float, hi: float = np.inf, *, hi_open: bool = False) -> None:
    """MapError unless ``value`` is a number with lo <= value <= hi (< hi when ``hi_open``)."""
    if not (_is_number(value) and lo <= value and (value < hi if hi_open else value <= hi)):
        span = f">= {lo}" if np.isinf(hi) else f"in [{lo}, {hi}{')' if hi_open else ']'}"
        raise MapError(f"{kind}: {name} must be a number {span}, got {value!r}")


def _check_common(kind: str, height: int, width: int, seed: int, cell_size_m: float, connectivity: int) -> None:
    """Reject the arguments every generator shares, before drawing anything."""
    _check_int(kind, "height", height, 1)
    _check_int(kind, "width", width, 1)
    _check_int(kind, "seed", seed, 0)
    if connectivity not in (4, 8):
        raise MapError(f"{kind}: connectivity must be 4 or 8, got {connectivity!r}")
    if not (_is_number(cell_size_m) and cell_size_m > 0):
        raise MapError(f"{kind}: cell_size_m must be a positive number, got {cell_size_m!r}")


def _finish(free: np.ndarray, kind: str, seed: int, cell_size_m: float, connectivity: int) -> GridMap:
    """The GridMap of ``free``'s largest component, named after the generator, size and seed."""
    h, w = free.shape
    return GridMap.from_occupancy(
        free, cell_size_m=cell_size_m, name=f"{kind}_{h}x{w}_s{seed}", connectivity=connectivity
    )


# --------------------------------------------------------------------------- random obstacles


def random_obstacles(
    height: int,
    width: int,
    *,
    seed: int,
    cell_size_m: float = 3.0,
    connectivity: int = 4,
    density: float = 0.2,
) -> GridMap:
    """Each cell an obstacle independently with probability ``density``.

    :param density: obstacle probability, in [0, 1).
    :raises MapError: a bad parameter, or (tiny map, high density) no free cell drawn.
    """
    _check_common("random", height, width, seed, cell_size_m, connectivity)
    _check_range("random", "density", density, 0.0, 1.0, hi_open=True)
    rng = np.random.default_rng(seed)
    return _finish(rng.random((height, width)) >= density, "random", seed, cell_size_m, connectivity)


# --------------------------------------------------------------------------- city blocks


def _bands(rng: np.random.Generator, length: int, block: float, street: int, jitter: float) -> list[tuple[int, int]]:
    """The (start, stop) streets across one axis of ``length`` cells; the blocks lie between.

    The first street starts at a random offset so maps do not all begin with a street, but
    always inside the axis, so every map has at least one street each way (the street grid is
    what keeps the city connected). About one street in five is a double-width avenue.
    """
    def block_len() -> int:
        return max(1, int(round(block * (1.0 + rng.uniform(-jitter, jitter)))))

    width = min(street, length)
    pos = int(rng.integers(0, max(1, min(block_len(), length - width) + 1)))
    streets = []
    while pos < length:
        w = width * 2 if rng.random() < 0.2 else width
        streets.append((pos, min(length, pos + w)))
        pos += w + block_len()
    return streets


def _cuts(rng: np.random.Generator, lo: int, hi: int, low: int, high: int) -> list[tuple[int, int]]:
    """Split [lo, hi) into runs of random length in [low, high]; the last one absorbs any
    remainder shorter than ``low`` (a short [lo, hi) is one run)."""
    out = []
    while lo < hi:
        step = int(rng.integers(low, high + 1))
        if hi - (lo + step) < low:  # no sliver at the end: give it to this run
            step = hi - lo
        out.append((lo, lo + step))
        lo += step
    return out


def _build_block(
    rng: np.random.Generator, free: np.ndarray, r0: int, r1: int, c0: int, c1: int, fill: float, courtyard: float
) -> None:
    """Put buildings on one block: a ring around a gated courtyard, or a row of lots.

    Lots 4-10 cells wide run along the block's longer side, two deep (back to back) when the
    block is at least 12 cells across, and each building keeps a one-cell setback from each
    edge of its lot with probability 0.2, so buildings leave alleys and forecourts between
    them as real street maps do.
    """
    h, w = r1 - r0, c1 - c0
    if min(h, w) >= 9 and rng.random() < courtyard:
        free[r0:r1, c0:c1] = False
        t = int(rng.integers(2, max(3, min(h, w) // 4) + 1))  # ring depth
        free[r0 + t : r1 - t, c0 + t : c1 - t] = True
        # A gate from one street into the courtyard, so the yard is searchable.
        side = int(rng.integers(4))
        if side in (0, 1):
            c = int(rng.integers(c0 + t, c1 - t))
            free[(r0 if side == 0 else r1 - t) : (r0 + t if side == 0 else r1), c] = True
        else:
            r = int(rng.integers(r0 + t, r1 - t))
            free[r, (c0 if side == 2 else c1 - t) : (c0 + t if side == 2 else c1)] = True
        return
    rows_long = h >= w
    long_lo, long_hi, short_lo, short_hi = (r0, r1, c0, c1) if rows_long else (c0, c1, r0, r1)
    short = short_hi - short_lo
    depth = [(short_lo, short_lo + short // 2), (short_lo + short // 2, short_hi)] if short >= 12 else [(short_lo, short_hi)]
    for a0, a1 in _cuts(rng, long_lo, long_hi, 4, 10):
        for b0, b1 in depth:
            if rng.random() >= fill:
                continue  # an open yard or car park
            if a1 - a0 >= 4:
                a0, a1 = a0 + int(rng.random() < 0.2), a1 - int(rng.random() < 0.2)
            if b1 - b0 >= 4:
                b0, b1 = b0 + int(rng.random() < 0.2), b1 - int(rng.random() < 0.2)
            if rows_long:
                free[a0:a1, b0:b1] = False
            else:
                free[b0:b1, a0:a1] = False


def city_blocks(
    height: int,
    width: int,
    *,
    seed: int,
    cell_size_m: float = 3.0,
    connectivity: int = 4,
    block_size: float = 14.0,
    street_width: int = 3,
    jitter: float = 0.4,
    fill: float = 0.85,
    courtyard: float = 0.15,
    plaza: float = 0.05,
) -> GridMap:
    """A street grid around rectangular building blocks, like the Moving AI street maps.

    :param block_size: mean block edge in cells (>= 1).
    :param street_width: street width in cells (>= 1); about one street in five is doubled
        into an avenue.
    :param jitter: relative spread of block edges around ``block_size``, in [0, 1).
    :param fill: probability that a lot of a block is built on, in [0, 1]; the rest are open
        yards reachable from the street (when they touch it).
    :param courtyard: probability that a block of at least 9x9 cells is a ring of buildings
        around a courtyard with one gate, in [0, 1].
    :param plaza: probability that a block is an open plaza or park, in [0, 1].
    """
    kind = "city"
    _check_common(kind, height, width, seed, cell_size_m, connectivity)
    _check_range(kind, "block_size", block_size, 1.0)
    _check_int(kind, "street_width", street_width, 1)
    _check_range(kind, "jitter", jitter, 0.0, 1.0, hi_open=True)
    for name, value in (("fill", fill), ("courtyard", courtyard), ("plaza", plaza)):
        _check_range(kind, name, value, 0.0, 1.0)
    rng = np.random.default_rng(seed)
    row_streets = _bands(rng, height, block_size, street_width, jitter)
    col_streets = _bands(rng, width, block_size, street_width, jitter)
    free = np.ones((height, width), dtype=bool)
    for r0, r1 in _gaps(row_streets, height):
        for c0, c1 in _gaps(col_streets, width):
            if rng.random() >= plaza:
                _build_block(rng, free, r0, r1, c0, c1, fill, courtyard)
    return _finish(free, kind, seed, cell_size_m, connectivity)


def _gaps(streets: list[tuple[int, int]], length: int) -> list[tuple[int, int]]:
    """The (start, stop) runs of an axis between its streets (the blocks)."""
    edges = [0] + [x for s in streets for x in s] + [length]
    return [(a, b) for a, b in zip(edges[0::2], edges[1::2]) if b > a]


# --------------------------------------------------------------------------- rooms


@dataclasses.dataclass
class _Wall:
    """A straight one-cell wall: along a row (``horizontal``) at ``at``, over [lo, hi)."""

    horizontal: bool
    at: int
    lo: int
    hi: int
    corridor: bool  # a corridor wall: a door into every room along it


def _split_rooms(
    rng: np.random.Generator, free: np.ndarray, corridor_mask: np.ndarray, room: int, corridor_width: int
) -> list[_Wall]:
    """Recursively cut the map into rooms by walls, or by corridors for big regions."""
    walls: list[_Wall] = []
    todo = [(0, free.shape[0], 0, free.shape[1])]
    min_side = max(2, room // 2)
    while todo:
        r0, r1, c0, c1 = todo.pop()
        horizontal = (r1 - r0) >= (c1 - c0)  # cut across the longer side
        lo, hi = (r0, r1) if horizontal else (c0, c1)
        n = hi - lo
        use_corridor = corridor_width > 0 and n >= 4 * room and n >= 2 * min_side + corridor_width + 2
        if not use_corridor and (n <= 1.5 * room or n < 2 * min_side + 1):
            continue  # a leaf room
        gap = corridor_width + 2 if use_corridor else 1
        mid = lo + (n - gap) // 2
        spread = max(0, (n - gap) // 2 - min_side)
        cut = mid + int(rng.integers(-spread // 2, spread // 2 + 1))
        cross = (c0, c1) if horizontal else (r0, r1)
        sides = [(lo, cut), (cut + gap, hi)]
        lines = [cut, cut + gap - 1] if use_corridor else [cut]
        for at in lines:
            walls.append(_Wall(horizontal, at, cross[0], cross[1], use_corridor))
            if horizontal:
                free[at, c0:c1] = False
            else:
                free[r0:r1, at] = False
        if use_corridor:
            if horizontal:
                corridor_mask[cut + 1 : cut + gap - 1, c0:c1] = True
            else:
                corridor_mask[r0:r1, cut + 1 : cut + gap - 1] = True
        for a, b in sides:
            todo.append((a, b, c0, c1) if horizontal else (r0, r1, a, b))
    return walls


def _wall_segments(free: np.ndarray, wall: _Wall) -> list[np.ndarray]:
    """Runs of wall cells with free cells on both sides: each faces one room on each side.

    A wall that meets another one (from either side) is cut there, so every run lies between
    one pair of rooms and a door in it joins exactly those two.
    """
    h, w = free.shape
    pos = np.arange(wall.lo, wall.hi)
    if wall.horizontal:
        before = free[wall.at - 1, pos] if wall.at > 0 else np.zeros(pos.size, bool)
        after = free[wall.at + 1, pos] if wall.at + 1 < h else np.zeros(pos.size, bool)
    else:
        before = free[pos, wall.at - 1] if wall.at > 0 else np.zeros(pos.size, bool)
        after = free[pos, wall.at + 1] if wall.at + 1 < w else np.zeros(pos.size, bool)
    ok = before & after
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [pos[a:b] for a, b in zip(edges[0::2], edges[1::2])]


def _open(free: np.ndarray, wall: _Wall, cells: np.ndarray) -> None:
    if wall.horizontal:
        free[wall.at, cells] = True
    else:
        free[cells, wall.at] = True


def _add_doors(
    rng: np.random.Generator, free: np.ndarray, corridor_mask: np.ndarray, walls: list[_Wall], door: int, extra: float
) -> None:
    """Doors: one per corridor-side room, one per split wall (a spanning tree), some extra."""
    walled = free.copy()  # segments are found on the walls alone, before any door is cut
    for wall in walls:
        segments = _wall_segments(walled, wall)
        if not segments:
            continue
        first = int(rng.integers(len(segments)))
        for k, seg in enumerate(segments):
            if wall.corridor or k == first or rng.random() < extra:
                width = min(door, seg.size)
                start = int(rng.integers(0, seg.size - width + 1))
                _open(free, wall, seg[start : start + width])
    # Where two corridors meet, open the whole junction instead of a door.
    for wall in walls:
        if not wall.corridor:
            continue
        pos = np.arange(wall.lo, wall.hi)
        h, w = free.shape
        if wall.horizontal and 0 < wall.at < h - 1:
            both = corridor_mask[wall.at - 1, pos] & corridor_mask[wall.at + 1, pos]
        elif not wall.horizontal and 0 < wall.at < w - 1:
            both = corridor_mask[pos, wall.at - 1] & corridor_mask[pos, wall.at + 1]
        else:
            continue
        _open(free, wall, pos[both])


def rooms(
    height: int,
    width: int,
    *,
    seed: int,
    cell_size_m: float = 3.0,
    connectivity: int = 4,
    room_size: int = 8,
    corridor_width: int = 2,
    door_width: int = 1,
    extra_doors: float = 0.3,
) -> GridMap:
    """An indoor floor plan: rooms behind one-cell walls, corridors, doors.

    Regions are cut recursively across their longer side; a region at least ``4 *
    room_size`` long is cut by a corridor (walls on both sides, a door into every room along
    it), a smaller one by a wall with one door, so every room is reachable.

    :param room_size: typical room edge in cells (>= 3); rooms span about 0.5-1.5 of it.
    :param corridor_width: corridor width in cells (0: no corridors, only rooms).
    :param door_width: door width in cells (>= 1).
    :param extra_doors: probability of a door in each further room-to-room wall stretch
        (loops), in [0, 1].
    """
    kind = "rooms"
    _check_common(kind, height, width, seed, cell_size_m, connectivity)
    _check_int(kind, "room_size", room_size, 3)
    _check_int(kind, "corridor_width", corridor_width, 0)
    _check_int(kind, "door_width", door_width, 1)
    _check_range(kind, "extra_doors", extra_doors, 0.0, 1.0)
    rng = np.random.default_rng(seed)
    free = np.ones((height, width), dtype=bool)
    corridor_mask = np.zeros_like(free)
    walls = _split_rooms(rng, free, corridor_mask, room_size, corridor_width)
    _add_doors(rng, free, corridor_mask, walls, door_width, extra_doors)
    return _finish(free, kind, seed, cell_size_m, connectivity)


# --------------------------------------------------------------------------- by name

GENERATORS: dict[str, Callable[..., GridMap]] = {"city": city_blocks, "random": random_obstacles, "rooms": rooms}


def generate(kind: str, height: int, width: int, *, seed: int, **params: Any) -> GridMap:
    """Generate a map of ``kind`` (a key of :data:`GENERATORS`) with its own ``params``.

    :raises MapError: an unknown kind or parameter, or a bad value.
    """
    if kind not in GENERATORS:
        raise MapError(f"unknown map generator {kind!r}; choose one of {', '.join(sorted(GENERATORS))}")
    fn = GENERATORS[kind]
    known = [p for p in inspect.signature(fn).parameters if p not in ("height", "width", "seed")]
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise MapError(f"{kind}: unknown parameter {unknown[0]!r}; expected one of {', '.join(known)}")
    return fn(height, width, seed=seed, **params)
