"""The Spot driver against the fake Spot, through the unmodified bosdyn-client."""

import time

import numpy as np
import pytest

from drivers.base import Command, CommandMode, PersistentDriverError, UnsafeCommand
from drivers.spot import SpotConfig, SpotRobot
from tests.spot.conftest import spot_config


def test_start_up_authenticates_syncs_time_registers_estop_takes_lease_and_stands(fake_spot, certs, credentials):
    said = []
    robot = SpotRobot(spot_config(fake_spot, certs), say=said.append)
    robot.connect()
    try:
        assert fake_spot.state.lease_holder and fake_spot.state.powered and fake_spot.state.estop_endpoint
        kinds = [c.kind for c in fake_spot.state.commands]
        assert "stand" in kinds
        text = " | ".join(said)
        for step in ("connecting", "time sync", "e-stop", "lease", "powering on", "standing"):
            assert step in text, text
        skew = robot.robot.time_sync.get_robot_clock_skew()
        assert abs(skew.seconds + skew.nanos / 1e9 - fake_spot.state.clock_skew_s) < 0.05
    finally:
        robot.stop()
        robot.close()
    assert fake_spot.state.lease_holder is None  # returned
    assert not fake_spot.state.powered


def test_closing_leaves_no_thread_or_channel_behind(fake_spot, certs, credentials):
    # lm-eval connects a driver to a fresh simulated Spot for each randomised world in one process:
    # a time-sync thread left running would go on syncing with a port another robot then holds
    import threading

    before = set(threading.enumerate())
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    # the driver's and the SDK's threads: not the fake robot's own server threads (its pool's
    # workers and gRPC's, which its requests start)
    started = {t for t in set(threading.enumerate()) - before if not t.name.startswith(("ThreadPoolExecutor-", "Dummy-"))}
    assert {"spot-images", "token_manager"} <= {t.name for t in started}
    assert any("timesync" in t.name for t in started) and sum("check_in" in t.name for t in started) >= 1
    robot.stop()
    robot.close()
    deadline = time.monotonic() + 5
    while any(t.is_alive() for t in started) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not {t.name for t in started if t.is_alive()}


def test_velocity_commands_carry_robot_time_end_times_within_the_ttl(fake_spot, certs, credentials):
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    try:
        start = fake_spot.state.body.pose.x, fake_spot.state.body.pose.y
        for _ in range(5):
            robot.send(Command(CommandMode.VELOCITY, 0.3, 0.0, 0.0, ttl_s=0.6))
            time.sleep(0.1)
        velocity = [c for c in fake_spot.state.commands if c.kind == "velocity"]
        assert len(velocity) == 5 and all(c.accepted for c in velocity)
        for c in velocity:
            # end time is in the robot's clock (3.25 s ahead: a local one would lie in the past), at most
            # the TTL ahead of when it arrived (the RPC's transit time depends on the machine's load)
            assert 0 < c.end_time_s - c.robot_time_s <= 0.61
        robot.stop()
        assert fake_spot.state.commands[-1].kind == "stop"
        moved = np.hypot(fake_spot.state.body.pose.x - start[0], fake_spot.state.body.pose.y - start[1])
        assert moved > 0.1
    finally:
        robot.close()


def test_each_episode_returns_the_lease_and_the_next_takes_it_back(fake_spot, certs, credentials):
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    try:
        for episode in range(2):
            robot.begin_episode()
            assert fake_spot.state.lease_holder is not None
            robot.send(Command(CommandMode.VELOCITY, 0.3, 0.0, 0.0, ttl_s=0.6))
            robot.end_episode()
            assert fake_spot.state.lease_holder is None, f"episode {episode} kept the lease"
            assert fake_spot.state.commands[-1].kind == "stop" and not fake_spot.state.body.moving
            robot.stop()  # a stop between episodes (lm-eval's at the end) has nothing to do, and fails nothing
            assert robot.stop_failures == 0 and robot.link_ok() == (True, "")
            # between episodes nothing this client sends moves the robot: it holds no lease
            accepted = sum(c.accepted for c in fake_spot.state.commands)
            with pytest.raises(PersistentDriverError, match="lease"):
                robot.send(Command(CommandMode.VELOCITY, 0.3, 0.0, 0.0, ttl_s=0.6))
            assert sum(c.accepted for c in fake_spot.state.commands) == accepted and not fake_spot.state.body.moving
            robot._fatal = ""  # the refused send above is this test's doing, not the next episode's
        assert [event for event, _, _ in fake_spot.state.lease_log] == [
            "acquired", "returned", "acquired", "returned"]
    finally:
        robot.close()
    assert fake_spot.state.lease_holder is None and not fake_spot.state.powered  # it took the lease back to sit


def test_a_wrong_password_is_a_clear_error(fake_spot, certs, monkeypatch):
    monkeypatch.setenv("BOSDYN_CLIENT_USERNAME", "user")
    monkeypatch.setenv("BOSDYN_CLIENT_PASSWORD", "wrong")
    with pytest.raises(PersistentDriverError, match="authentication failed for user 'user'"):
        SpotRobot(spot_config(fake_spot, certs)).connect()
    assert fake_spot.state.lease_holder is None and not fake_spot.state.commands


