"""The mock robot's camera rig, defined once: the renderer places these cameras in every scene and
the object-centric recipe stores the same rig in its checkpoint (``runtime.geometry``).

Four cameras at Spot's body camera positions, roughly (the stitched front pair at the nose, the
sides mid-body, the back camera at the rear), 0.55 m up and tilted 7 degrees down. Each is
110 degrees wide, so neighbouring views overlap by 20 degrees, as Spot's do (its stitched front
view alone is about 120 degrees): a target is never in a blind sector between two views.
"""

from __future__ import annotations

from runtime.geometry import CameraGeometry, GeometrySpec

#: Horizontal (and, the views being square, vertical) field of view of every mock camera (deg).
MOCK_HFOV_DEG = 110.0
#: Tilt below the horizon (deg) and height above the floor (m) of every mock camera.
MOCK_PITCH_DEG = 7.0
MOCK_HEIGHT_M = 0.55

MOCK_CAMERAS = (
    CameraGeometry("front", 0.0, MOCK_HFOV_DEG, MOCK_PITCH_DEG, MOCK_HEIGHT_M, 0.45, 0.0),
    CameraGeometry("left", 90.0, MOCK_HFOV_DEG, MOCK_PITCH_DEG, MOCK_HEIGHT_M, 0.0, 0.12),
    CameraGeometry("right", -90.0, MOCK_HFOV_DEG, MOCK_PITCH_DEG, MOCK_HEIGHT_M, 0.0, -0.12),
    CameraGeometry("back", 180.0, MOCK_HFOV_DEG, MOCK_PITCH_DEG, MOCK_HEIGHT_M, -0.45, 0.0),
)


def mock_geometry_spec() -> GeometrySpec:
    """The geometry features' specification for the mock's cameras (the recipe's default)."""
    return GeometrySpec(cameras=MOCK_CAMERAS)


def camera_quat(cam: CameraGeometry) -> tuple[float, float, float, float]:
    """MuJoCo orientation (w, x, y, z) of a camera that looks along its yaw, tilted down by its pitch.

    A MuJoCo camera looks along its -z axis with x to the image's right and y up.
    """
    import math

    import numpy as np

    yaw, pitch = math.radians(cam.yaw_deg), math.radians(cam.pitch_deg)
    forward = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    z = -forward
    y = np.cross(z, right)
    rotation = np.stack([right, y, z], axis=1)  # columns: the camera's axes in the body frame
    w = math.sqrt(max(0.0, 1 + np.trace(rotation))) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + rotation[0, 0] - rotation[1, 1] - rotation[2, 2])) / 2,
                      rotation[2, 1] - rotation[1, 2])
    yq = math.copysign(math.sqrt(max(0.0, 1 - rotation[0, 0] + rotation[1, 1] - rotation[2, 2])) / 2,
                       rotation[0, 2] - rotation[2, 0])
    zq = math.copysign(math.sqrt(max(0.0, 1 - rotation[0, 0] - rotation[1, 1] + rotation[2, 2])) / 2,
                       rotation[1, 0] - rotation[0, 1])
    return (w, x, yq, zq)
