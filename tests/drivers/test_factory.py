"""``make_driver``: the one place a command gets its robot from."""

import pytest

from configs.errors import UserError
from drivers.base import VIEWS, PersistentDriverError
from drivers.factory import make_driver
from drivers.mock import MockRobot
from drivers.spot import SpotRobot
from drivers.zenoh_robot import ZenohRobot
from runtime.settings import RuntimeConfig


def test_the_mock_is_started_by_its_driver_unless_one_is_given_to_connect_to():
    started = make_driver("mock", RuntimeConfig(), VIEWS, world="map3", target_masks=True)
    assert isinstance(started, MockRobot) and started.process.process is None  # nothing runs before connect()
    assert started.config.connect == (started.endpoint,) and started.endpoint.startswith("tcp/127.0.0.1:")
    assert "--target-masks" in started.process.args and "map3" in started.process.args
    assert started.connect_timeout_s == RuntimeConfig().mock.start_timeout_s
    given = make_driver("mock", RuntimeConfig(), VIEWS, connect=("tcp/127.0.0.1:7777",), connect_timeout_s=3.0)
    assert type(given) is ZenohRobot and given.config.connect == ("tcp/127.0.0.1:7777",) and given.connect_timeout_s == 3.0
    started.close()  # closing a driver that never connected stops nothing and raises nothing


def test_the_mock_process_takes_the_mock_settings():
    import dataclasses

    config = RuntimeConfig()
    config = dataclasses.replace(config, mock=dataclasses.replace(config.mock, rate_hz=7.0, image_size=(96, 128)))
    args = make_driver("mock", config, VIEWS).process.args
    assert args[args.index("--rate") + 1] == "7.0" and args[args.index("--image-size") + 1] == "96x128"


def test_spot_needs_a_hostname_and_an_unknown_robot_is_refused():
    import dataclasses

    config = RuntimeConfig()
    with pytest.raises(PersistentDriverError, match="no robot hostname"):
        make_driver("spot", config, VIEWS)
    spot = dataclasses.replace(config, spot=dataclasses.replace(config.spot, hostname="192.168.80.3"))
    assert isinstance(make_driver("spot", spot, VIEWS, cameras_only=True), SpotRobot)
    with pytest.raises(UserError, match="unknown robot 'tank'"):
        make_driver("tank", config, VIEWS)
