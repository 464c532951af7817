"""Dataclass configs loaded from YAML with dotted ``key=value`` overrides.

Each tool owns one dataclass tree; ``load_config`` reads the shipped defaults from
``configs/<name>.yaml``, layers a user file and ``--set`` overrides on top, and builds the
dataclasses, so a typo in a key or a value of the wrong type is caught at start-up with a
one-line error instead of deep inside a running loop.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from configs.errors import UserError

T = TypeVar("T")

# libyaml's loader where PyYAML was built with it (its wheels are): the same data as the pure-Python
# SafeLoader, 11x faster (the four shipped files: 3.5 ms against 40 ms), which every tool pays at start.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping, raising ``UserError`` for a missing, unreadable or non-mapping file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"config file {path} does not exist: check the path") from None
    except OSError as exc:
        raise UserError(f"cannot read config file {path}: {exc.strerror}") from None
    try:
        data = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as exc:
        first_line = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise UserError(f"config file {path} is not valid YAML ({first_line}): fix its syntax") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"config file {path} must hold a mapping of keys to values, not {type(data).__name__}")
    return data


def merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """Recursively merge ``update`` into a copy of ``base``."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``a.b.c=value`` strings; values are parsed as YAML scalars (``3``, ``0.5``, ``true``)."""
    out = dict(data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"override {item!r} is not of the form key=value (e.g. --set loop.rate_hz=5)")
        try:
            value = yaml.load(raw, Loader=_LOADER) if raw.strip() else None
        except yaml.YAMLError:
            value = raw
        parts = key.strip().split(".")
        nested: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            nested = {part: nested}
        out = merge(out, nested)
    return out


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert lists to tuples where declared."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(value, option, where)
            except UserError as exc:
                errors.append(str(exc))
        raise UserError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if typing.get_origin(tp) is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise UserError(f"{where} must be one of {', '.join(map(repr, allowed))}, not {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping of keys to values, not {value!r}")
        return build_dataclass(tp, value, where)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where} must be a list, not {value!r}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise UserError(f"{where} must have {len(args)} items, not {len(value)}")
            items = [_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_tp = args[0] if args else Any
            items = [_coerce(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping, not {value!r}")
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where} must be true or false, not {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where} must be a number, not {value!r}")
        if not math.isfinite(value):
            # nan and inf pass every range check (``age > nan`` is never true): refused outright.
            raise UserError(f"{where} must be a finite number, not {value!r}: nan and inf would turn its checks off")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where} must be an integer, not {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"{where} must be a string, not {value!r}")
        return value
    if not isinstance(value, tp):
        raise UserError(f"{where} must be of type {_type_name(tp)}, not {value!r}")
    return value


def build_dataclass(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build ``cls`` from a mapping, rejecting unknown keys and values of the wrong type."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        prefix = f"{where}." if where else ""
        raise UserError(
            f"unknown config key {prefix}{unknown[0]!s}: valid keys here are {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in data.items():
        key = f"{where}.{name}" if where else name
        kwargs[name] = _coerce(value, hints[name], key)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise UserError(f"invalid config{' ' + where if where else ''}: {exc}") from None


def load_config(
    cls: type[T],
    defaults: str | Path | Sequence[str | Path],
    user_file: str | Path | None = None,
    overrides: list[str] | None = None,
) -> T:
    """Defaults file(s), then an optional user file, then ``key=value`` overrides, into ``cls``.

    Several defaults files are merged in order: ``lm-eval`` reads ``runtime.yaml`` (the loop it
    runs) and ``sim.yaml`` (the expert and the scoring) into one tree.
    """
    paths = [defaults] if isinstance(defaults, (str, Path)) else list(defaults)
    data: dict[str, Any] = {}
    for path in paths:
        data = merge(data, read_yaml(path))
    if user_file is not None:
        data = merge(data, read_yaml(user_file))
    data = apply_overrides(data, overrides or [])
    return build_dataclass(cls, data)


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain dicts and lists (tuples become lists), for JSON and YAML; fields
    that are not constructor arguments (caches, derived state) are left out."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def parse_image_size(text: str, flag: str = "--image-size") -> tuple[int, int]:
    """``224``, ``224x224`` or ``480x640`` (height x width), as every tool's ``--image-size`` takes it."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:[x,]\s*(\d+))?\s*", text)
    if not match:
        raise UserError(f"{flag} {text!r} is not HEIGHTxWIDTH (e.g. 224x224 or 480x640)")
    height = int(match.group(1))
    width = int(match.group(2)) if match.group(2) else height
    return height, width
