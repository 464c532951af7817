"""Every tunable lives twice, in a dataclass and in its YAML file: the two must say the same."""

import pytest

from configs import default_config_path
from configs.loader import build_dataclass, merge, read_yaml, to_dict
from export.settings import ExportConfig
from runtime.settings import RuntimeConfig
from sim.settings import DEFAULTS, SimConfig
from training.settings import TrainConfig

TOOLS = [(RuntimeConfig, ("runtime",)), (SimConfig, DEFAULTS), (ExportConfig, ("export",)), (TrainConfig, ("train",))]


def shipped(names):
    data = {}
    for name in names:
        data = merge(data, read_yaml(default_config_path(name)))
    return data


def keys(tree, prefix=""):
    out = set()
    for key, value in tree.items():
        out.add(prefix + key)
        if isinstance(value, dict):
            out |= keys(value, f"{prefix}{key}.")
    return out


@pytest.mark.parametrize("cls, names", TOOLS, ids=[cls.__name__ for cls, _ in TOOLS])
def test_the_yaml_files_name_every_setting_of_the_dataclass_and_no_other(cls, names):
    assert keys(shipped(names)) == keys(to_dict(cls()))


@pytest.mark.parametrize("cls, names", TOOLS, ids=[cls.__name__ for cls, _ in TOOLS])
def test_the_yaml_defaults_equal_the_dataclass_defaults(cls, names):
    assert to_dict(build_dataclass(cls, shipped(names))) == to_dict(cls())


def test_a_changed_default_is_noticed():
    data = shipped(("runtime",))
    data["loop"]["rate_hz"] = 6.0
    assert to_dict(build_dataclass(RuntimeConfig, data)) != to_dict(RuntimeConfig())
