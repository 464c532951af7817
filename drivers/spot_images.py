"""Spot's body-camera images: decoding, upright rotation, and the stitched front view.

The two front cameras are mounted cross-eyed and rolled (frontleft by 78 degrees, frontright by
102): the front view is made by a virtual pinhole camera between them, looking straight ahead
at a plane 2 m away, as the Spot SDK's front-stitching example does with OpenGL. The remap
tables are computed once from each camera's intrinsics and body-to-sensor transform, and every
frame costs two ``cv2.remap`` calls. Without intrinsics, the fallback rotates both images
upright and puts them side by side (frontright on the left: it looks across to the left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

FRONT_LEFT = "frontleft_fisheye_image"
FRONT_RIGHT = "frontright_fisheye_image"
#: Camera source -> lastmeter view; the two front cameras make the front view together.
SOURCES = {
    FRONT_LEFT: "front", FRONT_RIGHT: "front",
    "left_fisheye_image": "left", "right_fisheye_image": "right", "back_fisheye_image": "back",
}
#: The five sources, in the order the driver asks for them.
CAMERA_SOURCES = tuple(SOURCES)
#: The sources that are a view each, rotated upright (the front view is the two front ones stitched).
SINGLE_SOURCES = ("left_fisheye_image", "right_fisheye_image", "back_fisheye_image")
#: Rotation (degrees, counter-clockwise positive as in OpenCV) that makes each camera upright.
UPRIGHT_DEG = {FRONT_LEFT: -78.0, FRONT_RIGHT: -102.0, "right_fisheye_image": 180.0,
               "left_fisheye_image": 0.0, "back_fisheye_image": 0.0}


def decode_raw(data: bytes, rows: int, cols: int, channels: int) -> np.ndarray:
    """A raw Spot image (row-major, uint8) as (rows, cols) or (rows, cols, 3)."""
    expected = rows * cols * channels
    if len(data) != expected:
        raise ValueError(f"image has {len(data)} bytes, {cols}x{rows}x{channels} needs {expected}")
    array = np.frombuffer(data, np.uint8)
    return array.reshape((rows, cols) if channels == 1 else (rows, cols, channels))


def rotate_upright(image: np.ndarray, degrees: float) -> np.ndarray:
    """Rotate by ``degrees`` (counter-clockwise), growing the canvas so no corner is cut."""
    if degrees % 360 == 0:
        return image
    if degrees % 360 == 180:
        return cv2.rotate(image, cv2.ROTATE_180)
    height, width = image.shape[:2]
    matrix = cv2.getRotationMatrix2D((width / 2, height / 2), degrees, 1.0)
    cos, sin = abs(matrix[0, 0]), abs(matrix[0, 1])
    new_w, new_h = int(round(height * sin + width * cos)), int(round(height * cos + width * sin))
    matrix[0, 2] += new_w / 2 - width / 2
    matrix[1, 2] += new_h / 2 - height / 2
    return cv2.warpAffine(image, matrix, (new_w, new_h))


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics (pixels) and the body-frame pose of the optical frame (z forward, x right, y down)."""

    fx: float
    fy: float
    cx: float
    cy: float
    rows: int
    cols: int
    body_R_sensor: np.ndarray  # 3x3
    body_t_sensor: np.ndarray  # 3


class FrontStitcher:
    """Remap tables for the front view, computed once; ``stitch`` applies them to a frame pair."""

    def __init__(self, front_left: PinholeCamera, front_right: PinholeCamera, output_size: tuple[int, int],
                 horizontal_fov_deg: float = 120.0, plane_distance_m: float = 2.0) -> None:
        height, width = output_size
        origin = (front_left.body_t_sensor + front_right.body_t_sensor) / 2
        focal = (width / 2) / math.tan(math.radians(horizontal_fov_deg) / 2)
        u, v = np.meshgrid(np.arange(width, dtype=np.float64) + 0.5, np.arange(height, dtype=np.float64) + 0.5)
        # Virtual camera looking along body +x, upright: its x is body -y, its y is body -z.
        rays = np.stack([np.ones_like(u), -(u - width / 2) / focal, -(v - height / 2) / focal], axis=-1)
        scale = plane_distance_m / rays[..., 0]
        points = origin + rays * scale[..., None]  # on the plane x = origin.x + distance
        self.output_size = output_size
        self.maps = {}
        self.masks = {}
        for name, camera in ((FRONT_LEFT, front_left), (FRONT_RIGHT, front_right)):
            local = (points - camera.body_t_sensor) @ camera.body_R_sensor  # = R^T (p - t)
            z = local[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                map_x = (camera.fx * local[..., 0] / z + camera.cx).astype(np.float32)
                map_y = (camera.fy * local[..., 1] / z + camera.cy).astype(np.float32)
            valid = (z > 1e-6) & (map_x >= 0) & (map_x <= camera.cols - 1) & (map_y >= 0) & (map_y <= camera.rows - 1)
            self.maps[name] = (np.where(valid, map_x, -1).astype(np.float32), np.where(valid, map_y, -1).astype(np.float32))
            self.masks[name] = valid
        # Where both cameras see the plane, the seam is the image centre: frontright fills the
        # left half (it looks across to the left), frontleft the right half.
        left_half = u < width / 2
        both = self.masks[FRONT_LEFT] & self.masks[FRONT_RIGHT]
        self.use_right = self.masks[FRONT_RIGHT] & (~self.masks[FRONT_LEFT] | left_half)
        self.use_left = self.masks[FRONT_LEFT] & ~self.use_right
        self.overlap = both

    def warp(self, name: str, image: np.ndarray) -> np.ndarray:
        map_x, map_y = self.maps[name]
        return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def stitch(self, front_left: np.ndarray, front_right: np.ndarray) -> np.ndarray:
        left_view = self.warp(FRONT_LEFT, front_left)
        right_view = self.warp(FRONT_RIGHT, front_right)
        mask = self.use_right if left_view.ndim == 2 else self.use_right[..., None]
        return np.where(mask, right_view, left_view)


def side_by_side(front_left: np.ndarray, front_right: np.ndarray) -> np.ndarray:
    """Fallback front view: both rotated upright, frontright on the left, same height."""
    right = rotate_upright(front_right, UPRIGHT_DEG[FRONT_RIGHT])
    left = rotate_upright(front_left, UPRIGHT_DEG[FRONT_LEFT])
    height = min(right.shape[0], left.shape[0])

    def fit(image):
        return cv2.resize(image, (int(round(image.shape[1] * height / image.shape[0])), height))

    return np.concatenate([fit(right), fit(left)], axis=1)


def assemble_views(images: dict[str, np.ndarray], stitcher: FrontStitcher | None) -> dict[str, np.ndarray]:
    """The five cameras' images -> lastmeter's four views: the side and back cameras rotated
    upright, the front pair stitched (or, without a stitcher, put side by side). Views whose
    cameras are missing are left out. The driver and the simulated Spot's rig both make their
    views here, so the simulator's views are the robot's by construction."""
    views = {SOURCES[name]: rotate_upright(images[name], UPRIGHT_DEG[name]) for name in SINGLE_SOURCES if name in images}
    if FRONT_LEFT in images and FRONT_RIGHT in images:
        views["front"] = (stitcher.stitch(images[FRONT_LEFT], images[FRONT_RIGHT]) if stitcher is not None
                          else side_by_side(images[FRONT_LEFT], images[FRONT_RIGHT]))
    return views

