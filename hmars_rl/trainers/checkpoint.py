"""Checkpoints: written atomically, checksummed, loaded with ``weights_only=True``.

A checkpoint is one ``torch.save`` file of plain containers: state dicts (networks, optimiser,
simulator, random generators), counters, the config as a dict, the team spec as a dict and
the versions of the format, the package and torch. Writing goes to a temporary file in the
same folder, is flushed and fsynced, then renamed over the target (``os.replace`` is atomic),
so a crash leaves the previous checkpoint intact. A SHA-256 of the bytes is written beside it
(``<file>.sha256``); loading checks it, so a truncated or altered file is reported as such.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any, Optional

import torch

from hmars_rl.errors import CheckpointError

#: 2: the region policies read 9 image channels (the regional observation gained region entropy).
FORMAT = 2


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        own = version("hmars_rl")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        own = "0+unknown"
    return {"format": str(FORMAT), "hmars_rl": own, "torch": str(torch.__version__)}


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus versions) to ``path`` atomically, with its checksum beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({**payload, "versions": _versions()}, buf)
    data = buf.getvalue()
    digest = hashlib.sha256(data).hexdigest()
    for target, content in ((path, data), (path.with_name(path.name + ".sha256"), digest.encode())):
        tmp = target.with_name(target.name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(content)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    _fsync_dir(path.parent)
    return path


def load_checkpoint(path: str | Path, *, expect_format: int = FORMAT) -> dict[str, Any]:
    """The payload of a checkpoint; :class:`CheckpointError` naming the file when it is unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    data = path.read_bytes()
    check = path.with_name(path.name + ".sha256")
    if check.is_file() and hashlib.sha256(data).hexdigest() != check.read_text().strip():
        raise CheckpointError(f"{path}: checksum mismatch ({len(data)} bytes): truncated or corrupt")
    try:
        payload = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises several types for a damaged zip
        raise CheckpointError(f"{path}: cannot be read ({type(exc).__name__}): truncated or not a checkpoint") from None
    got = str(payload.get("versions", {}).get("format"))
    if got != str(expect_format):
        raise CheckpointError(f"{path}: checkpoint format {got}, this hmars_rl reads format {expect_format}")
    return payload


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


def mix_levels(base: str | Path, donor: str | Path, take: list[str]) -> dict[str, Any]:
    """The payload of checkpoint ``base`` with the networks ``take`` copied from checkpoint ``donor``:
    which level (and group) makes one team better than another.

    ``take`` names policy parts of the team (``cell``, ``region``, ``cell_critic``,
    ``region_critic``), each optionally of one group (``cell:drones``). The counters record the mix.
    """
    a, b = load_checkpoint(base), load_checkpoint(donor)
    if a["spec"] != b["spec"]:
        raise CheckpointError(f"{base} and {donor} hold different team specs: {a['spec']} and {b['spec']}")
    groups = list(dict.fromkeys(a["spec"]["agent_groups"]))
    state = dict(a["policy"])
    for item in take:
        part, _, group = item.partition(":")
        if group and group not in groups:
            raise CheckpointError(f"{item}: no group {group!r} in {base} (its groups: {', '.join(groups)})")
        prefixes = tuple(f"groups.{g}.{part}." for g in ([group] if group else groups))
        keys = [k for k in b["policy"] if k.startswith(prefixes)]
        if not keys:
            parts = sorted({k.split(".")[2] for k in b["policy"] if k.startswith("groups.")})
            raise CheckpointError(f"{item}: no such networks in {donor} (its parts: {', '.join(parts)})")
        state.update({k: b["policy"][k] for k in keys})
    counters = dict(a["counters"], mixed_from={"base": str(base), "donor": str(donor), "take": list(take)})
    return {**{k: v for k, v in a.items() if k != "versions"}, "policy": state, "counters": counters}


def average_policies(paths: list[str | Path]) -> dict[str, Any]:
    """The payload of the first checkpoint of ``paths`` with every floating-point tensor of the team
    replaced by its mean over all of them: a uniform "model soup" (Wortsman et al., 2022) of runs
    fine-tuned from one clone, whose weights lie in one basin. The counters record the parts."""
    if len(paths) < 2:
        raise CheckpointError(f"average_policies: needs at least two checkpoints, got {len(paths)}")
    first, *rest = [load_checkpoint(p) for p in paths]
    for path, other in zip(paths[1:], rest):
        if other["spec"] != first["spec"]:
            raise CheckpointError(f"{paths[0]} and {path} hold different team specs: {first['spec']} and {other['spec']}")
        if other["policy"].keys() != first["policy"].keys():
            raise CheckpointError(f"{paths[0]} and {path} hold different networks")
    state = {}
    for k, v in first["policy"].items():
        stack = [v] + [o["policy"][k] for o in rest]
        state[k] = torch.stack(stack).double().mean(0).to(v.dtype) if v.is_floating_point() else v
    counters = dict(first["counters"], averaged_from=[str(p) for p in paths])
    return {**{k: v for k, v in first.items() if k not in ("versions", "trainer")}, "policy": state, "counters": counters}
