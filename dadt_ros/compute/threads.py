"""Thread counts per process. OpenMP threads spinning at barriers on oversubscribed cores made
steps 5-25x slower here, so every process gets an explicit count that fits what runs beside it:
inference gets up to ``INFERENCE_CORES_MAX`` cores, a training worker beside it the rest (at
least one, at a lower scheduling priority so the inference threads win a shared core)."""

from __future__ import annotations

import os

from dadt_ros.compute.cpu import usable_cores

#: Beyond 4 threads the dense layers of the shipped model gain little (measured: 1 -> 2 threads
#: is 1.6x; docs/performance.md), while a training worker beside it gains almost linearly.
INFERENCE_CORES_MAX = 4
#: ``nice`` increment of a training worker that shares cores with inference.
WORKER_NICE = 10


def inference_threads(cores: int | None = None) -> int:
    cores = usable_cores() if cores is None else cores
    return max(1, min(cores, INFERENCE_CORES_MAX))


def worker_threads(cores: int | None = None, beside_inference: bool = True) -> int:
    """Threads of a training worker: all cores when alone, else what inference leaves (>= 1)."""
    cores = usable_cores() if cores is None else cores
    if not beside_inference:
        return max(1, cores)
    return max(1, cores - inference_threads(cores))


def resolve_threads(requested: int, default: int) -> int:
    """``requested`` when positive; else (0: "decide at run time") ``OMP_NUM_THREADS`` where the
    environment sets it, as OpenMP programs read it, or ``default``."""
    if requested < 0:
        raise ValueError(f"threads must be >= 0 (0: decide at run time), got {requested}")
    if requested > 0:
        return requested
    try:
        from_env = int(os.environ.get("OMP_NUM_THREADS", ""))
    except ValueError:
        from_env = 0
    return from_env if from_env > 0 else default


def apply_threads(threads: int) -> int:
    """Set torch's intra-op threads for this process; returns what torch now uses."""
    import torch

    torch.set_num_threads(max(1, threads))
    return torch.get_num_threads()
