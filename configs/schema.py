"""What a setting means beyond its type, declared once on the dataclass field.

A field's annotation carries its rule: ``ttl_s: Annotated[float, In(gt=0, le=5, unit="s")] = 0.6``.
From that one declaration come the loader's check and its error line (``configs/loader.py``), the
same check when code builds the dataclass (``@checked``), the settings table of docs/settings.md
(``python -m bench.settings_doc``) and the generated tests' valid and invalid values
(tests/configs/test_schema.py). Checks that tie two fields together stay in the class's own
``__post_init__``, which runs after the rules.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import typing
from dataclasses import dataclass
from typing import Any

#: Characters a Zenoh key expression may use as wildcards or that are reserved: never in a key the
#: runtime publishes on, or one command would reach every robot the pattern matches.
KEY_RESERVED = re.compile(r"[*$?#\s]")


@dataclass(frozen=True)
class In:
    """A setting's range (inclusive ``ge``/``le``, exclusive ``gt``/``lt``), choices, unit and meaning.

    ``each``: the range applies to every item of a tuple. ``key``: a concrete Zenoh key
    expression (no wildcards, no empty chunks). ``nonempty``: a string, tuple or mapping that must
    hold something. ``hex_digits``: a digest of that many lowercase hex digits. ``zero``: what 0
    means where it is a switch ("off", "one per core"). ``why``: the reason, said in the error line.
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple = ()
    unit: str = ""
    each: bool = False
    key: bool = False
    nonempty: bool = False
    zero: str = ""
    why: str = ""
    hex_digits: int = 0

    def problem(self, value: Any) -> str | None:
        """What is wrong with ``value`` (already of the field's type), or None."""
        if self.nonempty and isinstance(value, (str, tuple, list, dict)) and len(value) == 0:
            return "must not be empty"
        if self.choices and value not in self.choices:
            return f"must be one of {', '.join(map(str, self.choices))}, not {shown(value)}"
        if self.hex_digits and not (isinstance(value, str) and re.fullmatch(f"[0-9a-f]{{{self.hex_digits}}}", value)):
            return f"must be {self.hex_digits} lowercase hex digits, not {shown(value)}"
        if self.key and isinstance(value, str):
            if not value or any(chunk == "" for chunk in value.split("/")):
                return f"must be a key expression of non-empty chunks (a/b/c), not {shown(value)}"
            if KEY_RESERVED.search(value):
                return (f"must be a concrete key (no *, **, $*, ?, # or spaces), not {shown(value)}: "
                        "commands would go to every robot it matches")
        items = value if self.each and isinstance(value, (tuple, list)) else (value,)
        for item in items:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                continue
            if not self._inside(item):
                return f"must be {self.range_text()}, not {item!r}"
        return None

    def _inside(self, x: float) -> bool:
        return not ((self.ge is not None and x < self.ge) or (self.gt is not None and x <= self.gt)
                    or (self.le is not None and x > self.le) or (self.lt is not None and x >= self.lt))

    def range_text(self) -> str:
        low = f"[{_num(self.ge)}" if self.ge is not None else f"({_num(self.gt)}" if self.gt is not None else None
        high = f"{_num(self.le)}]" if self.le is not None else f"{_num(self.lt)})" if self.lt is not None else None
        unit = f" {self.unit}" if self.unit else ""
        if low and high:
            return f"in {low}, {high}{unit}"
        if low:
            return f">= {_num(self.ge)}{unit}" if self.ge is not None else f"> {_num(self.gt)}{unit}"
        if high:
            return f"<= {_num(self.le)}{unit}" if self.le is not None else f"< {_num(self.lt)}{unit}"
        return "any value"

    def describe(self) -> str:
        """The rule in words, for the docs table."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(f"`{c}`" for c in self.choices))
        if any(v is not None for v in (self.ge, self.gt, self.le, self.lt)):
            parts.append(("each " if self.each else "") + self.range_text())
        if self.key:
            parts.append("a concrete key expression")
        if self.nonempty:
            parts.append("not empty")
        if self.hex_digits:
            parts.append(f"{self.hex_digits} hex digits")
        if self.zero:
            parts.append(f"0 = {self.zero}")
        if self.why:
            parts.append(f"({self.why})")
        return "; ".join(parts)


def shown(value: Any) -> str:
    """A value as an error line shows it: its repr, cut short."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _num(x: float) -> str:
    """1e7 as 10,000,000 and 0.001 as 0.001: a range readable in an error line."""
    return f"{int(x):,}" if float(x).is_integer() and abs(x) >= 1000 else f"{x:g}"


