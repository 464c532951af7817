"""The object-geometry features on hand-made masks: where a box is, how far, which way."""

import math

import numpy as np
import pytest

from runtime.geometry import CameraGeometry, GeometrySpec, any_found, geometry_features, ground_point, view_features

FRONT = CameraGeometry("front", 0.0, 90.0, pitch_deg=0.0, height_m=0.5)
LEFT = CameraGeometry("left", 90.0, 90.0, pitch_deg=0.0, height_m=0.5)
SPEC = GeometrySpec(cameras=(FRONT, LEFT), columns=4, bearing_bins=8, max_range_m=6.0)


def box_mask(x0, y0, x1, y1, size=(100, 100)):
    mask = np.zeros(size, bool)
    mask[y0:y1, x0:x1] = True
    return mask


def test_a_centred_box_has_its_centroid_area_and_box_and_zero_bearing():
    features, hist, area = view_features(box_mask(40, 50, 60, 80), FRONT, SPEC)
    assert features[0] == 1.0 and area == 600
    assert features[1] == pytest.approx(600 / 10_000)
    assert features[3:5] == pytest.approx([0.0, 2 * 65 / 100 - 1])  # centroid u, v in [-1, 1]
    assert features[5:9] == pytest.approx([0.4, 0.5, 0.6, 0.8])  # the box, normalised
    sin, cos = features[-5], features[-4]
    assert math.atan2(sin, cos) == pytest.approx(0.0, abs=1e-6)
    assert hist.sum() == 600


def test_a_box_right_of_centre_bears_to_the_right_by_the_pinhole_angle():
    features, _, _ = view_features(box_mask(70, 50, 80, 80), FRONT, SPEC)
    # Column centre 75 of 100 at 90 degrees: tan(angle) = 25 / 50.
    assert math.degrees(math.atan2(features[-5], features[-4])) == pytest.approx(-math.degrees(math.atan(0.5)), abs=0.6)


def test_the_lowest_row_gives_the_floor_range_from_the_camera_height():
    # Lowest row at 75 of 100 (25 px below centre, focal 50 px): the ray falls 0.5 per unit forward,
    # so it meets the floor 0.5 m / 0.5 = 1 m ahead of a camera 0.5 m up.
    features, _, _ = view_features(box_mask(45, 40, 55, 75), FRONT, SPEC)
    assert features[-3] * SPEC.max_range_m == pytest.approx(1.0, rel=1e-5)  # x of the ground point
    assert features[-2] == pytest.approx(0.0, abs=1e-6)
    assert features[-6] == 1.0  # hit: the ray meets the floor within range


def test_a_ray_above_the_horizon_is_clipped_to_the_maximum_range():
    x, y, hit = ground_point(FRONT, 0.0, -0.1, 6.0)
    assert not hit and x == pytest.approx(6.0) and y == pytest.approx(0.0)


def test_the_bearing_histogram_is_continuous_across_a_view_border():
    # The front view's left edge and the left view's right edge both look 45 degrees left: with
    # 30-degree bins, both land in the bin of 30-60 degrees.
    spec = GeometrySpec(cameras=(FRONT, LEFT), columns=4, bearing_bins=12)
    front_edge = view_features(box_mask(0, 40, 4, 60), FRONT, spec)[1]
    left_edge = view_features(box_mask(96, 40, 100, 60), LEFT, spec)[1]
    assert np.flatnonzero(front_edge).tolist() == np.flatnonzero(left_edge).tolist() == [1]


def test_no_target_gives_zeros_and_not_found():
    features = geometry_features({"front": None, "left": np.zeros((100, 100), bool)}, SPEC)
    assert features.shape == (SPEC.size,)
    assert not features.any() and not any_found(features)


def test_views_are_fused_by_area_and_the_share_of_views_is_last():
    features = geometry_features({"front": box_mask(45, 40, 55, 75), "left": None}, SPEC)
    assert any_found(features) and features[-1] == 0.5
    assert features[-6] * SPEC.max_range_m == pytest.approx(1.0, rel=1e-5)  # fused x


def test_the_spec_round_trips_through_its_dict_and_refuses_nonsense():
    assert GeometrySpec.from_dict(SPEC.to_dict()) == SPEC
    with pytest.raises(ValueError):
        GeometrySpec(cameras=(FRONT, FRONT))
    with pytest.raises(ValueError):
        CameraGeometry("front", 0.0, 200.0)
