"""Make a detector fast for serving on this machine: which engine runs its dense layers (BEV
encoder + head), in which memory format, chosen by measuring the candidates once per machine,
model architecture, precision and thread count, and cached (``serving_plans.json`` in the cache).

Candidates: PyTorch eager in channels-last and in NCHW (in the detector's precision), and ONNX
Runtime fp32 where it is installed. ONNX Runtime computes the same fp32 maps (max difference
~1e-5), so the choice changes speed, not boxes. On a CUDA device the detector is served by
PyTorch on the GPU, in the precision the GPU computes natively: the ONNX Runtime installed here
is its CPU build, and copying every canvas to the host and back would throw the GPU away.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dadt_ros.compute.cpu import probe_cpu
from dadt_ros.compute.device import current_device
from dadt_ros.compute.onnx_dense import OnnxDense, onnxruntime_available
from dadt_ros.compute.options import BACKENDS, current_options
from dadt_ros.compute.precision import PrecisionChoice
from dadt_ros.models.detector import Detector, bf16_autocast
from dadt_ros.models.voxelize import points_to_batch

log = logging.getLogger(__name__)

_CACHE_NAME = "serving_plans.json"


@dataclass(frozen=True)
class ServingPlan:
    """How a detector is served. ``backend`` is ``torch`` or ``onnxruntime``; ``precision`` that
    of the dense layers; ``timings_ms`` the measured dense-layer cost of each candidate;
    ``device`` where the whole model runs (``cpu`` or ``cuda:N``)."""

    backend: str
    precision: str
    channels_last: bool
    threads: int
    reason: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    device: str = "cpu"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        layout = (
            ""
            if self.backend != "torch"
            else (", channels-last" if self.channels_last else ", NCHW")
        )
        where = f" on {self.device}" if self.device != "cpu" else f", {self.threads} threads"
        return f"{self.backend} {self.precision}{layout}{where}: {self.reason}"


def check_backend(value: str) -> str:
    if value not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {value!r}")
    return value


def example_canvas(detector: Detector) -> torch.Tensor:
    """A canvas of the shape the dense layers see for one frame (values do not change the cost
    of dense convolutions)."""
    was_training = detector.training
    detector.eval()  # in training mode batch norm would also move its running statistics
    try:
        with torch.no_grad():
            batch = points_to_batch([np.zeros((1, 4), np.float32)], detector.device)
            shape = detector.bev_canvas(batch).shape
    finally:
        detector.train(was_training)
    generator = torch.Generator().manual_seed(0)
    return torch.randn(tuple(shape), generator=generator)


class _TorchDense:
    """The detector's own dense layers in a given memory format, as an engine."""

    def __init__(self, detector: Detector) -> None:
        self.detector = detector

    def __call__(self, canvas: torch.Tensor) -> dict[str, torch.Tensor]:
        detector = self.detector
        with bf16_autocast(canvas.device, detector.bf16):
            features = detector.backbone.bev_encoder(
                canvas.contiguous(memory_format=torch.channels_last)
                if detector.channels_last
                else canvas
            )
        return detector.head(features)


def _fastest_ms(
    engines: dict[str, Callable[[torch.Tensor], Any]], canvas: torch.Tensor, rounds: int
) -> dict[str, float]:
    """Each engine's fastest time (ms) over ``rounds``, taken in turns: on a shared CPU the
    minimum approximates the uncontended cost, and turns spread any drift over all of them."""
    best = dict.fromkeys(engines, float("inf"))
    with torch.no_grad():
        for engine in engines.values():
            engine(canvas)  # warm-up: the first call allocates and picks kernels
        for _ in range(rounds):
            for name, engine in engines.items():
                start = time.perf_counter()
                engine(canvas)
                best[name] = min(best[name], 1e3 * (time.perf_counter() - start))
    return best


def _plan_key(detector: Detector, threads: int) -> str:
    features = probe_cpu()
    try:
        import onnxruntime

        ort_version = onnxruntime.__version__
    except ImportError:
        ort_version = None
    architecture = {k: v for k, v in detector.config.items() if k != "runtime"}
    identity = {
        "cpu": features.model_name,
        "capability": features.capability,
        "onednn": features.onednn_max_isa,
        "native_bf16": features.native_bf16,
        "torch": torch.__version__,
        "onnxruntime": ort_version,
        "threads": threads,
        "precision": detector.precision.precision,
        "architecture": architecture,
        "classes": list(detector.class_names),
    }
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:24]


def _cache_file(cache: Path | None) -> Path | None:
    if cache is not None:
        return cache
    if os.environ.get("DADT_SERVING_CACHE", "1") == "0":
        return None
    from dadt_ros.paths import cache_dir

    return cache_dir() / _CACHE_NAME


def _read_plans(path: Path | None) -> dict[str, Any]:
    if path is None or not path.is_file():
        return {}
    try:
        plans = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}  # a damaged cache is re-measured, never fatal
    return plans if isinstance(plans, dict) else {}


def _write_plan(path: Path | None, key: str, plan: ServingPlan) -> None:
    if path is None:
        return
    plans = _read_plans(path)
    plans[key] = plan.as_dict()
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(plans, indent=1, sort_keys=True))
        tmp.replace(path)
    except OSError as exc:  # a read-only cache only costs a re-measurement next time
        log.debug("serving plan not cached: %s", exc)


