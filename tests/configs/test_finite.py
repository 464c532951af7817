"""nan and inf pass every range check (``age > nan`` is never true): every float setting refuses them."""

import dataclasses
import re
import typing

import pytest

from configs.errors import UserError
from configs.loader import apply_overrides, build_dataclass
from tests.configs.test_defaults import TOOLS, shipped


def float_keys(cls, prefix=""):
    """(key, items): each float setting, with the length of its list (0 for a single number)."""
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        tp, args = hints[field.name], typing.get_args(hints[field.name])
        if type(None) in args and len(args) == 2:  # optional: its value, when one is given
            tp = next(a for a in args if a is not type(None))
            args = typing.get_args(tp)
        if dataclasses.is_dataclass(tp):
            yield from float_keys(tp, f"{prefix}{field.name}.")
        elif tp is float or (float in args and typing.get_origin(tp) is not tuple):
            yield f"{prefix}{field.name}", 0
        elif typing.get_origin(tp) is tuple and float in args:
            yield f"{prefix}{field.name}", 1 if args[-1] is Ellipsis else len(args)


CASES = [(cls, names, key, items) for cls, names in TOOLS for key, items in float_keys(cls)]


def test_every_tool_has_float_settings_to_check():
    assert {case[0] for case in CASES} == {cls for cls, _ in TOOLS}
    assert {"safety.max_frame_age_s", "mock.start_pose", "mock.start.heading_deg"} <= {case[2] for case in CASES}


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf"])
@pytest.mark.parametrize("cls, names, key, items", CASES, ids=[f"{c[0].__name__}:{c[2]}" for c in CASES])
def test_a_non_finite_value_is_refused_naming_the_setting(cls, names, key, items, value):
    given = value if not items else "[" + ", ".join([value] * items) + "]"
    data = apply_overrides(shipped(names), [f"{key}={given}"])
    named = re.escape(key + ("[0]" if items else ""))
    with pytest.raises(UserError, match=rf"{named} must be a finite number"):
        build_dataclass(cls, data)
