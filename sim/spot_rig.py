"""Spot's body-camera rig in the simulator, beside the mock's four ideal cameras (``sim/rig.py``).

Five cameras at Spot's mount positions (frontleft, frontright, left, right, back), 640x480, pinhole,
described as the Spot SDK reports them: an ImageSource pinhole model (focal length, principal
point) and a body-to-sensor transform from the frame tree (``drivers.spot_images.PinholeCamera``,
the optical frame: z forward, x right, y down). The two front cameras look across the nose and
are rolled by 78 and 102 degrees, the right camera is mounted upside down, as on the robot. The
numbers are rounded values of the kind a Spot reports, not one robot's calibration: a real robot's
own calibration is read from its image responses at start-up.

The views are made from the rendered cameras by the driver's own code (``assemble_views``: the
front view stitched by ``FrontStitcher``, never rendered directly), and the geometry features'
cameras come from the same calibration (``runtime.spot_rig.spot_view_geometry``), so what the
simulator trains on is what the robot computes. Greyscale by default, as most Spot units' body
cameras are; RGB as an option.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from configs.errors import UserError
from drivers.spot import SpotConfig
from drivers.spot_images import CAMERA_SOURCES, FRONT_LEFT, FRONT_RIGHT, FrontStitcher, PinholeCamera, assemble_views
from runtime.geometry import GeometrySpec
from runtime.spot_rig import spot_view_geometry

#: Rows and columns of every body camera's image, and its focal length there (px); at another
#: image size the same lens has the focal length scaled with the width.
SPOT_IMAGE_SIZE = (480, 640)
SPOT_FOCAL_PX = 330.0


@dataclass(frozen=True)
class SpotMount:
    """One body camera: position in the body frame (m), where its optical axis points (heading
    and tilt below the horizon, deg) and its roll about that axis (deg)."""

    source: str
    position: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float
    roll_deg: float


SPOT_MOUNTS = (
    SpotMount(FRONT_LEFT, (0.42, 0.04, 0.03), -22.0, 20.0, 78.0),
    SpotMount(FRONT_RIGHT, (0.42, -0.04, 0.03), 22.0, 20.0, 102.0),
    SpotMount("left_fisheye_image", (-0.10, 0.11, 0.0), 90.0, 15.0, 0.0),
    SpotMount("right_fisheye_image", (-0.10, -0.11, 0.0), -90.0, 15.0, 180.0),
    SpotMount("back_fisheye_image", (-0.43, 0.0, 0.03), 180.0, 15.0, 0.0),
)


def body_R_sensor(mount: SpotMount) -> np.ndarray:
    """The optical frame's axes (columns: x right, y down, z forward) in the body frame."""
    yaw, pitch, roll = (math.radians(v) for v in (mount.yaw_deg, mount.pitch_deg, mount.roll_deg))
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), -math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(forward, right)
    # Rolled by ``roll`` about the optical axis: the image's right turns towards its down.
    return np.stack([math.cos(roll) * right + math.sin(roll) * down,
                     -math.sin(roll) * right + math.cos(roll) * down, forward], axis=1)


def spot_calibration(image_size: tuple[int, int] = SPOT_IMAGE_SIZE) -> dict[str, PinholeCamera]:
    """Each body camera as the simulated Spot reports it (and the renderer places it), its images
    ``image_size`` (rows, columns) through the same lens."""
    rows, cols = image_size
    focal_px = SPOT_FOCAL_PX * cols / SPOT_IMAGE_SIZE[1]
    return {mount.source: PinholeCamera(fx=focal_px, fy=focal_px, cx=cols / 2, cy=rows / 2, rows=rows, cols=cols,
                                        body_R_sensor=body_R_sensor(mount), body_t_sensor=np.array(mount.position))
            for mount in SPOT_MOUNTS}


