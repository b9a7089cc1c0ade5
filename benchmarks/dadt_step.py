"""Cost of one finetuning step, vanilla vs DADT, and what the teacher and each loss add.

    .venv/bin/python -m benchmarks.dadt_step [--threads 2] [--steps 5] [--batch-size 4]
                                             [--device auto|cpu|cuda[:N]]

Uses the shipped model and simulated HDL-64E frames (4 simulated on the fly). Prints the median
seconds per step (forward, backward, AdamW) of: vanilla (L_det), DADT without L_c, DADT without
L_o, full DADT, and the context loss alone in its closed form and written out as eqs. 3-5.
"""

from __future__ import annotations

import numpy as np
import torch

from benchmarks import harness
from dadt_ros.compute.device import choose_device
from dadt_ros.compute.options import device_argument
from dadt_ros.compute.precision import set_precision_override
from dadt_ros.dadt.losses import context_similarity_loss, pool_object_features
from dadt_ros.dadt.objective import (
    DadtLoss,
    DadtWeights,
    _gt_lists,
    bev_geometry,
)
from dadt_ros.dadt.teacher import frozen_teacher
from dadt_ros.dadt.tuner import with_teacher_mask
from dadt_ros.models.checkpoint import load_checkpoint
from dadt_ros.models.pretrained import default_checkpoint_path
from dadt_ros.sim import simulate
from dadt_ros.train import DetectionDataset, DetectionLoss, collate
from dadt_ros.train.dataset import batch_to

_SYNC = [lambda: None]  # torch.cuda.synchronize on a GPU: its kernels run asynchronously


def timed(fn, steps: int) -> float:
    """Median seconds per call (the device's queued work included), after one warm-up call."""

    def synced() -> None:
        fn()
        _SYNC[0]()

    return harness.percentile(harness.time_calls(synced, steps), 50)


def direct_context_loss(f_t, f_s, teacher, student) -> torch.Tensor:
    """Eqs. 3-5 with full (C, H*W) products per frame and class."""
    channels = f_s.shape[1]
    loss, frames = f_s.new_zeros(()), torch.unique(student.batch_index)
    for b in frames:
        fs, ft = f_s[b].reshape(channels, -1), f_t[b].reshape(channels, -1)
        for c in torch.unique(student.class_index[student.batch_index == b]):
            rows = (student.batch_index == b) & (student.class_index == c)
            sim_s = student.features[rows].mean(0) @ fs * channels**-0.5
            sim_t = teacher.features[rows].mean(0) @ fs * channels**-0.5
            loss = loss + ((ft * sim_t - fs * sim_s) ** 2).mean()
    return loss / max(len(frames), 1)


def main() -> int:
    parser = harness.parser(__doc__, json_option=False)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto")
    parser.add_argument("--device", type=device_argument, default="auto")
    args = parser.parse_args()
    set_precision_override(args.precision)
    torch.set_num_threads(args.threads)
    device = choose_device(args.device)
    if device.cuda:
        _SYNC[0] = torch.cuda.synchronize
    print(f"device {device.summary()}")
    model, _ = load_checkpoint(default_checkpoint_path(), map_location=device.device)
    frames = list(simulate("hdl64", args.batch_size, seed=3, frames_per_scene=1))
    masked = [with_teacher_mask(f, np.ones(len(f.points), dtype=bool)) for f in frames]
    dataset = DetectionDataset(
        masked,
        point_range=tuple(model.config["point_range"]),
        class_names=model.class_names,
        augment=None,
    )
    batch = batch_to(collate([dataset[i] for i in range(len(dataset))]), device.device)
    objects = sum(len(b) for b in _gt_lists(batch)[0])
    print(harness.cpu_line())
    print(
        f"batch {args.batch_size} simulated HDL-64E frames, {len(batch['points'])} points, "
        f"{objects} objects; torch threads {torch.get_num_threads()}"
    )
    teacher = frozen_teacher(model)  # ONNX Runtime BEV encoder where compute options allow
    torch_teacher = frozen_teacher(model, backend="torch")
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-5)
    model.train()

    def step_with(loss_fn):
        def step() -> None:
            loss, _ = loss_fn(model, batch)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()

        return step

    geometry = bev_geometry(model)
    rows = {
        "vanilla (L_det)": DetectionLoss(),
        "DADT, full, teacher in PyTorch": DadtLoss(torch_teacher, geometry, DadtWeights()),
        "DADT, L_det + L_o (teacher on)": DadtLoss(teacher, geometry, DadtWeights(use_lc=False)),
        "DADT, L_det + L_c": DadtLoss(teacher, geometry, DadtWeights(use_lo=False)),
        "DADT, full": DadtLoss(teacher, geometry, DadtWeights()),
    }
    print(f"teacher engine: {'onnxruntime' if teacher.engine is not None else 'torch'}")
    base = None
    for label, loss_fn in rows.items():
        seconds = timed(step_with(loss_fn), args.steps)
        base = base or seconds
        print(
            f"{label:34s} {seconds:6.3f} s/step  (+{seconds - base:5.3f} s, "
            f"{seconds / base:4.2f}x vanilla)"
        )
    teacher_batch = {"points": batch["teacher_points"], "batch_size": batch["batch_size"]}
    for label, module in (
        ("teacher forward", teacher),
        ("teacher forward, PyTorch", torch_teacher),
    ):
        with torch.no_grad():
            seconds = timed(lambda module=module: module(teacher_batch), args.steps)
        print(f"{label:34s} {seconds:6.3f} s")

    with torch.no_grad():
        f_t = teacher({"points": batch["teacher_points"], "batch_size": batch["batch_size"]})
    f_t = f_t.float()
    # a leaf, so the timing is the loss alone, not the backbone's backward behind it
    f_s = model.extract_bev(batch).float().detach().requires_grad_(True)
    boxes, classes = _gt_lists(batch)
    z_s = pool_object_features(f_s, boxes, classes, geometry)  # keeps the graph to f_s
    z_t = pool_object_features(f_t, boxes, classes, geometry)
    for label, fn in (("closed form", context_similarity_loss), ("eqs. 3-5", direct_context_loss)):

        def run(fn=fn) -> None:
            f_s.grad = None
            fn(f_t, f_s, z_t, z_s).backward(retain_graph=True)

        print(f"L_c forward+backward, {label:12s} {timed(run, args.steps):6.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
