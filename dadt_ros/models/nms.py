"""Rotated BEV IoU and non-maximum suppression (rotated-IoU or centre-distance "circle" NMS).

The intersection of two convex quadrilaterals is the convex polygon whose vertices are the corners
of each inside the other plus the edge-edge crossings; all pairs are evaluated at once by
collecting those (up to 24) candidate points, ordering them by angle about their centroid and
applying the shoelace formula.
"""

from __future__ import annotations

import numpy as np

from dadt_ros.boxes import as_boxes, bev_corners

_EPS = 1e-9


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """``(P, K)``: point ``k`` of pair ``p`` lies in counter-clockwise quad ``polygon[p]``."""
    start = polygon[:, None, :, :]  # (P, 1, 4, 2)
    edge = np.roll(polygon, -1, axis=1)[:, None] - start
    side = _cross(edge, points[:, :, None, :] - start)  # (P, K, 4)
    return np.asarray((side >= -1e-7).all(axis=2))


def intersection_area(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """Overlap area of paired counter-clockwise quads ``(P, 4, 2)`` each."""
    pairs = len(corners_a)
    if pairs == 0:
        return np.zeros(0)
    a0, b0 = corners_a, corners_b
    ra = np.roll(a0, -1, axis=1) - a0
    rb = np.roll(b0, -1, axis=1) - b0
    denom = _cross(ra[:, :, None], rb[:, None])  # (P, 4, 4)
    offset = b0[:, None] - a0[:, :, None]
    safe = np.where(np.abs(denom) > _EPS, denom, 1.0)
    t = _cross(offset, rb[:, None]) / safe
    u = _cross(offset, ra[:, :, None]) / safe
    crossing = (np.abs(denom) > _EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    crossings = a0[:, :, None] + t[..., None] * ra[:, :, None]
    points = np.concatenate([a0, b0, crossings.reshape(pairs, 16, 2)], axis=1)  # (P, 24, 2)
    valid = np.concatenate([_inside(a0, b0), _inside(b0, a0), crossing.reshape(pairs, 16)], axis=1)
    count = valid.sum(axis=1)
    centroid = (points * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = points - centroid[:, None]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1)
    ordered = np.take_along_axis(points, order[..., None], axis=1)
    # Unused slots repeat the first vertex, so they add zero-length edges to the shoelace sum.
    unused = np.arange(points.shape[1])[None, :] >= count[:, None]
    ordered = np.where(unused[..., None], ordered[:, :1], ordered)
    area = 0.5 * np.abs(_cross(ordered, np.roll(ordered, -1, axis=1)).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_iou_matrix(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated bird's-eye-view IoU, ``(N, M)``; pairs too far apart to touch are not computed."""
    a, b = as_boxes(boxes_a), as_boxes(boxes_b)
    iou = np.zeros((len(a), len(b)))
    if len(a) == 0 or len(b) == 0:
        return iou
    reach_a = 0.5 * np.hypot(a[:, 3], a[:, 4])
    reach_b = 0.5 * np.hypot(b[:, 3], b[:, 4])
    dist = np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2)
    ia, ib = np.nonzero(dist < reach_a[:, None] + reach_b[None, :])
    if len(ia) == 0:
        return iou
    inter = intersection_area(bev_corners(a)[ia], bev_corners(b)[ib])
    union = a[ia, 3] * a[ia, 4] + b[ib, 3] * b[ib, 4] - inter
    iou[ia, ib] = inter / np.maximum(union, _EPS)
    return iou


def _greedy(order: np.ndarray, overlaps: np.ndarray) -> np.ndarray:
    """Greedy suppression over a score-sorted ``overlaps[i, j]`` boolean matrix."""
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(order[i])
        suppressed |= overlaps[i]
    return np.asarray(keep, dtype=np.int64)


def rotated_nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept (best first) after suppressing boxes whose BEV IoU exceeds the threshold."""
    b = as_boxes(boxes)
    order = np.argsort(-np.asarray(scores), kind="stable")
    iou = bev_iou_matrix(b[order], b[order])
    return _greedy(order, iou > iou_threshold)


def circle_nms(boxes: np.ndarray, scores: np.ndarray, radius: float) -> np.ndarray:
    """Indices kept (best first) after suppressing boxes whose centres lie within ``radius`` m of
    a better one (CenterPoint's circle NMS: Yin et al., CVPR 2021)."""
    b = as_boxes(boxes)
    order = np.argsort(-np.asarray(scores), kind="stable")
    centres = b[order, :2]
    dist2 = ((centres[:, None] - centres[None]) ** 2).sum(-1)
    return _greedy(order, dist2 < radius**2)
