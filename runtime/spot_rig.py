"""The geometry features' cameras for Spot's four views, from the body cameras' own calibration.

The driver turns five body-camera images into four views (``drivers.spot_images.assemble_views``):
the side and back cameras rotated upright, the two front cameras stitched into a virtual pinhole
camera between them, level and looking straight ahead. This module describes each of those views
as the geometry features need it (``runtime.geometry.CameraGeometry``: heading, width, tilt, height,
place), from the same description the driver reads on the robot (``PinholeCamera``: intrinsics
and body-to-sensor transform, ``drivers.spot.read_calibration``) and the stitcher's settings. The
simulated Spot's rig is described the same way (``sim/spot_rig.py``), so training and the robot
compute the features from one description.

What a ``CameraGeometry`` cannot hold is refused rather than approximated: a camera still rolled
after its upright rotation, pixels that are not square, a principal point away from the centre.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from configs.errors import UserError
from drivers.spot_images import FRONT_LEFT, FRONT_RIGHT, SINGLE_SOURCES, SOURCES, UPRIGHT_DEG, PinholeCamera
from runtime.geometry import CameraGeometry

#: The most a view may stay rolled after its upright rotation, differ in fx and fy, or have its
#: principal point off the centre (as a share of the image size), for one CameraGeometry to hold it.
MAX_ROLL_DEG = 2.0
MAX_ASPECT_ERROR = 0.02
MAX_CENTRE_SHARE = 0.03


def upright_axes(camera: PinholeCamera, upright_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The body-frame directions of the upright image's right, down and optical axis."""
    rotation = np.asarray(camera.body_R_sensor, dtype=float)
    right, down, forward = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    # The image is turned by ``upright_deg`` counter-clockwise on screen (x right, y down): its new
    # right is what lay that angle clockwise of the old right, its new down likewise.
    angle = math.radians(upright_deg)
    return (math.cos(angle) * right + math.sin(angle) * down,
            -math.sin(angle) * right + math.cos(angle) * down, forward)


def roll_deg(right: np.ndarray, forward: np.ndarray) -> float:
    """How far the image's right axis is turned about the optical axis from level (deg, towards the
    image's down positive)."""
    level_right = np.cross(forward, [0.0, 0.0, 1.0])
    level_right /= max(float(np.linalg.norm(level_right)), 1e-12)  # a camera looking straight down has none
    level_down = np.cross(forward, level_right)
    return math.degrees(math.atan2(float(right @ level_down), float(right @ level_right)))


def single_view_geometry(view: str, camera: PinholeCamera, upright_deg: float, body_height_m: float) -> CameraGeometry:
    """A side or back view: its camera as the upright image sees it."""
    right, _, forward = upright_axes(camera, upright_deg)
    roll = roll_deg(right, forward)
    if abs(roll) > MAX_ROLL_DEG:
        raise ValueError(f"{view} camera is rolled {roll:.1f} deg after its upright rotation (at most {MAX_ROLL_DEG:g})")
    if abs(camera.fx - camera.fy) > MAX_ASPECT_ERROR * camera.fx:
        raise ValueError(f"{view} camera's pixels are not square (fx {camera.fx:.1f}, fy {camera.fy:.1f})")
    for centre, size, axis in ((camera.cx, camera.cols, "x"), (camera.cy, camera.rows, "y")):
        if abs(centre - size / 2) > MAX_CENTRE_SHARE * size:
            raise ValueError(f"{view} camera's principal point {axis} {centre:.1f} is off the image centre {size / 2:g}")
    width = camera.rows if int(round(upright_deg)) % 180 else camera.cols
    return CameraGeometry(
        view, yaw_deg=math.degrees(math.atan2(forward[1], forward[0])),
        hfov_deg=math.degrees(2 * math.atan((width / 2) / camera.fx)),
        pitch_deg=math.degrees(math.asin(max(-1.0, min(1.0, -float(forward[2]))))),
        height_m=body_height_m + float(camera.body_t_sensor[2]),
        x_m=float(camera.body_t_sensor[0]), y_m=float(camera.body_t_sensor[1]))


