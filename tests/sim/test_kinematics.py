import math

import pytest

from drivers.base import Command, CommandMode
from sim.kinematics import PlanarBody, Pose


def velocity(x=0.0, y=0.0, yaw=0.0, ttl=0.6):
    return Command(CommandMode.VELOCITY, x, y, yaw, ttl)


def test_a_velocity_command_holds_until_its_end_time_and_no_longer():
    body = PlanarBody(Pose())
    assert body.command(velocity(x=0.5, ttl=0.6), sent_s=10.0, now_s=10.0)
    body.advance(10.4)
    assert body.pose.x == pytest.approx(0.2) and body.moving
    body.advance(11.0)  # expired at 10.6
    assert body.pose.x == pytest.approx(0.3) and not body.moving
    assert body.expiries == 1


def test_motion_follows_the_heading():
    body = PlanarBody(Pose(yaw=math.pi / 2))
    body.command(velocity(x=0.5, ttl=1.0), sent_s=0.0, now_s=0.0)
    body.advance(1.0)
    assert body.pose.x == pytest.approx(0.0, abs=1e-9) and body.pose.y == pytest.approx(0.5)


def test_expired_and_too_distant_commands_are_rejected():
    body = PlanarBody(Pose())
    assert not body.command(velocity(x=0.5, ttl=0.5), sent_s=0.0, now_s=1.0)
    assert not body.command(velocity(x=0.5, ttl=30.0), sent_s=1.0, now_s=1.0)
    assert body.rejected == 2 and not body.moving


def test_a_zero_command_stops_at_once():
    body = PlanarBody(Pose())
    body.command(velocity(x=0.5), sent_s=0.0, now_s=0.0, seq=1)
    body.command(velocity(), sent_s=0.1, now_s=0.1, seq=2)
    assert body.last_seq == 2
    body.advance(0.5)
    assert body.pose.x == pytest.approx(0.05) and not body.moving


def test_a_displacement_moves_by_the_step_in_the_body_frame():
    body = PlanarBody(Pose(yaw=math.pi))
    body.command(Command(CommandMode.DISPLACEMENT, 0.2, 0.0, 0.1, 1.0), sent_s=0.0, now_s=0.0)
    for t in (0.3, 0.6, 0.9, 1.2):
        body.advance(t)
    assert body.pose.x == pytest.approx(-0.2) and body.pose.y == pytest.approx(0.0, abs=1e-9)
    assert body.pose.yaw == pytest.approx(-math.pi + 0.1)
    assert not body.moving


def test_a_command_not_newer_than_the_last_accepted_one_is_dropped():
    body = PlanarBody(Pose())
    assert body.command(velocity(x=0.2), sent_s=1.0, now_s=1.0, seq=5)
    assert not body.command(velocity(x=-0.2), sent_s=1.0, now_s=1.05, seq=6)  # a replay of the same instant
    assert not body.command(velocity(x=-0.2), sent_s=0.9, now_s=1.05, seq=4)  # an older one, late
    assert body.velocity[0] == 0.2 and body.last_seq == 5 and body.rejected == 2


def test_a_non_finite_command_or_stamp_is_rejected():
    body = PlanarBody(Pose())
    assert not body.command(velocity(x=float("nan")), sent_s=0.0, now_s=0.0)
    assert not body.command(velocity(x=0.2), sent_s=float("nan"), now_s=0.0)
    assert body.rejected == 2 and not body.moving
