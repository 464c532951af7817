"""Dataclass configs loaded from YAML with dotted ``key=value`` overrides.

Each tool owns one dataclass tree; ``load_config`` reads the shipped defaults from
``configs/<name>.yaml``, layers a user file and ``--set`` overrides on top, and builds the
dataclasses, so a typo in a key or a value of the wrong type is caught at start-up with a
one-line error instead of deep inside a running loop.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import stat
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from configs.errors import UserError
from configs.schema import bare, explain, hints, rule_of, shown

T = TypeVar("T")

# libyaml's loader where PyYAML was built with it (its wheels are): the same data as the pure-Python
# SafeLoader, 11x faster (the four shipped files: 3.5 ms against 40 ms), which every tool pays at start.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


#: The largest settings or world file read (a shipped one is under 10 KB).
MAX_YAML_BYTES = 1 << 20
#: Values a YAML file may expand to, aliases counted each time they are used: a few aliases nested
#: can stand for billions of values (an "alias bomb"); a real settings file has a few hundred.
MAX_YAML_VALUES = 100_000
#: Characters of a parser's message kept in the one error line.
MAX_DETAIL = 160


def check_input_file(path: str | Path, what: str, max_bytes: int, fix: str = "check the path") -> Path:
    """Refuse in one line an input that is not a regular file of at most ``max_bytes`` (a FIFO
    would block the reader, a device or a huge file would never end)."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise UserError(f"{what} {path} does not exist: {fix}") from None
    except OSError as exc:
        raise UserError(f"cannot read {what} {path}: {exc.strerror}") from None
    if stat.S_ISDIR(info.st_mode):
        raise UserError(f"{what} {path} is a directory: name a file")
    if not stat.S_ISREG(info.st_mode):
        raise UserError(f"{what} {path} is not a regular file (a FIFO, socket or device): name a file")
    if info.st_size > max_bytes:
        raise UserError(f"{what} {path} is {info.st_size:,} bytes, more than the {max_bytes:,} it may be: is it the right file?")
    return path


def read_text(path: str | Path, what: str, max_bytes: int, fix: str = "check the path") -> str:
    """A small UTF-8 text input (``check_input_file``), refused in one line unless it decodes."""
    path = check_input_file(path, what, max_bytes, fix)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{what} {path} is not UTF-8 text (byte {exc.start} is 0x{data[exc.start]:02x}): "
                        "is it a binary file?") from None


def _count_values(data: Any, limit: int) -> int:
    """Values in ``data`` with shared (aliased) parts counted at each use; stops past ``limit``."""
    count, stack = 0, [data]
    while stack and count <= limit:
        item = stack.pop()
        count += 1
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, (list, tuple)):
            stack.extend(item)
    return count


def parse_yaml(text: str, source: str, what: str = "config file") -> Any:
    """YAML text to data, with a one-line error for a syntax error or an alias bomb."""
    try:
        data = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as exc:
        first_line = str(exc).splitlines()[0] if str(exc) else "syntax error"
        raise UserError(f"{what} {source} is not valid YAML ({first_line[:MAX_DETAIL]}): fix its syntax") from None
    except RecursionError:
        raise UserError(f"{what} {source} nests deeper than YAML can be read here: flatten it") from None
    if _count_values(data, MAX_YAML_VALUES) > MAX_YAML_VALUES:
        raise UserError(f"{what} {source} expands to more than {MAX_YAML_VALUES:,} values (aliases counted at each "
                        "use): a settings file needs a few hundred")
    return data


def read_yaml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """Read a YAML mapping, raising ``UserError`` for a missing, unreadable, oversized, binary or
    non-mapping file, a FIFO or device, and an alias bomb."""
    path = Path(path)
    data = parse_yaml(read_text(path, what, MAX_YAML_BYTES), str(path), what)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{what} {path} must hold a mapping of keys to values, not {type(data).__name__}")
    if any(not isinstance(key, str) for key in data):
        raise UserError(f"{what} {path} has a key that is not text ({next(k for k in data if not isinstance(k, str))!r})")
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
        if isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
            value = float(value)
        if _count_values(value, MAX_YAML_VALUES) > MAX_YAML_VALUES:
            raise UserError(f"override {key.strip()} expands to more than {MAX_YAML_VALUES:,} values: give a plain value")
        parts = key.strip().split(".")
        nested: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            nested = {part: nested}
        out = merge(out, nested)
    return out


