"""Loading maps: Moving AI ``.map`` files, PNG/NPY occupancy images and ASCII grids.

Maps are named by file name (``Boston_0_256``) and found on a search path: an explicit
``maps_dir``, then the ``HMARS_MAPS_DIR`` environment variable, then the maps shipped in the
package (``hmars_rl/world/maps_data``: the 256x256 street maps, ``den312d``, ``maze-32-32-2``,
``random-64-64-20`` and a few scenario files), then ``../shared/maps/movingai`` seen from the
working directory and from the project root. The Moving AI benchmark maps are by
N. R. Sturtevant, "Benchmarks for Grid-Based Pathfinding", IEEE TCIAIG 4(2), 2012
(see ``maps_data/README.md``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hmars_rl.errors import MapError
from hmars_rl.world.grid import GridMap
from hmars_rl.world.memory import MAP_BYTES_PER_CELL, check_memory

#: Moving AI legend: '.' and 'G' passable; '@', 'O' out of bounds; 'T' trees; 'S' swamp;
#: 'W' water. Only '.' and 'G' are searchable on foot. ASCII grids also take '#' and ' '.
PASSABLE = frozenset(".G")
BLOCKED = frozenset("@OTSW#")
MOVINGAI_URL = "https://movingai.com/benchmarks"
MAP_SUFFIXES = (".map", ".png", ".npy", ".txt")

_PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: The Moving AI files shipped with the package, byte for byte (``maps_data/SHA256SUMS``).
SHIPPED_MAPS_DIR = Path(__file__).resolve().parent / "maps_data"
#: The full Moving AI set beside a checkout (relative to the working directory or the project).
SHARED_MAPS = Path("..") / "shared" / "maps" / "movingai"


def search_path(maps_dir: str | Path | None = None) -> list[Path]:
    """The folders searched for a named map, in order (each folder once)."""
    dirs: list[Path] = []
    if maps_dir:
        dirs.append(Path(maps_dir))
    if os.environ.get("HMARS_MAPS_DIR"):
        dirs.append(Path(os.environ["HMARS_MAPS_DIR"]))
    dirs += [SHIPPED_MAPS_DIR, Path.cwd() / SHARED_MAPS, _PROJECT_ROOT / SHARED_MAPS]
    unique: list[Path] = []
    for d in dirs:
        if not any(_same_folder(d, u) for u in unique):
            unique.append(d)
    return unique


def _same_folder(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return a == b


def shipped_maps() -> list[str]:
    """Names of the maps shipped with the package (``Boston_0_256``, ``den312d``, ...)."""
    return sorted(p.stem for p in SHIPPED_MAPS_DIR.glob("*.map"))


def find_map_file(name: str | Path, maps_dir: str | Path | None = None) -> Path | None:
    """The file of ``name`` (a path, or a file name with or without a map suffix, e.g. a
    ``.map.scen``) on :func:`search_path`, or ``None`` when no folder has it."""
    path = Path(name)
    if path.is_file():
        return path
    for folder in search_path(maps_dir):
        for candidate in [folder / path.name] + [folder / f"{path.name}{s}" for s in MAP_SUFFIXES]:
            if candidate.is_file():
                return candidate
    return None


def resolve_map(name: str | Path, maps_dir: str | Path | None = None) -> Path:
    """The file of map ``name`` (a path, or a file name with or without its suffix)."""
    found = find_map_file(name, maps_dir)
    if found is not None:
        return found
    looked = ", ".join(str(d) for d in search_path(maps_dir))
    raise MapError(
        f"map {str(name)!r} not found (looked in: {looked}); the package ships only "
        f"{', '.join(shipped_maps())}. Download it from {MOVINGAI_URL} (the .map file) into a folder "
        f"and pass --maps-dir FOLDER or set HMARS_MAPS_DIR=FOLDER, or keep the full set at {SHARED_MAPS}"
    )


def parse_ascii(text: str, *, source: str = "<ascii>") -> np.ndarray:
    """(H, W) bool free mask of an ASCII grid; every row the same width."""
    rows = [line.rstrip("\r") for line in text.split("\n")]
    while rows and rows[-1] == "":
        rows.pop()
    if not rows:
        raise MapError(f"{source}: empty grid")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        bad = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise MapError(f"{source}: row {bad} has {len(rows[bad])} characters, row 0 has {len(rows[0])}")
    try:
        codes = np.frombuffer("".join(rows).encode("ascii"), dtype=np.uint8).reshape(len(rows), -1)
    except UnicodeEncodeError:
        raise MapError(f"{source}: map has a non-ASCII character") from None
    unknown = set(np.unique(codes).tolist()) - {ord(c) for c in PASSABLE | BLOCKED | {" "}}
    if unknown:
        raise MapError(f"{source}: unknown map character {chr(min(unknown))!r}")
    return np.isin(codes, [ord(c) for c in PASSABLE])


def parse_movingai(text: str, *, source: str = "<map>") -> np.ndarray:
    """(H, W) bool free mask of a Moving AI ``.map`` text (CRLF or LF line endings)."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    header: dict[str, str] = {}
    i = 0
    while i < len(lines) and lines[i].strip() != "map":
        parts = lines[i].split()
        if len(parts) == 2:
            header[parts[0]] = parts[1]
        elif parts:
            raise MapError(f"{source}: malformed header line {i + 1}: {lines[i]!r}")
        i += 1
        if i > 8:
            break
    if i >= len(lines) or lines[i].strip() != "map":
        raise MapError(f"{source}: no 'map' line in the header (not a Moving AI .map file?)")
    try:
        height, width = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise MapError(f"{source}: header must give integer 'height' and 'width', got {header}") from None
    if height <= 0 or width <= 0:
        raise MapError(f"{source}: height and width must be positive, got {height}x{width}")
    body = [ln for ln in lines[i + 1 :]]
    while body and body[-1] == "":
        body.pop()
    if len(body) != height:
        raise MapError(f"{source}: header says height {height}, file has {len(body)} rows (truncated?)")
    for r, row in enumerate(body):
        if len(row) != width:
            raise MapError(f"{source}: row {r} has {len(row)} characters, header says width {width}")
    return parse_ascii("\n".join(body), source=source)


