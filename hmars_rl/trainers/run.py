"""The run folder ``runs/<name>/`` of one training run: its checkpoints (listing, the newest
readable one, pruning), its config, and shipping a checkpoint.

A run folder belongs to one run. A new run into a folder that holds anything is refused up
front (:meth:`RunFolder.claim`) with the three ways on: ``--resume`` it, choose a new
``--name``, or ``--overwrite`` it (which empties it first). Pruning removes only checkpoints
older than the one just written, so a run never deletes what it has just saved.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from hmars_rl.errors import CheckpointError, ConfigError
from hmars_rl.policies.checkpoint import check_layouts, load_checkpoint, save_checkpoint


def checkpoint_files(folder: str | Path) -> list[Path]:
    """The checkpoints of a run folder, oldest first (by the frame counter in the name)."""
    folder = Path(folder)
    return sorted(folder.glob("ckpt_*.pt"), key=_frames_of)


def _frames_of(path: Path) -> int:
    return int(path.stem.split("_")[1])


def latest_good(folder: str | Path, warn: Optional[Callable[[str], None]] = None, *,
                verify: bool = True) -> Optional[tuple[Path, dict[str, Any]]]:
    """The newest checkpoint of ``folder`` that loads; damaged newer ones are skipped with ``warn``."""
    for path in reversed(checkpoint_files(folder)):
        try:
            return path, load_checkpoint(path, verify=verify)
        except CheckpointError as exc:
            if warn is not None:
                warn(f"skipping {exc}")
    return None


def prune(folder: str | Path, keep: int, newest: Path) -> None:
    """Delete all but the ``keep`` newest checkpoints up to ``newest`` (just written; kept), and
    their checksums. Checkpoints past ``newest`` are not this run's history: they are left."""
    upto = [p for p in checkpoint_files(folder) if _frames_of(p) <= _frames_of(newest)]
    for path in upto[:-keep]:
        path.unlink(missing_ok=True)
        path.with_name(path.name + ".sha256").unlink(missing_ok=True)


def ship(src: str | Path, dst: str | Path) -> Path:
    """A copy of checkpoint ``src`` for ``checkpoints/``: networks, spec, config, counters and versions,
    without the trainer's state (optimiser, workers' simulators, generators), which only ``--resume`` needs."""
    payload = load_checkpoint(src)
    return save_checkpoint(dst, {k: v for k, v in payload.items() if k not in ("trainer", "versions")})


class RunFolder:
    """``runs_dir/name``: ``config.yaml``, TensorBoard events, ``checkpoints/``, ``imitation.pt``, ``eval.json``
    (and ``teacher/`` while the imitation phase is under way)."""

    def __init__(self, runs_dir: str | Path, name: str):
        """:param name: a plain folder name (``TrainConfig.validate`` checks it)."""
        self.name = name
        self.path = Path(runs_dir) / name
        self.checkpoints = self.path / "checkpoints"
        self.teacher = self.path / "teacher"

    def claim(self, *, resume: bool, overwrite: bool) -> None:
        """Make the folder this run's: a new run needs it without checkpoints (``overwrite`` empties it).
        A folder whose run stopped before its first checkpoint holds nothing to resume or lose, so a
        new run clears it: ``make train`` starts again after an interrupted imitation."""
        if resume and overwrite:
            raise ConfigError("--resume continues the run in the folder, --overwrite deletes it: choose one")
        if not resume and self.path.is_dir() and any(self.path.iterdir()):
            if not overwrite and self.holds_checkpoints():
                raise ConfigError(f"{self.path} holds another run: continue it with --resume, choose another "
                                  f"--name, or start it again with --overwrite (deletes the folder's contents)")
            shutil.rmtree(self.path)
        self.path.mkdir(parents=True, exist_ok=True)

    def holds_checkpoints(self) -> bool:
        """Whether the folder holds a checkpoint of its run (the series or the imitation copy)."""
        return any(self.checkpoints.glob("ckpt_*.pt")) or (self.path / "imitation.pt").exists()

    def write_config(self, text: str) -> None:
        (self.path / "config.yaml").write_text(text)

    def latest(self, warn: Callable[[str], None], *, verify: bool = True) -> tuple[Path, dict[str, Any]]:
        """The newest readable checkpoint, to resume from (``imitation.pt`` where the series holds none newer)."""
        found = latest_good(self.checkpoints, warn=warn, verify=verify)
        copy = self.path / "imitation.pt"
        if (found is None or found[1]["counters"]["phase"] == "cloning") and copy.is_file():
            # newer than any checkpoint taken during imitation (whose teacher data is gone once it ended)
            try:
                return copy, load_checkpoint(copy, verify=verify)
            except CheckpointError as exc:
                warn(f"skipping {exc}")
        if found is None:
            raise CheckpointError(f"{self.checkpoints}: no readable checkpoint to resume from; start the run "
                                  f"again with --overwrite (deletes the folder's contents)")
        return found

    def save(self, payload: dict[str, Any], frames: int, keep: int) -> Path:
        """Write checkpoint ``ckpt_<frames>.pt``, then prune to the ``keep`` newest."""
        path = save_checkpoint(self.checkpoints / f"ckpt_{frames}.pt", payload)
        prune(self.checkpoints, keep, path)
        return path

    def keep_imitation(self, path: Path) -> Path:
        """A copy of the imitation checkpoint ``path`` as ``imitation.pt``, outside the pruned series."""
        return save_checkpoint(self.path / "imitation.pt", load_checkpoint(path))

    def newest(self) -> Optional[Path]:
        """The newest checkpoint of the series (None before the first)."""
        files = checkpoint_files(self.checkpoints)
        return files[-1] if files else None

    # The teacher data of a stopped imitation: each stage's new samples in ``teacher/stage_<k>.pt``,
    # written once (in the checkpoint format: atomic, digest inside), dropped when the phase ends.

    def save_teacher_data(self, stage: int, data: dict[str, np.ndarray]) -> Path:
        return save_checkpoint(self.teacher / f"stage_{stage}.pt",
                               {"stage": stage, "data": {k: torch.from_numpy(v) for k, v in data.items()}})

    def load_teacher_data(self, stages: int, *, verify: bool = True) -> list[dict[str, np.ndarray]]:
        """The new data of stages ``0 .. stages - 1``; :class:`CheckpointError` naming a missing or damaged one."""
        out = []
        for k in range(stages):
            path = self.teacher / f"stage_{k}.pt"
            try:
                payload = load_checkpoint(path, verify=verify)
            except CheckpointError as exc:
                raise CheckpointError(f"{exc} (the teacher data of imitation stage {k}, which the checkpoint "
                                      f"continues from: start the run again with --overwrite)") from None
            out.append({name: v.numpy() for name, v in payload["data"].items()})
        return out

    def drop_teacher_data(self) -> None:
        shutil.rmtree(self.teacher, ignore_errors=True)


