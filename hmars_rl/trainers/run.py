"""The run folder's checkpoints: listing, the newest readable one, pruning, shipping."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

from hmars_rl.errors import CheckpointError
from hmars_rl.policies.checkpoint import load_checkpoint, save_checkpoint


def checkpoint_files(folder: str | Path) -> list[Path]:
    """The checkpoints of a run folder, oldest first (by the frame counter in the name)."""
    folder = Path(folder)
    return sorted(folder.glob("ckpt_*.pt"), key=lambda p: int(p.stem.split("_")[1]))


def latest_good(folder: str | Path, warn=None) -> Optional[tuple[Path, dict[str, Any]]]:
    """The newest checkpoint of ``folder`` that loads; damaged newer ones are skipped with ``warn``."""
    for path in reversed(checkpoint_files(folder)):
        try:
            return path, load_checkpoint(path)
        except CheckpointError as exc:
            if warn is not None:
                warn(f"skipping {exc}")
    return None


def prune(folder: str | Path, keep: int) -> None:
    """Delete all but the ``keep`` newest checkpoints (and their checksums)."""
    for path in checkpoint_files(folder)[:-keep]:
        path.unlink(missing_ok=True)
        path.with_name(path.name + ".sha256").unlink(missing_ok=True)


def ship(src: str | Path, dst: str | Path) -> Path:
    """A copy of checkpoint ``src`` for ``checkpoints/``: networks, spec, config, counters and versions,
    without the trainer's state (optimiser, workers' simulators, generators), which only ``--resume`` needs."""
    payload = load_checkpoint(src)
    return save_checkpoint(dst, {k: v for k, v in payload.items() if k not in ("trainer", "versions")})
