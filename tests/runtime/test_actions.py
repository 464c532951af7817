import math

import pytest

from drivers.base import CommandMode
from runtime.actions import command_for, limit_twist
from runtime.settings import ActionConfig


def test_classes_map_to_signed_speeds_per_axis():
    config = ActionConfig(vx=0.2, vy=0.1, wz=0.3, max_linear_speed=0.5, max_angular_speed=1)
    command = command_for((2, 0, 1), config)
    assert (command.x, command.y, command.yaw) == (0.2, -0.1, 0.0)
    assert command.mode == CommandMode.VELOCITY and command.ttl_s == config.ttl_s


def test_the_stop_action_is_a_zero_command():
    assert command_for((1, 1, 1), ActionConfig()).is_zero


def test_a_twist_over_the_limit_is_scaled_as_a_vector_not_clipped_per_axis():
    x, y, yaw = limit_twist(0.2, 0.2, 0.3, max_linear=0.25, max_angular=1.0)
    assert math.hypot(x, y) == pytest.approx(0.25)
    assert x / y == pytest.approx(1.0) and yaw / x == pytest.approx(1.5)  # direction kept


def test_the_angular_limit_scales_the_whole_twist_too():
    x, y, yaw = limit_twist(0.1, 0.0, 0.6, max_linear=1.0, max_angular=0.3)
    assert yaw == pytest.approx(0.3) and x == pytest.approx(0.05)


def test_displacement_mode_sends_one_relative_step():
    config = ActionConfig(mode="displacement", step_x=0.2, step_y=0.2, step_yaw=0.2, step_time_s=1.0)
    command = command_for((0, 2, 2), config)
    assert command.mode == CommandMode.DISPLACEMENT
    assert (command.x, command.y, command.yaw, command.ttl_s) == (-0.2, 0.2, 0.2, 1.0)
