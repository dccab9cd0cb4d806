"""Memory guards: what a map, a batch of simulators or an episode will need, checked before
it is allocated, so that a map too large is refused in one line instead of dying of memory.

The figures are estimates per map cell, measured on procedural and file maps of 512x512 to
5000x5000 (README.md, "Memory limit"). The limit is the environment variable
``HMARS_MAX_MEMORY_GB`` when set, else three quarters of the machine's physical memory.
"""

from __future__ import annotations

import math
import os

from hmars_rl.errors import ConfigError

#: The environment variable that sets the limit, in GB (2**30 bytes).
ENV_VAR = "HMARS_MAX_MEMORY_GB"
#: Share of the physical memory allowed when the variable is not set.
DEFAULT_SHARE = 0.75
#: A map and its region hierarchy (about 210 measured for a 1024x1024 procedural map, 300 for
#: a 5000x5000 file map: parsing the text, the connected components, METIS).
MAP_BYTES_PER_CELL = 320
#: The simulator's tables per world (free cells, regions, legal moves), per cell.
CORE_BYTES_PER_CELL = 64
#: One batched simulator's state (belief, evidence, marks, regions), per cell: 60 measured.
ENV_BYTES_PER_CELL = 64
#: An episode played by a tabular planner, in all (map, simulator, planner), per cell: about
#: 1150 measured for H-MARS on a 1024x1024 map.
EPISODE_BYTES_PER_CELL = 1200
#: A region-distance table, per (region, free cell): float64 fields stacked, then float32.
DISTANCE_BYTES = 12

GB = 2**30


def physical_memory() -> float:
    """The machine's physical memory in bytes (inf where the platform does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return math.inf


def memory_limit() -> float:
    """The limit in bytes: ``HMARS_MAX_MEMORY_GB`` GB, or :data:`DEFAULT_SHARE` of the memory."""
    text = os.environ.get(ENV_VAR, "").strip()
    if not text:
        return DEFAULT_SHARE * physical_memory()
    try:
        gb = float(text)
    except ValueError:
        gb = math.nan
    if not (math.isfinite(gb) and gb > 0):
        raise ConfigError(f"{ENV_VAR}: expected a positive number of GB, got {text!r}")
    return gb * GB


def check_memory(what: str, need_bytes: float) -> None:
    """ConfigError naming ``what``, the estimate and the limit when ``need_bytes`` is above it."""
    limit = memory_limit()
    if need_bytes > limit:
        raise ConfigError(f"{what} would need about {need_bytes / GB:,.1f} GB of memory, above the limit of "
                          f"{limit / GB:,.1f} GB (set {ENV_VAR} to change it)")