def front_view_geometry(front_left: PinholeCamera, front_right: PinholeCamera, fov_deg: float,
                        body_height_m: float) -> CameraGeometry:
    """The stitched front view: the stitcher's virtual camera, level, between the two front cameras."""
    origin = (np.asarray(front_left.body_t_sensor, float) + np.asarray(front_right.body_t_sensor, float)) / 2
    return CameraGeometry("front", yaw_deg=0.0, hfov_deg=fov_deg, pitch_deg=0.0,
                          height_m=body_height_m + float(origin[2]), x_m=float(origin[0]), y_m=float(origin[1]))


def spot_view_geometry(calibration: Mapping[str, PinholeCamera], front_fov_deg: float,
                       body_height_m: float) -> tuple[CameraGeometry, ...]:
    """The four views' cameras (front, left, right, back) from the five body cameras' calibration;
    ``body_height_m``: the body frame's origin above the floor (the robot standing)."""
    missing = [name for name in (FRONT_LEFT, FRONT_RIGHT, *SINGLE_SOURCES) if name not in calibration]
    if missing:
        raise ValueError(f"no calibration for {', '.join(missing)}")
    singles = {SOURCES[name]: single_view_geometry(SOURCES[name], calibration[name], UPRIGHT_DEG[name], body_height_m)
               for name in SINGLE_SOURCES}
    front = front_view_geometry(calibration[FRONT_LEFT], calibration[FRONT_RIGHT], front_fov_deg, body_height_m)
    return (front, singles["left"], singles["right"], singles["back"])


#: How far a robot's camera may be from the bundle's before the features use the robot's own.
ANGLE_TOLERANCE_DEG = 2.0
PLACE_TOLERANCE_M = 0.03


def camera_differences(bundle: tuple[CameraGeometry, ...], robot: tuple[CameraGeometry, ...]) -> list[str]:
    """What differs between the bundle's cameras and the robot's beyond the tolerances, one text a
    camera (e.g. "left: pitch 15.0 deg on the robot, 7.0 in the bundle")."""
    robot_by_view = {camera.view: camera for camera in robot}
    out = []
    for mine in bundle:
        theirs = robot_by_view.get(mine.view)
        if theirs is None:
            out.append(f"{mine.view}: no such camera on the robot")
            continue
        parts = []
        for name, unit, tolerance in (("yaw_deg", "deg", ANGLE_TOLERANCE_DEG), ("hfov_deg", "deg", ANGLE_TOLERANCE_DEG),
                                      ("pitch_deg", "deg", ANGLE_TOLERANCE_DEG), ("height_m", "m", PLACE_TOLERANCE_M),
                                      ("x_m", "m", PLACE_TOLERANCE_M), ("y_m", "m", PLACE_TOLERANCE_M)):
            a, b = getattr(theirs, name), getattr(mine, name)
            gap = abs(math.remainder(a - b, 360.0)) if name == "yaw_deg" else abs(a - b)
            if gap > tolerance:
                parts.append(f"{name.rsplit('_', 1)[0]} {a:.2f} {unit} on the robot, {b:.2f} in the bundle")
        if parts:
            out.append(f"{mine.view}: " + ", ".join(parts))
    return out


def apply_robot_calibration(policy, driver, config, say) -> None:
    """A geometry bundle on Spot: compare its cameras with the robot's own calibration (read from the
    first image responses) and, where they differ beyond the tolerances, compute the features with
    the robot's (``spot.calibration: robot``) or refuse in one line (``refuse``)."""
    calibration = getattr(driver, "calibration", None)
    if not calibration:
        say(f"the robot reported no camera calibration: the features use the bundle's {policy.spec.rig} rig as it is")
        return
    try:
        robot = spot_view_geometry(calibration, config.spot.front_fov_deg, config.spot.body_height_m)
    except ValueError as exc:
        raise UserError(f"the robot's camera calibration cannot be used for the geometry features: {exc}") from None
    differences = camera_differences(policy.spec.cameras, robot)
    if not differences:
        say(f"the robot's camera calibration matches the bundle's {policy.spec.rig} rig")
        return
    if config.spot.calibration == "refuse":
        raise UserError(f"the robot's cameras differ from the bundle's {policy.spec.rig} rig ({differences[0]}"
                        f"{f'; {len(differences) - 1} more' if len(differences) > 1 else ''}): use a bundle made for "
                        "this robot's rig, or --set spot.calibration=robot")
    policy.use_cameras(robot)
    say(f"the features use the robot's own camera calibration, which differs from the bundle's {policy.spec.rig} rig: "
        + "; ".join(differences))
