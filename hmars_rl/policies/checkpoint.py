"""Team checkpoints: the file format, written atomically, with its digest inside, loaded with ``weights_only=True``.

A checkpoint is one ``torch.save`` file of plain containers: state dicts (networks, optimiser,
simulator, random generators), counters, the config as a dict, the team spec as a dict and
the versions of the format, the package and torch. Writing goes to a temporary file in the
same folder, is flushed and fsynced, then renamed over the target (``os.replace`` is atomic),
so a crash leaves the previous checkpoint intact; a failed write (a full disk) removes the
temporary file and raises :class:`~hmars_rl.errors.CheckpointError`.

**The digest travels with the file.** ``torch.save`` writes a zip archive; its end record
may carry a comment, which readers (``torch.load``, ``zipfile``) skip. The comment is
``hmars_rl sha256 <hex>``, the SHA-256 of every byte before it, so a copied file carries its
own check and ``torch.load`` still reads it as it is. Loading refuses a file whose digest is
missing or wrong (truncated, altered, or not written by this code) unless ``verify=False``
(``--no-verify``). Files of the earlier layout (the digest in ``<file>.sha256`` beside it, like
the shipped ``checkpoints/default.pt``) load when that file is there and matches.

Non-finite parameters (a diverged run) are refused on save and on load.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
from pathlib import Path
from typing import Any, Optional

import torch

from hmars_rl.config import from_dict
from hmars_rl.envs.config import EnvConfig
from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import CheckpointError
from hmars_rl.policies.config import PolicyConfig
from hmars_rl.policies.team import TeamPolicy, TeamSpec

#: 2: the region policies read 9 image channels (the regional observation gained region entropy).
#: 3: the policy config records ``region_arch`` (``cnn`` or ``graph``, the graph team's networks).
FORMAT = 3
#: Earlier formats that :func:`load_checkpoint` still reads, with what their files hold: a
#: format-2 team is a cnn team (its config has no ``region_arch``; :func:`policy_config_of`).
MIGRATED_FORMATS = {"2": "cnn region policies only"}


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


#: The zip comment holding a checkpoint's digest: this prefix, then 64 hex digits.
DIGEST_PREFIX = b"hmars_rl sha256 "
_DIGEST_LEN = len(DIGEST_PREFIX) + 64
_END_RECORD = b"PK\x05\x06"  # the zip end-of-central-directory record, 22 bytes with an empty comment


def _with_digest(data: bytes) -> bytes:
    """``torch.save`` bytes ``data`` with their digest as the archive's comment."""
    if data[-22:-18] != _END_RECORD or data[-2:] != b"\x00\x00":
        raise CheckpointError("torch.save wrote no plain zip end record: cannot put the digest inside the file")
    body = data[:-2] + _DIGEST_LEN.to_bytes(2, "little")
    return body + DIGEST_PREFIX + hashlib.sha256(body).hexdigest().encode()


def _check_digest(path: Path, data: bytes) -> None:
    """:class:`CheckpointError` unless ``data`` (the bytes of ``path``) carry a matching digest,
    inside (this format) or in ``<path>.sha256`` beside it (the earlier one)."""
    tail = data[-_DIGEST_LEN:]
    if tail.startswith(DIGEST_PREFIX):
        body, want = data[:-_DIGEST_LEN], tail[len(DIGEST_PREFIX):].decode("ascii", "replace")
    else:
        beside = path.with_name(path.name + ".sha256")
        if not beside.is_file():
            raise CheckpointError(f"{path}: no digest inside the file and no {beside.name} beside it: truncated, "
                                  "altered or not an hmars_rl checkpoint; only if you trust it, load it unchecked "
                                  "(hmars train --resume --no-verify; verify=False in Python)")
        body, want = data, beside.read_text().strip()
    if hashlib.sha256(body).hexdigest() != want:
        raise CheckpointError(f"{path}: checksum mismatch ({len(data)} bytes): truncated or corrupt")


