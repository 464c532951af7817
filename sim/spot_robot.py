"""A simulated Spot that the unmodified ``bosdyn.client.Robot`` accepts, on 127.0.0.1 over TLS.

It serves the ``bosdyn.api`` services the lastmeter driver uses (auth, directory, robot-id,
time-sync, estop, lease, power, robot-state, robot-command, image) with the robot's rules:
its clock runs ``clock_skew_s`` ahead of ours, velocity commands move it only until their
``end_time`` and are rejected when already expired or too far away, commands need the current
lease and an un-stopped e-stop, and power is cut when the e-stop endpoint stops checking in.
Every command is recorded with its end time. Its five body cameras are Spot's rig
(``sim/spot_rig.py``): each image rendered by MuJoCo in a world, sent with the intrinsics and the
body-to-sensor transform the rig describes, greyscale or RGB as asked. The tests drive the driver
against it (``tests/spot/``); ``python -m sim.spot_robot`` runs one for ``lm-run --robot spot``.
"""

from __future__ import annotations

import math
import threading
import time
from concurrent import futures
from dataclasses import dataclass, field

import grpc
from bosdyn.api import (auth_pb2, auth_service_pb2_grpc, directory_pb2, directory_service_pb2_grpc, estop_pb2,
                        estop_service_pb2_grpc, image_pb2, image_service_pb2_grpc, lease_pb2, lease_service_pb2_grpc,
                        power_pb2, power_service_pb2_grpc, robot_command_pb2, robot_command_service_pb2_grpc,
                        robot_id_pb2, robot_id_service_pb2_grpc, robot_state_pb2, robot_state_service_pb2_grpc,
                        time_sync_pb2, time_sync_service_pb2_grpc, geometry_pb2)
from bosdyn.client.server_util import populate_response_header

from drivers.base import Command, CommandMode
from drivers.spot_images import PinholeCamera
from sim.kinematics import PlanarBody, Pose
from configs.errors import UserError
from sim.spot_certs import Certs
from sim.spot_rig import SpotRig, greyscale, rotation_quat

SERVICES = {
    "auth": ("bosdyn.api.AuthService", "auth.spot.robot"),
    "directory": ("bosdyn.api.DirectoryService", "api.spot.robot"),
    "robot-id": ("bosdyn.api.RobotIdService", "id.spot.robot"),
    "time-sync": ("bosdyn.api.TimeSyncService", "api.spot.robot"),
    "estop": ("bosdyn.api.EstopService", "api.spot.robot"),
    "lease": ("bosdyn.api.LeaseService", "api.spot.robot"),
    "power": ("bosdyn.api.PowerService", "api.spot.robot"),
    "robot-state": ("bosdyn.api.RobotStateService", "api.spot.robot"),
    "robot-command": ("bosdyn.api.RobotCommandService", "api.spot.robot"),
    "image": ("bosdyn.api.ImageService", "api.spot.robot"),
}
CAMERAS = ("frontleft_fisheye_image", "frontright_fisheye_image", "left_fisheye_image",
           "right_fisheye_image", "back_fisheye_image")
#: The furthest ahead Spot accepts a command's end time.
MAX_COMMAND_HORIZON_S = 5.0


def _ts(seconds: float):
    from google.protobuf.timestamp_pb2 import Timestamp

    stamp = Timestamp()
    stamp.FromNanoseconds(int(seconds * 1e9))
    return stamp


@dataclass
class RecordedCommand:
    kind: str
    robot_time_s: float
    end_time_s: float | None
    velocity: tuple[float, float, float] | None
    accepted: bool


@dataclass
class SpotState:
    username: str = "user"
    password: str = "secret"
    clock_skew_s: float = 3.25
    greyscale_only: bool = False
    # Rows and columns of each body camera's image (a real Spot's are 480 x 640; smaller is faster).
    image_size: tuple[int, int] = (240, 320)
    lease_holder: str | None = None
    lease_epoch: str = "epoch-1"
    lease_sequence: int = 0
    powered: bool = False
    estop_timeout_s: float | None = None
    estop_last_checkin: float | None = None
    estop_endpoint: str | None = None
    estop_endpoint_name: str = "lastmeter"
    estop_cut: bool = False
    image_error: bool = False
    intrinsics: bool = True
    stale_images_s: float = 0.0
    # A robot that stops answering: command and image RPCs hang this long (s) before they answer.
    silent_s: float = 0.0
    # An image service that answers this long (s) after it captured the images.
    image_delay_s: float = 0.0
    commands: list[RecordedCommand] = field(default_factory=list)
    # (event, client, robot time) of each lease change: acquired, taken, returned.
    lease_log: list[tuple[str, str | None, float]] = field(default_factory=list)
    body: PlanarBody = field(default_factory=lambda: PlanarBody(Pose(-0.6, 0.3, 0.4)))

    def robot_now(self) -> float:
        return time.time() + self.clock_skew_s


