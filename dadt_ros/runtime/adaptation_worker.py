"""The training worker of :mod:`dadt_ros.runtime.adaptation.manager`: ``python -m
dadt_ros.runtime.adaptation_worker JOB.json`` trains as the job file says and writes
``outcome.json`` beside it.

It runs in a process of its own so that the node's callbacks never wait for training, with few
threads and a lower priority so that a detector on the same cores keeps its rate, and it dies
with the node (a kill -9 of the node must not leave a trainer running). torch is imported only
after the thread limits are set.
"""

from __future__ import annotations

import importlib
import json
import os
import signal
import sys
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from dadt_ros.data.frame import LabelledFrame
from dadt_ros.runtime.adaptation.files import OUTCOME_FILE, file_sha256, write_json
from dadt_ros.runtime.adaptation.held_out import read_frames


def checkpoint_score(checkpoint: str | Path, frames: Sequence[LabelledFrame], metric: str) -> float:
    """The tuner's validation AP of the checkpoint on ``frames``."""
    from dadt_ros.dadt.tuner import validation_score
    from dadt_ros.models.checkpoint import load_checkpoint

    model, _ = load_checkpoint(checkpoint)
    return validation_score(model, frames, metric)


def _import(name: str) -> Callable[..., Any]:
    module, _, attribute = name.partition(":")
    return getattr(importlib.import_module(module), attribute)


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a kill -9 of the node must not
    leave a trainer running); exit at once if the parent is already gone."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1  # <linux/prctl.h>
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(3)


def _count_objects(frames: Iterable[LabelledFrame]) -> int:
    return sum(int(sum(str(n).lower() != "dontcare" for n in f.names)) for f in frames)


def _train(job: dict[str, Any]) -> dict[str, Any]:
    from dadt_ros.dadt.tuner import FinetuneConfig
    from dadt_ros.models.checkpoint import load_checkpoint, save_checkpoint
    from dadt_ros.runtime.model_holder import checkpoint_version

    frames_dir = Path(job["frames_dir"])
    train, val = read_frames(frames_dir / "train"), read_frames(frames_dir / "val")
    tuner, scorer = _import(job["tuner"]), _import(job["scorer"])
    config = FinetuneConfig(**job["finetune"])
    try:
        result = tuner(
            job["base_checkpoint"], train, config, job["out_dir"], val_frames=val, progress=False
        )
    except FloatingPointError as exc:
        return {"status": "diverged", "reason": f"non-finite loss: {exc}"}
    if result.start_is_init and result.start_val_score is not None:
        base_ap = float(result.start_val_score)  # the tuner scored the base on these frames
    else:
        base_ap = float(scorer(job["base_checkpoint"], val, job["metric"]))
    model, meta = load_checkpoint(result.checkpoint)
    base_version = job["base_version"]
    if not base_version:
        _, base_meta = load_checkpoint(job["base_checkpoint"])
        base_version = checkpoint_version(base_meta, job["base_checkpoint"])
    val_ap = float(result.val_score)
    save_checkpoint(
        job["output"],
        model,
        config=meta.config,
        sensor=meta.sensor,
        data_summary=meta.data_summary,
        extra={
            **meta.extra,
            "version": job["version"],
            "parent_version": base_version,
            "val_ap": val_ap,
            "base_ap": base_ap,
        },
    )
    return {
        "status": "trained",
        "val_ap": val_ap,
        "base_ap": base_ap,
        "base_version": base_version,
        "val_objects": _count_objects(val),
        "checkpoint": job["output"],
        # The parent publishes only these bytes: a file changed or cut short after this point
        # is refused.
        "checkpoint_sha256": file_sha256(Path(job["output"])),
    }


def run_worker(job_path: str | Path) -> int:
    """The worker process: train as ``job_path`` says and write ``outcome.json`` beside it."""
    job_path = Path(job_path)
    job = json.loads(job_path.read_text(encoding="utf-8"))
    _die_with_parent(int(job["parent_pid"]))
    if job["nice"] > 0:
        os.nice(int(job["nice"]))
    from dadt_ros.compute.options import ComputeOptions, apply_compute_options

    compute = ComputeOptions(
        precision=job.get("precision", "auto"),
        threads=int(job["threads"]),
        device=job.get("device", "auto"),
    )
    print(apply_compute_options(compute, int(job["threads"])), flush=True)
    try:
        outcome = _train(job)
    except Exception as exc:  # reported to the node, which keeps serving the current model
        traceback.print_exc()
        outcome = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
    write_json(job_path.with_name(OUTCOME_FILE), outcome)
    return 0


if __name__ == "__main__":
    sys.exit(run_worker(sys.argv[1]))