def rule_of(tp: Any) -> In | None:
    """The ``In`` of an ``Annotated[...]`` annotation, or None."""
    if typing.get_origin(tp) is typing.Annotated:
        return next((m for m in tp.__metadata__ if isinstance(m, In)), None)
    return None


def bare(tp: Any) -> Any:
    """The type under an ``Annotated[...]``."""
    return typing.get_args(tp)[0] if typing.get_origin(tp) is typing.Annotated else tp


@functools.lru_cache(maxsize=None)
def hints(cls: type) -> dict[str, Any]:
    """A class's resolved annotations, rules kept (cached: every build of a checked dataclass asks)."""
    return typing.get_type_hints(cls, include_extras=True)


def explain(where: str, rule: In, problem: str) -> str:
    """One line: the key, what is wrong, and why the rule exists where it says."""
    return f"{where} {problem}" + (f": {rule.why}" if rule.why else "")


def checked(section: str):
    """Class decorator: check every field's rule when the dataclass is built, before its own
    ``__post_init__`` (so that a config made in code holds the same rules as one read from YAML)."""

    def wrap(cls):
        own = cls.__dict__.get("__post_init__")

        def __post_init__(self) -> None:
            types = hints(type(self))
            for f in dataclasses.fields(self):
                rule = rule_of(types.get(f.name))
                if rule is not None:
                    problem = rule.problem(getattr(self, f.name))
                    if problem:
                        raise ValueError(explain(f"{section}.{f.name}", rule, problem))
            if own is not None:
                own(self)

        cls.__post_init__ = __post_init__
        cls.SECTION = section
        return cls

    return wrap


# -- the docs table -------------------------------------------------------------------------------

def _type_text(tp: Any) -> str:
    tp = bare(tp)
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "choice"
    if origin in (tuple, list):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_text(args[0])}"
        return "(" + ", ".join(_type_text(a) for a in args) + ")"
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " or ".join(_type_text(a) for a in typing.get_args(tp) if a is not type(None)) + " or null"
    return {float: "number", int: "integer", bool: "true/false", str: "text"}.get(tp, getattr(tp, "__name__", str(tp)))


def _default_text(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_default_text(v) for v in value) + "]"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"' if value == "" else value
    return f"{value:g}" if isinstance(value, float) else str(value)


@dataclass(frozen=True)
class Leaf:
    """One setting of a tree: its dotted key, its type (bare), its rule (or None) and its default."""

    key: str
    type: Any
    rule: In | None
    default: Any


def leaves(cls: type, prefix: str = "") -> list[Leaf]:
    """Every leaf setting of ``cls``, sections in order."""
    out = []
    types = hints(cls)
    defaults = cls()
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = types[f.name]
        if dataclasses.is_dataclass(bare(tp)):
            out += leaves(bare(tp), f"{prefix}{f.name}.")
        else:
            out.append(Leaf(f"{prefix}{f.name}", bare(tp), rule_of(tp), getattr(defaults, f.name)))
    return out


def rows(cls: type) -> list[tuple[str, str, str, str]]:
    """(key, type, default, rule) for every leaf setting of ``cls``: the docs table."""
    out = []
    for leaf in leaves(cls):
        text = leaf.rule.describe() if leaf.rule else ""
        if leaf.type is float:
            text = (text + "; " if text else "") + "finite"
        out.append((leaf.key, _type_text(leaf.type), _default_text(leaf.default), text))
    return out


def markdown(trees: list[tuple[str, type]]) -> str:
    lines = ["# Settings", "",
             "Generated from the dataclasses' rules by `python -m bench.settings_doc --out docs/settings.md`; "
             "tests/configs/test_schema.py fails when this page is not what they declare. Every key can "
             "be set in a `--config FILE` or with `--set section.key=value`; a key that is not here, a "
             "value of another type, a number that is not finite or outside its range is refused "
             "before anything runs, in one line naming the key (exit 2).", ""]
    for title, cls in trees:
        lines += [f"## {title}", "", "| key | type | default | allowed |", "|---|---|---|---|"]
        lines += [f"| `{k}` | {t} | `{d}` | {r} |" for k, t, d, r in rows(cls)]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"