#: The largest integer and the longest text a setting may hold.
MAX_INT = 2**63 - 1
MAX_TEXT = 4096
#: A number YAML 1.1 reads as text (``1e-5``: no dot), which --set reads as the number it means.
_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Check ``value`` against the annotation ``tp`` (its type, then its rule where it is
    ``Annotated``: configs/schema.py) and convert lists to tuples where declared."""
    rule = rule_of(tp)
    value = _coerce_type(value, bare(tp), where)
    problem = rule.problem(value) if rule is not None else None
    if problem:
        raise UserError(explain(where, rule, problem))
    return value


def _coerce_type(value: Any, tp: Any, where: str) -> Any:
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
        raise UserError(errors[0] if errors else f"{where}: invalid value {shown(value)}")
    if typing.get_origin(tp) is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise UserError(f"{where} must be one of {', '.join(map(repr, allowed))}, not {shown(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise UserError(f"{where} must be a mapping of keys to values, not {shown(value)}")
        return build_dataclass(tp, value, where)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise UserError(f"{where} must be a list, not {shown(value)}")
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
            raise UserError(f"{where} must be a mapping, not {shown(value)}")
        args = typing.get_args(tp)
        if len(args) == 2:
            return {_coerce(k, args[0], f"{where} key"): _coerce(v, args[1], f"{where}.{k}") for k, v in value.items()}
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"{where} must be true or false, not {shown(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"{where} must be a number, not {shown(value)}")
        if isinstance(value, int) and abs(value) > MAX_INT:
            raise UserError(f"{where} must be a number of at most {MAX_INT:.0e}, not one of {len(str(abs(value)))} digits")
        if not math.isfinite(value):
            # nan and inf pass every range check (``age > nan`` is never true): refused outright.
            raise UserError(f"{where} must be a finite number, not {value!r}: nan and inf would turn its checks off")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"{where} must be an integer, not {shown(value)}")
        if abs(value) > MAX_INT:
            raise UserError(f"{where} must be an integer of at most 2**63 - 1, not one of {len(str(abs(value)))} digits")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"{where} must be a string, not {shown(value)}")
        if len(value) > MAX_TEXT:
            raise UserError(f"{where} is {len(value):,} characters, more than the {MAX_TEXT:,} a setting may be")
        return value
    if not isinstance(value, tp):
        raise UserError(f"{where} must be of type {_type_name(tp)}, not {shown(value)}")
    return value


def build_dataclass(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build ``cls`` from a mapping, rejecting unknown keys and values of the wrong type."""
    types = hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown and getattr(cls, "UNKNOWN_KEYS", "refuse") == "ignore":  # a file format's optional parts
        data, unknown = {k: v for k, v in data.items() if k in fields}, []
    if unknown:
        prefix = f"{where}." if where else ""
        raise UserError(
            f"unknown config key {prefix}{unknown[0]!s}: valid keys here are {', '.join(sorted(fields))}"
        )
    kwargs = {}
    required = [f.name for f in fields.values() if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    absent = [name for name in required if name not in data]
    if absent:
        prefix = f"{where}." if where else ""
        raise UserError(f"{prefix}{absent[0]} is missing: it has no default")
    for name, value in data.items():
        key = f"{where}.{name}" if where else name
        kwargs[name] = _coerce(value, types[name], key)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        # The rules' messages (configs/schema.py) and the classes' own checks name their keys.
        named = not where or str(exc).startswith(where.split(".")[-1] + ".")
        raise UserError(str(exc) if named else f"invalid config{' ' + where if where else ''}: {exc}") from None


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


def parse_triple(text: str, what: str, form: str) -> tuple[float, float, float]:
    """Three finite numbers separated by commas (``--start-pose x,y,yaw``, ``--start R,A,O``)."""
    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{what} {text[:60]!r} is not {form}") from None
    if not all(math.isfinite(v) for v in (a, b, c)):
        raise UserError(f"{what} {text[:60]!r} has a value that is not a finite number: give {form}")
    return a, b, c


def int_in(low: int, high: int):
    """An argparse ``type`` for a count or seed flag: an integer in [low, high], or argparse's one
    error line (exit 2) naming the flag and the range."""
    import argparse

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside [{low:,}, {high:,}]")
        return value

    parse.__name__ = "integer"
    return parse


def check_output_dir(path: str | Path, flag: str) -> Path:
    """Refuse, before any work, an output directory that cannot be made: a file in its place or on
    its way, or a parent that is not writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{flag} {path} is a file: name a directory (it will hold the outputs)")
    ancestor = path
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UserError(f"{flag} {path}: {ancestor} is a file, so the directory cannot be made")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: {ancestor} is not writable here")
    return path


def check_output_file(path: str | Path, flag: str, make_parents: bool = False) -> Path:
    """Refuse, before any work, an output file that cannot be written: a directory in its place, an
    existing file that is read-only, or a directory for it that is missing (``make_parents``: that
    cannot be made)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UserError(f"{flag} {path} is a directory: name a file")
    if make_parents:
        check_output_dir(parent, flag)  # the first directory that exists on the way must be writable
    elif not parent.is_dir():
        raise UserError(f"{flag} {path}: the directory {parent} does not exist: create it or pick another path")
    elif not os.access(parent, os.W_OK):
        raise UserError(f"{flag} {path} cannot be written here: pick a writable path")
    if path.exists() and not os.access(path, os.W_OK):
        raise UserError(f"{flag} {path} cannot be written here: pick a writable path")
    return path
