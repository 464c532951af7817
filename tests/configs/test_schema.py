"""Every setting checked by its declared rule: valid values generated from the rules load, mutated
ones (wrong type, out of range, not finite, huge, nested, a wildcard key) are refused in one line
naming the key, and docs/settings.md is what the rules say.

Hypothesis runs derandomized (a fixed seed) with no example database; the fast tier draws a few
hundred cases, the slow tier (``test_every_tool_refuses_*``) a few thousand within its budget.
"""

from __future__ import annotations

import math
import typing
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.settings_doc import trees
from configs.errors import UserError
from configs.loader import build_dataclass
from configs.schema import In, Leaf, leaves, markdown

pytestmark = pytest.mark.usefixtures("ieee_floats")  # hypothesis needs IEEE floats (tests/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
TREES = {cls.__name__: cls for _, cls in trees()}
LEAVES = [(name, leaf) for name, cls in TREES.items() for leaf in leaves(cls)]
#: Keys that another key must accompany (a cross-field check of the class): alone, a valid value
#: of theirs may still be refused, and must then be refused in one line.
NEEDS_ANOTHER = {"zenoh.access_control", "zenoh.tls_mutual", "zenoh.listen", "zenoh.connect"}
FAST = settings(derandomize=True, database=None, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def nested(key: str, value) -> dict:
    out = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def bounds(rule: In | None, integer: bool) -> tuple[float, float, bool, bool]:
    """(low, high, low excluded, high excluded) of a rule; an unbounded side at +-1e6."""
    ge, gt, le, lt = (getattr(rule, k, None) for k in ("ge", "gt", "le", "lt"))
    if integer:
        low = ge if ge is not None else math.floor(gt) + 1 if gt is not None else -10**6
        high = le if le is not None else math.ceil(lt) - 1 if lt is not None else 10**6
        return int(low), int(high), False, False
    low = ge if ge is not None else gt if gt is not None else -1e6
    high = le if le is not None else lt if lt is not None else 1e6
    return low, high, gt is not None, lt is not None


def non_null(leaf: Leaf) -> Leaf:
    """An optional setting's leaf as its other type (a tuple's default stands for its length)."""
    inner = next(a for a in typing.get_args(leaf.type) if a is not type(None))
    example = (0,) * len(typing.get_args(inner)) if typing.get_origin(inner) is tuple else None
    return Leaf(leaf.key, inner, leaf.rule, example)


def valid(leaf: Leaf):
    """Values the rule allows."""
    tp, rule = leaf.type, leaf.rule
    if rule and rule.choices:
        return st.sampled_from(rule.choices)
    if tp is bool:
        return st.booleans()
    if tp in (int, float):
        low, high, open_low, open_high = bounds(rule, tp is int)
        if tp is int:
            return st.integers(low, high)
        return st.floats(low, high, exclude_min=open_low, exclude_max=open_high, allow_nan=False, allow_infinity=False)
    if tp is str:
        if rule and rule.key:
            return st.lists(st.from_regex(r"[a-z0-9_-]{1,8}", fullmatch=True), min_size=1, max_size=4).map("/".join)
        return st.text(st.characters(codec="utf-8", exclude_categories=["Cs", "Cc"]), min_size=1 if rule and rule.nonempty else 0, max_size=30)
    if type(None) in typing.get_args(tp):  # optional: null, or a value of the other type
        return st.one_of(st.none(), valid(non_null(leaf)))
    if isinstance(leaf.default, tuple):
        args = getattr(tp, "__args__", ())
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(st.text("abcXYZ", min_size=1, max_size=12), min_size=1, max_size=4)
        item = Leaf(leaf.key, args[0], In(ge=rule.ge, le=rule.le, gt=rule.gt, lt=rule.lt) if rule else None, 0)
        return st.lists(valid(item), min_size=len(args), max_size=len(args))
    raise AssertionError(f"no strategy for {leaf.key}: {tp}")


def invalid(leaf: Leaf):
    """Values that must be refused: of another type, out of range, not finite, huge, nested."""
    if type(None) in typing.get_args(leaf.type):  # optional: what the other type refuses, null aside
        return invalid(non_null(leaf)).filter(lambda value: value is not None)
    tp, rule = leaf.type, leaf.rule
    wrong_kind = st.sampled_from([[1, 2], {"a": 1}, {"deep": [[[1]]]}, None] + (["text", "1,5"] if tp is not str else [3, 2.5, True]))
    options = [wrong_kind]
    if tp in (int, float) and not (rule and rule.choices):
        low, high, open_low, open_high = bounds(rule, tp is int)
        options.append(st.sampled_from([10**400, -10**400]))
        if tp is float:
            options.append(st.sampled_from([math.nan, math.inf, -math.inf]))
        if rule and (rule.ge is not None or rule.gt is not None):
            below = st.floats(min(-1e9, 2 * low), low, exclude_max=not open_low, allow_nan=False) if tp is float else st.integers(min(-10**9, 2 * low), low - 1)
            options.append(below)
        if rule and (rule.le is not None or rule.lt is not None):
            above = st.floats(high, max(1e9, 2 * high), exclude_min=not open_high, allow_nan=False) if tp is float else st.integers(high + 1, max(10**9, 2 * high))
            options.append(above)
        if tp is int:
            options.append(st.just(True))
            options.append(st.floats(-100, 100).filter(lambda v: not float(v).is_integer()))
    if tp is str:
        options.append(st.just("x" * 5000))
        if rule and rule.choices:
            options.append(st.text(min_size=1, max_size=10).filter(lambda v: v not in rule.choices))
        if rule and rule.key:
            options.append(st.sampled_from(["a/**", "a/*", "**", "a//b", "/a", "a/", "", "a/$*b", "a b", "a/?", "a#"]))
        if rule and rule.nonempty:
            options.append(st.just(""))
    if tp is bool:
        options.append(st.sampled_from(["yes please", 0, 1]))
    if isinstance(leaf.default, tuple):
        if rule and rule.nonempty:
            options.append(st.just([]))
        args = getattr(tp, "__args__", ())
        if len(args) and args[-1] is not Ellipsis:
            options.append(st.just([1] * (len(args) + 1)))
            if rule and rule.ge is not None:
                options.append(st.just([int(rule.ge) - 1] * len(args)))
    return st.one_of(options)


def refusal(cls, key: str, value) -> str:
    with pytest.raises(UserError) as refused:
        build_dataclass(cls, nested(key, value))
    return str(refused.value)


def test_the_settings_page_is_what_the_rules_declare():
    page = (ROOT / "docs" / "settings.md").read_text()
    assert page == markdown(trees()), "run: python -m bench.settings_doc --out docs/settings.md --safety docs/safety.md"


def test_the_safety_pages_table_of_input_kinds_is_what_the_schemas_declare():
    from bench.settings_doc import with_input_kinds

    page = (ROOT / "docs" / "safety.md").read_text()
    assert page == with_input_kinds(page), "run: python -m bench.settings_doc --out docs/settings.md --safety docs/safety.md"


def test_every_default_holds_its_rule():
    for name, leaf in LEAVES:
        assert leaf.rule is None or leaf.rule.problem(leaf.default) is None, (name, leaf.key)


def test_what_keeps_the_robot_safe_is_declared():
    rules = {leaf.key: leaf.rule for name, leaf in LEAVES if name == "SimConfig"}
    assert rules["zenoh.stop_ttl_s"].gt == 0 and rules["action.ttl_s"].gt == 0
    assert rules["zenoh.robot"].key and rules["loop.rate_hz"].gt == 0 and rules["mock.rate_hz"].gt == 0
    assert rules["inference.warmup_runs"].le is not None and rules["loop.max_steps"].le is not None
    assert rules["eval.success_radius_m"].gt == 0 and rules["safety.max_consecutive_misses"].ge == 1


@pytest.mark.parametrize("name, leaf", LEAVES, ids=[f"{n}:{leaf.key}" for n, leaf in LEAVES])
def test_a_valid_value_loads_and_an_invalid_one_is_one_line_naming_its_key(name, leaf):
    cls = TREES[name]

    @settings(FAST, max_examples=6)
    @given(st.data())
    def check(data):
        good = data.draw(valid(leaf), label="valid")
        try:
            built = build_dataclass(cls, nested(leaf.key, good))
        except UserError as exc:
            assert leaf.key in NEEDS_ANOTHER and "\n" not in str(exc), (leaf.key, good, exc)
        else:
            value = built
            for part in leaf.key.split("."):
                value = getattr(value, part)
            assert value == (tuple(good) if isinstance(good, list) else good)
        bad = data.draw(invalid(leaf), label="invalid")
        line = refusal(cls, leaf.key, bad)
        assert leaf.key in line and "\n" not in line and len(line) <= 300, line

    check()


@pytest.mark.parametrize("name", sorted(TREES))
def test_unknown_keys_and_sections_that_are_not_mappings_are_refused(name):
    cls = TREES[name]
    assert "unknown config key" in refusal(cls, "no_such_key", 1)
    sections = sorted({leaf.key.split(".")[0] for n, leaf in LEAVES if n == name and "." in leaf.key})
    for section in sections:
        assert f"{section} must be a mapping" in refusal(cls, section, 3)
        assert f"unknown config key {section}.typo" in refusal(cls, f"{section}.typo", 3)


def test_a_number_written_with_an_exponent_is_a_number_on_the_command_line(tmp_path):
    from configs import default_config_path
    from configs.loader import load_config
    from export.settings import ExportConfig

    config = load_config(ExportConfig, default_config_path("export"), None, ["parity.max_abs_logit_diff=1e-5"])
    assert config.parity.max_abs_logit_diff == 1e-5


# -- the tools: a bad setting never reaches the robot ---------------------------------------------

ROBOT_TOOLS = [("lm-run", "runtime.cli", ["--mock", "-q"]), ("lm-eval", "sim.eval_cli", ["--world", "map2", "--expert"]),
               ("lm-collect", "sim.collect", ["--world", "map1", "--episodes", "1"])]
SAFETY_KEYS = [leaf for name, leaf in LEAVES if name == "SimConfig" and leaf.key.split(".")[0] in
               ("action", "loop", "safety", "zenoh", "mock", "inference", "eval", "expert")
               and leaf.key not in NEEDS_ANOTHER]


def as_override(key: str, value) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    return f"{key}={text.removesuffix('...').strip()}"


def run_refused(capsys, tool: str, module: str, argv: list[str]) -> str:
    import importlib

    code = importlib.import_module(module).main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"{tool}: error: "), (argv, err)
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("tool, module, base", ROBOT_TOOLS, ids=[t[0] for t in ROBOT_TOOLS])
def test_a_bad_safety_setting_is_refused_before_any_driver_is_made(tool, module, base, capsys, no_driver, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for key, value in [("zenoh.stop_ttl_s", -1), ("zenoh.robot", "a/**"), ("inference.warmup_runs", 100_000_000),
                       ("eval.success_radius_m", -1), ("loop.rate_hz", 0), ("action.ttl_s", 1e400)]:
        if tool == "lm-run" and key.startswith("eval."):
            continue  # lm-run's settings have no eval section (an unknown key there)
        line = run_refused(capsys, tool, module, [*base, "--set", as_override(key, value)])
        assert key in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("tool, module, base", ROBOT_TOOLS, ids=[t[0] for t in ROBOT_TOOLS])
def test_every_tool_refuses_every_mutated_safety_setting_in_one_line(tool, module, base, capsys, no_driver, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    @settings(derandomize=True, database=None, max_examples=2000, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(st.data())
    def check(data):
        leaf = data.draw(st.sampled_from([k for k in SAFETY_KEYS if tool != "lm-run" or k.key.split(".")[0] not in ("eval", "expert")]), label="key")
        bad = data.draw(invalid(leaf), label="value")
        line = run_refused(capsys, tool, module, [*base, "--set", as_override(leaf.key, bad)])
        assert leaf.key.split(".")[-1] in line or "override" in line, line

    check()
    assert list(tmp_path.iterdir()) == []