def test_a_lease_held_by_the_tablet_is_a_clear_error_and_nothing_moves(fake_spot, certs, credentials):
    fake_spot.state.lease_holder = "tablet"
    with pytest.raises(PersistentDriverError, match="held by another client"):
        SpotRobot(spot_config(fake_spot, certs)).connect()
    assert fake_spot.state.commands == [] and not fake_spot.state.powered


def test_take_lease_takes_it_deliberately(fake_spot, certs, credentials):
    fake_spot.state.lease_holder = "tablet"
    robot = SpotRobot(spot_config(fake_spot, certs, take_lease=True, power_on_and_stand=False))
    robot.connect()
    try:
        assert fake_spot.state.lease_holder != "tablet"
    finally:
        robot.close()


def test_no_estop_needs_an_endpoint_that_someone_else_holds(fake_spot, certs, credentials):
    with pytest.raises(PersistentDriverError, match="no e-stop endpoint is configured"):
        SpotRobot(spot_config(fake_spot, certs, use_estop=False)).connect()


def test_greyscale_only_cameras_fall_back_to_three_channel_frames(certs, credentials, fake_state):
    from sim.spot_robot import SimulatedSpot

    fake_state.greyscale_only = True
    with SimulatedSpot(certs, fake_state) as spot:
        robot = SpotRobot(spot_config(spot, certs, power_on_and_stand=False))
        robot.connect()
        try:
            assert robot.rgb_supported is False
            assert robot.wait_for_frames(5.0)
            frames = robot.latest_frames()
        finally:
            robot.close()
    assert set(frames.frames) == {"front", "left", "right", "back"}
    assert frames.frames["left"].image.ndim == 2  # greyscale; prepare_view makes it 3 channels


def test_frame_stamps_come_from_acquisition_time_through_time_sync(fake_spot, certs, credentials):
    robot = SpotRobot(spot_config(fake_spot, certs, power_on_and_stand=False))
    robot.connect()
    try:
        assert robot.wait_for_frames(5.0)
        frames = robot.latest_frames()
        ages = [time.time() - f.stamp_s for f in frames.frames.values()]
        assert all(0 <= age < 0.5 for age in ages), ages  # the 3.25 s skew is removed
    finally:
        robot.close()


def test_the_stitched_front_view_is_continuous_across_the_seam(fake_spot, certs, credentials):
    from drivers.spot_images import FRONT_LEFT, FRONT_RIGHT

    fake_spot.state.body.pose.x, fake_spot.state.body.pose.y, fake_spot.state.body.pose.yaw = 1.9, 0.0, 0.0  # 2 m from the wall
    robot = SpotRobot(spot_config(fake_spot, certs, power_on_and_stand=False))
    robot.connect()
    try:
        assert robot.wait_for_frames(5.0)
        stitcher = robot._stitcher
        assert stitcher is not None
        responses = robot._image_client.get_image(robot._request(True))
        raw = {r.source.name: np.frombuffer(r.shot.image.data, np.uint8).reshape(r.shot.image.rows, r.shot.image.cols, 3)
               for r in responses}
    finally:
        robot.close()
    left_view = stitcher.warp(FRONT_LEFT, raw[FRONT_LEFT]).astype(int)
    right_view = stitcher.warp(FRONT_RIGHT, raw[FRONT_RIGHT]).astype(int)
    overlap = stitcher.overlap
    assert overlap.sum() > 1000  # the cameras share a strip around the seam
    agree = np.abs(left_view - right_view)[overlap].mean()
    # A wrong geometry (here: the two cameras' maps swapped) disagrees by far more.
    swapped = np.abs(stitcher.warp(FRONT_LEFT, raw[FRONT_RIGHT]).astype(int) - stitcher.warp(FRONT_RIGHT, raw[FRONT_LEFT]).astype(int))
    assert agree < 12 and swapped[overlap].mean() > 3 * agree


def test_the_fake_rejects_a_too_distant_command_and_the_driver_stops_the_loop(fake_spot, certs, credentials):
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    try:
        sent = len(fake_spot.state.commands)
        with pytest.raises(UnsafeCommand, match="lifetime"):  # beyond the hard ceiling: never sent
            robot.send(Command(CommandMode.VELOCITY, 0.3, 0.0, 0.0, ttl_s=30.0))
        assert len(fake_spot.state.commands) == sent
        with pytest.raises(PersistentDriverError, match="robot_command failed"):  # the robot's own 5 s horizon
            robot.send(Command(CommandMode.VELOCITY, 0.3, 0.0, 0.0, ttl_s=8.0))
        assert fake_spot.state.commands[-1].accepted is False
        assert robot.link_ok()[0] is False  # the loop ends with the reason
    finally:
        robot.close()