class _Servicers(auth_service_pb2_grpc.AuthServiceServicer, directory_service_pb2_grpc.DirectoryServiceServicer,
                 robot_id_service_pb2_grpc.RobotIdServiceServicer, time_sync_service_pb2_grpc.TimeSyncServiceServicer,
                 estop_service_pb2_grpc.EstopServiceServicer, lease_service_pb2_grpc.LeaseServiceServicer,
                 power_service_pb2_grpc.PowerServiceServicer, robot_state_service_pb2_grpc.RobotStateServiceServicer,
                 robot_command_service_pb2_grpc.RobotCommandServiceServicer, image_service_pb2_grpc.ImageServiceServicer):
    """All services in one object (unserved RPCs answer UNIMPLEMENTED), sharing one lock."""

    def __init__(self, state: SpotState, render, calibration: dict[str, PinholeCamera]) -> None:
        self.state = state
        self.render = render
        self.calibration = calibration
        self.lock = threading.RLock()

    # -- auth, directory, id, time --------------------------------------------------------
    def GetAuthToken(self, request, context):
        response = auth_pb2.GetAuthTokenResponse()
        if request.username == self.state.username and request.password == self.state.password:
            response.status = auth_pb2.GetAuthTokenResponse.STATUS_OK
            response.token = "fake-token"
        else:
            response.status = auth_pb2.GetAuthTokenResponse.STATUS_INVALID_LOGIN
        populate_response_header(response, request)
        return response

    def _entry(self, name):
        service_type, authority = SERVICES[name]
        return directory_pb2.ServiceEntry(name=name, type=service_type, authority=authority)

    def ListServiceEntries(self, request, context):
        response = directory_pb2.ListServiceEntriesResponse(service_entries=[self._entry(n) for n in SERVICES])
        populate_response_header(response, request)
        return response

    def GetServiceEntry(self, request, context):
        response = directory_pb2.GetServiceEntryResponse()
        if request.service_name in SERVICES:
            response.status = directory_pb2.GetServiceEntryResponse.STATUS_OK
            response.service_entry.CopyFrom(self._entry(request.service_name))
        else:
            response.status = directory_pb2.GetServiceEntryResponse.STATUS_NONEXISTENT_SERVICE
        populate_response_header(response, request)
        return response

    def GetRobotId(self, request, context):
        response = robot_id_pb2.RobotIdResponse(robot_id=robot_id_pb2.RobotId(
            serial_number="fake-0001", species="spot", nickname="fake-spot"))
        populate_response_header(response, request)
        return response

    def TimeSyncUpdate(self, request, context):
        response = time_sync_pb2.TimeSyncUpdateResponse(clock_identifier="fake-clock")
        response.state.status = time_sync_pb2.TimeSyncState.STATUS_OK
        response.state.best_estimate.clock_skew.FromNanoseconds(int(self.state.clock_skew_s * 1e9))
        response.state.best_estimate.round_trip_time.FromNanoseconds(1_000_000)
        response.state.measurement_time.CopyFrom(_ts(self.state.robot_now()))
        populate_response_header(response, request)
        # Stamps in the header are in robot time, as on the robot.
        response.header.request_received_timestamp.CopyFrom(_ts(self.state.robot_now()))
        response.header.response_timestamp.CopyFrom(_ts(self.state.robot_now()))
        return response

    # -- estop ----------------------------------------------------------------------------
    def _estop_tick(self) -> None:
        state = self.state
        if state.estop_timeout_s and state.estop_last_checkin is not None:
            if time.time() - state.estop_last_checkin > state.estop_timeout_s and not state.estop_cut:
                state.estop_cut = True
                state.powered = False
                state.body.stop()

    @property
    def estopped(self) -> bool:
        self._estop_tick()
        return self.state.estop_endpoint is None or self.state.estop_cut

    def GetEstopConfig(self, request, context):
        response = estop_pb2.GetEstopConfigResponse(active_config=estop_pb2.EstopConfig(unique_id="cfg-1"))
        if self.state.estop_endpoint:
            response.active_config.endpoints.add(role="PDB_rooted", name=self.state.estop_endpoint_name,
                                                 unique_id=self.state.estop_endpoint)
        populate_response_header(response, request)
        return response

    def SetEstopConfig(self, request, context):
        response = estop_pb2.SetEstopConfigResponse(request=request, active_config=request.config)
        response.active_config.unique_id = "cfg-1"
        response.status = estop_pb2.SetEstopConfigResponse.STATUS_SUCCESS
        populate_response_header(response, request)
        return response

    def RegisterEstopEndpoint(self, request, context):
        with self.lock:
            response = estop_pb2.RegisterEstopEndpointResponse(request=request, new_endpoint=request.new_endpoint)
            response.new_endpoint.unique_id = "endpoint-1"
            self.state.estop_endpoint = "endpoint-1"
            self.state.estop_endpoint_name = request.new_endpoint.name
            self.state.estop_timeout_s = request.new_endpoint.timeout.seconds + request.new_endpoint.timeout.nanos / 1e9
            self.state.estop_last_checkin = time.time()
            self.state.estop_cut = False
            response.status = estop_pb2.RegisterEstopEndpointResponse.STATUS_SUCCESS
        populate_response_header(response, request)
        return response

    def DeregisterEstopEndpoint(self, request, context):
        with self.lock:
            self.state.estop_endpoint = None
            self.state.estop_last_checkin = None
        response = estop_pb2.DeregisterEstopEndpointResponse(request=request,
                                                             status=estop_pb2.DeregisterEstopEndpointResponse.STATUS_SUCCESS)
        populate_response_header(response, request)
        return response

    def EstopCheckIn(self, request, context):
        with self.lock:
            self._estop_tick()
            response = estop_pb2.EstopCheckInResponse(request=request, challenge=int(time.time() * 1000) % 100000)
            if self.state.estop_cut:
                response.status = estop_pb2.EstopCheckInResponse.STATUS_OK  # cut stays until re-registered
            else:
                self.state.estop_last_checkin = time.time()
                response.status = estop_pb2.EstopCheckInResponse.STATUS_OK
        populate_response_header(response, request)
        return response

    def GetEstopSystemStatus(self, request, context):
        response = estop_pb2.GetEstopSystemStatusResponse()
        response.status.stop_level = estop_pb2.ESTOP_LEVEL_CUT if self.estopped else estop_pb2.ESTOP_LEVEL_NONE
        populate_response_header(response, request)
        return response

    # -- lease ----------------------------------------------------------------------------
    def _lease(self) -> lease_pb2.Lease:
        return lease_pb2.Lease(resource="body", epoch=self.state.lease_epoch, sequence=[self.state.lease_sequence])

    def AcquireLease(self, request, context):
        with self.lock:
            client = _client_name(request)
            response = lease_pb2.AcquireLeaseResponse()
            if self.state.lease_holder not in (None, client):
                response.status = lease_pb2.AcquireLeaseResponse.STATUS_RESOURCE_ALREADY_CLAIMED
                response.lease_owner.client_name = self.state.lease_holder
            else:
                self.state.lease_holder = client
                self.state.lease_sequence += 1
                self.state.lease_log.append(("acquired", client, self.state.robot_now()))
                response.status = lease_pb2.AcquireLeaseResponse.STATUS_OK
                response.lease.CopyFrom(self._lease())
                response.lease_owner.client_name = client
        populate_response_header(response, request)
        return response

    def TakeLease(self, request, context):
        with self.lock:
            client = _client_name(request)
            self.state.lease_holder = client
            self.state.lease_sequence += 1
            self.state.lease_log.append(("taken", client, self.state.robot_now()))
            response = lease_pb2.TakeLeaseResponse(status=lease_pb2.TakeLeaseResponse.STATUS_OK, lease=self._lease())
            response.lease_owner.client_name = client
        populate_response_header(response, request)
        return response

    def ReturnLease(self, request, context):
        with self.lock:
            response = lease_pb2.ReturnLeaseResponse(status=lease_pb2.ReturnLeaseResponse.STATUS_OK)
            if self._use_result(request.lease).status != lease_pb2.LeaseUseResult.STATUS_OK:
                response.status = lease_pb2.ReturnLeaseResponse.STATUS_NOT_ACTIVE_LEASE  # not the robot's current one
            else:
                self.state.lease_log.append(("returned", self.state.lease_holder, self.state.robot_now()))
                self.state.lease_holder = None
        populate_response_header(response, request)
        return response

    def RetainLease(self, request, context):
        response = lease_pb2.RetainLeaseResponse()
        response.lease_use_result.CopyFrom(self._use_result(request.lease))
        populate_response_header(response, request)
        return response

    def ListLeases(self, request, context):
        response = lease_pb2.ListLeasesResponse()
        resource = response.resources.add(resource="body")
        if self.state.lease_holder:
            resource.lease.CopyFrom(self._lease())
            resource.lease_owner.client_name = self.state.lease_holder
        populate_response_header(response, request)
        return response

    def _use_result(self, lease) -> lease_pb2.LeaseUseResult:
        result = lease_pb2.LeaseUseResult(attempted_lease=lease)
        current = self._lease()
        if self.state.lease_holder is None or lease.epoch != current.epoch or list(lease.sequence)[:1] != list(current.sequence):
            result.status = lease_pb2.LeaseUseResult.STATUS_OLDER if self.state.lease_holder else lease_pb2.LeaseUseResult.STATUS_UNMANAGED
        else:
            result.status = lease_pb2.LeaseUseResult.STATUS_OK
        result.latest_known_lease.CopyFrom(current)
        return result

    # -- power and state ------------------------------------------------------------------
    def PowerCommand(self, request, context):
        with self.lock:
            response = power_pb2.PowerCommandResponse(power_command_id=1)
            use = self._use_result(request.lease)
            response.lease_use_result.CopyFrom(use)
            if use.status != lease_pb2.LeaseUseResult.STATUS_OK:
                response.status = power_pb2.PowerCommandStatus.STATUS_UNKNOWN
            elif request.request == power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS and self.estopped:
                response.status = power_pb2.PowerCommandStatus.STATUS_ESTOPPED
            else:
                self.state.powered = request.request == power_pb2.PowerCommandRequest.REQUEST_ON_MOTORS
                response.status = power_pb2.PowerCommandStatus.STATUS_SUCCESS
        populate_response_header(response, request)
        return response

    def PowerCommandFeedback(self, request, context):
        response = power_pb2.PowerCommandFeedbackResponse(status=power_pb2.PowerCommandStatus.STATUS_SUCCESS)
        populate_response_header(response, request)
        return response

    def GetRobotState(self, request, context):
        self._estop_tick()
        response = robot_state_pb2.RobotStateResponse()
        power = response.robot_state.power_state
        power.motor_power_state = (robot_state_pb2.PowerState.MOTOR_POWER_STATE_ON if self.state.powered
                                   else robot_state_pb2.PowerState.MOTOR_POWER_STATE_OFF)
        with self.lock:
            self.state.body.advance(self.state.robot_now())
            pose = self.state.body.pose
        snapshot = response.robot_state.kinematic_state.transforms_snapshot
        snapshot.child_to_parent_edge_map["body"].parent_frame_name = ""
        odom = snapshot.child_to_parent_edge_map["odom"]
        odom.parent_frame_name = "body"
        # body_tform_odom = inverse(odom_tform_body), with odom_tform_body = the planar pose.
        c, s_ = math.cos(pose.yaw), math.sin(pose.yaw)
        odom.parent_tform_child.position.CopyFrom(geometry_pb2.Vec3(x=-(c * pose.x + s_ * pose.y), y=-(-s_ * pose.x + c * pose.y), z=0))
        odom.parent_tform_child.rotation.CopyFrom(geometry_pb2.Quaternion(w=math.cos(-pose.yaw / 2), z=math.sin(-pose.yaw / 2)))
        populate_response_header(response, request)
        return response

    # -- commands -------------------------------------------------------------------------
    def RobotCommand(self, request, context):
        if self.state.silent_s:
            time.sleep(self.state.silent_s)
        with self.lock:
            now_robot = self.state.robot_now()
            self.state.body.advance(now_robot)
            response = robot_command_pb2.RobotCommandResponse(robot_command_id=len(self.state.commands) + 1)
            use = self._use_result(request.lease)
            response.lease_use_result.CopyFrom(use)
            command = request.command
            kind, velocity, end = _describe(command)
            accepted = False
            if use.status != lease_pb2.LeaseUseResult.STATUS_OK:
                response.status = robot_command_pb2.RobotCommandResponse.STATUS_UNKNOWN
                response.message = "lease"
            elif self.estopped or not self.state.powered:
                response.status = robot_command_pb2.RobotCommandResponse.STATUS_NOT_POWERED_ON
            elif end is not None and end <= now_robot:
                response.status = robot_command_pb2.RobotCommandResponse.STATUS_EXPIRED
            elif end is not None and end - now_robot > MAX_COMMAND_HORIZON_S:
                response.status = robot_command_pb2.RobotCommandResponse.STATUS_TOO_DISTANT
            else:
                response.status = robot_command_pb2.RobotCommandResponse.STATUS_OK
                accepted = True
                if kind == "velocity":
                    self.state.body.command(Command(CommandMode.VELOCITY, *velocity, end - now_robot), now_robot, now_robot)
                elif kind == "stop":
                    self.state.body.stop()
                elif kind == "safe_power_off":
                    self.state.body.stop()
                    self.state.powered = False
                elif kind == "trajectory":
                    goal = command.synchronized_command.mobility_command.se2_trajectory_request.trajectory.points[-1].pose
                    pose = self.state.body.pose
                    dx, dy = goal.position.x - pose.x, goal.position.y - pose.y
                    c, s_ = math.cos(pose.yaw), math.sin(pose.yaw)
                    move = (c * dx + s_ * dy, -s_ * dx + c * dy, math.atan2(math.sin(goal.angle - pose.yaw), math.cos(goal.angle - pose.yaw)))
                    self.state.body.command(Command(CommandMode.DISPLACEMENT, *move, end - now_robot), now_robot, now_robot)
            self.state.commands.append(RecordedCommand(kind, now_robot, end, velocity, accepted))
        populate_response_header(response, request)
        return response

    def RobotCommandFeedback(self, request, context):
        response = robot_command_pb2.RobotCommandFeedbackResponse()
        commands = self.state.commands
        kind = commands[request.robot_command_id - 1].kind if 0 < request.robot_command_id <= len(commands) else ""
        if kind == "safe_power_off":
            response.feedback.full_body_feedback.safe_power_off_feedback.status = 1  # STATUS_POWERED_OFF
            response.feedback.full_body_feedback.status = 1
        else:
            mobility = response.feedback.synchronized_feedback.mobility_command_feedback
            mobility.status = 1  # STATUS_PROCESSING
            if kind == "sit":
                mobility.sit_feedback.status = 1  # STATUS_IS_SITTING
            else:
                mobility.stand_feedback.status = 1  # STATUS_IS_STANDING
        populate_response_header(response, request)
        return response

    def ClearBehaviorFault(self, request, context):
        response = robot_command_pb2.ClearBehaviorFaultResponse(status=1)
        populate_response_header(response, request)
        return response

    # -- images ---------------------------------------------------------------------------
    def ListImageSources(self, request, context):
        response = image_pb2.ListImageSourcesResponse()
        rows, cols = self.state.image_size
        for name in CAMERAS:
            source = response.image_sources.add(name=name, rows=rows, cols=cols)
            if self.state.intrinsics:
                _set_intrinsics(source.pinhole.intrinsics, self.calibration[name])
            source.pixel_formats.append(image_pb2.Image.PIXEL_FORMAT_GREYSCALE_U8)
            if not self.state.greyscale_only:
                source.pixel_formats.append(image_pb2.Image.PIXEL_FORMAT_RGB_U8)
        populate_response_header(response, request)
        return response

    def GetImage(self, request, context):
        if self.state.silent_s:
            time.sleep(self.state.silent_s)
        response = image_pb2.GetImageResponse()
        if self.state.image_error:
            populate_response_header(response, request, error_code=2, error_msg="image service fault")  # CODE_INTERNAL_SERVER_ERROR
            return response
        wants_rgb = [r.pixel_format == image_pb2.Image.PIXEL_FORMAT_RGB_U8 for r in request.image_requests]
        if any(wants_rgb) and self.state.greyscale_only:
            for image_request in request.image_requests:
                reply = response.image_responses.add()
                reply.source.name = image_request.image_source_name
                reply.status = image_pb2.ImageResponse.STATUS_UNSUPPORTED_PIXEL_FORMAT_REQUESTED
            populate_response_header(response, request)
            return response
        with self.lock:
            self.state.body.advance(self.state.robot_now())
            pose = self.state.body.pose
            captured = self.state.robot_now() - self.state.stale_images_s
            views = self.render(pose.x, pose.y, pose.yaw)
        if self.state.image_delay_s:
            time.sleep(self.state.image_delay_s)
        rows, cols = self.state.image_size
        for image_request, rgb in zip(request.image_requests, wants_rgb):
            name = image_request.image_source_name
            image = views[name]
            reply = response.image_responses.add(status=image_pb2.ImageResponse.STATUS_OK)
            reply.source.name, reply.source.rows, reply.source.cols = name, rows, cols
            if self.state.intrinsics:
                _set_intrinsics(reply.source.pinhole.intrinsics, self.calibration[name])
            reply.shot.acquisition_time.CopyFrom(_ts(captured))
            reply.shot.frame_name_image_sensor = name
            if rgb:
                pixels, fmt = image, image_pb2.Image.PIXEL_FORMAT_RGB_U8
            else:
                pixels, fmt = greyscale(image), image_pb2.Image.PIXEL_FORMAT_GREYSCALE_U8
            reply.shot.image.CopyFrom(image_pb2.Image(rows=rows, cols=cols, data=pixels.tobytes(),
                                                       format=image_pb2.Image.FORMAT_RAW, pixel_format=fmt))
            _set_body_to_sensor(reply.shot.transforms_snapshot, name, self.calibration[name])
        populate_response_header(response, request)
        return response


