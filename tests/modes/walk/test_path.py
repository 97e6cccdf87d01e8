"""Path geometry (modes/walk/path.py): the experiments' error measure and the followers' errors."""

from __future__ import annotations

import numpy as np
import pytest

from modes.walk.path import Polyline

RIGHT_ANGLE = Polyline([[0.0, 0.0], [0.84, 0.0], [0.84, 0.84]])
LINE = Polyline([[0.0, 0.0], [1.0, 0.0]])


def test_cross_track_of_points_near_a_right_angle():
    pts = np.array([[0.5, 0.03], [0.5, -0.02], [0.9, 0.5], [0.80, 0.4], [1.0, 0.0]])
    np.testing.assert_allclose(RIGHT_ANGLE.cross_track_m(pts), [0.03, 0.02, 0.06, 0.04, 0.16], atol=1e-12)
    # + = right of the direction of travel: east of the first leg (northward), south of the second (eastward)
    np.testing.assert_allclose(RIGHT_ANGLE.signed_lateral_m(pts[:4]), [0.03, -0.02, -0.06, 0.04], atol=1e-12)


def test_cross_track_is_across_the_path_its_open_ends_extended():
    """Behind the start or past the end a body is off the path only by its sideways offset;
    at the corner (an inner end) the distance to the corner still counts."""
    pts = np.array([[-0.04, 0.01], [1.06, -0.02], [0.5, 0.03]])
    np.testing.assert_allclose(LINE.cross_track_m(pts), [0.01, 0.02, 0.03], atol=1e-12)
    np.testing.assert_allclose(LINE.signed_lateral_m(pts), [0.01, -0.02, 0.03], atol=1e-12)
    pts = np.array([[-0.05, 0.02], [0.84 + 0.01, 0.94], [0.9, -0.05]])   # before start, past end, beyond the corner
    np.testing.assert_allclose(RIGHT_ANGLE.cross_track_m(pts), [0.02, 0.01, np.hypot(0.06, 0.05)], atol=1e-12)


def test_how_far_along_counts_past_the_open_ends():
    assert LINE.along_m(1.2, 0.1) == pytest.approx(1.2)
    assert LINE.along_m(-0.1, 0.0) == pytest.approx(-0.1)
    assert RIGHT_ANGLE.along_m(0.5, 0.01) == pytest.approx(0.5)
    assert RIGHT_ANGLE.along_m(0.85, 0.5) == pytest.approx(0.84 + 0.5)
    assert RIGHT_ANGLE.along_m(0.84, 1.0) == pytest.approx(0.84 + 1.0)     # past the end
    assert RIGHT_ANGLE.arc_position(0.84, 1.0) == pytest.approx(1.68)       # clamped at the end
    np.testing.assert_allclose(RIGHT_ANGLE.point_at(1.0), [0.84, 0.16])
    assert RIGHT_ANGLE.length_m == pytest.approx(1.68)


def test_segment_offsets_and_bad_paths():
    along, across = RIGHT_ANGLE.segment_offsets(0.9, 0.3, 1)
    assert along == pytest.approx(0.3) and across == pytest.approx(-0.06)      # left of the second leg
    for bad in ([[0, 0]], [[0, 0], [0, 0]], [[0, 0], [np.nan, 1]], [0, 1, 2]):
        with pytest.raises(ValueError):
            Polyline(bad)