def _check_finite(path: Path, payload: dict[str, Any]) -> None:
    """:class:`CheckpointError` naming the first parameters that hold NaN or infinity."""
    bad = [k for k, v in (payload.get("policy") or {}).items()
           if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise CheckpointError(f"{path}: non-finite parameters (NaN or inf) in {', '.join(bad[:3])}"
                              f"{f' and {len(bad) - 3} more' if len(bad) > 3 else ''}: the run diverged")


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (plus versions) to ``path`` atomically, its digest inside."""
    path = Path(path)
    _check_finite(path, payload)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({**payload, "versions": versions()}, buf)
    data = _with_digest(buf.getvalue())
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)  # a full disk or a signal must not keep a half file (the previous one is untouched)
        if not isinstance(exc, OSError):
            raise
        raise CheckpointError(f"{path}: cannot be written ({exc.strerror or exc}); "
                              f"the previous checkpoint is kept") from None
    path.with_name(path.name + ".sha256").unlink(missing_ok=True)  # an earlier file's, now stale
    _fsync_dir(path.parent)
    return path


def load_checkpoint(path: str | Path, *, expect_format: int = FORMAT, verify: bool = True) -> dict[str, Any]:
    """The payload of a checkpoint; :class:`CheckpointError` naming the file when it is unusable.

    :param verify: check the file's digest (``False``: load a file without one, e.g. copied
        without its ``.sha256``; its parameters are still checked to be finite).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    data = path.read_bytes()
    if verify:
        _check_digest(path, data)
    try:
        payload = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except Exception as exc:  # torch raises several types for a damaged zip
        raise CheckpointError(f"{path}: cannot be read ({type(exc).__name__}): truncated or not a checkpoint") from None
    got = str(payload.get("versions", {}).get("format"))
    migrated = int(expect_format) == FORMAT and got in MIGRATED_FORMATS
    if got != str(expect_format) and not migrated:
        also = "".join(f" (and migrates format {k}: {v})" for k, v in MIGRATED_FORMATS.items()
                       if int(expect_format) == FORMAT)
        raise CheckpointError(f"{path}: checkpoint format {got}, this hmars_rl reads format {expect_format}{also}")
    _check_finite(path, payload)
    return payload


def team_payload(policy: TeamPolicy, config: dict, counters: dict, trainer: Optional[dict] = None) -> dict[str, Any]:
    """What a checkpoint of ``policy`` holds: its weights and spec, the experiment's ``config``
    (a dict), the ``counters`` and, for ``--resume``, the ``trainer``'s state."""
    payload = {"policy": policy.state_dict(), "spec": dataclasses.asdict(policy.spec), "config": config,
               "counters": dict(counters)}
    if trainer is not None:
        payload["trainer"] = trainer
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
    width, 8; those written before ``region_draws`` drew every agent's region independently;
    those before ``region_arch`` (format 2) are cnn teams."""
    sizes = dict(payload["config"]["train"]["policy"])
    sizes.setdefault("region_arch", "cnn")
    sizes.setdefault("cell_channels", 8)
    sizes.setdefault("region_draws", "independent")
    return from_dict(PolicyConfig, sizes)


def load_policy(path: str | Path, *, verify: bool = True):
    """The team of a checkpoint (``weights_only`` load; a clear error for a damaged or foreign file;
    ``verify``: see :func:`load_checkpoint`)."""
    payload = load_checkpoint(path, verify=verify)
    try:
        check_layouts(payload["spec"], path)  # a CheckpointError of its own, not caught below
        spec = spec_from_dict(payload["spec"])
        policy = build_policy(spec, policy_config_of(payload), 0)
        policy.load_state_dict(payload["policy"])
    except (KeyError, TypeError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a team checkpoint of this version ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    return policy


def env_of_checkpoint(path: str | Path, *, verify: bool = True) -> EnvConfig:
    """The simulator config a checkpoint was trained with."""
    return from_dict(EnvConfig, load_checkpoint(path, verify=verify)["config"]["env"])