def _client_name(request) -> str:
    return request.header.client_name or "unknown"


def _describe(command) -> tuple[str, tuple[float, float, float] | None, float | None]:
    mobility = command.synchronized_command.mobility_command
    end = None
    if command.HasField("full_body_command"):
        body = command.full_body_command
        if body.HasField("stop_request"):
            return "stop", None, None
        if body.HasField("safe_power_off_request"):
            return "safe_power_off", None, None
    if mobility.HasField("se2_velocity_request"):
        req = mobility.se2_velocity_request
        end = req.end_time.seconds + req.end_time.nanos / 1e9
        return "velocity", (req.velocity.linear.x, req.velocity.linear.y, req.velocity.angular), end
    if mobility.HasField("se2_trajectory_request"):
        req = mobility.se2_trajectory_request
        end = req.end_time.seconds + req.end_time.nanos / 1e9
        return "trajectory", None, end
    if mobility.HasField("stand_request"):
        return "stand", None, None
    if mobility.HasField("sit_request"):
        return "sit", None, None
    return "other", None, None


def _set_intrinsics(intrinsics, camera: PinholeCamera) -> None:
    intrinsics.focal_length.x = camera.fx
    intrinsics.focal_length.y = camera.fy
    intrinsics.principal_point.x = camera.cx
    intrinsics.principal_point.y = camera.cy


