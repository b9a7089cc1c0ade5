"""Scoring a model on a target's held-out frames, and ST3D-style pseudo labels."""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.data.loading import labels_only
from research.experiments.targets import TargetData


def summarise(results: dict[str, Any], classes: Sequence[str]) -> dict[str, float | None]:
    """Flat numbers of one evaluation: per class and mean over the classes that have ground
    truth (``*_map`` / ``*_mean``): KITTI 3D/BEV AP R40 per difficulty and its ceiling, Waymo
    L1 AP/APH."""
    out: dict[str, float | None] = {}

    def mean_of(prefix: str) -> float | None:
        values = [out[f"{prefix}/{c}"] for c in classes if out.get(f"{prefix}/{c}") is not None]
        return float(np.mean(values)) if values else None

    kitti = results.get("kitti")
    if kitti is not None:
        for c in classes:
            per = kitti["classes"].get(c, {})
            ceiling = kitti["ceiling"].get(c, {})
            for box in ("3d", "bev"):
                for level, short in (("easy", "easy"), ("moderate", "mod"), ("hard", "hard")):
                    out[f"kitti_{box}_{short}/{c}"] = per.get(f"{box}_r40", {}).get(level)
                    out[f"ceiling_{box}_{short}/{c}"] = ceiling.get(f"{box}_r40", {}).get(level)
        for box in ("3d", "bev"):
            out[f"kitti_{box}_mod_map"] = mean_of(f"kitti_{box}_mod")
            out[f"ceiling_{box}_mod_map"] = mean_of(f"ceiling_{box}_mod")
    waymo = results.get("waymo")
    if waymo is not None:
        for c in classes:
            per = waymo["classes"].get(c, {})
            out[f"waymo_ap_l1/{c}"] = per.get("ap_l1")
            out[f"waymo_aph_l1/{c}"] = per.get("aph_l1")
        out["waymo_ap_l1_mean"] = mean_of("waymo_ap_l1")
        out["waymo_aph_l1_mean"] = mean_of("waymo_aph_l1")
    return out


def evaluate_on(
    model: Any, data: TargetData, fov_only: bool, batch_size: int = 4
) -> dict[str, Any]:
    """Predict once on the target's evaluation frames and score every metric of the target."""
    from dadt_ros.eval.runner import predict_labels_only, score_predictions

    classes = data.target.classes
    frames, detections, seconds = predict_labels_only(
        model, data.evaluation, fov_only=fov_only, batch_size=batch_size, progress=False
    )
    results: dict[str, Any] = {
        "frames": len(frames),
        "seconds": seconds,
        "frames_per_s": len(frames) / max(seconds, 1e-9),
        "fov_only": fov_only,
    }
    for metric in data.target.metrics:
        scored = score_predictions(frames, detections, metric, classes, fov_only=fov_only)
        results[metric] = {"classes": scored["classes"], "ceiling": scored["ceiling"]}
    results["summary"] = summarise(results, classes)
    # A fold's detections are pooled with the other folds' (pooled_score); the test split's
    # feed the bootstrap over its frames (dadt_ros.eval.bootstrap).
    if data.target.folds or data.target.test_split:
        results["detections"] = {
            f.frame_id: detections_json(d) for f, d in zip(frames, detections, strict=True)
        }
    return results


def detections_json(detections: Detections) -> dict[str, list]:
    return {
        "boxes": np.round(detections.boxes, 4).tolist(),
        "names": [str(n) for n in detections.names],
        "scores": np.round(detections.scores, 5).tolist(),
    }


def pooled_predictions(
    parts: Sequence[tuple[Sequence[LabelledFrame], dict[str, Any]]],
) -> tuple[list[LabelledFrame], list[Detections]]:
    """Every part's evaluation frames with the detections its own fold's model made
    (``(evaluation frames, stored eval)`` pairs)."""
    frames: list[LabelledFrame] = []
    detections: list[Detections] = []
    for evaluation, stored in parts:
        by_id = stored["detections"]
        for frame in evaluation:
            if frame.frame_id not in by_id:
                raise KeyError(f"no stored detections of frame {frame.frame_id}")
            frames.append(labels_only(frame))
            d = by_id[frame.frame_id]
            boxes = np.asarray(d["boxes"], dtype=float).reshape(-1, 7)
            detections.append(Detections(boxes, d["names"], d["scores"]))
    return frames, detections


def pooled_score(
    parts: Sequence[tuple[Sequence[LabelledFrame], dict[str, Any]]],
    classes: Sequence[str],
    fov_only: bool,
) -> dict[str, float | None]:
    """Cross-validation's pooled score: every part's evaluation frames scored at once, each
    with the detections its own fold's model made, so the AP has every fold's objects behind
    it rather than one fold's few."""
    from dadt_ros.eval.runner import score_predictions

    frames, detections = pooled_predictions(parts)
    results = {"kitti": score_predictions(frames, detections, "kitti", classes, fov_only=fov_only)}
    return summarise(results, classes)


def pseudo_label(
    model: Any,
    frames: Sequence[LabelledFrame],
    threshold: float,
    classes: Sequence[str],
    *,
    in_view: bool = False,
) -> tuple[list[LabelledFrame], dict[str, Any]]:
    """``frames`` with their labels replaced by the model's detections of score >= threshold
    (on the whole cloud), and how good those labels are against the true ones: KITTI 3D AP R40
    moderate, scored in camera 2's view when ``in_view`` (as the evaluations are)."""
    from dadt_ros.eval.camera_view import detections_in_view, frame_camera
    from dadt_ros.eval.predictions import evaluate_predictions
    from dadt_ros.eval.runner import iter_predictions

    out, truth, kept = [], [], []
    for frame, det in iter_predictions(model, frames, batch_size=4, progress=False):
        keep = det.scores >= threshold
        chosen = Detections(det.boxes[keep], det.names[keep], det.scores[keep])
        out.append(
            dataclasses.replace(
                frame,
                boxes=chosen.boxes,
                names=chosen.names,
                difficulty=None,
                num_points=None,
                occlusion=None,
                truncation=None,
            )
        )
        truth.append(labels_only(frame))
        if in_view and len(chosen):
            chosen = detections_in_view(chosen, *frame_camera(frame))
        kept.append(chosen)
    quality = evaluate_predictions(truth, kept, "kitti", classes, fov_only=in_view)["classes"]
    stats = {
        "frames": len(out),
        "threshold": threshold,
        "boxes": dict(sorted(Counter(str(n) for f in out for n in f.names).items())),
        "true_objects": dict(sorted(Counter(str(n) for f in truth for n in f.names).items())),
        "kitti_3d_mod": {c: quality.get(c, {}).get("3d_r40", {}).get("moderate") for c in classes},
    }
    return out, stats
