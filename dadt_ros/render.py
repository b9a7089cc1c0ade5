"""Bird's-eye-view pictures of a frame: points, label boxes and detections, as PNG (no ROS).

The view is the LiDAR frame from above with REP-103 axes as drawn on paper: x (forward) to the
right, y (left) up, so yaw is counter-clockwise as in :mod:`dadt_ros.boxes`. Uses matplotlib's
Agg canvas directly (no pyplot state), so it is safe in scripts and threads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dadt_ros.boxes import as_boxes, bev_corners
from dadt_ros.data.frame import Detections

LABEL_COLOUR = "#22cc22"
#: Detection colour per class; other classes are grey.
CLASS_COLOURS: dict[str, str] = {"Car": "#1a99ff", "Pedestrian": "#ff4d4d", "Cyclist": "#ffcc1a"}
OTHER_COLOUR = "#b3b3b3"
COLOUR_BY = ("height", "intensity")
HEIGHT_RANGE_M = (-2.5, 1.5)  # ground to roof height for a roof-mounted sensor


class RenderError(ValueError):
    """Inputs that cannot be drawn: wrong array shapes or options."""


def _outline(ax, boxes: np.ndarray, colour, width: float) -> None:
    """Closed box outlines plus a line from the centre to the front edge (the heading)."""
    for corners, box, c in zip(bev_corners(boxes), boxes, colour, strict=True):
        ring = np.vstack([corners, corners[:1]])
        ax.plot(ring[:, 0], ring[:, 1], color=c, linewidth=width)
        front = corners[[0, 3]].mean(axis=0)  # corners 0 and 3 are front-left and front-right
        ax.plot([box[0], front[0]], [box[1], front[1]], color=c, linewidth=width)


def render_bev(
    points: np.ndarray,
    *,
    path: str | Path,
    gt_boxes: np.ndarray | None = None,
    gt_names: np.ndarray | None = None,
    det: Detections | None = None,
    title: str = "",
    range_m: float = 50.0,
    colour_by: str = "height",
    size_px: int = 800,
) -> Path:
    """Draw points ``(N, >=3)`` (``(N, >=4)`` for ``colour_by="intensity"``) within ``range_m``
    of the sensor, label boxes in green (with ``gt_names`` as text when given) and detections
    coloured by class with their score; write a ``size_px`` square PNG to ``path``."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise RenderError(f"points must be (N, >=3), got shape {points.shape}")
    if colour_by not in COLOUR_BY:
        raise RenderError(f"colour_by must be one of {COLOUR_BY}, got {colour_by!r}")
    if colour_by == "intensity" and points.shape[1] < 4:
        raise RenderError("colour_by='intensity' needs (N, >=4) points")
    if not range_m > 0:
        raise RenderError(f"range_m must be positive, got {range_m}")
    if size_px < 64:
        raise RenderError(f"size_px must be at least 64, got {size_px}")
    gt = as_boxes(np.zeros((0, 7)) if gt_boxes is None else gt_boxes)
    if gt_names is not None and len(gt_names) != len(gt):
        raise RenderError(f"{len(gt_names)} gt_names for {len(gt)} gt_boxes")

    dpi = 100
    fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi, facecolor="black")
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.96 if title else 1.0), facecolor="black")
    near = (np.abs(points[:, 0]) <= range_m) & (np.abs(points[:, 1]) <= range_m)
    shown = points[near]
    if colour_by == "height":
        values, (low, high), cmap = shown[:, 2], HEIGHT_RANGE_M, "viridis"
    else:
        # Intensity scales differ by sensor (0..1, 0..255): stretch to this cloud's 99th percentile.
        values, cmap = shown[:, 3], "plasma"
        low, high = 0.0, float(np.percentile(values, 99)) if len(values) else 1.0
        high = high if high > 0 else 1.0
    ax.scatter(
        shown[:, 0],
        shown[:, 1],
        c=values,
        s=0.3,
        cmap=cmap,
        vmin=low,
        vmax=high,
        linewidths=0,
    )
    if len(gt):
        _outline(ax, gt, [LABEL_COLOUR] * len(gt), 1.2)
        for box, name in zip(gt, [] if gt_names is None else gt_names, strict=False):
            ax.text(box[0], box[1] - box[4], str(name), color=LABEL_COLOUR, fontsize=6)
    if det is not None and len(det):
        colours = [CLASS_COLOURS.get(str(n), OTHER_COLOUR) for n in det.names]
        _outline(ax, det.boxes, colours, 1.0)
        for box, score, c in zip(det.boxes, det.scores, colours, strict=True):
            ax.text(box[0], box[1] + box[4], f"{score:.2f}", color=c, fontsize=6)
    ax.set_xlim(-range_m, range_m)
    ax.set_ylim(-range_m, range_m)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        fig.suptitle(title, color="white", fontsize=9, y=0.995)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, facecolor=fig.get_facecolor())
    return path


def render_bag(
    bag: Path,
    out: Path,
    *,
    every: int = 1,
    range_m: float = 50.0,
    colour_by: str = "height",
    points_topic: str = "/points",
    labels_topic: str = "/labels",
    detections_topic: str = "/dadt/detections",
    max_frames: int | None = None,
) -> tuple[int, int]:
    """Every ``every``-th frame of ``bag`` (at most ``max_frames``) as ``out/frame_NNNNNN.png``
    with its labels and the detections of the same stamp; (PNGs written, how many had
    detections)."""
    from dadt_ros.data.bags import read_bag, read_detections

    detections = read_detections(bag, detections_topic)
    frames = read_bag(bag, points_topic=points_topic, labels_topic=labels_topic)
    written = with_detections = 0
    for index, frame in enumerate(frames):
        if index % every:
            continue
        if max_frames is not None and written >= max_frames:
            break
        det = detections.get(frame.stamp_ns)
        with_detections += det is not None
        title = (
            f"{bag.name}  frame {index}  t={frame.stamp_ns / 1e9:.3f} s  "
            f"{len(frame.boxes)} labels" + (f", {len(det)} detections" if det is not None else "")
        )
        render_bev(
            frame.points,
            path=out / f"frame_{index:06d}.png",
            gt_boxes=frame.boxes,
            gt_names=frame.names,
            det=det,
            title=title,
            range_m=range_m,
            colour_by=colour_by,
        )
        written += 1
    return written, with_detections
