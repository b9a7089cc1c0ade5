"""Image boxes of 3D boxes under a pinhole calibration, worked by hand."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from dadt_ros.eval.image_boxes import image_boxes, lidar_to_image_matrix


@dataclass
class Calib:
    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray


# Focal 100 px, principal point (50, 40); LiDAR (x fwd, y left, z up) -> camera (right, down, fwd).
CALIB = Calib(
    P2=np.array([[100.0, 0, 50, 0], [0, 100, 40, 0], [0, 0, 1, 0]]),
    R0_rect=np.eye(3),
    Tr_velo_to_cam=np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0]]),
)


def test_matrix_maps_forward_point_to_principal_point() -> None:
    u, v, w = lidar_to_image_matrix(CALIB) @ np.array([10.0, 0, 0, 1])
    assert (u / w, v / w) == (pytest.approx(50.0), pytest.approx(40.0))


def test_box_projection_by_hand() -> None:
    # 2 m cube centred 10 m ahead: near face at 9 m spans +-1 m -> +-100/9 px, the widest.
    box = np.array([[10.0, 0, 0, 2, 2, 2, 0]])
    x1, y1, x2, y2 = image_boxes(box, CALIB)[0]
    assert (x1, x2) == (pytest.approx(50 - 100 / 9), pytest.approx(50 + 100 / 9))
    assert (y1, y2) == (pytest.approx(40 - 100 / 9), pytest.approx(40 + 100 / 9))


def test_clipping_and_invisible_boxes() -> None:
    near_left = np.array([[3.0, 2.0, 0, 2, 2, 2, 0]])  # reaches past the left image edge
    x1, _, x2, _ = image_boxes(near_left, CALIB, image_size=(100, 80))[0]
    assert x1 == 0.0 and 0 < x2 < 99
    behind = np.array([[-10.0, 0, 0, 2, 2, 2, 0]])
    off_image = np.array([[10.0, 30.0, 0, 2, 2, 2, 0]])  # far to the left, outside the image
    np.testing.assert_array_equal(image_boxes(behind, CALIB, (100, 80)), 0.0)
    np.testing.assert_array_equal(image_boxes(off_image, CALIB, (100, 80)), 0.0)


def test_box_straddling_the_camera_uses_its_visible_part() -> None:
    # 4 m long box from x = -1 to 3: cut at the 0.1 m near plane, its near face is huge but finite.
    box = np.array([[1.0, 0, 0, 4, 2, 2, 0]])
    out = image_boxes(box, CALIB)
    assert np.isfinite(out).all()
    x1, _y1, x2, _y2 = out[0]
    assert x1 == pytest.approx(50 - 100 / 0.1) and x2 == pytest.approx(50 + 100 / 0.1)
    clipped = image_boxes(box, CALIB, image_size=(100, 80))[0]
    np.testing.assert_allclose(clipped, [0, 0, 99, 79])
