"""Typed, validated configuration.

Configs are plain dataclasses; every field has a default and a docstring given with
:func:`fld`. :func:`from_dict` builds one from nested dicts (YAML), refusing unknown keys and
wrong types with an error naming the dotted field path and the value; :func:`to_dict`
goes back, so YAML round-trips. Each dataclass may define ``validate()``, called after
construction, that raises :class:`~hmars_rl.errors.ConfigError` naming the values that
conflict.

Every number is checked once, here, whatever config it belongs to: a float must be finite
and at most :data:`FLOAT_LIMIT` in magnitude (a larger weight or scale is a typo, and times the
steps of an episode it overflows), an integer must fit in 64 bits, a seed (a field ``seed`` or
``*_seed``) must be >= 0. A YAML file must be UTF-8
text whose top level is a mapping without repeated keys.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin

import yaml

from hmars_rl.errors import ConfigError

T = TypeVar("T")

#: The largest magnitude of a config float: 1e9 (a weight, rate or scale beyond it is a typo;
#: 1e9 times any step count still fits a float32 return).
FLOAT_LIMIT = 1e9
#: The largest magnitude of a config integer: what a torch/numpy int64 holds.
INT_LIMIT = 2**63 - 1


def fld(default: Any, doc: str) -> Any:
    """A dataclass field with a default and a one-line docstring. A mutable default is deep-copied
    for every instance: a shallow copy would share its nested sections, so setting
    ``exp.train.collector.backend`` on one config would change every later default."""
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        return dataclasses.field(default_factory=lambda d=default: copy.deepcopy(d), metadata={"doc": doc})
    return dataclasses.field(default=default, metadata={"doc": doc})


def field_docs(cls: type) -> dict[str, str]:
    """The docstring of every field of a config dataclass, by name."""
    return {f.name: f.metadata.get("doc", "") for f in dataclasses.fields(cls)}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(tp: Any, value: Any, path: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert (nested dataclasses, tuples)."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, path)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{path}: expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        if value not in get_args(tp):
            choices = ", ".join(repr(a) for a in get_args(tp))
            raise ConfigError(f"{path}: expected one of {choices}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, path)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{path}: expected {len(args)} items, got {value!r}")
            return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        item = args[0] if args else Any
        items = [_convert(item, v, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {_short(value)}")
        check(abs(value) <= INT_LIMIT, f"{path}: {value} does not fit in 64 bits")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {_short(value)}" + _as_text_hint(value))
        check_finite(value, path)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} at {path}")  # a bug, not a user error


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a whole file may land in a message)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _as_text_hint(value: Any) -> str:
    """Why a number-looking string is one: YAML 1.1 reads ``1e-5`` and ``1.0e5`` as text."""
    try:
        float(value)
    except (TypeError, ValueError):
        return ""
    return " (a string: YAML reads an exponent as text unless the number has a dot and the exponent a sign, e.g. 1.0e+5)"


def check_finite(value: float, path: str) -> None:
    """ConfigError unless ``value`` is finite and at most :data:`FLOAT_LIMIT` in magnitude."""
    check(math.isfinite(value), f"{path}: must be a finite number, got {value!r}")
    check(abs(value) <= FLOAT_LIMIT, f"{path}: {value!r} is out of range (the limit is {FLOAT_LIMIT:g} in magnitude)")


def _field_default(f: dataclasses.Field) -> Any:
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f.default_factory()  # type: ignore[misc]
    return None if f.default is dataclasses.MISSING else f.default


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for k, v in override.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def from_dict(cls: type[T], data: dict[str, Any] | None, path: str = "") -> T:
    """Build the dataclass ``cls`` from ``data``; unknown keys and wrong types raise ConfigError."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a mapping of {cls.__name__} fields, got {_short(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{_join(path, unknown[0])}: unknown key (known keys: {', '.join(sorted(names))})"
        )
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        default = _field_default(fields[k])
        if dataclasses.is_dataclass(default) and isinstance(v, dict):
            # A partial section overrides the field's own default, not the bare class defaults.
            v = _merge(to_dict(default), v)
        kwargs[k] = _convert(hints[k], v, _join(path, k))
        if (k == "seed" or k.endswith("_seed")) and isinstance(kwargs[k], int):
            check(kwargs[k] >= 0, f"{_join(path, k)}: a seed must be >= 0, got {kwargs[k]}")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as exc:  # validate() names fields relative to its own class
            raise ConfigError(_join(path, str(exc))) from None
    return obj


def to_dict(obj: Any) -> Any:
    """A config dataclass as nested plain dicts/lists, ready for YAML or JSON."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def finite_json(obj):
    """``obj`` with every NaN or infinite float replaced by None (strict JSON), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def load_yaml(cls: type[T], path: str | Path) -> T:
    """Read a YAML file into the config dataclass ``cls`` (errors name the file)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a config file")
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a YAML text file (byte {exc.object[exc.start]:#04x} at offset "
                          f"{exc.start} is not UTF-8)") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    try:
        return from_dict(cls, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _node_text(node: yaml.Node) -> str:
    """A YAML value as the message names it: the text and its line."""
    text = repr(node.value) if isinstance(node, yaml.ScalarNode) else f"a {node.id}"
    return f"{text} (line {node.start_mark.line + 1})"


class _UniqueKeyLoader(yaml.SafeLoader):
    """The safe loader, refusing a key given twice in one mapping (YAML would keep the last)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, value_node in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                repeated = key in seen
            except TypeError:  # an unhashable key: the base loader says so
                break
            if repeated:
                raise ConfigError(f"key {key!r} given twice: {_node_text(seen[key])} and {_node_text(value_node)}")
            seen[key] = value_node
        return super().construct_mapping(node, deep=deep)


def dump_yaml(obj: Any, path: str | Path | None = None) -> str:
    """The config as YAML text; written to ``path`` when given."""
    text = yaml.safe_dump(to_dict(obj), sort_keys=False)
    if path is not None:
        Path(path).write_text(text)
    return text


def check_at_least(obj: Any, minimum: float, *names: str) -> None:
    """ConfigError naming the first of ``obj``'s fields ``names`` below ``minimum``."""
    for name in names:
        value = getattr(obj, name)
        check(value >= minimum, f"{name}: must be >= {minimum}, got {value}")


def check(condition: bool, message: str) -> None:
    """Raise ConfigError(message) unless ``condition``: the one-liner of every ``validate``.

    Messages start with the field name relative to the validated class; :func:`from_dict`
    prefixes the path of the enclosing configs.
    """
    if not condition:
        raise ConfigError(message)


def check_probability(value: float, path: str) -> None:
    check(0.0 <= value <= 1.0, f"{path}: must lie in [0, 1], got {value!r}")
