"""The last check before a command leaves for a robot: finite, a sane lifetime, under hard ceilings."""

import math

import numpy as np
import pytest

from drivers.base import (
    MAX_ANGULAR_SPEED,
    MAX_LINEAR_SPEED,
    MAX_STEP_M,
    Command,
    CommandMode,
    UnsafeCommand,
    guard_command,
)
from drivers.spot import SpotConfig, SpotRobot
from drivers.zenoh_link import ZenohConfig
from drivers.zenoh_robot import ZenohRobot
from runtime.settings import ActionConfig

NAN, INF = float("nan"), float("inf")


def velocity(x=0.2, y=0.0, yaw=0.0, ttl=0.6):
    return Command(CommandMode.VELOCITY, x, y, yaw, ttl)


def test_an_ordinary_command_passes_unchanged():
    command = velocity(0.2, -0.1, 0.3)
    assert guard_command(command) is command
    assert guard_command(Command.zero(1.0)).is_zero


@pytest.mark.parametrize("field", ["x", "y", "yaw", "ttl"])
@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_non_finite_field_is_refused(field, value):
    with pytest.raises(UnsafeCommand, match="not finite"):
        guard_command(velocity(**{field: value}))


@pytest.mark.parametrize("ttl", [0.0, -1.0, 10.5])
def test_a_lifetime_out_of_range_is_refused(ttl):
    with pytest.raises(UnsafeCommand, match="lifetime"):
        guard_command(velocity(ttl=ttl))


def test_a_velocity_above_the_ceiling_is_scaled_down_keeping_its_direction():
    out = guard_command(velocity(3.0, 4.0, 0.5))
    assert math.hypot(out.x, out.y) == pytest.approx(MAX_LINEAR_SPEED)
    assert out.x / out.y == pytest.approx(0.75) and out.yaw == pytest.approx(0.5 * MAX_LINEAR_SPEED / 5.0)
    turn = guard_command(velocity(0.0, 0.0, -4.0))
    assert turn.yaw == pytest.approx(-MAX_ANGULAR_SPEED)


def test_a_displacement_above_the_ceiling_is_scaled_down():
    out = guard_command(Command(CommandMode.DISPLACEMENT, 2.0, 0.0, 0.0, 1.0))
    assert out.x == pytest.approx(MAX_STEP_M) and out.mode == CommandMode.DISPLACEMENT


def test_action_settings_above_the_ceilings_are_refused():
    with pytest.raises(ValueError, match=r"max_linear_speed must be in \[0, 0.5\] m/s, not 0.6: the hard ceiling"):
        ActionConfig(max_linear_speed=0.6)
    with pytest.raises(ValueError, match="step_yaw"):
        ActionConfig(step_yaw=2.0)


@pytest.mark.parametrize("make", [
    lambda: ZenohRobot(ZenohConfig(), ("front",)),
    lambda: SpotRobot(SpotConfig(hostname="192.0.2.1")),
], ids=["zenoh", "spot"])
def test_each_driver_refuses_a_non_finite_command_before_anything_else(make):
    driver = make()
    with pytest.raises(UnsafeCommand):
        driver.send(velocity(x=float(np.float32("nan"))))
