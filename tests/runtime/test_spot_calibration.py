"""A geometry bundle on Spot: the rig its manifest records, compared at start-up with the robot's own
camera calibration (runtime/spot_rig.py: ``apply_robot_calibration``, which lm-run and lm-eval call)."""

import dataclasses
from types import SimpleNamespace

import pytest

from configs import default_config_path
from configs.errors import UserError
from configs.loader import load_config
from runtime.bundles import open_policy
from runtime.default_model import shipped_bundle
from runtime.geometry import GeometrySpec
from runtime.settings import RuntimeConfig
from runtime.spot_rig import apply_robot_calibration, camera_differences, spot_view_geometry
from sim.spot_rig import SpotRig, spot_calibration

CONFIG = load_config(RuntimeConfig, default_config_path("runtime"))


def robot_cameras():
    return spot_view_geometry(spot_calibration(), CONFIG.spot.front_fov_deg, CONFIG.spot.body_height_m)


def test_the_manifest_records_the_rig_and_an_older_bundle_is_the_mocks():
    spec = SpotRig().spec
    assert spec.rig == "spot" and GeometrySpec.from_dict(spec.to_dict()) == spec
    assert open_policy(shipped_bundle(), CONFIG).spec.rig == "mock"
    older = {k: v for k, v in spec.to_dict().items() if k != "rig"}  # a manifest from before the field
    assert GeometrySpec.from_dict(older).rig == "mock"
    with pytest.raises(ValueError, match="rig 'tank' is not one of mock, spot"):
        dataclasses.replace(spec, rig="tank")


def test_cameras_within_the_tolerances_do_not_differ_and_a_tilted_one_is_named():
    cameras = robot_cameras()
    assert camera_differences(cameras, cameras) == []
    nudged = tuple(dataclasses.replace(c, pitch_deg=c.pitch_deg + 1.0, height_m=c.height_m + 0.01) for c in cameras)
    assert camera_differences(cameras, nudged) == []
    back = dataclasses.replace(cameras[3], yaw_deg=-179.5)  # 180 and -179.5 are half a degree apart
    assert camera_differences(cameras[:3] + (back,), cameras) == []
    tilted = cameras[:1] + (dataclasses.replace(cameras[1], pitch_deg=25.0),) + cameras[2:]
    assert camera_differences(cameras, tilted) == ["left: pitch 25.00 deg on the robot, 15.00 in the bundle"]


def spot_driver(calibration):
    return SimpleNamespace(calibration=calibration)


def test_a_mock_rig_bundle_on_spot_computes_its_features_with_the_robots_calibration():
    policy, said = open_policy(shipped_bundle(), CONFIG), []
    apply_robot_calibration(policy, spot_driver(spot_calibration()), CONFIG, said.append)
    assert policy.spec.cameras == robot_cameras() and policy.spec.rig == "mock"
    assert said[0].startswith("the features use the robot's own camera calibration, which differs from the bundle's "
                              "mock rig: front: ")
    apply_robot_calibration(policy, spot_driver(spot_calibration()), CONFIG, said.append)  # now the same cameras
    assert said[1] == "the robot's camera calibration matches the bundle's mock rig"


def test_with_refuse_a_different_rig_is_one_line_naming_the_camera():
    policy = open_policy(shipped_bundle(), CONFIG)
    refuse = dataclasses.replace(CONFIG, spot=dataclasses.replace(CONFIG.spot, calibration="refuse"))
    with pytest.raises(UserError, match=r"the robot's cameras differ from the bundle's mock rig \(front: .*; 3 more\)"):
        apply_robot_calibration(policy, spot_driver(spot_calibration()), refuse, lambda text: None)


def test_no_calibration_keeps_the_bundles_rig_and_says_so_and_a_bad_one_is_refused():
    policy, said = open_policy(shipped_bundle(), CONFIG), []
    before = policy.spec
    apply_robot_calibration(policy, spot_driver({}), CONFIG, said.append)
    assert policy.spec == before and "reported no camera calibration" in said[0]
    calibration = spot_calibration()
    calibration["left_fisheye_image"] = dataclasses.replace(calibration["left_fisheye_image"], fy=200.0)
    with pytest.raises(UserError, match="left camera's pixels are not square"):
        apply_robot_calibration(policy, spot_driver(calibration), CONFIG, said.append)
