"""The renderer's cameras are the rig the geometry features assume: a chair measured where it stands."""

import math

import pytest

from runtime.geometry import geometry_features
from sim.rig import mock_geometry_spec
from sim.scene import SceneRenderer


def fused_point(yaw: float) -> tuple[float, float]:
    renderer = SceneRenderer(None, (224, 224))
    try:
        spec = mock_geometry_spec()
        masks = {v: renderer.target_mask(v, 0.3, 0.0, yaw) for v in spec.views}
        features = geometry_features({v: m if m.any() else None for v, m in masks.items()}, spec)
    finally:
        renderer.close()
    return features[-6] * spec.max_range_m, features[-5] * spec.max_range_m


@pytest.mark.parametrize("yaw, expected", [(0.0, (1.0, 0.0)), (math.pi / 2, (0.0, -1.0)), (math.pi, (-1.0, 0.0))])
def test_the_chairs_nearest_foot_is_found_where_the_scene_puts_it(yaw, expected):
    # MAP 1's chair stands at x = 1.5 facing -x; its front legs' near edges are at x = 1.3, so from
    # (0.3, 0) the nearest foot is 1.0 m away, in the front, right or back view by the heading.
    x, y = fused_point(yaw)
    assert x == pytest.approx(expected[0], abs=0.08) and y == pytest.approx(expected[1], abs=0.08)


def test_a_chair_across_a_view_seam_bears_where_it_stands():
    # Heading 45 degrees left of it: the chair straddles the front and right views' overlap.
    x, y = fused_point(math.pi / 4)
    assert math.degrees(math.atan2(y, x)) == pytest.approx(-45.0, abs=8.0) and 0.9 < math.hypot(x, y) < 1.25
