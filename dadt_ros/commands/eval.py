"""``dadt eval``: score a checkpoint on labelled frames (KITTI AP R40 or Waymo LEVEL_1 AP/APH),
or, with ``--pred``, the KITTI result files of any detector."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from dadt_ros.commands._argtypes import positive_int
from dadt_ros.commands.detect import add_model_data_arguments

if TYPE_CHECKING:
    from dadt_ros.data.frame import LabelledFrame

_CEILING_NOTE = (
    "(in brackets: the ceiling, the AP of the ground truth itself; below 100 where a level has "
    "<= 40 scored objects, the KITTI devkit's R40 cap)"
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``dadt eval`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "eval",
        help="score a detector on labelled frames (KITTI AP R40, Waymo AP/APH)",
        description="Run a detector over labelled frames (a KITTI object-layout root or a Waymo "
        "v1 .tfrecord) and print its average precision per class, next to the ceiling that the "
        "ground truth itself reaches on the same frames.",
    )
    add_model_data_arguments(parser)
    parser.add_argument(
        "--metric",
        choices=("kitti", "waymo"),
        default="kitti",
        help="kitti: 3D and BEV AP R40 per difficulty; waymo: LEVEL_1 3D AP and APH",
    )
    from dadt_ros.sensors import PROFILES

    teacher = parser.add_mutually_exclusive_group()
    teacher.add_argument(
        "--plbg-match",
        choices=sorted(PROFILES),
        metavar="SENSOR",
        help="score the model on pseudo low-beam clouds: the beams nearest this sensor "
        f"profile's elevations ({', '.join(sorted(PROFILES))}), as DADT's teacher sees them",
    )
    teacher.add_argument(
        "--plbg-beams",
        type=positive_int,
        metavar="N",
        help="score the model on pseudo low-beam clouds keeping N beams evenly",
    )
    parser.add_argument(
        "--z-shift",
        type=z_shift,
        metavar="M|auto",
        help="move every cloud up by M metres before the model and its boxes back down: the "
        "scene as seen from M m lower. auto: the data's mounting height (estimated from its "
        "road points) minus the model's sensor profile's (DADT's --teacher-height align)",
    )
    parser.add_argument(
        "--pred",
        type=Path,
        metavar="PRED_DIR",
        help="score the KITTI result files PRED_DIR/<frame id>.txt (label_2 columns plus a "
        "score, as `dadt detect` or OpenPCDet write them) instead of running a model; every "
        "selected frame needs a file (empty: no detections)",
    )
    parser.add_argument(
        "--intensity",
        type=float,
        metavar="V",
        help="replace every point's intensity by V before the model: how much the model's "
        "score rests on intensity (a cause of a domain gap when two sensors' reflectances "
        "differ)",
    )
    parser.add_argument(
        "--errors",
        action="store_true",
        help="also break each class's boxes down: centre, z, size and yaw errors of the boxes "
        "found, and the 3D/BEV AP with each of those taken from the ground truth "
        "(dadt_ros.eval.box_errors)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.set_defaults(func=handler)


# Options that only make sense when our model runs: refused with --pred rather than ignored.
_MODEL_ONLY = (
    ("ckpt", "--ckpt"),
    ("plbg_match", "--plbg-match"),
    ("plbg_beams", "--plbg-beams"),
    ("z_shift", "--z-shift"),
    ("intensity", "--intensity"),
)


def z_shift(text: str) -> float | str:
    """``--z-shift`` (argparse type): metres within +-10, or ``auto``."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected metres or 'auto', got {text!r}") from None
    if not abs(value) < 10:
        raise argparse.ArgumentTypeError(f"a shift of {text} m is not a sensor height difference")
    return value


def _cell(value: float | None, ceiling: float | None) -> str:
    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    return f"{fmt(value)} ({fmt(ceiling)})"


def format_table(result: dict) -> str:
    """The result of :func:`dadt_ros.eval.runner.evaluate_model` (or of scoring result files)
    as a readable table."""
    classes, ceiling = result["classes"], result["ceiling"]
    view = ", camera view only" if result.get("fov_only") else ""
    if "predictions" in result:
        head = f"{result['metric']} metric on {result['frames']} frames{view}: result files in "
        head += result["predictions"]
    else:
        head = (
            f"{result['metric']} metric on {result['frames']} frames{view}: inference "
            f"{result['seconds']:.1f} s ({result['frames_per_s']:.2f} frames/s)"
        )
    lines = [head]
    height = result.get("height")
    if height:
        lines.append(f"clouds moved up {height['z_shift']:+.3f} m for the model (boxes moved back)")
    plbg = result.get("plbg")
    if plbg:
        kept = (
            f"the beams nearest {plbg['match']}" if plbg.get("match") else f"{plbg['beams']} beams"
        )
        lines.append(
            f"the model saw pseudo low-beam clouds ({kept}); the labels are the full scan's"
        )
    if result["metric"] == "kitti":
        lines.append(f"{'class':<12}{'AP R40':<8}{'easy':>18}{'moderate':>18}{'hard':>18}")
        for cls, metrics in classes.items():
            for key, levels in metrics.items():
                cells = [_cell(levels[lvl], ceiling[cls][key][lvl]) for lvl in levels]
                name = key.removesuffix("_r40").upper()
                lines.append(f"{cls:<12}{name:<8}" + "".join(f"{c:>18}" for c in cells))
    else:
        lines.append(f"{'class':<12}{'AP L1':>18}{'APH L1':>18}")
        for cls, values in classes.items():
            cells = [_cell(values[k], ceiling[cls][k]) for k in ("ap_l1", "aph_l1")]
            lines.append(f"{cls:<12}" + "".join(f"{c:>18}" for c in cells))
    lines.append(_CEILING_NOTE)
    return "\n".join(lines)


