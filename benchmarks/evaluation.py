"""Evaluation speed: rotated IoU and the KITTI / Waymo evaluators on random scenes.

Run: ``.venv/bin/python -m benchmarks.evaluation [--repeats N] [--json OUT.json]``. Prints ms
(p50 / min / max).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from benchmarks import harness
from dadt_ros.data.frame import Detections, LabelledFrame
from dadt_ros.eval import evaluate_kitti, evaluate_waymo, iou_3d

SIZES = {"Car": (4.0, 1.8, 1.5), "Pedestrian": (0.8, 0.7, 1.7), "Cyclist": (1.8, 0.7, 1.7)}
NAMES = ["Car", "Car", "Car", "Van", "Pedestrian", "Pedestrian", "Cyclist", "DontCare"]


def random_boxes(rng: np.random.Generator, n: int, spread: float = 40.0) -> np.ndarray:
    boxes = np.zeros((n, 7))
    boxes[:, 0] = rng.uniform(0, spread * 2, n)
    boxes[:, 1] = rng.uniform(-spread, spread, n)
    boxes[:, 3:6] = rng.uniform(0.5, 4.5, (n, 3))
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return boxes


def random_scene(
    rng: np.random.Generator, n_frames: int, n_gt: int, n_det: int
) -> tuple[list[LabelledFrame], list[Detections]]:
    """Frames of ``n_gt`` labelled boxes and ``n_det`` detections (noisy hits plus clutter)."""
    frames, preds = [], []
    for i in range(n_frames):
        names = rng.choice(NAMES, n_gt)
        boxes = np.array(
            [
                [rng.uniform(3, 70), rng.uniform(-20, 20), -0.8, *SIZES.get(n, (5, 2, 2)), 0.0]
                for n in names
            ]
        )
        boxes[:, 6] = rng.uniform(-np.pi, np.pi, n_gt)
        frames.append(
            LabelledFrame(
                frame_id=str(i),
                points=np.zeros((0, 4)),
                boxes=boxes,
                names=names,
                difficulty=rng.integers(-1, 3, n_gt),
                num_points=rng.integers(0, 200, n_gt),
            )
        )
        hits = rng.choice(n_gt, min(n_det, n_gt), replace=False)
        det_boxes = boxes[hits].copy()
        det_boxes[:, :2] += rng.normal(0, 0.2, (len(hits), 2))
        det_names = np.where(names[hits] == "Van", "Car", names[hits])
        det_names = np.where(det_names == "DontCare", "Car", det_names)
        clutter = n_det - len(hits)
        det_boxes = np.concatenate([det_boxes, random_boxes(rng, clutter)])
        det_names = np.concatenate([det_names, rng.choice(list(SIZES), clutter)])
        preds.append(Detections(det_boxes, det_names, rng.uniform(0, 1, n_det)))
    return frames, preds


def main(argv: list[str] | None = None) -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    print(harness.cpu_line())
    result: dict[str, dict[str, float]] = {}

    def timed(name: str, fn: Callable[[], object]) -> str:
        seconds = harness.time_calls(fn, args.repeats)
        result[name] = harness.summary_ms(seconds)
        return harness.format_ms(seconds, ("p50", "min", "max"))

    a, b = random_boxes(rng, 500, spread=10.0), random_boxes(rng, 500, spread=10.0)
    overlapping = int((iou_3d(a, b) > 0).sum())
    print(
        f"iou_3d 500x500 (dense, {overlapping} overlapping pairs): "
        f"{timed('iou_3d_dense', lambda: iou_3d(a, b))}"
    )
    c, d = random_boxes(rng, 500), random_boxes(rng, 500)
    print(
        f"iou_3d 500x500 (scene-like spread):      {timed('iou_3d_spread', lambda: iou_3d(c, d))}"
    )

    frames, preds = random_scene(rng, 100, n_gt=20, n_det=30)
    print(
        f"evaluate_kitti 100 frames x 30 det x 20 GT: "
        f"{timed('evaluate_kitti', lambda: evaluate_kitti(frames, preds))}"
    )
    print(
        f"evaluate_waymo 100 frames x 30 det x 20 GT: "
        f"{timed('evaluate_waymo', lambda: evaluate_waymo(frames, preds))}"
    )
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
