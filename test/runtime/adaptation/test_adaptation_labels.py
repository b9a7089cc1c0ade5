"""Label checks: each reason a label array cannot train a detector has its own key."""

import numpy as np
import pytest

from dadt_ros.runtime.adaptation.labels import label_problem


@pytest.mark.parametrize(
    ("box", "name", "frame", "problem"),
    [
        ([1, 2, 0, 4, 2, 1.5, 0], "Car", "lidar", None),
        ([np.nan, 2, 0, 4, 2, 1.5, 0], "Car", "lidar", "non_finite_box"),
        ([1, 2, 0, 4, -2, 1.5, 0], "Car", "lidar", "non_positive_size"),
        ([1, 2, 0, 0, 0, 0, 0], "DontCare", "lidar", None),  # KITTI's 2D-only regions
        ([1, 2, 0, 0, 0, 0, 0], "Van", "lidar", "non_positive_size"),
        ([1, 2, 0, 4, 2, 1.5, 0], " ", "lidar", "empty_class"),
        ([1, 2, 0, 4, 2, 1.5, 0], "Car", "", "unknown_frame"),
    ],
)
def test_label_problems_are_named(box, name, frame, problem):
    assert label_problem(np.array([box], dtype=float), [name], frame) == problem