def _set_body_to_sensor(snapshot, name: str, camera: PinholeCamera) -> None:
    """The frame tree edge body -> sensor (``parent_tform_child`` = body_tform_sensor)."""
    w, x, y, z = rotation_quat(camera.body_R_sensor)
    edge = snapshot.child_to_parent_edge_map[name]
    edge.parent_frame_name = "body"
    position = camera.body_t_sensor
    edge.parent_tform_child.position.CopyFrom(geometry_pb2.Vec3(x=float(position[0]), y=float(position[1]), z=float(position[2])))
    edge.parent_tform_child.rotation.CopyFrom(geometry_pb2.Quaternion(w=w, x=x, y=y, z=z))
    snapshot.child_to_parent_edge_map["body"].parent_frame_name = ""


#: The faults ``SimulatedSpot.inject`` takes, with their default seconds (None: no argument).
FAULTS = {"image_slow": 0.3, "image_error": None, "clock_jump": 2.0, "rpc_timeout": 3.0, "lease_taken": None,
          "estop": None, "power_off": None, "clear": None}


def parse_spot_fault(spec: str) -> tuple[str, float | None]:
    """``kind[:seconds]`` -> (kind, seconds or the kind's default); ValueError naming what is wrong."""
    kind, _, arg = spec.partition(":")
    if kind not in FAULTS:
        raise ValueError(f"unknown fault {spec[:60]!r}: one of {', '.join(FAULTS)}")
    if arg and FAULTS[kind] is None:
        raise ValueError(f"fault {kind} takes no argument")
    try:
        value = float(arg) if arg else FAULTS[kind]
    except ValueError:
        raise ValueError(f"fault {spec[:60]!r}: {arg[:20]!r} is not a number of seconds") from None
    if value is not None and not (math.isfinite(value) and abs(value) <= 3600):
        raise ValueError(f"fault {spec[:60]!r}: seconds must be finite, at most 3600")
    return kind, value


