"""Detector inference latency on a real 64-beam KITTI frame: decoded points -> boxes.

    .venv/bin/python -m benchmarks.inference [--config second_small pillars_small ...]
        [--frame FILE.bin] [--threads 2] [--repeats 20] [--fp32] [--nchw] [--checkpoint CKPT]
    .venv/bin/python -m benchmarks.inference --engines [--checkpoint CKPT]   # shipped model

``--engines`` times the same frame through every way of running the dense layers: PyTorch bf16
and fp32 (channels-last and NCHW), ONNX Runtime fp32, and what ``auto`` picks on this machine.
Run it natively and with ``ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2`` (an AVX2-only CPU).

Prints p50/p95/min end-to-end (``Detector.predict``) and the p50/min of each stage: voxelise,
3D encoder (after voxelisation), BEV encoder, head, decode. On a CPU shared with other work,
min approximates the uncontended cost and p50 the typical one. Without a checkpoint the weights are random:
the head's initial bias keeps about top_k peaks near the score threshold, which makes decode/NMS
a pessimistic case.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch

from benchmarks import harness
from dadt_ros.compute.precision import set_precision_override
from dadt_ros.data.pointfiles import read_kitti_bin
from dadt_ros.models import build_detector, load_checkpoint, load_config, points_to_batch
from dadt_ros.models.detector import bf16_autocast
from dadt_ros.models.pretrained import default_checkpoint_path
from dadt_ros.models.serving import prepare_for_inference
from dadt_ros.models.voxelize import voxelize
from dadt_ros.paths import shared_data_dir

DEFAULT_FRAME = shared_data_dir() / "kitti_object_sample" / "training" / "velodyne" / "000000.bin"


def dense(model, canvas):
    """The dense layers as :meth:`Detector.predict` runs them (an attached engine, or PyTorch)."""
    if model.dense_engine is not None:
        return model.dense_engine(canvas)
    with bf16_autocast(canvas.device, model.bf16):
        features = model.backbone.bev_encoder(
            canvas.contiguous(memory_format=torch.channels_last) if model.channels_last else canvas
        )
    return model.head(features)


def stage_times(model, points: np.ndarray) -> dict[str, float]:
    timings = {}
    with torch.no_grad():
        with harness.Stopwatch() as voxelise:
            batch = points_to_batch([points])
            encoder = model.backbone.encoder_3d
            voxels = voxelize(batch["points"], encoder.grid, 1)
        with harness.Stopwatch() as encoder_3d:
            bev = encoder.encode(voxels)
        with harness.Stopwatch() as dense_layers:
            out = dense(model, bev)
        with harness.Stopwatch() as decode:
            detections = model.decode(out)
    timings["voxelise"] = voxelise.seconds
    timings["encoder_3d"] = encoder_3d.seconds
    timings["dense"] = dense_layers.seconds
    timings["decode"] = decode.seconds
    timings["voxels"] = len(voxels.coords)
    timings["detections"] = len(detections[0])
    return timings


def run(name: str, model, points: np.ndarray, repeats: int, warmup: int) -> None:
    model.eval()
    for _ in range(warmup):
        model.predict([points])
    totals = harness.time_calls(lambda: model.predict([points]), repeats, warmup=0)
    stages = [stage_times(model, points) for _ in range(max(3, repeats // 2))]
    grid = model.bev_grid
    print(
        f"{name}: BEV {grid.height}x{grid.width} @ {grid.cell_size[0]:.2f} m, "
        f"bf16={model.bf16} channels_last={model.channels_last} "
        f"engine={'onnxruntime' if model.dense_engine is not None else 'torch'}, "
        f"{int(stages[0]['voxels'])} voxels, {int(stages[0]['detections'])} boxes"
    )
    print(f"  end-to-end  {harness.format_ms(totals)}")
    for key in ("voxelise", "encoder_3d", "dense", "decode"):
        values = [s[key] for s in stages]
        print(f"  {key:<11} {harness.format_ms(values, ('p50', 'min'))}")


def compare_engines(checkpoint, points: np.ndarray, args: argparse.Namespace) -> int:
    """The same weights and frame through every engine; boxes compared with fp32 PyTorch."""
    rows = [
        ("torch fp32 channels-last", "fp32", "torch", True),
        ("torch fp32 NCHW", "fp32", "torch", False),
        ("torch bf16 channels-last", "bf16", "torch", True),
        ("onnxruntime fp32", "fp32", "onnxruntime", False),
        ("auto (what serving picks)", "auto", "auto", None),
    ]
    reference = None
    for label, precision, backend, channels_last in rows:
        set_precision_override(precision)
        model, _ = load_checkpoint(checkpoint)
        if backend == "torch":
            model.set_channels_last(channels_last)
            model.serving_plan = None
        else:
            plan = prepare_for_inference(model, backend, threads=args.threads)
            if backend == "auto":
                label = f"{label}: {plan.summary()}"
        detections = model.predict([points])[0]
        if reference is None:
            reference = detections
        same = len(detections) == len(reference) and np.allclose(
            np.sort(detections.scores), np.sort(reference.scores), atol=1e-3
        )
        run(label, model, points, args.repeats, args.warmup)
        print(f"  boxes {len(detections)} (fp32 reference {len(reference)}), scores match: {same}")
    set_precision_override("auto")
    return 0


def main() -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--config", nargs="+", default=["second_small", "pillars_small"])
    parser.add_argument("--checkpoint", help="time this trained checkpoint instead of --config")
    parser.add_argument("--frame", type=Path, default=DEFAULT_FRAME)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--fp32", action="store_true", help="turn bf16 autocast off")
    parser.add_argument("--nchw", action="store_true", help="turn channels-last off")
    parser.add_argument(
        "--engines", action="store_true", help="time every dense-layer engine on one model"
    )
    args = parser.parse_args()
    if not args.frame.exists():
        print(
            f"frame {args.frame} not found (set DADT_SHARED_DATA or pass --frame)", file=sys.stderr
        )
        return 1
    torch.set_num_threads(args.threads)
    points = read_kitti_bin(args.frame)
    print(f"frame {args.frame.name}: {len(points)} points, torch threads {torch.get_num_threads()}")
    print(harness.cpu_line())
    if args.engines:
        return compare_engines(args.checkpoint or default_checkpoint_path(), points, args)
    if args.checkpoint:
        model, _ = load_checkpoint(args.checkpoint)
        run(Path(args.checkpoint).name, model, points, args.repeats, args.warmup)
        return 0
    for name in args.config:
        config = copy.deepcopy(load_config(name)["model"])
        runtime = config.setdefault("runtime", {})
        if args.fp32:
            runtime["bf16"] = False
        if args.nchw:
            runtime["channels_last"] = False
        torch.manual_seed(0)
        run(name, build_detector(config), points, args.repeats, args.warmup)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
