"""``dadt detect``: run a checkpoint over a KITTI-layout root and write KITTI result files."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dadt_ros.commands._argtypes import positive_int
from dadt_ros.compute.options import add_compute_arguments


def frame_range(text: str) -> slice:
    """``--frames`` as a slice (argparse type), ``START:STOP`` or a single index."""
    from dadt_ros.data.loading import parse_frame_range

    try:
        return parse_frame_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def unit_float(text: str) -> float:
    """A number in [0, 1] (argparse type), for a score threshold."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def add_model_data_arguments(parser: argparse.ArgumentParser) -> None:
    """The options ``dadt detect`` and ``dadt eval`` share: model, data, frames, field of view."""
    parser.add_argument(
        "--ckpt",
        type=Path,
        help="checkpoint (.pt); default: the shipped model dadt_ros/models/pretrained/",
    )
    parser.add_argument(
        "--data",
        type=Path,
        required=True,
        help="KITTI object-layout root (holding training/), real or from `dadt simulate`",
    )
    parser.add_argument("--split", help="read ROOT/ImageSets/NAME.txt (default: every frame)")
    parser.add_argument(
        "--frames",
        type=frame_range,
        metavar="A:B",
        help="only frame positions A..B-1 of the (split's) list, e.g. 0:20",
    )
    parser.add_argument(
        "--fov-only",
        action="store_true",
        help="keep only points and boxes in camera 2's view (use on KITTI: labels exist only there)",
    )
    parser.add_argument(
        "--score-threshold",
        type=unit_float,
        metavar="T",
        help="drop detections scoring below T (default: the model's own threshold)",
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=1, metavar="N", help="clouds per forward pass"
    )
    add_compute_arguments(parser)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt detect`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "detect",
        help="run a detector over a KITTI-layout root and write KITTI result files",
        description="Detect objects in every frame of a KITTI object-layout root and write "
        "PRED_DIR/NNNNNN.txt in the KITTI result format (label_2 columns plus a score: camera "
        "boxes, alpha, the 2D box of the projected 3D box), readable by any KITTI evaluator.",
    )
    add_model_data_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, metavar="PRED_DIR", help="result dir")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """``dadt detect``: run the model over the frames and write one KITTI result file each."""
    from dadt_ros.data.kitti import write_label
    from dadt_ros.data.loading import load_frames
    from dadt_ros.eval.kitti_results import detections_to_kitti
    from dadt_ros.eval.runner import iter_predictions
    from dadt_ros.models.serving import load_for_serving

    frames = load_frames(args.data, split=args.split, frame_range=args.frames, require_calib=True)
    model, meta, _ = load_for_serving(args.ckpt)
    args.out.mkdir(parents=True, exist_ok=True)
    written = boxes = 0
    start = time.perf_counter()
    for frame, detections in iter_predictions(
        model,
        frames,
        score_threshold=args.score_threshold,
        fov_only=args.fov_only,
        batch_size=args.batch_size,
    ):
        write_label(args.out / f"{frame.frame_id}.txt", detections_to_kitti(detections, frame))
        written += 1
        boxes += len(detections)
    elapsed = max(time.perf_counter() - start, 1e-9)
    print(f"model: {meta.sensor} checkpoint, weights {meta.weights_sha256[:12]}")
    print(f"wrote {written} result files ({boxes} detections) to {args.out}")
    print(f"frames/s: {written / elapsed:.2f}")
    return 0
