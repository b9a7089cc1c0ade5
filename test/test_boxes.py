import numpy as np
import pytest

from dadt_ros.boxes import (
    as_boxes,
    bev_corners,
    corners_3d,
    count_points_in_boxes,
    points_in_boxes,
    wrap_angle,
)


def test_as_boxes_rejects_wrong_shapes_and_accepts_empty():
    assert as_boxes([]).shape == (0, 7)
    with pytest.raises(ValueError, match=r"\(M, 7\)"):
        as_boxes(np.zeros((2, 6)))


def test_bev_corners_of_a_rotated_box():
    box = np.array([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2]])
    corners = bev_corners(box)[0]
    # Heading +y: the front-left corner is at +y (length) and -x (width to the left).
    assert np.allclose(corners[0], [0.0, 4.0])
    assert np.allclose(corners.mean(0), [1.0, 2.0])


def test_corners_3d_span_the_height_about_the_centre():
    c = corners_3d(np.array([[0, 0, 1.0, 2, 2, 2, 0.3]]))[0]
    assert np.allclose(c[:4, 2], 0.0) and np.allclose(c[4:, 2], 2.0)


def test_points_in_boxes_respects_yaw_and_height():
    box = np.array([[0.0, 0.0, 0.0, 4.0, 1.0, 2.0, np.pi / 4]])
    along = np.array([[1.2, 1.2, 0.0]])  # 1.7 m along the heading: inside
    across = np.array([[1.2, -1.2, 0.0]])  # 1.7 m across: outside (half width 0.5)
    above = np.array([[0.0, 0.0, 1.1]])
    assert points_in_boxes(np.vstack([along, across, above]), box)[:, 0].tolist() == [
        True,
        False,
        False,
    ]


def test_count_points_in_boxes_chunks_consistently():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, (1000, 3))
    boxes = np.array([[0, 0, 0, 4, 4, 4, 0.2], [2, 2, 0, 1, 1, 10, 0]])
    assert (
        count_points_in_boxes(pts, boxes, chunk=37).tolist()
        == points_in_boxes(pts, boxes).sum(0).tolist()
    )


def test_wrap_angle():
    assert np.allclose(
        wrap_angle(np.array([np.pi, 3 * np.pi / 2, -np.pi])), [-np.pi, -np.pi / 2, -np.pi]
    )
