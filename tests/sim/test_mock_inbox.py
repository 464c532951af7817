"""The mock robot's inbox (sim/mock_robot.py ``Inbox``: what it does with each message it reads)
fed random and adversarial payloads: it never raises, accepts none of them, and the robot stays
where it is, stopped. The slow tier sends 10,000 to each topic; the fast tier 200."""

import json

import pytest
from hypothesis import HealthCheck, given, settings

from drivers.zenoh_link import CommandMessage
from sim.kinematics import PlanarBody, Pose
from sim.mock_episodes import EpisodeLog, start_list
from sim.mock_robot import Faults, Inbox
from sim.world import load_world
from tests.wire_payloads import NOW_S, adversarial_commands, fault_payloads, well_formed

pytestmark = pytest.mark.usefixtures("ieee_floats")  # hypothesis needs IEEE floats (tests/conftest.py)


GOAL = (0.0, 0.2, -2.2)


def fuzz(examples: int):
    return settings(derandomize=True, database=None, max_examples=examples, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def still(body: PlanarBody, where: tuple[float, float, float]) -> bool:
    body.advance(NOW_S + 0.5)
    return not body.moving and (body.pose.x, body.pose.y, body.pose.yaw) == where


def command_topic(examples: int) -> tuple[Inbox, int]:
    body = PlanarBody(Pose(0.5, -0.2, 0.1))
    inbox = Inbox(body, Faults())
    seen = []

    @fuzz(examples)
    @given(adversarial_commands)
    def send(payload):
        assert inbox.command(payload, NOW_S) is False, payload[:200]
        assert still(body, (0.5, -0.2, 0.1)), payload[:200]
        seen.append(1)

    send()
    return inbox, len(seen)


def fault_topic(examples: int) -> int:
    body = PlanarBody(Pose(0.0, 0.0, 0.0))
    faults = Faults()
    episodes = EpisodeLog(start_list(load_world("map5"), GOAL, (1.0, 25.0, -135.0), None, repeat=False), GOAL)
    inbox = Inbox(body, faults, episodes)
    seen = []

    @fuzz(examples)
    @given(fault_payloads)
    def send(payload):
        before = (body.pose.x, body.pose.y, body.pose.yaw)
        alive = inbox.fault(payload)
        assert alive or payload.strip() == b"die"
        assert not body.moving
        after = (body.pose.x, body.pose.y, body.pose.yaw)
        # a reset, or the start of a numbered episode, puts it somewhere, stopped
        assert after == before or payload.strip().startswith(b"reset:") or (
            payload.strip().startswith(b"episode:") and after in {s.pose for s in episodes.starts})
        assert 0 <= faults.delay_s <= 60
        seen.append(1)

    send()
    return len(seen)


def test_a_well_formed_fresh_command_is_still_obeyed():
    body = PlanarBody(Pose(0.0, 0.0, 0.0))
    inbox = Inbox(body, Faults())
    assert inbox.command(json.dumps(well_formed()).encode(), NOW_S)
    assert body.moving and inbox.dropped == 0
    assert CommandMessage.decode(json.dumps(well_formed()).encode()).x == 0.1


def test_no_payload_moves_the_robot_or_brings_the_inbox_down():
    inbox, sent = command_topic(200)
    assert sent == 200 and inbox.dropped + inbox.body.rejected == sent
    assert fault_topic(200) == 200


@pytest.mark.slow
def test_ten_thousand_commands_and_the_robot_has_not_moved():
    inbox, sent = command_topic(10_000)
    assert sent == 10_000 and inbox.dropped + inbox.body.rejected == sent


@pytest.mark.slow
def test_ten_thousand_fault_messages_and_the_robot_has_not_moved():
    assert fault_topic(10_000) == 10_000
