"""What every verb shares: the common options, the config with --map applied, JSON output.

Also the checks every verb makes of its arguments before any work: the argparse types of
counts, rates and folders (:func:`positive_int`, :func:`finite_float`, :func:`existing_dir`...;
argparse turns their refusal into its usage error, exit 2) and :func:`check_outputs`, which
makes sure every output path can be written before the work starts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import tempfile
from pathlib import Path
from typing import Any, Callable, Optional

from hmars_rl.errors import ConfigError, HmarsError
from hmars_rl.experiment import ExperimentConfig, load_config


class Parser(argparse.ArgumentParser):
    """The parser of ``hmars`` and its verbs: a usage mistake is one ``hmars: error:`` line (exit 2)
    like every other user error, naming the flag: ``--steps: must be >= 1, got 0``."""

    def error(self, message: str):
        message = re.sub(r"^argument ([^:/ ]+)(/[^:]+)?: ", r"\1: ", message)
        raise ConfigError(f"{message} (see {self.prog} --help)")


def _number(kind: Callable[[str], Any], test: Callable[[Any], bool], bound: str, name: str) -> Callable[[str], Any]:
    """An argparse type ``name``: ``kind(text)``, refused unless finite and ``test`` holds (``bound``)."""
    noun = "a whole number" if kind is int else "a number"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {noun}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if not test(value):
            raise argparse.ArgumentTypeError(f"must {bound}, got {value}")
        return value

    parse.__name__ = name
    return parse


#: The argparse types of counts, seeds, rates and times: ``type=positive_int`` and so on.
positive_int = _number(int, lambda v: v >= 1, "be >= 1", "positive_int")
nonneg_int = _number(int, lambda v: v >= 0, "be >= 0", "nonneg_int")
positive_float = _number(float, lambda v: v > 0, "be > 0", "positive_float")
nonneg_float = _number(float, lambda v: v >= 0, "be >= 0", "nonneg_float")
probability = _number(float, lambda v: 0 <= v <= 1, "lie in [0, 1]", "probability")


def existing_dir(text: str) -> str:
    """An argparse type: a folder that exists."""
    if not Path(text).is_dir():
        what = "is a file, not a folder" if Path(text).exists() else "no such folder"
        raise argparse.ArgumentTypeError(f"{text}: {what}")
    return text


def _writable_here(path: Path, flag: str) -> None:
    """ConfigError unless files can be created at ``path``: its nearest existing ancestor is a
    folder in which a file can be made (tried, not just asked: root passes every access test)."""
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{flag}: cannot write {path}: {ancestor} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=ancestor):
            pass
    except OSError as exc:
        raise ConfigError(f"{flag}: cannot write {path}: {ancestor} is not writable ({exc.strerror})") from None


def check_output_file(path: Optional[str | Path], flag: str) -> None:
    """ConfigError unless the file ``path`` (when given) can be written: not a folder, in a
    folder that exists or can be made, writable."""
    if not path:
        return
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag}: {p} is a folder; give a file path")
    if p.exists():
        try:
            open(p, "ab").close()
        except OSError as exc:
            raise ConfigError(f"{flag}: cannot write {p} ({exc.strerror})") from None
        return
    _writable_here(p.parent if p.parent != Path("") else Path("."), flag)


def check_output_dir(path: Optional[str | Path], flag: str) -> None:
    """ConfigError unless the folder ``path`` (when given) exists or can be made, and is writable."""
    if not path:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag}: {p} is a file; give a folder")
    _writable_here(p, flag)


def check_outputs(args: argparse.Namespace, files: tuple[str, ...] = ("json",), folders: tuple[str, ...] = ()) -> None:
    """What every verb calls first: each output path among ``args``' attributes ``files`` and
    ``folders`` can be written, or a ConfigError names the flag, the path and why not."""
    for name in files:
        check_output_file(getattr(args, name, None), "--" + name.replace("_", "-"))
    for name in folders:
        check_output_dir(getattr(args, name, None), "--" + name.replace("_", "-"))


def print_summary(summary: dict) -> None:
    """One ``key  value`` line per entry, the keys padded to one width."""
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"{k:<{width}}  {v}")


def write_json(path: Optional[str], payload: Any) -> None:
    """Write ``payload`` as indented JSON to ``path`` (creating folders), when a path is given."""
    if path:
        p = Path(path)
        text = json.dumps(payload, indent=2, sort_keys=False) + "\n"
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        except OSError as exc:
            raise HmarsError(f"cannot write {p} ({exc.strerror})") from None


class PartialJsonl:
    """Records appended, one JSON line each, to ``<path>.partial.jsonl`` as they come (so that a
    run that dies keeps what it finished); :meth:`done` removes the file once the whole result
    is written. Does nothing without a path."""

    def __init__(self, path: Optional[str]):
        self.path = Path(f"{path}.partial.jsonl") if path else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text("")

    def __call__(self, record: Any) -> None:
        if self.path is not None:
            with open(self.path, "a") as f:
                f.write(json.dumps(record) + "\n")

    def done(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)


def env_config_for_map(args: argparse.Namespace) -> ExperimentConfig:
    """The config of --config, with --map / --maps-dir applied."""
    cfg = load_config(args.config)
    if getattr(args, "map", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, source="file", name=args.map)
    if getattr(args, "maps_dir", None):
        cfg.env.map = dataclasses.replace(cfg.env.map, maps_dir=args.maps_dir)
    return cfg


def add_no_verify(p: argparse.ArgumentParser, when: str = "") -> None:
    p.add_argument("--no-verify", action="store_true",
                   help=f"{when}accept a checkpoint without a valid digest (e.g. copied without its .sha256)")


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="YAML config (default: configs/default.yaml)")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results as JSON")
    p.add_argument("--maps-dir", type=existing_dir, default=None, help="folder searched first for named maps")
