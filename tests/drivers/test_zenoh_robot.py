"""``ZenohRobot`` against a robot peer made in the test: frames in, commands out, liveliness, on loopback."""

import time

import numpy as np
import pytest

from drivers.base import VIEWS, Command, CommandMode, PersistentDriverError
from drivers.mock import free_loopback_port
from drivers.zenoh_link import CommandMessage, Keys, ZenohConfig, encode_frame, open_session
from drivers.zenoh_robot import ZenohRobot


class RobotPeer:
    """The robot's end: it listens, declares its liveliness token, publishes frames, reads commands."""

    def __init__(self, robot: str) -> None:
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
        self.keys = Keys(robot)
        self.session = open_session(ZenohConfig(robot=robot, listen=(self.endpoint,), connect=()))
        self.token = self.session.liveliness().declare_token(self.keys.alive("robot"))
        self.commands = self.session.declare_subscriber(self.keys.cmd_vel, zenoh.handlers.FifoChannel(64))

    def publish(self, view: str, value: int, stamp: float, corrupt: bool = False) -> None:
        payload, attachment = encode_frame(np.full((6, 8, 3), value, np.uint8), value, stamp)
        self.session.put(self.keys.image(view), payload[: 10] if corrupt else payload, attachment=attachment)

    def received(self) -> list[CommandMessage]:
        out = []
        while (sample := self.commands.try_recv()) is not None:
            out.append(CommandMessage.decode(sample.payload.to_bytes()))
        return out

    def close(self) -> None:
        for entity in (self.commands, self.token):
            if entity is not None:
                entity.undeclare()
        self.session.close()


def wait_for(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def linked(tmp_path):
    peer = RobotPeer(f"test/{tmp_path.name}")
    driver = ZenohRobot(ZenohConfig(robot=peer.keys.robot, connect=(peer.endpoint,)), VIEWS, connect_timeout_s=5.0)
    try:
        driver.connect()
        yield peer, driver
    finally:
        driver.close()
        peer.close()


def routed(peer, driver) -> bool:
    """Publish a first frame per camera until the driver has them all: a put made before the
    driver's subscriptions reached the peer is lost, as on any Zenoh link."""
    def arrived() -> bool:
        for view in VIEWS:
            peer.publish(view, 1, 1000.0)
        time.sleep(0.05)
        return set(driver.latest_frames().frames) == set(VIEWS)

    return wait_for(arrived)


def test_the_newest_frame_of_each_camera_arrives_and_a_corrupt_one_is_named(linked):
    peer, driver = linked
    assert routed(peer, driver)
    for value in (10, 20):  # only the newest of a burst is kept
        for view in VIEWS:
            peer.publish(view, value, 1000.0 + value)
    assert wait_for(lambda: driver.latest_frames().frames.get("back", None) is not None
                    and driver.latest_frames().frames["back"].seq == 20)
    frames = driver.latest_frames()
    assert wait_for(lambda: all(f.seq == 20 for f in driver.latest_frames().frames.values()))
    assert {v: int(f.image.mean()) for v, f in driver.latest_frames().frames.items()} == {v: 20 for v in VIEWS}
    assert frames.frames["back"].stamp_s == 1020.0
    peer.publish("left", 30, 1030.0, corrupt=True)
    assert wait_for(lambda: "left" in driver.latest_frames().invalid)
    frames = driver.latest_frames()
    assert "left" not in frames.frames and "bytes" in frames.invalid["left"]


def test_commands_go_out_numbered_with_their_ttl_and_stop_is_a_zero_command(linked):
    peer, driver = linked
    driver.send(Command(CommandMode.VELOCITY, 0.2, 0.0, -0.1, 0.6))
    driver.stop()
    seen = []
    assert wait_for(lambda: seen.extend(peer.received()) or len(seen) >= 2)
    first, stop = seen
    assert (first.mode, first.x, first.yaw, first.ttl_s, first.seq) == ("velocity", 0.2, -0.1, 0.6, 1)
    assert (stop.x, stop.y, stop.yaw, stop.ttl_s, stop.seq) == (0.0, 0.0, 0.0, driver.config.stop_ttl_s, 2)
    assert abs(first.stamp_s - time.time()) < 5


def test_stops_are_never_dropped_under_congestion_and_motion_commands_may_be(linked):
    import zenoh

    _, driver = linked
    assert driver._stop_publisher.congestion_control == zenoh.CongestionControl.BLOCK
    assert driver._publisher.congestion_control == zenoh.CongestionControl.DROP  # a dropped one expires by its TTL


def test_the_link_is_lost_when_the_robots_token_goes(linked):
    peer, driver = linked
    assert driver.link_ok() == (True, "")
    peer.token.undeclare()
    peer.token = None
    assert wait_for(lambda: not driver.link_ok()[0])
    assert "liveliness token" in driver.link_ok()[1]


def test_no_robot_is_a_clear_persistent_error(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    driver = ZenohRobot(ZenohConfig(robot=f"test/{tmp_path.name}", connect=(endpoint,)), VIEWS, connect_timeout_s=0.5)
    try:
        with pytest.raises(PersistentDriverError, match="no robot answered .* is it running"):
            driver.connect()
    finally:
        driver.close()
