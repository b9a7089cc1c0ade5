"""Detections as a ``visualization_msgs/MarkerArray``: box edges, heading arrow, class + score.

Every array starts with a DELETEALL marker so boxes of the previous frame never linger, and every
marker has a lifetime of a few frame periods, so the last boxes leave RViz once the node stops.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from dadt_ros.boxes import corners_3d
from dadt_ros.data.frame import Detections

#: RGBA per class; unknown classes are grey.
CLASS_COLOURS: dict[str, tuple[float, float, float]] = {
    "Car": (0.1, 0.6, 1.0),
    "Pedestrian": (1.0, 0.3, 0.3),
    "Cyclist": (1.0, 0.8, 0.1),
}

# Corner pairs of the 12 box edges (corners_3d order: bottom 0-3, top 4-7).
_EDGES = np.array(
    [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
)


#: Markers outlive this many frame periods (a frame or two may be skipped under load).
LIFETIME_FRAMES = 3
DEFAULT_FRAME_PERIOD_S = 0.1  # a 10 Hz LiDAR, until the input rate is measured
LIFETIME_RANGE_S = (0.2, 5.0)


def marker_lifetime_s(rate_hz: float | None) -> float:
    """:data:`LIFETIME_FRAMES` periods of the measured input rate (10 Hz until measured),
    within :data:`LIFETIME_RANGE_S`."""
    period = 1.0 / rate_hz if rate_hz else DEFAULT_FRAME_PERIOD_S
    low, high = LIFETIME_RANGE_S
    return min(max(LIFETIME_FRAMES * period, low), high)


def _duration(seconds: float) -> Duration:
    whole = int(seconds)
    return Duration(sec=whole, nanosec=int(round((seconds - whole) * 1e9)))


def _colour(name: str, alpha: float = 1.0) -> ColorRGBA:
    r, g, b = CLASS_COLOURS.get(name, (0.7, 0.7, 0.7))
    return ColorRGBA(r=r, g=g, b=b, a=alpha)


def _point(xyz: np.ndarray) -> Point:
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def detections_to_markers(
    detections: Detections,
    header: Any,
    namespace: str = "dadt",
    lifetime_s: float = LIFETIME_FRAMES * DEFAULT_FRAME_PERIOD_S,
) -> MarkerArray:
    """One LINE_LIST, ARROW and TEXT_VIEW_FACING marker per detection, after a DELETEALL; each
    lives ``lifetime_s`` unless the next array replaces it first."""
    out = MarkerArray()
    lifetime = _duration(lifetime_s)
    clear = Marker(header=header, ns=namespace, action=Marker.DELETEALL)
    out.markers.append(clear)
    if len(detections) == 0:
        return out
    corners = corners_3d(detections.boxes)
    for i, (box, name, score) in enumerate(
        zip(detections.boxes, detections.names, detections.scores, strict=True)
    ):
        colour = _colour(str(name))
        edges = Marker(header=header, ns=namespace, id=3 * i, type=Marker.LINE_LIST)
        edges.action = Marker.ADD
        edges.lifetime = lifetime
        edges.pose.orientation.w = 1.0
        edges.scale.x = 0.06
        edges.color = colour
        edges.points = [_point(corners[i, j]) for pair in _EDGES for j in pair]
        out.markers.append(edges)

        arrow = Marker(header=header, ns=namespace, id=3 * i + 1, type=Marker.ARROW)
        arrow.action = Marker.ADD
        arrow.lifetime = lifetime
        arrow.pose.orientation.w = 1.0
        arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.08, 0.2, 0.2
        arrow.color = colour
        tip = box[:3] + 0.5 * box[3] * np.array([np.cos(box[6]), np.sin(box[6]), 0.0])
        arrow.points = [_point(box[:3]), _point(tip)]
        out.markers.append(arrow)

        text = Marker(header=header, ns=namespace, id=3 * i + 2, type=Marker.TEXT_VIEW_FACING)
        text.action = Marker.ADD
        text.lifetime = lifetime
        text.pose.position = _point(box[:3] + np.array([0.0, 0.0, box[5] / 2 + 0.4]))
        text.pose.orientation.w = 1.0
        text.scale.z = 0.5
        text.color = _colour(str(name))
        text.text = f"{name} {score:.2f}"
        out.markers.append(text)
    return out
