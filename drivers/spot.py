"""Spot through bosdyn-client: start-up in a fixed order, TTL'd commands, polled cameras.

Start-up: authenticate (``BOSDYN_CLIENT_USERNAME`` / ``BOSDYN_CLIENT_PASSWORD``), time sync,
our own e-stop endpoint kept alive by ``EstopKeepAlive``, the lease acquired (not taken) with
``LeaseKeepAlive(must_acquire=True, return_at_exit=True)``, then power on and stand. Both
keep-alives' keep-running callback is the control loop's heartbeat (it asks for frames every
period): a dead runtime stops checking in, and so does a hung one, so the robot's e-stop timeout
cuts motor power either way. Before the loop starts (``loop_started``) and during shut-down, the
runtime's own calls (each with a timeout, none moving the robot) stand in for it. Every velocity
command carries ``end_time_secs = now + ttl``, so the robot stops by itself; a retryable RPC error
is retried within the command's lifetime and then held as a stop (``RetryableDriverError``), any
other error stops the loop with the reason. A failed stop is counted and ends the run
(``link_ok``). A background thread polls the five body cameras in one ``get_image`` request, so
frames are fetched while the loop infers.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import numpy as np

from configs.schema import In, checked
from drivers.base import (VIEWS, Command, CommandMode, Frame, FrameSet, PersistentDriverError, RetryableDriverError,
                          RobotDriver, guard_command)
from drivers.spot_images import (CAMERA_SOURCES, FRONT_LEFT, FRONT_RIGHT, SINGLE_SOURCES, SOURCES, FrontStitcher,
                                 PinholeCamera, assemble_views, decode_raw)

log = logging.getLogger(__name__)



@dataclass(frozen=True)
@checked("spot")
class SpotConfig:
    """``spot:`` in configs/runtime.yaml: how to reach the robot and how start-up and shutdown go."""

    # Robot hostname or IP (also --hostname).
    hostname: str = ""
    # Secure-channel port, for a robot behind a forwarded port (0 = the default 443).
    port: Annotated[int, In(ge=0, le=65535, zero="443", why="a TCP port")] = 0
    # Robot CA certificate file (empty = the one shipped with bosdyn-client).
    cert: str = ""
    # Timeout of our own e-stop endpoint (s): a dead or hung runtime cuts motor power after it.
    estop_timeout_s: Annotated[float, In(gt=0, le=30, unit="s")] = 2.0
    # Register our own e-stop endpoint; false only when another endpoint is known to hold it.
    use_estop: bool = True
    # Take the lease by force instead of acquiring it (only when you mean to).
    take_lease: bool = False
    # Power on and stand at start; sit and power off gently at the end.
    power_on_and_stand: bool = True
    sit_and_power_off: bool = True
    # Seconds to wait for time sync, power-on and stand.
    time_sync_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 5.0
    power_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 20.0
    # Seconds to wait for authentication, and for the robot to stand up or sit down.
    auth_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 5.0
    stand_timeout_s: Annotated[float, In(gt=0, le=600, unit="s")] = 10.0
    # Stitched front view: size (height, width), horizontal field of view (deg), plane distance (m).
    front_size: Annotated[tuple[int, int], In(ge=16, le=4096, each=True, unit="px")] = (240, 480)
    front_fov_deg: Annotated[float, In(gt=0, lt=180, unit="deg")] = 120.0
    front_plane_m: Annotated[float, In(gt=0, le=100, unit="m")] = 2.0
    # The body frame's origin above the floor with the robot standing (m): where the geometry
    # features' camera heights start.
    body_height_m: Annotated[float, In(gt=0, le=2, unit="m")] = 0.52
    # A geometry bundle whose cameras differ from the robot's own calibration (the image responses'
    # intrinsics and the frame tree): "robot" computes the features with the robot's (and says so),
    # "refuse" ends the start-up in one line naming the camera and the difference.
    calibration: Annotated[str, In(choices=("robot", "refuse"))] = "robot"
    # Timeout of one RPC (s).
    rpc_timeout_s: Annotated[float, In(gt=0, le=60, unit="s")] = 1.0
    # How often the background thread asks for the five body-camera images (Hz; the cameras run at ~15).
    image_poll_hz: Annotated[float, In(gt=0, le=100, unit="Hz")] = 15.0
    # The control loop must have asked for frames within this long (s) for the lease keep-alive to go on.
    heartbeat_timeout_s: Annotated[float, In(gt=0, le=60, unit="s")] = 2.0


def credentials_from_env() -> tuple[str, str] | None:
    import os

    user, password = os.environ.get("BOSDYN_CLIENT_USERNAME"), os.environ.get("BOSDYN_CLIENT_PASSWORD")
    return (user, password) if user and password else None


class SpotRobot(RobotDriver):
    """The driver interface on a real Spot (or anything that speaks its API, like the fake)."""

    cameras = VIEWS

    def __init__(self, config: SpotConfig, credentials: Callable[[], tuple[str, str]] | None = None,
                 say: Callable[[str], None] = lambda text: None, poll_period_s: float | None = None,
                 cameras_only: bool = False, loop_period_s: float | None = None) -> None:
        if not config.hostname:
            raise PersistentDriverError("no robot hostname: pass --hostname HOST (or set spot.hostname)")
        self.config = config
        # cameras_only: authenticate, sync time and read images; no e-stop, lease or power
        # (recording a goal set while the tablet drives the robot).
        self.cameras_only = cameras_only
        self._credentials = credentials
        self.say = say
        self.poll_period_s = 1.0 / config.image_poll_hz if poll_period_s is None else poll_period_s
        self.robot = None
        self._estop_keepalive = None
        self._estop_endpoint = None
        self._lease_keepalive = None
        self._command_client = None
        self._image_client = None
        self._state_client = None
        self._rgb = True
        self._stitcher: FrontStitcher | None = None
        self._stitch_checked = False
        # Each body camera's intrinsics and mount, from the first image responses (read_calibration).
        self.calibration: dict[str, PinholeCamera] = {}
        self._frames = FrameSet()
        self._frames_lock = threading.Lock()
        self._poller: threading.Thread | None = None
        self._running = False
        self._heartbeat = time.monotonic()
        # The loop asks for frames once a period: at a slow rate its heartbeat needs longer.
        self.heartbeat_timeout_s = max(config.heartbeat_timeout_s, 3 * loop_period_s if loop_period_s else 0.0)
        # The heartbeat counts only once the control loop has started (``loop_started``), and not
        # while the driver's own shut-down calls run (they time out by themselves).
        self._in_driver_call = False
        self._armed = False
        self._estop_lapsed = ""
        self.stop_failures = 0
        self._fatal = ""
        self.powered_by_us = False
        self.rgb_supported: bool | None = None
        # end_episode returned the lease and begin_episode has not taken it again.
        self._between_episodes = False

    def __str__(self) -> str:
        return f"SpotRobot({self.config.hostname}{':' + str(self.config.port) if self.config.port else ''})"

    # -- start-up ---------------------------------------------------------------------------
    def connect(self) -> None:
        import bosdyn.client
        from bosdyn.client.auth import InvalidLoginError
        from bosdyn.client.exceptions import Error as BosdynError
        from bosdyn.client.image import ImageClient
        from bosdyn.client.robot_command import RobotCommandClient
        from bosdyn.client.robot_state import RobotStateClient

        config = self.config
        self.say(f"connecting to {config.hostname}" + (f" port {config.port}" if config.port else ""))
        try:
            sdk = bosdyn.client.create_standard_sdk("lastmeter", cert_resource_glob=config.cert or None)
            self.robot = sdk.create_robot(config.hostname)
            if config.port:
                self.robot.update_secure_channel_port(config.port)
            user, password = self._get_credentials()
            try:
                self.robot.authenticate(user, password, timeout=config.auth_timeout_s)
            except InvalidLoginError:
                raise PersistentDriverError(
                    f"authentication failed for user {user!r}: check BOSDYN_CLIENT_USERNAME / BOSDYN_CLIENT_PASSWORD"
                ) from None
            self.say("authenticated; waiting for time sync")
            self.robot.time_sync.wait_for_sync(timeout_sec=config.time_sync_timeout_s)
            skew = self.robot.time_sync.get_robot_clock_skew()
            self.say(f"time synced (robot clock skew {skew.seconds + skew.nanos / 1e9:+.3f} s)")
            self._image_client = self.robot.ensure_client(ImageClient.default_service_name)
            self._detect_pixel_format()
            if not self.cameras_only:
                self._setup_estop()
                self._setup_lease()
                self._command_client = self.robot.ensure_client(RobotCommandClient.default_service_name)
                self._state_client = self.robot.ensure_client(RobotStateClient.default_service_name)
                if config.power_on_and_stand:
                    self._power_on_and_stand()
        except PersistentDriverError:
            self.close()
            raise
        except BosdynError as exc:
            self.close()
            raise PersistentDriverError(f"{type(exc).__name__} during start-up: {_first_line(exc)}") from None
        self._running = True
        self._poller = threading.Thread(target=self._poll_images, name="spot-images", daemon=True)
        self._poller.start()

    def _get_credentials(self) -> tuple[str, str]:
        found = credentials_from_env() or (self._credentials() if self._credentials else None)
        if not found:
            raise PersistentDriverError("no robot credentials: set BOSDYN_CLIENT_USERNAME and BOSDYN_CLIENT_PASSWORD")
        return found

    def _setup_estop(self) -> None:
        from bosdyn.client.estop import EstopClient, EstopEndpoint, EstopKeepAlive

        client = self.robot.ensure_client(EstopClient.default_service_name)
        if self.config.use_estop:
            others = [e.name or e.role for e in client.get_config().endpoints if e.name != "lastmeter"]
            if others:
                # SetEstopConfig replaces the whole configuration (a new config id): the API does not
                # say that the others' registrations survive, so they are dropped, and said so.
                self.say(f"replacing the robot's e-stop configuration: its endpoints {', '.join(others)} are "
                         "dropped while lastmeter runs (--no-estop runs under theirs instead)")
            self.say(f"registering our e-stop endpoint (timeout {self.config.estop_timeout_s:g} s)")
            self._estop_endpoint = EstopEndpoint(client, "lastmeter", self.config.estop_timeout_s)
            self._estop_endpoint.force_simple_setup()
            self._estop_keepalive = EstopKeepAlive(self._estop_endpoint, keep_running_cb=self._estop_keep_running)
        else:
            endpoints = client.get_config().endpoints
            if not endpoints:
                raise PersistentDriverError(
                    "--no-estop, but no e-stop endpoint is configured on the robot: start one (the tablet, "
                    "estop_gui) or drop --no-estop"
                )
            self.say(f"using the robot's existing e-stop endpoint {endpoints[0].name!r}")
        if self.robot.is_estopped():
            raise PersistentDriverError("the robot is e-stopped: release the e-stop, then start again")

    def _setup_lease(self) -> None:
        from bosdyn.client.lease import LeaseClient, LeaseKeepAlive, ResourceAlreadyClaimedError

        client = self.robot.ensure_client(LeaseClient.default_service_name)
        try:
            if self.config.take_lease:
                self.say("taking the lease (--take-lease)")
                client.take()
            else:
                self.say("acquiring the lease")
            self._lease_keepalive = LeaseKeepAlive(client, must_acquire=not self.config.take_lease,
                                                   return_at_exit=True, keep_running_cb=self._loop_alive)
            self._between_episodes = False
        except ResourceAlreadyClaimedError:
            raise PersistentDriverError(
                "the robot's lease is held by another client (the tablet?): release control there, or pass --take-lease"
            ) from None

    def _power_on_and_stand(self) -> None:
        from bosdyn.client.robot_command import blocking_stand

        self.say("powering on")
        self.robot.power_on(timeout_sec=self.config.power_timeout_s)
        self.powered_by_us = True
        self.say("standing")
        blocking_stand(self._command_client, timeout_sec=self.config.stand_timeout_s)
        self.say("standing: ready")

    def _detect_pixel_format(self) -> None:
        from bosdyn.api import image_pb2

        sources = {s.name: s for s in self._image_client.list_image_sources()}
        missing = [name for name in CAMERA_SOURCES if name not in sources]
        if missing:
            raise PersistentDriverError(f"the robot has no camera {missing[0]}: is this a Spot with body cameras?")
        rgb = image_pb2.Image.PIXEL_FORMAT_RGB_U8
        listed = [list(sources[name].pixel_formats) for name in CAMERA_SOURCES]
        self._rgb = all(rgb in formats for formats in listed) if all(listed) else True
        self.rgb_supported = self._rgb
        self.say("cameras: " + ("RGB" if self._rgb else "greyscale only (turned into three channels)"))

    def _loop_alive(self) -> bool:
        if self._in_driver_call or not self._armed:
            return True
        return time.monotonic() - self._heartbeat < self.heartbeat_timeout_s

    def loop_started(self) -> None:
        self._heartbeat = time.monotonic()
        self._armed = True

    def begin_episode(self) -> None:
        """The next episode takes the lease again (the last one's end returned it)."""
        from bosdyn.client.exceptions import Error as BosdynError

        if self.cameras_only or self.robot is None or self._lease_keepalive is not None:
            return
        try:
            self._setup_lease()
        except BosdynError as exc:
            raise PersistentDriverError(f"{type(exc).__name__} acquiring the lease: {_first_line(exc)}") from None

    def end_episode(self) -> None:
        """Stop, then return the lease: between episodes the robot stands, and nothing this client
        sends can move it (a command without the lease is refused by the robot)."""
        self.stop()
        self._armed = False  # no loop asks for frames until the next one starts
        self._return_lease()
        self._between_episodes = True

    def _return_lease(self) -> None:
        if self._lease_keepalive is None:
            return
        was_in_call, self._in_driver_call = self._in_driver_call, True
        try:
            self._lease_keepalive.shutdown()  # returns the lease (return_at_exit)
            self.say("lease returned")
        except Exception as exc:  # noqa: BLE001 - shutdown goes on
            log.warning("returning the lease failed: %s", _first_line(exc))
        finally:
            self._lease_keepalive = None
            self._in_driver_call = was_in_call

    def _estop_keep_running(self) -> bool:
        """The e-stop keep-alive's callback: once the loop stops asking for frames it stops checking
        in for good, and the robot's e-stop timeout cuts power."""
        alive = self._loop_alive()
        if not alive and not self._estop_lapsed:
            self._estop_lapsed = (f"e-stop check-ins stopped: the control loop asked for no frames for "
                                  f"{self.heartbeat_timeout_s:g} s (hung?), so the robot cuts motor power")
        return alive

    # -- images -----------------------------------------------------------------------------
    def _request(self, rgb: bool):
        from bosdyn.api import image_pb2
        from bosdyn.client.image import build_image_request

        fmt = image_pb2.Image.PIXEL_FORMAT_RGB_U8 if rgb else image_pb2.Image.PIXEL_FORMAT_GREYSCALE_U8
        return [build_image_request(name, pixel_format=fmt, quality_percent=100, image_format=image_pb2.Image.FORMAT_RAW)
                for name in CAMERA_SOURCES]

    def fetch_frames(self) -> FrameSet:
        """One ``get_image`` for the five cameras -> the four views, upright, with local stamps."""
        from bosdyn.client.image import UnsupportedPixelFormatRequestedError

        try:
            responses = self._image_client.get_image(self._request(self._rgb), timeout=self.config.rpc_timeout_s)
        except UnsupportedPixelFormatRequestedError:
            log.warning("the cameras refused RGB: falling back to greyscale")
            self._rgb = False
            self.rgb_supported = False
            responses = self._image_client.get_image(self._request(False), timeout=self.config.rpc_timeout_s)
        skew = self.robot.time_sync.get_robot_clock_skew()
        skew_s = skew.seconds + skew.nanos / 1e9
        images, stamps, invalid = {}, {}, {}
        for response in responses:
            name = response.source.name
            shot = response.shot
            try:
                channels = 3 if self._rgb else 1
                images[name] = decode_raw(shot.image.data, shot.image.rows, shot.image.cols, channels)
            except ValueError as exc:
                invalid[SOURCES.get(name, name)] = str(exc)
                continue
            stamps[name] = shot.acquisition_time.seconds + shot.acquisition_time.nanos / 1e9 - skew_s
        if not self._stitch_checked:
            self._stitcher = self._build_stitcher(responses)
            self._stitch_checked = True
        views = assemble_views(images, self._stitcher)
        view_stamps = {SOURCES[name]: stamps[name] for name in SINGLE_SOURCES if name in stamps}
        if "front" in views:
            view_stamps["front"] = min(stamps[FRONT_LEFT], stamps[FRONT_RIGHT])
        frames = {view: Frame(image, view_stamps[view]) for view, image in views.items()}
        return FrameSet(frames=frames, invalid=invalid)

    def _build_stitcher(self, responses) -> FrontStitcher | None:
        self.calibration = read_calibration(responses)
        missing = [name for name in (FRONT_LEFT, FRONT_RIGHT) if name not in self.calibration]
        if missing:
            log.warning("no pinhole intrinsics or body-to-sensor transform for %s: front view is rotate-and-concatenate",
                        ", ".join(missing))
            return None
        return FrontStitcher(self.calibration[FRONT_LEFT], self.calibration[FRONT_RIGHT], self.config.front_size,
                             self.config.front_fov_deg, self.config.front_plane_m)

    def _poll_images(self) -> None:
        from bosdyn.client.exceptions import Error as BosdynError

        while self._running:
            start = time.monotonic()
            try:
                frames = self.fetch_frames()
            except BosdynError as exc:
                reason = f"get_image failed: {type(exc).__name__}: {_first_line(exc)}"
                frames = FrameSet(frames={}, invalid={view: reason for view in self.cameras})
            except Exception as exc:  # noqa: BLE001 - the thread must report, never die silently
                reason = f"image thread error: {type(exc).__name__}: {exc}"
                frames = FrameSet(frames={}, invalid={view: reason for view in self.cameras})
            with self._frames_lock:
                self._frames = frames
            time.sleep(max(0.0, self.poll_period_s - (time.monotonic() - start)))

    def latest_frames(self) -> FrameSet:
        self._heartbeat = time.monotonic()  # the loop is alive: the lease keep-alive may go on
        with self._frames_lock:
            return FrameSet(frames=dict(self._frames.frames), invalid=dict(self._frames.invalid))

    # -- commands ---------------------------------------------------------------------------
    def send(self, command: Command) -> None:
        from bosdyn.client.exceptions import Error as BosdynError
        from bosdyn.client.exceptions import RetryableRpcError
        from bosdyn.client.robot_command import RobotCommandBuilder

        command = guard_command(command)
        if self._command_client is None:
            raise PersistentDriverError("not connected for motion")
        deadline = time.monotonic() + min(command.ttl_s, self.config.rpc_timeout_s)
        while True:
            try:
                if command.mode == CommandMode.DISPLACEMENT:
                    cmd = self._displacement(command)
                else:
                    cmd = RobotCommandBuilder.synchro_velocity_command(v_x=command.x, v_y=command.y, v_rot=command.yaw)
                self._command_client.robot_command(cmd, end_time_secs=time.time() + command.ttl_s,
                                                   timeout=self.config.rpc_timeout_s)
                return
            except RetryableRpcError as exc:
                if time.monotonic() < deadline:
                    continue  # a transient transport error: try again within the command's period
                raise RetryableDriverError(f"robot_command failed, retryable: {type(exc).__name__}: {_first_line(exc)}") from None
            except BosdynError as exc:
                self._fatal = f"robot_command failed: {type(exc).__name__}: {_first_line(exc)}"
                raise PersistentDriverError(self._fatal) from None
            except Exception as exc:  # noqa: BLE001 - the lease wallet's errors are not bosdyn Errors
                self._fatal = f"robot_command failed: {type(exc).__name__}: {_first_line(exc)} (lease lost?)"
                raise PersistentDriverError(self._fatal) from None

    def _displacement(self, command: Command):
        """A relative SE2 move in the odom frame, as the thesis authors' robot code sends it."""
        from bosdyn.client.frame_helpers import BODY_FRAME_NAME, ODOM_FRAME_NAME, get_se2_a_tform_b
        from bosdyn.client.math_helpers import SE2Pose
        from bosdyn.client.robot_command import RobotCommandBuilder

        snapshot = self._state_client.get_robot_state(timeout=self.config.rpc_timeout_s).kinematic_state.transforms_snapshot
        odom_tform_body = get_se2_a_tform_b(snapshot, ODOM_FRAME_NAME, BODY_FRAME_NAME)
        goal = odom_tform_body * SE2Pose(x=command.x, y=command.y, angle=command.yaw)
        return RobotCommandBuilder.synchro_se2_trajectory_point_command(
            goal_x=goal.x, goal_y=goal.y, goal_heading=goal.angle, frame_name=ODOM_FRAME_NAME)

    def stop(self) -> None:
        if self._command_client is None or self._between_episodes:
            return  # not connected for motion, or the lease is back with the robot (stopped as it went back)
        try:
            from bosdyn.client.robot_command import RobotCommandBuilder

            self._command_client.robot_command(RobotCommandBuilder.stop_command(), timeout=self.config.rpc_timeout_s)
        except Exception as exc:  # noqa: BLE001 - stop never raises; the next link_ok ends the run
            self.stop_failures += 1
            self._fatal = self._fatal or f"stop command failed: {type(exc).__name__}: {_first_line(exc)}"
            log.warning("stop command failed: %s", _first_line(exc))

    def link_ok(self) -> tuple[bool, str]:
        if self.robot is None:
            return False, "not connected"
        if self._fatal:
            return False, self._fatal
        if self._estop_lapsed:
            return False, self._estop_lapsed
        if self._lease_keepalive is not None and not self._lease_keepalive.is_alive():
            return False, "the lease keep-alive stopped (lease lost or revoked)"
        return True, ""

    # -- shutdown ---------------------------------------------------------------------------
    def close(self) -> None:
        self._in_driver_call = True
        try:
            self._close()
        finally:
            self._in_driver_call = False

    def _close(self) -> None:
        self._running = False
        if self._poller is not None:
            self._poller.join(timeout=2)
            self._poller = None
        if self.robot is not None and self._command_client is not None and self.config.sit_and_power_off and self.powered_by_us:
            try:
                from bosdyn.client.robot_command import blocking_sit

                if self._lease_keepalive is None:  # returned at an episode's end: sitting needs it
                    self._setup_lease()
                self.say("sitting and powering off")
                blocking_sit(self._command_client, timeout_sec=self.config.stand_timeout_s)
                self.robot.power_off(cut_immediately=False, timeout_sec=self.config.power_timeout_s)
            except Exception as exc:  # noqa: BLE001 - shutdown goes on
                log.warning("sit / power off failed: %s", _first_line(exc))
        self._return_lease()
        if self._estop_keepalive is not None:
            try:
                self._estop_keepalive.shutdown()
                self._estop_endpoint.deregister()
            except Exception as exc:  # noqa: BLE001
                log.warning("e-stop shutdown failed: %s", _first_line(exc))
            self._estop_keepalive = None
        self._command_client = None
        if self.robot is not None:  # the SDK's time-sync and token threads, then the channels
            self.robot.__exit__(None, None, None)
            self.robot.shutdown()


def read_calibration(responses) -> dict[str, PinholeCamera]:
    """Each camera's intrinsics and body-to-sensor transform, as the image responses report them
    (the source's pinhole model, the shot's frame tree snapshot); a camera without either is left out."""
    from bosdyn.client.frame_helpers import BODY_FRAME_NAME, get_a_tform_b

    cameras = {}
    for response in responses:
        intrinsics = response.source.pinhole.intrinsics
        if not response.source.HasField("pinhole") or intrinsics.focal_length.x <= 0:
            continue
        body_tform_sensor = get_a_tform_b(response.shot.transforms_snapshot, BODY_FRAME_NAME,
                                          response.shot.frame_name_image_sensor)
        if body_tform_sensor is None:
            continue
        cameras[response.source.name] = PinholeCamera(
            fx=intrinsics.focal_length.x, fy=intrinsics.focal_length.y,
            cx=intrinsics.principal_point.x, cy=intrinsics.principal_point.y,
            rows=response.shot.image.rows, cols=response.shot.image.cols,
            body_R_sensor=np.asarray(body_tform_sensor.rotation.to_matrix()),
            body_t_sensor=np.array([body_tform_sensor.x, body_tform_sensor.y, body_tform_sensor.z]),
        )
    return cameras


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