def measure_candidates(detector: Detector, threads: int, rounds: int = 5) -> dict[str, float]:
    """The dense-layer cost (ms, fastest of ``rounds``) of each candidate on this machine."""
    canvas = example_canvas(detector)
    channels_last = copy.deepcopy(detector).eval()
    channels_last.set_channels_last(True)
    nchw = copy.deepcopy(detector).eval()
    nchw.set_channels_last(False)
    engines: dict[str, Callable[[torch.Tensor], Any]] = {
        "torch-channels-last": _TorchDense(channels_last),
        "torch-nchw": _TorchDense(nchw),
    }
    if onnxruntime_available():
        engines["onnxruntime"] = OnnxDense(_TorchDenseModule(nchw), canvas, threads)
    return _fastest_ms(engines, canvas, rounds)


class _TorchDenseModule(torch.nn.Module):
    """BEV encoder + head of a detector in fp32, as one module to export."""

    def __init__(self, detector: Detector) -> None:
        super().__init__()
        self.bev_encoder = detector.backbone.bev_encoder
        self.dense_head = detector.dense_head

    def forward(self, canvas: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.dense_head(self.bev_encoder(canvas))


def _decide_cuda(detector: Detector, backend: str, threads: int) -> ServingPlan:
    """On a GPU: PyTorch, in the precision the GPU computes natively (nothing to measure)."""
    if backend == "onnxruntime":
        raise ValueError(
            f"backend onnxruntime runs on the CPU only, but the device is {detector.device}: use "
            "backend auto or torch on a GPU, or device cpu"
        )
    why = "requested" if backend == "torch" else "auto"
    reason = f"{why}: PyTorch on the GPU (ONNX Runtime here is CPU only)"
    precision = detector.precision.precision
    return ServingPlan(
        "torch", precision, detector.channels_last, threads, reason, device=str(detector.device)
    )


def _decide(detector: Detector, backend: str, threads: int, cache: Path | None) -> ServingPlan:
    if detector.device.type == "cuda":
        return _decide_cuda(detector, backend, threads)
    precision = detector.precision.precision
    if backend == "torch" or (backend == "auto" and not onnxruntime_available()):
        why = "requested" if backend == "torch" else "onnxruntime not installed"
        return ServingPlan("torch", precision, detector.channels_last, threads, why)
    if backend == "onnxruntime":
        if not onnxruntime_available():
            raise RuntimeError("backend onnxruntime requested but onnxruntime is not installed")
        return ServingPlan("onnxruntime", "fp32", False, threads, "requested")
    path = _cache_file(cache)
    key = _plan_key(detector, threads)
    cached = _read_plans(path).get(key)
    if isinstance(cached, dict):
        try:
            return ServingPlan(**cached)
        except TypeError:
            pass
    timings = measure_candidates(detector, threads)
    best = min(timings, key=timings.__getitem__)
    listing = ", ".join(f"{name} {ms:.0f} ms" for name, ms in sorted(timings.items()))
    reason = f"fastest measured ({listing})"
    if best == "onnxruntime":
        plan = ServingPlan("onnxruntime", "fp32", False, threads, reason, timings)
    else:
        plan = ServingPlan(
            "torch", precision, best == "torch-channels-last", threads, reason, timings
        )
    _write_plan(path, key, plan)
    return plan


def prepare_for_inference(
    detector: Detector,
    backend: str | None = None,
    threads: int | None = None,
    cache: Path | None = None,
    device: torch.device | str | None = None,
) -> ServingPlan:
    """Move ``detector`` to ``device`` and choose and attach the fastest dense engine for serving
    it (in eval mode) with ``threads`` intra-op threads (default: torch's current count).
    ``backend`` and ``device`` default to the process's compute options (``--backend``,
    ``--device`` as resolved by :func:`~dadt_ros.compute.device.current_device`). Returns the
    plan; ``summary()`` is what to log."""
    backend = check_backend(backend or current_options().backend)
    threads = threads or torch.get_num_threads()
    target = torch.device(device if device is not None else current_device().device)
    if detector.device != target:
        detector.to(target)  # re-chooses the precision for the device (Detector._apply)
    detector.eval()
    plan = _decide(detector, backend, threads, cache)
    detector.serving_plan = plan
    if plan.backend == "onnxruntime":
        engine = OnnxDense(_TorchDenseModule(detector), example_canvas(detector), threads)
        detector.set_dense_engine(engine)
    else:
        detector.set_dense_engine(None)
        if plan.channels_last != detector.channels_last:
            detector.set_channels_last(plan.channels_last)
        detector.set_precision(PrecisionChoice(plan.precision, detector.precision.reason))
    return plan


def load_for_serving(
    path: str | Path | None = None,
    backend: str | None = None,
    device: torch.device | str | None = None,
) -> tuple[Detector, Any, ServingPlan]:
    """``(detector, CheckpointMeta, plan)``: a checkpoint (the shipped one when None) ready to
    serve on this machine, on ``device`` (default: the process's, see
    :func:`prepare_for_inference`)."""
    from dadt_ros.models.checkpoint import load_checkpoint
    from dadt_ros.models.pretrained import default_checkpoint_path

    detector, meta = load_checkpoint(default_checkpoint_path() if path is None else path)
    return detector, meta, prepare_for_inference(detector, backend, device=device)


def serving_summary(model: Any) -> str:
    """One line on how ``model`` (a detector, or a wrapper with ``.model``) is served."""
    while not isinstance(model, Detector) and hasattr(model, "model"):
        model = model.model
    plan = getattr(model, "serving_plan", None)
    if isinstance(plan, ServingPlan):
        return plan.summary()
    if isinstance(model, Detector):
        return f"torch {model.precision.precision}, not prepared for serving"
    return "unknown"
