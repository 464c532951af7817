import pytest

from configs import default_config_path
from configs.loader import load_config
from configs.errors import UserError
from runtime.settings import RuntimeConfig


def load(*overrides, user_file=None):
    return load_config(RuntimeConfig, default_config_path("runtime"), user_file, list(overrides))


def test_the_shipped_defaults_are_the_safe_ones():
    config = load()
    assert config.loop.rate_hz == 5.0 and config.loop.budget_s == pytest.approx(0.2)
    assert config.action.ttl_s == 0.6 and config.action.mode == "velocity"
    assert config.safety.max_frame_age_s == 0.5 and config.safety.max_consecutive_misses == 3
    assert config.safety.stop_after == 2 and config.safety.max_episode_s == 100.0
    assert config.zenoh.connect == ("tcp/127.0.0.1:7448",)


def test_dotted_overrides_and_a_user_file_layer_over_the_defaults(tmp_path):
    user = tmp_path / "lab.yaml"
    user.write_text("loop:\n  rate_hz: 10\naction:\n  vx: 0.1\n")
    config = load("action.vx=0.15", user_file=user)
    assert config.loop.rate_hz == 10.0 and config.action.vx == 0.15


@pytest.mark.parametrize("override, message", [
    ("loop.rate_hz=fast", "loop.rate_hz must be a number"),
    ("loop.rate_hz=0", "rate_hz must be in"),
    ("action.mode=teleport", "action.mode must be one of velocity, displacement, not 'teleport'"),
    ("safety.max_frame_age=1", "unknown config key safety.max_frame_age"),
    ("zenoh.connect=tcp/1.2.3.4:7447", "zenoh.connect must be a list"),
    ("rate_hz", "key=value"),
])
def test_a_malformed_value_is_one_clear_line(override, message):
    with pytest.raises(UserError, match=message) as err:
        load(override)
    assert "\n" not in str(err.value)


def test_a_broken_yaml_file_is_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop: [unclosed\n")
    with pytest.raises(UserError, match="not valid YAML"):
        load(user_file=bad)
