"""Training cost per frame: forward + backward + optimiser step, batch of 4.

    .venv/bin/python -m benchmarks.training [--config second_small pillars_small ...]
        [--steps 8] [--threads 2] [--batch-size 4] [--fp32] [--json OUT.json]

Frames are the three real KITTI object sample frames (with the config's augmentation, ground-truth
sampling included), or synthetic frames when the shared data is absent. Prints the data pipeline
time per batch and the p50/p95 step time per frame.
"""

from __future__ import annotations

import copy
import tempfile

import numpy as np
import torch

from benchmarks import harness
from dadt_ros.models import build_detector, load_config
from dadt_ros.paths import shared_data_dir
from dadt_ros.train import (
    AugmentConfig,
    DetectionDataset,
    TrainConfig,
    Trainer,
    collate,
)
from dadt_ros.train.synthetic import synthetic_frames


def load_frames() -> tuple[list, str]:
    root = shared_data_dir() / "kitti_object_sample"
    try:
        from dadt_ros.data.kitti import KittiDataset

        return list(KittiDataset(root)), f"KITTI object sample ({root})"
    except (ImportError, OSError, ValueError):
        return synthetic_frames(4, seed=0), "synthetic frames (KITTI sample not available)"


def main() -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--config", nargs="+", default=["second_small", "pillars_small"])
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--fp32", action="store_true", help="turn bf16 autocast off")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    frames, source = load_frames()
    print(harness.cpu_line())
    result: dict[str, object] = {"frames": source, "batch_size": args.batch_size}
    print(
        f"{source}: {len(frames)} frames, batch {args.batch_size}, torch threads {torch.get_num_threads()}"
    )
    for name in args.config:
        config = load_config(name)
        model_config = copy.deepcopy(config["model"])
        if args.fp32:
            model_config.setdefault("runtime", {})["bf16"] = False
        train_config = TrainConfig.from_dict(config["train"], batch_size=args.batch_size)
        torch.manual_seed(0)
        model = build_detector(model_config)
        augment = (
            AugmentConfig.from_dict(train_config.augment)
            if train_config.augment is not None
            else None
        )
        dataset = DetectionDataset(
            frames,
            model.voxel_grid.point_range,
            augment=augment,
            fov_deg=train_config.fov_deg,
            min_points=train_config.min_points,
        )
        batches, data_times = [], []
        for step in range(args.steps + args.warmup):
            dataset.set_epoch(step)
            with harness.Stopwatch() as watch:
                items = [
                    dataset[(step * args.batch_size + i) % len(dataset)]
                    for i in range(args.batch_size)
                ]
                batches.append(collate(items))
            data_times.append(watch.seconds)
        with tempfile.TemporaryDirectory() as out:
            trainer = Trainer(
                model,
                dataset,
                train_config,
                out,
                full_config=config,
                progress=False,
                data_summary={},
            )
            step_times = []
            for step, batch in enumerate(batches):
                with harness.Stopwatch() as watch:
                    trainer.train_step(batch)
                if step >= args.warmup:
                    step_times.append(watch.seconds)
        data_ms = harness.summary_ms(np.asarray(data_times) / args.batch_size)
        step_ms = harness.summary_ms(np.asarray(step_times) / args.batch_size)
        result[name] = {
            "bf16": model.bf16,
            "data_ms_per_frame": data_ms,
            "step_ms_per_frame": step_ms,
        }
        print(
            f"{name}: bf16={model.bf16}  data {data_ms['p50']:6.1f} ms/frame  "
            f"step p50 {step_ms['p50']:6.1f} ms/frame  p95 {step_ms['p95']:6.1f} ms/frame"
        )
    harness.write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