class SimulatedSpot:
    """``with SimulatedSpot(certs) as spot: spot.port`` -> a TLS gRPC server on 127.0.0.1.

    ``world`` (a ``sim.world.World``; None: the mock's default room) is what its cameras see."""

    def __init__(self, certs: Certs, state: SpotState | None = None, world=None, port: int = 0) -> None:
        self.certs = certs
        self.state = state or SpotState()
        self.rig = SpotRig(image_size=self.state.image_size)
        self.world = world
        placed = {world.target_body: world.target_pose} if world is not None and world.target_pose else None
        scene_args = (dict(body_poses=placed, target_body=world.target_body, others=world.others)
                      if world is not None else {})
        # MuJoCo's GL context belongs to the thread that made it: one thread renders everything.
        self._render_pool = futures.ThreadPoolExecutor(max_workers=1)
        self.renderer = self._render_pool.submit(self.rig.renderer, world.scene if world is not None else None,
                                                 **scene_args).result()
        if world is not None and world.seed is not None:  # a randomised world: its room, chairs and clutter
            from sim.procedural import RandomWorld

            self.on_render_thread(RandomWorld.sample(world.seed).apply, self.renderer)
        # Where the world's target stands and its goal pose (None without a world), read once.
        self.target_pose = self.on_render_thread(self.renderer.body_pose, world.target_body) if world is not None else None
        self.goal_pose = world.goal_pose(self.target_pose) if world is not None else None
        self.servicers = _Servicers(self.state, self._render, self.rig.calibration)
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        for adder in (auth_service_pb2_grpc.add_AuthServiceServicer_to_server,
                      directory_service_pb2_grpc.add_DirectoryServiceServicer_to_server,
                      robot_id_service_pb2_grpc.add_RobotIdServiceServicer_to_server,
                      time_sync_service_pb2_grpc.add_TimeSyncServiceServicer_to_server,
                      estop_service_pb2_grpc.add_EstopServiceServicer_to_server,
                      lease_service_pb2_grpc.add_LeaseServiceServicer_to_server,
                      power_service_pb2_grpc.add_PowerServiceServicer_to_server,
                      robot_state_service_pb2_grpc.add_RobotStateServiceServicer_to_server,
                      robot_command_service_pb2_grpc.add_RobotCommandServiceServicer_to_server,
                      image_service_pb2_grpc.add_ImageServiceServicer_to_server):
            adder(self.servicers, self.server)
        credentials = grpc.ssl_server_credentials([(certs.server_key.read_bytes(), certs.server_cert.read_bytes())])
        self.port = self.server.add_secure_port(f"127.0.0.1:{port}", credentials)
        if not self.port:
            raise UserError(f"port {port} on 127.0.0.1 is taken: pick another with --port, or 0 for a free one")

    def __enter__(self) -> "SimulatedSpot":
        self.server.start()
        self._watchdog_stop = threading.Event()
        threading.Thread(target=self._watchdog, name="simulated-spot-estop", daemon=True).start()
        return self

    def _watchdog(self) -> None:
        # The robot cuts power by itself when its e-stop endpoint stops checking in.
        while not self._watchdog_stop.wait(0.05):
            with self.servicers.lock:
                self.servicers._estop_tick()

    def _render(self, x: float, y: float, yaw: float) -> dict:
        return self._render_pool.submit(self.renderer.render, x, y, yaw).result()

    def on_render_thread(self, function, *args):
        """``function(*args)`` on the thread that owns the renderer's GL context."""
        return self._render_pool.submit(function, *args).result()

    def views_at(self, pose: tuple[float, float, float]) -> dict:
        """The four views at ``pose`` as the driver makes them (RGB unless the cameras are greyscale only)."""
        from drivers.spot_images import assemble_views

        images = self._render(*pose)
        if self.state.greyscale_only:
            images = {name: greyscale(image) for name, image in images.items()}
        return assemble_views(images, self.rig.stitcher)

    def __exit__(self, *exc: object) -> None:
        self._watchdog_stop.set()
        self.server.stop(grace=0.5).wait()
        self._render_pool.submit(self.renderer.close).result()
        self._render_pool.shutdown()

    def inject(self, spec: str) -> None:
        """A fault on the robot, as ``kind[:arg]`` (``FAULTS``): what a real Spot can do to a run."""
        kind, value = parse_spot_fault(spec)
        state = self.state
        with self.servicers.lock:
            if kind == "image_slow":
                state.image_delay_s = value
            elif kind == "image_error":
                state.image_error = True
            elif kind == "clock_jump":
                state.clock_skew_s += value
            elif kind == "rpc_timeout":
                state.silent_s = value
            elif kind == "lease_taken":
                state.lease_holder, state.lease_sequence = "tablet", state.lease_sequence + 1
                state.lease_log.append(("taken", "tablet", state.robot_now()))
            elif kind == "estop":
                state.estop_cut, state.powered = True, False
                state.body.stop()
            elif kind == "power_off":
                state.powered = False
                state.body.stop()
            elif kind == "clear":
                state.image_delay_s, state.image_error, state.silent_s = 0.0, False, 0.0

    @property
    def estop_cut(self) -> bool:
        self.servicers._estop_tick()
        return self.state.estop_cut


