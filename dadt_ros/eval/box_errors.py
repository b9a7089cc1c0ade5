"""Where a detector's 3D AP goes: the localisation errors of the boxes it found, and the AP it
would reach with each box component made right.

A detection *matches* a ground-truth box of its class when its BEV centre lies within
``max_distance`` of it; detections take their nearest free box in descending score order (each
box once). For the matched pairs the errors are measured in the ground-truth box's own frame
(longitudinal along its heading, lateral across it), sizes as predicted minus true, and yaw
modulo pi (a box and its half-turn are the same box to IoU; the half-turns are counted).

The *oracle* rows rescore the same detections with one component of every matched box replaced
by the ground truth's (centre x/y, z, size, yaw, or all): the AP gained says how much of the gap
between 3D and BEV AP, or to the ceiling, that component holds. Unmatched detections and missed
boxes stay as they are, so the "all" row is the AP of the detector's recall and ranking alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval.camera_view import restrict_to_camera_view
from dadt_ros.eval.predictions import evaluate_predictions

#: Box columns (x, y, z, dx, dy, dz, yaw) each oracle row takes from the ground truth.
COMPONENTS: dict[str, tuple[int, ...]] = {
    "centre x/y": (0, 1),
    "z": (2,),
    "size": (3, 4, 5),
    "yaw": (6,),
    "all": (0, 1, 2, 3, 4, 5, 6),
}
MAX_DISTANCE = 2.0  # m: a car's half length; farther, the box is another object or a miss


def wrap_half_turn(angle: np.ndarray) -> np.ndarray:
    """``angle`` modulo pi, in [-pi/2, pi/2)."""
    return (np.asarray(angle) + np.pi / 2) % np.pi - np.pi / 2


def match_boxes(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    name: str,
    max_distance: float = MAX_DISTANCE,
) -> list[tuple[int, int, int]]:
    """``(frame, detection, ground truth)`` index triples of the matched pairs of class
    ``name`` (see the module docstring)."""
    matches = []
    for f, (frame, det) in enumerate(zip(frames, detections, strict=True)):
        truth = np.flatnonzero((frame.names == name) & (frame.boxes[:, 3:6].min(axis=1) > 0))
        mine = np.flatnonzero(det.names == name)
        if not len(truth) or not len(mine):
            continue
        mine = mine[np.argsort(-det.scores[mine], kind="stable")]
        free = np.ones(len(truth), dtype=bool)
        for d in mine:
            gaps = np.linalg.norm(frame.boxes[truth, :2] - det.boxes[d, :2], axis=1)
            gaps[~free] = np.inf
            best = int(np.argmin(gaps))
            if gaps[best] <= max_distance:
                free[best] = False
                matches.append((f, int(d), int(truth[best])))
    return matches


def matched_errors(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    matches: Sequence[tuple[int, int, int]],
) -> dict[str, Any]:
    """Median absolute and mean signed errors of the matched pairs, in metres and degrees."""
    if not matches:
        return {"pairs": 0}
    pred = np.stack([detections[f].boxes[d] for f, d, _ in matches])
    true = np.stack([frames[f].boxes[g] for f, _, g in matches])
    offset = pred[:, :2] - true[:, :2]
    heading = np.stack([np.cos(true[:, 6]), np.sin(true[:, 6])], axis=1)
    across = np.stack([-heading[:, 1], heading[:, 0]], axis=1)
    yaw = wrap_half_turn(pred[:, 6] - true[:, 6])
    turned = np.abs((pred[:, 6] - true[:, 6] + np.pi) % (2 * np.pi) - np.pi) > np.pi / 2
    errors = {
        "longitudinal_m": (offset * heading).sum(axis=1),
        "lateral_m": (offset * across).sum(axis=1),
        "z_m": pred[:, 2] - true[:, 2],
        "length_m": pred[:, 3] - true[:, 3],
        "width_m": pred[:, 4] - true[:, 4],
        "height_m": pred[:, 5] - true[:, 5],
        "yaw_deg": np.degrees(yaw),
    }
    out: dict[str, Any] = {"pairs": len(matches), "half_turns": int(turned.sum())}
    for key, values in errors.items():
        out[key] = {
            "median_abs": float(np.median(np.abs(values))),
            "mean": float(np.mean(values)),
            "p90_abs": float(np.percentile(np.abs(values), 90)),
        }
    return out


def unmatched_detections(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    matches: Sequence[tuple[int, int, int]],
    name: str,
    max_distance: float = MAX_DISTANCE,
) -> dict[str, Any]:
    """The detections of ``name`` that matched nothing: how many, what labelled object of
    another name (a Van, a DontCare region) lies under them, and how many outrank the median
    matched detection (those are what pull AP down when recall is there)."""
    taken = {(f, d) for f, d, _ in matches}
    found_scores = [detections[f].scores[d] for f, d, _ in matches]
    median = float(np.median(found_scores)) if found_scores else float("inf")
    under: dict[str, int] = {}
    total = above = 0
    for f, (frame, det) in enumerate(zip(frames, detections, strict=True)):
        for d in np.flatnonzero(det.names == name):
            if (f, int(d)) in taken:
                continue
            total += 1
            above += int(det.scores[d] >= median)
            gaps = np.linalg.norm(frame.boxes[:, :2] - det.boxes[d, :2], axis=1)
            near = frame.names[gaps <= max_distance] if len(gaps) else np.array([])
            label = str(near[0]) if len(near) else "nothing"
            under[label] = under.get(label, 0) + 1
    return {
        "count": total,
        "above_median_found_score": above,
        "under": dict(sorted(under.items())),
    }


def with_truth(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    matches: Sequence[tuple[int, int, int]],
    columns: Sequence[int],
) -> list[Detections]:
    """Copies of ``detections`` whose matched boxes take ``columns`` from their ground truth."""
    boxes = [d.boxes.copy() for d in detections]
    cols = list(columns)
    for f, d, g in matches:
        boxes[f][d, cols] = frames[f].boxes[g, cols]
    return [Detections(b, d.names, d.scores) for b, d in zip(boxes, detections, strict=True)]


def _moderate(result: dict[str, Any], name: str) -> dict[str, float | None]:
    per = result["classes"].get(name, {})
    return {
        "3d": per.get("3d_r40", {}).get("moderate"),
        "bev": per.get("bev_r40", {}).get("moderate"),
    }


def box_error_breakdown(
    frames: Sequence[LabelledFrame],
    detections: Sequence[Detections],
    name: str = "Car",
    *,
    fov_only: bool = False,
    max_distance: float = MAX_DISTANCE,
) -> dict[str, Any]:
    """For class ``name``: ground truths, matched pairs and their errors, and KITTI moderate
    3D/BEV AP R40 as detected and with each :data:`COMPONENTS` entry taken from the truth.
    With ``fov_only`` only ground truth in camera 2's view counts (as ``dadt eval`` scores)."""
    if fov_only:
        frames = [restrict_to_camera_view(f) for f in frames]
    matches = match_boxes(frames, detections, name, max_distance)
    truths = sum(int(((f.names == name) & (f.boxes[:, 3:6].min(axis=1) > 0)).sum()) for f in frames)
    oracle = {
        "as detected": _moderate(evaluate_predictions(frames, detections, "kitti", (name,)), name)
    }
    for label, columns in COMPONENTS.items():
        fixed = with_truth(frames, detections, matches, columns)
        oracle[label] = _moderate(evaluate_predictions(frames, fixed, "kitti", (name,)), name)
    return {
        "class": name,
        "ground_truth": truths,
        "max_distance_m": max_distance,
        "errors": matched_errors(frames, detections, matches),
        "unmatched": unmatched_detections(frames, detections, matches, name, max_distance),
        "oracle_ap_moderate": oracle,
    }


