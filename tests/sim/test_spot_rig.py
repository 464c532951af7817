"""Spot's body-camera rig in the simulator (sim/spot_rig.py) and the views' geometry from its
calibration (runtime/spot_rig.py): hand-made points land where the stitched views and the
geometry features say."""

import dataclasses
import math

import numpy as np
import pytest

from drivers.spot_images import FRONT_LEFT, FRONT_RIGHT, SINGLE_SOURCES
from runtime.geometry import geometry_features
from runtime.spot_rig import spot_view_geometry
from drivers.spot import SpotConfig
from sim.spot_rig import SPOT_MOUNTS, SpotRig, body_R_sensor, spot_calibration

SPOT_BODY_HEIGHT_M = SpotConfig().body_height_m

SCENE = """<mujoco>
  <visual><headlight ambient="0.6 0.6 0.6"/></visual>
  <worldbody>
    <geom type="plane" size="10 10 0.1" rgba="0.5 0.5 0.5 1"/>
    <body name="robot" mocap="true" pos="0 0 0"/>
    <body name="target" pos="{x} {y} 0">
      <geom type="box" size="0.02 0.02 0.2" pos="0 0 0.2" rgba="1 0 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""
#: Where a pole stands in the body frame (the robot at the origin, facing +x), and the view that sees it.
POINTS = [("front", (1.5, 0.3)), ("front", (2.2, -0.6)), ("left", (0.1, 1.3)), ("right", (-0.3, -1.4)),
          ("back", (-1.6, 0.25))]


@pytest.fixture(scope="module")
def rig():
    return SpotRig()


@pytest.fixture(scope="module")
def renderer(rig, tmp_path_factory):
    """The five cameras in a scene with one pole at the world's origin (the robot moves, not the pole)."""
    path = tmp_path_factory.mktemp("pole") / "pole.xml"
    path.write_text(SCENE.format(x=0.0, y=0.0))
    renderer = rig.renderer(path)
    yield renderer
    renderer.close()


def robot_seeing_the_pole_at(x, y):
    """The robot's pose (facing +x) at which the pole stands at (x, y) in its body frame."""
    return (-x, -y, 0.0)


def pole_features(rig, renderer, x, y):
    masks = rig.target_masks(renderer, *robot_seeing_the_pole_at(x, y))
    return masks, geometry_features({v: m if m.any() else None for v, m in masks.items()}, rig.spec)


@pytest.mark.parametrize("view, point", POINTS, ids=[f"{v}-{p[0]:+g},{p[1]:+g}" for v, p in POINTS])
def test_a_pole_on_the_floor_lands_where_the_features_say(rig, renderer, view, point):
    masks, features = pole_features(rig, renderer, *point)
    assert masks[view].any(), f"the {view} view does not see a pole at {point}"
    index = rig.spec.views.index(view)
    per_view = features[index * rig.spec.view_features:(index + 1) * rig.spec.view_features]
    gx, gy = per_view[-3] * rig.spec.max_range_m, per_view[-2] * rig.spec.max_range_m
    distance = math.hypot(point[0] - rig.spec.camera(view).x_m, point[1] - rig.spec.camera(view).y_m)
    # The mask's lowest row is the pole's near edge, 2 cm before its centre; a pixel is 1-4 cm there.
    assert math.hypot(gx - point[0], gy - point[1]) < 0.03 + 0.04 * distance, (view, point, (gx, gy))
    bearing = math.atan2(per_view[-5], per_view[-4])  # sin, cos of the centroid's bearing
    assert abs(math.remainder(bearing - math.atan2(point[1] - rig.spec.camera(view).y_m,
                                                   point[0] - rig.spec.camera(view).x_m), math.tau)) < math.radians(3)


def test_the_front_view_is_stitched_from_the_two_front_cameras_never_rendered(rig, renderer):
    pose = robot_seeing_the_pole_at(1.5, 0.3)
    cameras = rig.camera_images(renderer, *pose)
    views = rig.views(renderer, *pose)
    assert set(cameras) == {FRONT_LEFT, FRONT_RIGHT, *SINGLE_SOURCES} and "front" not in cameras
    assert np.array_equal(views["front"], rig.stitcher.stitch(cameras[FRONT_LEFT], cameras[FRONT_RIGHT]))
    assert views["front"].shape == (240, 480) and views["left"].shape == (480, 640)
    assert all(image.ndim == 2 and image.dtype == np.uint8 for image in views.values())  # greyscale by default


def test_the_rgb_option_gives_colour_views(renderer):
    views = SpotRig(greyscale=False).views(renderer, *robot_seeing_the_pole_at(1.5, 0.3))
    assert all(image.ndim == 3 and image.shape[2] == 3 for image in views.values())


def test_the_views_geometry_recovers_each_mount_from_the_calibration(rig):
    mounts = {m.source: m for m in SPOT_MOUNTS}
    for source, view in zip(SINGLE_SOURCES, ("left", "right", "back")):
        camera, mount = rig.spec.camera(view), mounts[source]
        assert math.isclose(camera.yaw_deg, mount.yaw_deg, abs_tol=1e-6) or math.isclose(abs(camera.yaw_deg), 180)
        assert math.isclose(camera.pitch_deg, mount.pitch_deg, abs_tol=1e-6)
        assert math.isclose(camera.height_m, SPOT_BODY_HEIGHT_M + mount.position[2])
        assert math.isclose(camera.hfov_deg, math.degrees(2 * math.atan(320 / 330)))
    front = rig.spec.camera("front")
    assert (front.yaw_deg, front.pitch_deg, front.hfov_deg) == (0.0, 0.0, 120.0) and math.isclose(front.x_m, 0.42)


def calibration_with(source, **changes):
    calibration = spot_calibration()
    calibration[source] = dataclasses.replace(calibration[source], **changes)
    return calibration


@pytest.mark.parametrize("change, says", [
    (dict(body_R_sensor=body_R_sensor(dataclasses.replace(SPOT_MOUNTS[2], roll_deg=10.0))), "left camera is rolled 10.0 deg"),
    (dict(fy=300.0), "left camera's pixels are not square"),
    (dict(cx=400.0), "left camera's principal point x 400.0 is off the image centre 320"),
])
def test_a_camera_one_description_cannot_hold_is_refused_naming_it(change, says):
    with pytest.raises(ValueError, match=says):
        spot_view_geometry(calibration_with("left_fisheye_image", **change), 120.0, SPOT_BODY_HEIGHT_M)


def test_a_missing_camera_is_named():
    calibration = spot_calibration()
    del calibration["back_fisheye_image"]
    with pytest.raises(ValueError, match="no calibration for back_fisheye_image"):
        spot_view_geometry(calibration, 120.0, SPOT_BODY_HEIGHT_M)