def build_parser():
    import argparse

    from configs.loader import int_in

    parser = argparse.ArgumentParser(prog="lm-mock-robot --spot",
                                     description="A simulated Spot on 127.0.0.1 for lm-run --robot spot.")
    parser.add_argument("--world", help="map1 ... map5, random:<seed>, or a world YAML file (default mock.world)")
    parser.add_argument("--start", metavar="R,A,O", help="where the body starts around the goal pose (default mock.start)")
    parser.add_argument("--port", type=int_in(0, 65535), default=0, help="TCP port on 127.0.0.1 (0: a free one)")
    parser.add_argument("--certs", metavar="DIR", help="write the CA and server certificate here (default: a temporary "
                                                       "directory, removed at exit)")
    parser.add_argument("--goal-out", metavar="DIR", help="write the world's goal views here, as the driver makes them")
    parser.add_argument("--image-size", default="480x640", help="HEIGHTxWIDTH of each body camera (default 480x640)")
    parser.add_argument("--rgb", action="store_true", help="colour body cameras (default greyscale only, as on most "
                                                            "Spot units)")
    parser.add_argument("--clock-skew", type=float, default=3.25, help="seconds the robot's clock runs ahead of ours")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:S][@T]",
                        help=f"inject a fault T seconds after start (one of {', '.join(FAULTS)}), e.g. image_slow:0.3@5")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``lm-mock-robot --spot``: serve until SIGINT or SIGTERM, saying how to reach it."""
    import os
    import signal
    import tempfile
    from pathlib import Path

    from configs.errors import add_debug_flag, run_reporting_errors
    from configs.loader import check_output_dir, parse_image_size
    from drivers.mock import start_overrides
    from sim.mock_episodes import start_list
    from sim.fault_schedule import parse_fault
    from sim.settings import load_sim_config
    from sim.spot_certs import make_certs
    from sim.world import load_world

    parser = build_parser()
    add_debug_flag(parser)
    args = parser.parse_args(argv)

    def serve() -> int:
        from runtime.goal import save_goal_dir

        mock = load_sim_config(None, start_overrides(args.start) if args.start else []).mock
        if not math.isfinite(args.clock_skew) or abs(args.clock_skew) > 3600:
            raise UserError(f"--clock-skew {args.clock_skew!r} must be seconds in [-3600, 3600]")
        for path, flag in ((args.certs, "--certs"), (args.goal_out, "--goal-out")):
            if path:
                check_output_dir(path, flag)
        try:
            faults = [parse_fault(text) for text in args.fault]
            for _, spec in faults:
                parse_spot_fault(spec)
        except ValueError as exc:
            raise UserError(f"--fault: {exc}") from None
        world = load_world(args.world or mock.world)
        size = parse_image_size(args.image_size)
        temporary = None if args.certs else tempfile.TemporaryDirectory(prefix="lastmeter-spot-")
        certs = make_certs(Path(args.certs or temporary.name))
        state = SpotState(username=os.environ.get("BOSDYN_CLIENT_USERNAME", "user"),
                          password=os.environ.get("BOSDYN_CLIENT_PASSWORD", "secret"), clock_skew_s=args.clock_skew,
                          greyscale_only=not args.rgb, image_size=size)
        stopping = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stopping.set())
        try:
            with SimulatedSpot(certs, state, world, port=args.port) as spot:
                goal = spot.goal_pose
                start = start_list(world, goal, mock.start.values, mock.start_pose, repeat=True)[0]
                with spot.servicers.lock:
                    state.body = PlanarBody(Pose(*start.pose))
                if args.goal_out:
                    save_goal_dir(spot.views_at(goal), args.goal_out)
                print(f"simulated Spot in {world.name} on 127.0.0.1:{spot.port}: lm-run --robot spot --hostname "
                      f"127.0.0.1 --port {spot.port} --cert {certs.ca_cert}"
                      + (f" --goal {args.goal_out}" if args.goal_out else "")
                      + f" --model BUNDLE (user {state.username!r}, password from BOSDYN_CLIENT_PASSWORD or "
                        f"'secret'; Ctrl-C stops it)", flush=True)
                for at, spec in faults:
                    timer = threading.Timer(at, spot.inject, (spec,))
                    timer.daemon = True
                    timer.start()
                stopping.wait()
        finally:
            if temporary is not None:
                temporary.cleanup()
        return 0

    return run_reporting_errors("lm-mock-robot --spot", serve, debug=args.debug)


if __name__ == "__main__":
    import sys

    sys.exit(main())