def mujoco_quat(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """MuJoCo orientation (w, x, y, z) of a camera with optical axes ``rotation`` (a MuJoCo camera
    looks along its -z with y up: the optical frame with y and z flipped)."""
    return rotation_quat(rotation @ np.diag([1.0, -1.0, -1.0]))


def rotation_quat(matrix: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z) of a rotation matrix."""
    w = math.sqrt(max(0.0, 1 + np.trace(matrix))) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + matrix[0, 0] - matrix[1, 1] - matrix[2, 2])) / 2, matrix[2, 1] - matrix[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - matrix[0, 0] + matrix[1, 1] - matrix[2, 2])) / 2, matrix[0, 2] - matrix[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - matrix[0, 0] - matrix[1, 1] + matrix[2, 2])) / 2, matrix[1, 0] - matrix[0, 1])
    return (w, x, y, z)


class SpotRig:
    """The five cameras, their stitcher and the geometry features' description of the four views."""

    def __init__(self, spot: SpotConfig | None = None, greyscale: bool = True,
                 image_size: tuple[int, int] = SPOT_IMAGE_SIZE) -> None:
        """``spot``: the driver's settings (the stitched front view's size and width, the body's
        height above the floor), so that the rig makes the views and features the driver does."""
        spot = spot or SpotConfig()
        self.greyscale = greyscale
        self.image_size = image_size
        body_height_m = self.body_height_m = spot.body_height_m
        self.calibration = spot_calibration(image_size)
        self.stitcher = FrontStitcher(self.calibration[FRONT_LEFT], self.calibration[FRONT_RIGHT], spot.front_size,
                                      spot.front_fov_deg, spot.front_plane_m)
        self.spec = GeometrySpec(cameras=spot_view_geometry(self.calibration, spot.front_fov_deg, body_height_m), rig="spot")

    def camera_specs(self):
        """The body cameras for ``sim.scene.SceneRenderer`` (``extra_cameras``), placed above the floor."""
        from sim.scene import CameraSpec

        rows = self.image_size[0]
        fovy = math.degrees(2 * math.atan((rows / 2) / self.calibration[FRONT_LEFT].fy))
        return tuple(CameraSpec(name, (float(c.body_t_sensor[0]), float(c.body_t_sensor[1]),
                                       float(c.body_t_sensor[2]) + self.body_height_m),
                                mujoco_quat(c.body_R_sensor), fovy)
                     for name, c in self.calibration.items())

    def renderer(self, scene, **kwargs):
        """A ``SceneRenderer`` of the five body cameras in ``scene``."""
        from sim.scene import SceneRenderer

        return SceneRenderer(scene, self.image_size, views=CAMERA_SOURCES, extra_cameras=self.camera_specs(), **kwargs)

    def camera_images(self, renderer, x: float, y: float, yaw: float) -> dict[str, np.ndarray]:
        """The five cameras' images at a pose, as the image service sends them (greyscale: (H, W))."""
        images = renderer.render(x, y, yaw)
        if self.greyscale:
            return {name: greyscale(image) for name, image in images.items()}
        return images

    def views(self, renderer, x: float, y: float, yaw: float) -> dict[str, np.ndarray]:
        """The four views at a pose, made as the driver makes them."""
        return assemble_views(self.camera_images(renderer, x, y, yaw), self.stitcher)

    def target_masks(self, renderer, x: float, y: float, yaw: float, category: bool = False) -> dict[str, np.ndarray]:
        """Each view's boolean target mask (the simulator's segmentation; ``category``: of every
        object of the target's kind), through the same assembly."""
        masks = {name: renderer.target_mask(name, x, y, yaw, category).astype(np.uint8) * 255 for name in CAMERA_SOURCES}
        return {view: mask > 127 for view, mask in assemble_views(masks, self.stitcher).items()}


def greyscale(image: np.ndarray) -> np.ndarray:
    """An RGB render as a greyscale body camera gives it: one channel, ITU-R BT.601 luma."""
    weights = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return np.clip(image.astype(np.float32) @ weights + 0.5, 0, 255).astype(np.uint8)


#: Sides (px) a simulated body camera may have: as ``spot.front_size`` allows.
CAMERA_SIDE_PX = (16, 4096)


@dataclass(frozen=True)
class SpotCameras:
    """``--rig spot``: Spot's five body cameras at ``size`` (rows, columns), greyscale or colour,
    assembled into the four views as the Spot driver assembles them."""

    size: tuple[int, int]
    greyscale: bool = True

    def __post_init__(self) -> None:
        if not all(CAMERA_SIDE_PX[0] <= side <= CAMERA_SIDE_PX[1] for side in self.size):
            raise UserError(f"Spot's body cameras at {self.size[0]}x{self.size[1]}: each side must be "
                            f"{CAMERA_SIDE_PX[0]} to {CAMERA_SIDE_PX[1]} px (a real Spot's are 480x640)")

    def describe(self) -> str:
        """As the recording's metadata and lm-eval's report name them: ``greyscale 240x320``."""
        return f"{'greyscale' if self.greyscale else 'rgb'} {self.size[0]}x{self.size[1]}"

    @classmethod
    def parse(cls, text: str) -> "SpotCameras | None":
        """``describe``'s text back (None where it is not such a text)."""
        match = re.fullmatch(r"(greyscale|rgb) ([0-9]{1,5})x([0-9]{1,5})", text)
        if not match:
            return None
        size = (int(match.group(2)), int(match.group(3)))
        if not all(CAMERA_SIDE_PX[0] <= side <= CAMERA_SIDE_PX[1] for side in size):
            return None
        return cls(size, match.group(1) == "greyscale")

    def rig(self) -> "SpotRig":
        return SpotRig(greyscale=self.greyscale, image_size=self.size)


_WORLD_RENDERERS: dict = {}


def spot_procedural_renderer(rig: SpotRig):
    """This process's renderer of the rig's five cameras in the procedural scene, one per camera
    size (building the GL context is the slow part): ``RandomWorld.apply`` makes a world in it, as
    ``sim.procedural.procedural_renderer`` is for the mock's cameras."""
    from sim.procedural import OTHER_CHAIR_BODIES, scene_path

    key = ("random", tuple(rig.image_size), rig.body_height_m)
    if key not in _WORLD_RENDERERS:
        _WORLD_RENDERERS[key] = rig.renderer(scene_path(), others=OTHER_CHAIR_BODIES)
    return _WORLD_RENDERERS[key]


def spot_world_renderer(rig: SpotRig, world_name: str):
    """This process's renderer of the rig's five cameras in a world named as recordings and tasks
    name it: ``random:<seed>`` or ``random world <seed>`` (the procedural scene, the world made in
    it), or a world file or name (one renderer per world)."""
    from sim.world import RANDOM_PREFIX, RANDOM_WORLD_NAME, load_world

    if world_name.startswith((RANDOM_PREFIX, RANDOM_WORLD_NAME)):
        from sim.procedural import RandomWorld

        seed = world_name[len(RANDOM_PREFIX if world_name.startswith(RANDOM_PREFIX) else RANDOM_WORLD_NAME):]
        renderer = spot_procedural_renderer(rig)
        RandomWorld.sample(int(seed)).apply(renderer)
        return renderer
    world = load_world(world_name)
    key = (str(world.path), tuple(rig.image_size), rig.body_height_m)
    if key not in _WORLD_RENDERERS:
        placed = {world.target_body: world.target_pose} if world.target_pose else None
        _WORLD_RENDERERS[key] = rig.renderer(world.scene, body_poses=placed, target_body=world.target_body,
                                             others=world.others)
    return _WORLD_RENDERERS[key]