def score_result_files(args: argparse.Namespace) -> dict:
    """``--pred``: the KITTI result files of the selected frames, scored as ``dadt eval`` scores
    our model (detections out of camera 2's view dropped with ``--fov-only``, and those below
    ``--score-threshold``)."""
    from dadt_ros.boxes import CLASS_NAMES
    from dadt_ros.data.frame import Detections
    from dadt_ros.data.loading import labels_only, load_frames
    from dadt_ros.eval.camera_view import detections_in_view, frame_camera
    from dadt_ros.eval.kitti_results import read_result_dir
    from dadt_ros.eval.runner import score_predictions

    frames = load_frames(args.data, split=args.split, frame_range=args.frames, require_calib=True)
    frames = [labels_only(f) for f in frames]
    detections = read_result_dir(args.pred, frames)
    if args.score_threshold is not None:
        keep = [d.scores >= args.score_threshold for d in detections]
        detections = [
            Detections(d.boxes[k], d.names[k], d.scores[k])
            for d, k in zip(detections, keep, strict=True)
        ]
    if args.fov_only:
        detections = [
            detections_in_view(d, *frame_camera(f)) for d, f in zip(detections, frames, strict=True)
        ]
    result = score_predictions(frames, detections, args.metric, CLASS_NAMES, fov_only=args.fov_only)
    result["predictions"] = str(args.pred)
    if args.errors:
        result["box_errors"] = breakdowns(frames, detections, CLASS_NAMES, args.fov_only)
    return result


def with_intensity(frames: Iterable[LabelledFrame], value: float) -> Iterator[LabelledFrame]:
    """``frames`` with every point's intensity set to ``value`` (``--intensity``)."""
    import dataclasses

    for frame in frames:
        points = frame.points.copy()
        if points.shape[1] > 3:
            points[:, 3] = value
        yield dataclasses.replace(frame, points=points)


def breakdowns(
    frames: list, detections: list, classes: Sequence[str], fov_only: bool
) -> dict[str, dict]:
    """:func:`~dadt_ros.eval.box_errors.box_error_breakdown` of every class with ground truth."""
    from dadt_ros.eval.box_errors import box_error_breakdown

    present = {str(n) for f in frames for n in f.names}
    return {
        c: box_error_breakdown(frames, detections, c, fov_only=fov_only)
        for c in classes
        if c in present
    }


def show(result: dict, as_json: bool) -> str:
    """The result as printed: JSON, or the AP table and any box-error breakdowns."""
    if as_json:
        return json.dumps(result)
    from dadt_ros.eval.box_errors import format_breakdown

    parts = [format_table(result)]
    parts += [format_breakdown(b) for b in result.get("box_errors", {}).values()]
    return "\n\n".join(parts)


def handler(args: argparse.Namespace) -> int:
    """``dadt eval``: score the model (or, with ``--pred``, result files) on the frames and
    print the result; exit code 0."""
    if args.pred is not None:
        given = [flag for name, flag in _MODEL_ONLY if getattr(args, name) is not None]
        if given:
            raise ValueError(f"--pred scores result files without a model: drop {', '.join(given)}")
        result = score_result_files(args)
        print(show(result, args.json))
        return 0
    return _run_model(args)


def _run_model(args: argparse.Namespace) -> int:
    from dadt_ros.beams.low_beam import low_beam_frames
    from dadt_ros.beams.mounting import HeightShiftedModel, estimate_mount_height
    from dadt_ros.data.loading import load_frames
    from dadt_ros.eval.runner import PointDetector, predict_and_score
    from dadt_ros.models.pretrained import default_checkpoint_path
    from dadt_ros.models.serving import load_for_serving
    from dadt_ros.sensors import PROFILES

    frames = load_frames(args.data, split=args.split, frame_range=args.frames)
    if args.intensity is not None:
        frames = with_intensity(frames, args.intensity)
    low_beam = args.plbg_match is not None or args.plbg_beams is not None
    if low_beam:
        elevations = PROFILES[args.plbg_match].elevations_deg if args.plbg_match else None
        frames = low_beam_frames(frames, args.plbg_beams, elevations)
    checkpoint = args.ckpt if args.ckpt is not None else default_checkpoint_path()
    detector, meta, _ = load_for_serving(checkpoint)
    model: PointDetector = detector
    shift = None
    if args.z_shift is not None:
        if args.z_shift == "auto":
            frames = list(frames)
            target = estimate_mount_height(f.points for f in frames)
            if meta.sensor not in PROFILES:
                raise ValueError(
                    f"--z-shift auto needs the model's sensor profile; {meta.sensor!r} is not one "
                    f"of {sorted(PROFILES)}: give the shift in metres"
                )
            shift = {
                "data_mount_height": target,
                "model_mount_height": PROFILES[meta.sensor].mount_height,
            }
            shift["z_shift"] = target - shift["model_mount_height"]
        else:
            shift = {"z_shift": args.z_shift}
        model = HeightShiftedModel(model, shift["z_shift"])
    classes = tuple(getattr(detector, "class_names", ()))
    result, gt_frames, detections = predict_and_score(
        model,
        frames,
        args.metric,
        args.fov_only,
        classes=classes,
        score_threshold=args.score_threshold,
        batch_size=args.batch_size,
        progress=not args.json,
    )
    if args.errors:
        result["box_errors"] = breakdowns(gt_frames, detections, result["classes"], args.fov_only)
    result["checkpoint"] = str(Path(checkpoint))
    if shift is not None:
        result["height"] = shift
    if low_beam:
        result["plbg"] = {"match": args.plbg_match, "beams": args.plbg_beams}
    if args.intensity is not None:
        result["intensity"] = args.intensity
    print(show(result, args.json))
    return 0