def test_displacement_mode_sends_a_relative_move_in_the_odom_frame(fake_spot, certs, credentials):
    import math

    fake_spot.state.body.pose.x, fake_spot.state.body.pose.y, fake_spot.state.body.pose.yaw = 0.0, 0.0, math.pi / 2
    robot = SpotRobot(spot_config(fake_spot, certs))
    robot.connect()
    try:
        robot.send(Command(CommandMode.DISPLACEMENT, 0.2, 0.0, 0.0, ttl_s=1.0))
        time.sleep(1.2)
        fake_spot.state.body.advance(fake_spot.state.robot_now())
    finally:
        robot.close()
    assert any(c.kind == "trajectory" and c.accepted for c in fake_spot.state.commands)
    pose = fake_spot.state.body.pose
    assert abs(pose.x) < 0.02 and abs(pose.y - 0.2) < 0.02  # forward in the body frame = +y in odom


def test_a_hung_loop_stops_the_estop_check_ins_so_the_robot_cuts_power(fake_spot, certs, credentials):
    robot = SpotRobot(spot_config(fake_spot, certs, heartbeat_timeout_s=0.5))
    robot.connect()
    try:
        time.sleep(1.5)  # before the loop starts, the runtime's own set-up time does not count
        assert robot.link_ok() == (True, "") and fake_spot.state.powered
        robot.loop_started()
        for _ in range(5):  # the loop asks for frames each period: check-ins go on
            robot.latest_frames()
            time.sleep(0.2)
        assert fake_spot.state.powered and not fake_spot.state.estop_cut
        # the loop hangs: no frames asked for; heartbeat 0.5 s, then the fake's e-stop timeout of 1 s
        deadline = time.monotonic() + 5.0
        while not fake_spot.state.estop_cut and time.monotonic() < deadline:
            time.sleep(0.1)
        assert fake_spot.state.estop_cut and not fake_spot.state.powered
        ok, reason = robot.link_ok()
        assert not ok and "e-stop check-ins stopped" in reason
    finally:
        robot.stop()
        robot.close()


def test_the_heartbeat_timeout_is_at_least_three_loop_periods():
    assert SpotRobot(SpotConfig(hostname="h", heartbeat_timeout_s=2.0), loop_period_s=2.0).heartbeat_timeout_s == 6.0
    assert SpotRobot(SpotConfig(hostname="h", heartbeat_timeout_s=2.0), loop_period_s=0.2).heartbeat_timeout_s == 2.0


class FailingCommands:
    """A command client whose every RPC raises ``error``; counts the attempts."""

    def __init__(self, error: Exception) -> None:
        self.error, self.calls = error, 0

    def robot_command(self, *args, **kwargs):
        self.calls += 1
        raise self.error


def driver_with(commands: FailingCommands) -> SpotRobot:
    robot = SpotRobot(SpotConfig(hostname="h", rpc_timeout_s=0.05))
    robot.robot, robot._command_client = object(), commands
    return robot


def test_a_lease_wallet_error_is_a_persistent_driver_error_that_ends_the_run():
    from bosdyn.client.lease import LeaseNotOwnedByWallet

    robot = driver_with(FailingCommands(LeaseNotOwnedByWallet("body", None)))
    with pytest.raises(PersistentDriverError, match="LeaseNotOwnedByWallet"):
        robot.send(Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6))
    assert not robot.link_ok()[0]


def test_a_retryable_rpc_error_is_retried_within_the_period_then_reported_as_retryable():
    from bosdyn.client.exceptions import TimedOutError

    from drivers.base import RetryableDriverError

    commands = FailingCommands(TimedOutError(None, "timed out"))
    robot = driver_with(commands)
    with pytest.raises(RetryableDriverError, match="TimedOutError"):
        robot.send(Command(CommandMode.VELOCITY, 0.2, 0.0, 0.0, 0.6))
    assert commands.calls >= 2 and robot.link_ok() == (True, "")  # retried; the link itself is not given up


def test_a_failed_stop_is_counted_and_ends_the_run():
    robot = driver_with(FailingCommands(RuntimeError("channel closed")))
    robot.stop()  # never raises
    assert robot.stop_failures == 1
    ok, reason = robot.link_ok()
    assert not ok and "stop command failed" in reason


def test_replacing_another_operators_estop_endpoint_is_said_at_start_up(fake_spot, certs, credentials):
    fake_spot.state.estop_endpoint, fake_spot.state.estop_endpoint_name = "tablet-1", "tablet"
    fake_spot.state.estop_last_checkin = time.time()
    said = []
    robot = SpotRobot(spot_config(fake_spot, certs), say=said.append)
    robot.connect()
    try:
        notice = [line for line in said if "replacing the robot's e-stop configuration" in line]
        assert len(notice) == 1 and "tablet" in notice[0] and "--no-estop" in notice[0]
        assert fake_spot.state.estop_endpoint_name == "lastmeter"
    finally:
        robot.stop()
        robot.close()
