import numpy as np
import pytest

pytest.importorskip("visualization_msgs.msg")

from std_msgs.msg import Header  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from dadt_ros.data.frame import Detections  # noqa: E402
from dadt_ros.nodes.markers import (  # noqa: E402
    LIFETIME_FRAMES,
    detections_to_markers,
    marker_lifetime_s,
)


def test_markers_clear_first_then_three_per_detection():
    dets = Detections(
        np.array([[10.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.5], [5.0, -3.0, -0.9, 0.6, 0.6, 1.7, 0.0]]),
        ["Car", "Pedestrian"],
        [0.91, 0.42],
    )
    arr = detections_to_markers(dets, Header(frame_id="velodyne"))
    assert arr.markers[0].action == Marker.DELETEALL
    assert len(arr.markers) == 1 + 3 * 2
    edges, arrow, text = arr.markers[1:4]
    assert edges.type == Marker.LINE_LIST and len(edges.points) == 24
    zs = sorted({round(p.z, 6) for p in edges.points})
    assert zs == pytest.approx([-1.55, -0.05])
    assert arrow.points[1].x == pytest.approx(10.0 + 2.0 * np.cos(0.5))
    assert text.text == "Car 0.91" and arr.markers[6].text == "Pedestrian 0.42"
    assert len({m.id for m in arr.markers[1:]}) == 6


def test_no_detections_still_clears_old_markers():
    arr = detections_to_markers(Detections(), Header())
    assert [m.action for m in arr.markers] == [Marker.DELETEALL]


def test_markers_expire_after_a_few_frame_periods():
    dets = Detections(np.array([[10.0, 2.0, -0.8, 4.0, 1.8, 1.5, 0.5]]), ["Car"], [0.9])
    arr = detections_to_markers(dets, Header(frame_id="velodyne"), lifetime_s=1.25)
    for marker in arr.markers[1:]:
        assert (marker.lifetime.sec, marker.lifetime.nanosec) == (1, 250_000_000)
    default = detections_to_markers(dets, Header())
    assert all(m.lifetime.sec or m.lifetime.nanosec for m in default.markers[1:])  # never 0
    assert marker_lifetime_s(10.0) == pytest.approx(LIFETIME_FRAMES * 0.1)
    assert marker_lifetime_s(2.0) == pytest.approx(LIFETIME_FRAMES * 0.5)
    assert marker_lifetime_s(None) == pytest.approx(LIFETIME_FRAMES * 0.1)  # not measured yet
    assert marker_lifetime_s(0.01) == 5.0 and marker_lifetime_s(1000.0) == 0.2  # bounded
