"""Team checkpoints: the file format, written atomically, checksummed, loaded with ``weights_only=True``.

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
from typing import Any

import torch

from hmars_rl.config import from_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import CheckpointError
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.team import TeamPolicy, TeamSpec

#: 2: the region policies read 9 image channels (the regional observation gained region entropy).
FORMAT = 2


def versions() -> dict[str, str]:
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
    torch.save({**payload, "versions": versions()}, buf)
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


def build_policy(spec, cfg: PolicyConfig, seed: int):
    """A freshly initialised team, its weights drawn from a generator seeded by ``seed``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return TeamPolicy(spec, cfg)


#: The image channels of checkpoints saved before the layout was recorded (schema 1 of the export).
FIRST_IMAGE_LAYOUT = ("belief", "obstacles", "drones", "humans", "self",
                      "region_expected_mines", "region_entropy", "obstacles", "self")


#: The window channels of checkpoints saved before the window's layout was recorded.
FIRST_WINDOW_LAYOUT = ("belief", "blocked", "searched", "teammates", "goal_region", "goal_progress")


def spec_from_dict(d: dict):
    return TeamSpec(**{**d, "agent_groups": tuple(d["agent_groups"]),
                       "image_layout": tuple(d.get("image_layout", FIRST_IMAGE_LAYOUT)),
                       "window_layout": tuple(d.get("window_layout", FIRST_WINDOW_LAYOUT))})


def check_layouts(spec: dict, path: str | Path) -> None:
    """:class:`CheckpointError` naming both layouts when a checkpoint's team (its saved ``spec``)
    observes other image or window channels than this version builds."""
    for what, first, built in (("image", FIRST_IMAGE_LAYOUT, SearchCore.IMAGE_LAYOUT),
                               ("window", FIRST_WINDOW_LAYOUT, SearchCore.WINDOW_LAYOUT)):
        layout = tuple(spec.get(f"{what}_layout", first))
        if layout != built:
            raise CheckpointError(f"{path}: the team observes {what} channels {list(layout)}, this version "
                                  f"of hmars_rl builds {list(built)}: retrain it (hmars train)")


def policy_config_of(payload: dict) -> PolicyConfig:
    """The network sizes (and the controller's region draws) a checkpoint was trained with.
    Checkpoints written before ``cell_channels`` existed had the cell convolutions' old fixed
    width, 8; those written before ``region_draws`` drew every agent's region independently."""
    sizes = dict(payload["config"]["train"]["policy"])
    sizes.setdefault("cell_channels", 8)
    sizes.setdefault("region_draws", "independent")
    return from_dict(PolicyConfig, sizes)


def load_policy(path: str | Path):
    """The team of a checkpoint (``weights_only`` load; a clear error for a damaged or foreign file)."""
    payload = load_checkpoint(path)
    try:
        check_layouts(payload["spec"], path)  # a CheckpointError of its own, not caught below
        spec = spec_from_dict(payload["spec"])
        policy = build_policy(spec, policy_config_of(payload), 0)
        policy.load_state_dict(payload["policy"])
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a team checkpoint of this version ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    return policy


def env_of_checkpoint(path: str | Path) -> EnvConfig:
    """The simulator config a checkpoint was trained with."""
    return from_dict(EnvConfig, load_checkpoint(path)["config"]["env"])