def check_resumable(config: dict, payload: dict, path: Path) -> None:
    """Resuming needs the same env and networks as the checkpoint at ``path`` was written with;
    other fields (iterations, eval) may change. ``config``: this run's experiment as a dict."""
    for section in ("env",):
        if payload["config"].get(section) != config.get(section):
            raise CheckpointError(f"{path}: written with another '{section}' config than this run's; "
                                  "resume with the run's own config.yaml")
    if payload["config"]["train"]["policy"] != config["train"]["policy"]:
        raise CheckpointError(f"{path}: written with other train.policy sizes "
                              f"({payload['config']['train']['policy']}) than this config's ({config['train']['policy']})")
    was, now = payload["config"]["train"], config["train"]
    # A MAPPO checkpoint's episodes, and a stopped imitation's teacher data, index the training
    # maps; the imitation checkpoint holds neither, so MAPPO may start from it on other maps.
    for key in ("train_maps", "street_maps"):
        if payload["counters"]["phase"] != "imitation" and was.get(key, []) != now.get(key, []):
            raise CheckpointError(f"{path}: written with train.{key} {was.get(key, [])}, this config has "
                                  f"{now.get(key, [])}; resume with the run's own config.yaml")
    if payload["counters"]["phase"] == "cloning":
        # the stages still to run must draw the same teacher data as the ones done
        changed = [(f"teacher.{k}", was["teacher"].get(k), now["teacher"].get(k))
                   for k in sorted(set(was["teacher"]) | set(now["teacher"]))]
        changed += [("seed", was["seed"], now["seed"])]
        changed = [c for c in changed if c[1] != c[2]]
        if changed:
            key, old, new = changed[0]
            raise CheckpointError(f"{path}: stopped during imitation with train.{key} {old}, this config has {new}; "
                                  "resume with the run's own config.yaml")
    check_layouts(payload["spec"], path)


def start_from_imitation(imitation: str | Path, run: Path, config: dict) -> Path:
    """Put imitation checkpoint ``imitation`` (``RUN/imitation.pt`` of ``hmars train``) into the
    empty run folder ``run`` under ``config`` (a dict of the experiment: the same env and networks,
    checked on resume; other MAPPO settings free), so ``--resume`` starts MAPPO from it."""
    payload = load_checkpoint(imitation)
    check_layouts(payload["spec"], imitation)
    if payload["counters"]["phase"] != "imitation":
        raise CheckpointError(f"{imitation}: phase {payload['counters']['phase']!r}, need an imitation checkpoint")
    payload["config"] = config
    return save_checkpoint(run / "checkpoints" / f"ckpt_{payload['counters']['teacher_samples']}.pt",
                           {k: v for k, v in payload.items() if k != "versions"})
