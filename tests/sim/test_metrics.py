import math

import numpy as np
import pytest

from sim.metrics import (com_success, dtw, mask_centre_of_mass, ndtw, path_length, pose_error, score_episode,
                         summarise)


def test_pose_error_wraps_the_rotation():
    error = pose_error((1.0, 2.0, math.radians(179)), (1.3, 2.4, math.radians(-179)))
    assert error.translation_m == pytest.approx(0.5)
    assert error.rotation_deg == pytest.approx(-2.0)


def test_strict_and_relaxed_thresholds_are_the_thesis():
    assert score_episode([(1, 0, 0), (0.19, 0, math.radians(4.9))], (0, 0, 0)).strict
    edge = score_episode([(1, 0, 0), (0.25, 0, math.radians(8))], (0, 0, 0))
    assert not edge.strict and edge.relaxed
    assert not score_episode([(1, 0, 0), (0.1, 0, math.radians(11))], (0, 0, 0)).relaxed


def test_spl_by_hand():
    # start 1 m from the goal, walk 0.5 m away and back, then to the goal: 2 m for a 1 m shortest path
    path = [(1, 0, 0), (1.5, 0, 0), (1, 0, 0), (0, 0, 0)]
    score = score_episode(path, (0, 0, 0))
    assert score.trajectory_length_m == pytest.approx(2.0)
    assert score.spl == pytest.approx(0.5)
    failed = score_episode([(1, 0, 0), (0.9, 0, 0)], (0, 0, 0))
    assert failed.spl == 0 and not failed.success


def test_oracle_success_counts_a_pass_through_the_goal():
    score = score_episode([(1, 0, 0), (0.1, 0, 0), (1.0, 0, 0)], (0, 0, 0))
    assert score.oracle_success and not score.success
    assert score.navigation_error_m == pytest.approx(1.0)


def test_dtw_and_ndtw_on_tiny_paths_by_hand():
    reference = [(0, 0), (1, 0), (2, 0)]
    assert dtw(reference, reference) == 0
    assert ndtw(reference, reference, 0.3) == 1.0
    # query shifted by 0.3 m everywhere: DTW = 3 x 0.3 = 0.9, nDTW = exp(-0.9 / (3 x 0.3)) = e^-1
    shifted = [(0, 0.3), (1, 0.3), (2, 0.3)]
    assert dtw(reference, shifted) == pytest.approx(0.9)
    assert ndtw(reference, shifted, 0.3) == pytest.approx(math.exp(-1))
    # a query that lingers at the start: warping absorbs the repeat at no cost
    assert dtw(reference, [(0, 0), (0, 0), (1, 0), (2, 0)]) == 0


def test_sdtw_is_ndtw_of_successful_episodes_only():
    reference = [(1, 0), (0.5, 0), (0, 0)]
    good = score_episode([(1, 0, 0), (0.5, 0, 0), (0, 0, 0)], (0, 0, 0), reference=reference)
    assert good.ndtw == 1.0 and good.sdtw == 1.0
    bad = score_episode([(1, 0, 0), (1, 0, 0)], (0, 0, 0), reference=reference)
    assert bad.sdtw == 0.0 and 0 < bad.ndtw < 1


def test_centre_of_mass_is_scaled_to_640_px():
    mask = np.zeros((10, 20), bool)
    mask[2:4, 5:7] = True
    assert mask_centre_of_mass(mask) == (5.5, 2.5)
    assert mask_centre_of_mass(np.zeros((3, 3), bool)) is None
    # 30 px apart in a 160 px wide view is 120 px at 640: fails the 90 px criterion
    assert com_success((10, 0), (40, 0), 160) == (False, 120.0)
    assert com_success((10, 0), (30, 0), 160) == (True, 80.0)
    assert com_success(None, (30, 0), 160) == (False, None)


def test_summary_gives_percentages():
    scores = [score_episode([(1, 0, 0), (0, 0, 0)], (0, 0, 0)), score_episode([(1, 0, 0), (1, 0, 0)], (0, 0, 0))]
    summary = summarise(scores)
    assert summary["relaxed_pct"] == 50.0 and summary["SR"] == 50.0 and summary["episodes"] == 2
    assert path_length([(0, 0), (3, 4)]) == 5.0