def format_breakdown(result: dict[str, Any]) -> str:
    """The breakdown as two small text tables."""
    errors = result["errors"]
    lines = [
        f"{result['class']}: {errors['pairs']} of {result['ground_truth']} boxes found within "
        f"{result['max_distance_m']:g} m"
        + (f" ({errors['half_turns']} facing the wrong way)" if errors["pairs"] else "")
    ]
    extra = result.get("unmatched")
    if extra:
        under = ", ".join(f"{k} {v}" for k, v in extra["under"].items())
        lines.append(
            f"  {extra['count']} detections matched no {result['class']} "
            f"({extra['above_median_found_score']} score above the median found box); "
            f"under them: {under or 'none'}"
        )
    if errors["pairs"]:
        lines.append(f"  {'error':<14} {'median |e|':>10} {'mean e':>8} {'p90 |e|':>8}")
        for key, stat in errors.items():
            if isinstance(stat, dict):
                lines.append(
                    f"  {key:<14} {stat['median_abs']:>10.3f} {stat['mean']:>+8.3f} "
                    f"{stat['p90_abs']:>8.3f}"
                )
    lines.append(f"  {'AP R40 moderate':<22} {'3D':>6} {'BEV':>6}")
    for label, ap in result["oracle_ap_moderate"].items():
        row = label if label == "as detected" else f"{label} from truth"
        shown = [f"{v:6.1f}" if v is not None else "   n/a" for v in (ap["3d"], ap["bev"])]
        lines.append(f"  {row:<22} {shown[0]} {shown[1]}")
    return "\n".join(lines)
