"""Exact IoU of rotated boxes (bird's-eye view and 3D), vectorised over all pairs.

The BEV intersection of two convex rectangles is computed with Green's theorem: the boundary of
``A ∩ B`` is the part of ``A``'s edges inside ``B`` plus the part of ``B``'s edges inside ``A``, so
clipping each edge to the other rectangle (Cyrus-Beck, a fixed 4 x 4 set of half-plane tests) and
summing ``cross(start, end) / 2`` over the clipped pieces gives the area without building variable
length polygons. Edges lying on the other box's boundary are counted once when both boxes are on
the same side (same direction, as for identical boxes) and never when they only touch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dadt_ros.boxes import as_boxes, bev_corners

# Coordinates are metres: below this, an edge is taken as parallel to / lying on a clip line.
_COLLINEAR_TOL = 1e-9
# Pairs per vectorised chunk: bounds the (pairs, 4, 4) temporaries to a few tens of MB.
_CHUNK_PAIRS = 65_536


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``out[p, k, m] = u[p, k] . v[p, m]`` for 2-vectors (faster than einsum at these sizes)."""
    return u[:, :, None, 0] * v[:, None, :, 0] + u[:, :, None, 1] * v[:, None, :, 1]


def _clipped_edge_area(
    edges_from: np.ndarray, clip: np.ndarray, keep_shared_edges: bool
) -> np.ndarray:
    """Green's-theorem area contribution of the edges of ``edges_from`` inside ``clip``.

    Both are counter-clockwise ``(P, 4, 2)`` quads. Returns ``(P,)``.
    """
    start = edges_from
    end = np.roll(edges_from, -1, axis=1)
    seg = end - start  # (P, 4, 2)

    clip_dir = np.roll(clip, -1, axis=1) - clip  # (P, 4, 2)
    length = np.linalg.norm(clip_dir, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(length > 0, clip_dir / length, 0.0)
    # Outward normal of a counter-clockwise edge (dx, dy) is (dy, -dx); inside means n.(x - c) <= 0.
    normal = np.stack([unit[..., 1], -unit[..., 0]], axis=-1)  # (P, 4, 2)

    # dist[p, k, m]: signed distance of edge k's start from clip line m; rate: its change along k.
    offset = np.sum(normal * clip, axis=-1)[:, None, :]
    dist = _dot(start, normal) - offset
    rate = _dot(seg, normal)

    parallel = np.abs(rate) <= _COLLINEAR_TOL
    with np.errstate(invalid="ignore", divide="ignore"):
        crossing = np.where(parallel, 0.0, -dist / np.where(parallel, 1.0, rate))
    t_low = np.max(np.where(~parallel & (rate < 0), crossing, 0.0), axis=-1)
    t_high = np.min(np.where(~parallel & (rate > 0), crossing, 1.0), axis=-1)

    # A parallel edge is kept whole when inside the line, dropped when outside, and when it lies on
    # the line it is kept only if asked for and the two edges run the same way.
    same_direction = _dot(seg, unit) > 0
    on_line = parallel & (np.abs(dist) <= _COLLINEAR_TOL)
    rejected = parallel & (
        (dist > _COLLINEAR_TOL) | (on_line & ~(keep_shared_edges & same_direction))
    )
    keep = (t_high > t_low) & ~rejected.any(axis=-1)

    p0 = start + t_low[..., None] * seg
    p1 = start + t_high[..., None] * seg
    cross = p0[..., 0] * p1[..., 1] - p0[..., 1] * p1[..., 0]
    return 0.5 * np.sum(np.where(keep, cross, 0.0), axis=-1)


def _paired_bev_intersection(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """Intersection area of quads ``corners_a[i]`` and ``corners_b[i]``, ``(P,)``."""
    # Work relative to a's centre: the cross products then stay small and exact enough.
    origin = corners_a.mean(axis=1, keepdims=True)
    a = corners_a - origin
    b = corners_b - origin
    area = _clipped_edge_area(a, b, keep_shared_edges=True) + _clipped_edge_area(
        b, a, keep_shared_edges=False
    )
    return np.maximum(area, 0.0)


def _candidate_pairs(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs whose bounding circles in BEV overlap (all others intersect in zero area)."""
    radius_a = 0.5 * np.hypot(a[:, 3], a[:, 4])
    radius_b = 0.5 * np.hypot(b[:, 3], b[:, 4])
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    rows, cols = np.nonzero(dist < radius_a[:, None] + radius_b[None, :])
    return rows, cols


def bev_intersection_blocks(
    blocks: Sequence[tuple[np.ndarray, np.ndarray]],
) -> list[np.ndarray]:
    """:func:`bev_intersection` of many ``(boxes_a, boxes_b)`` blocks in one vectorised pass.

    Evaluators call this with one block per frame, so the fixed numpy overhead is paid once.
    """
    blocks = [(as_boxes(a), as_boxes(b)) for a, b in blocks]
    outputs = [np.zeros((len(a), len(b))) for a, b in blocks]
    corners_a, corners_b, targets = [], [], []
    for index, (a, b) in enumerate(blocks):
        if len(a) == 0 or len(b) == 0:
            continue
        rows, cols = _candidate_pairs(a, b)
        keep = (a[rows, 3] > 0) & (a[rows, 4] > 0) & (b[cols, 3] > 0) & (b[cols, 4] > 0)
        rows, cols = rows[keep], cols[keep]
        corners_a.append(bev_corners(a)[rows])
        corners_b.append(bev_corners(b)[cols])
        targets.append((index, rows, cols))
    if not targets:
        return outputs
    all_a, all_b = np.concatenate(corners_a), np.concatenate(corners_b)
    areas = np.concatenate(
        [
            _paired_bev_intersection(all_a[i : i + _CHUNK_PAIRS], all_b[i : i + _CHUNK_PAIRS])
            for i in range(0, len(all_a), _CHUNK_PAIRS)
        ]
        or [np.zeros(0)]
    )
    start = 0
    for index, rows, cols in targets:
        outputs[index][rows, cols] = areas[start : start + len(rows)]
        start += len(rows)
    return outputs


def bev_intersection(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Exact bird's-eye-view intersection areas of rotated boxes, ``(Na, Nb)`` in m²."""
    return bev_intersection_blocks([(boxes_a, boxes_b)])[0]


def _ratio(inter: np.ndarray, size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    union = size_a[:, None] + size_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    return np.clip(iou, 0.0, 1.0)


def _bev_and_3d(
    a: np.ndarray, b: np.ndarray, inter_area: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    top = np.minimum(a[:, None, 2] + a[:, None, 5] / 2, b[None, :, 2] + b[None, :, 5] / 2)
    bottom = np.maximum(a[:, None, 2] - a[:, None, 5] / 2, b[None, :, 2] - b[None, :, 5] / 2)
    inter = inter_area * np.maximum(top - bottom, 0.0)
    volume_a = a[:, 3] * a[:, 4] * np.maximum(a[:, 5], 0.0)
    volume_b = b[:, 3] * b[:, 4] * np.maximum(b[:, 5], 0.0)
    bev = _ratio(inter_area, a[:, 3] * a[:, 4], b[:, 3] * b[:, 4])
    return bev, _ratio(inter, volume_a, volume_b)


def iou_bev_3d_blocks(
    blocks: Sequence[tuple[np.ndarray, np.ndarray]],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(iou_bev, iou_3d)`` of each ``(boxes_a, boxes_b)`` block, sharing one clipping pass."""
    checked = [(as_boxes(a), as_boxes(b)) for a, b in blocks]
    areas = bev_intersection_blocks(checked)
    return [_bev_and_3d(a, b, area) for (a, b), area in zip(checked, areas, strict=True)]


def iou_bev(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated bird's-eye-view IoU of every pair, ``(Na, Nb)``. Boxes: :mod:`dadt_ros.boxes`."""
    return iou_bev_3d_blocks([(boxes_a, boxes_b)])[0][0]


def iou_3d(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Rotated 3D IoU of every pair (upright boxes: BEV intersection times height overlap)."""
    return iou_bev_3d_blocks([(boxes_a, boxes_b)])[0][1]
