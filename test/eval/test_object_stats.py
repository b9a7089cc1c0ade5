"""Object statistics: points per box by range, the upper share, intensity, clutter."""

from __future__ import annotations

import numpy as np
import pytest

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.eval.object_stats import format_stats, object_stats


def box_points(centre, dims, count, rng, upper_share, intensity):
    """``count`` points inside a box, ``upper_share`` of them in its upper 40 %."""
    upper = int(round(count * upper_share))
    local = rng.uniform(-0.5, 0.5, (count, 3)) * np.asarray(dims)
    local[:upper, 2] = rng.uniform(0.12, 0.49, upper) * dims[2]
    local[upper:, 2] = rng.uniform(-0.49, 0.08, count - upper) * dims[2]
    points = np.zeros((count, 4))
    points[:, :3] = local + np.asarray(centre)
    points[:, 3] = intensity
    return points


def test_counts_by_range_upper_share_intensity_and_unlabelled_clutter():
    rng = np.random.default_rng(0)
    dims = (4.0, 1.7, 1.5)
    near = box_points((15.0, 0.0, -1.0), dims, 400, rng, 0.25, 0.1)
    far = box_points((0.0, 25.0, -1.0), dims, 100, rng, 0.5, 0.3)
    clutter = np.array([[5.0, 5.0, 0.0, 0.5], [6.0, 5.0, -1.6, 0.5]])  # above / on the road
    frame = LabelledFrame(
        frame_id="0",
        points=np.vstack([near, far, clutter]),
        boxes=np.array([[15.0, 0.0, -1.0, *dims, 0.0], [0.0, 25.0, -1.0, *dims, 0.0]]),
        names=["Car", "Car"],
    )
    result = object_stats([frame], ["Car", "Van"], mount_height=1.73)
    car = result["classes"]["Car"]
    assert car["objects"] == 2 and result["classes"]["Van"]["objects"] == 0
    assert car["points_by_range"]["10-20 m"]["median"] == 400
    assert car["points_by_range"]["20-30 m"]["median"] == 100
    assert car["upper_share_of_points"]["p10"] == pytest.approx(0.25, abs=0.03)
    assert car["upper_share_of_points"]["p90"] == pytest.approx(0.5, abs=0.03)
    assert car["median_intensity"]["median"] == pytest.approx(0.2)
    assert car["length_m"]["median"] == 4.0
    # one clutter point stands 1.73 m above the road, the other lies on it
    assert result["unlabelled_points_above_road_per_frame"]["median"] == 1
    text = format_stats(result, "toy")
    assert text.startswith("toy: 1 frames") and "Van: none" in text and "10-20 m 400" in text