def load_image(path: Path) -> np.ndarray:
    """(H, W) free mask of an occupancy image: NPY nonzero = obstacle; PNG dark (< 128) = obstacle."""
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise MapError(f"{path}: not a readable .npy array ({exc})") from None
        if arr.ndim != 2:
            raise MapError(f"{path}: occupancy array must be 2-D, got shape {arr.shape}")
        return arr == 0
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            grey = np.asarray(img.convert("L"))
    except (UnidentifiedImageError, OSError) as exc:
        raise MapError(f"{path}: not a readable image ({exc})") from None
    return grey >= 128


def load_map(
    name: str | Path,
    *,
    maps_dir: str | Path | None = None,
    cell_size_m: float = 3.0,
    connectivity: int = 4,
) -> GridMap:
    """Load map ``name`` (see :func:`resolve_map`) and keep its largest connected component."""
    path = resolve_map(name, maps_dir)
    suffix = path.suffix.lower()
    if suffix in (".png", ".npy"):
        free = load_image(path)
        check_memory(f"map {path} ({free.shape[0]}x{free.shape[1]})", free.size * MAP_BYTES_PER_CELL)
    else:
        # A text map holds one character per cell: its size bounds the cells before it is read.
        check_memory(f"map {path} ({path.stat().st_size:,} bytes)", path.stat().st_size * MAP_BYTES_PER_CELL)
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise MapError(f"{path}: not a text map file") from None
        free = parse_movingai(text, source=str(path)) if suffix == ".map" else parse_ascii(text, source=str(path))
    return GridMap.from_occupancy(free, cell_size_m=cell_size_m, name=path.stem, connectivity=connectivity)
