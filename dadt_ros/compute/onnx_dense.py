"""The dense layers (BEV encoder and head) run by ONNX Runtime, for serving only.

Measured on the shipped model, ONNX Runtime's fp32 convolutions run the dense part 2-3x faster
than PyTorch's eager fp32 on an AVX2 CPU (docs/performance.md). The module is exported with its
current weights, so an engine belongs to one set of weights: the detector drops it when it
trains or loads others. Training always runs in PyTorch.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn


def onnxruntime_available() -> bool:
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


class _Outputs(nn.Module):
    """``module`` with its dict of maps flattened into a tuple in ``names`` order (ONNX needs
    positional outputs)."""

    def __init__(self, module: nn.Module, names: Sequence[str]) -> None:
        super().__init__()
        self.module = module
        self.names = tuple(names)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.module(x)
        return tuple(out[name] for name in self.names)


class OnnxDense:
    """``engine(canvas) -> {name: map}``, the same maps ``module(canvas)`` gives in fp32."""

    def __init__(self, module: nn.Module, example: torch.Tensor, threads: int) -> None:

        module = module.eval()
        with torch.no_grad():
            names = tuple(module(example))
        wrapped = _Outputs(module, names).eval()
        buffer = io.BytesIO()
        axes = {"canvas": {0: "batch"}, **{name: {0: "batch"} for name in names}}
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the exporter's deprecation notices
            torch.onnx.export(
                wrapped,
                (example.float().contiguous(),),
                buffer,
                input_names=["canvas"],
                output_names=list(names),
                dynamic_axes=axes,
                opset_version=17,
                dynamo=False,
            )
        self._model = buffer.getvalue()
        self._sessions: dict[int, Any] = {}
        self.names = names
        self.threads = max(1, threads)
        self.session = self._session(self.threads)

    def _session(self, threads: int) -> Any:
        """The session for ``threads`` intra-op threads, made on first use: a session's thread
        pool is fixed, and the thread governor may lower torch's count under load."""
        session = self._sessions.get(threads)
        if session is None:
            import onnxruntime as ort

            options = ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            options.log_severity_level = 3
            # ONNX Runtime's threads otherwise spin after each run, taking the cores from
            # PyTorch's sparse 3D encoder that runs next on the same frame.
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
            session = ort.InferenceSession(self._model, options, providers=["CPUExecutionProvider"])
            self._sessions[threads] = session
        return session

    def __call__(self, canvas: torch.Tensor) -> dict[str, torch.Tensor]:
        array = np.ascontiguousarray(canvas.detach().float().cpu().numpy())
        # as many threads as torch uses now (at most the count the engine was made for)
        session = self._session(max(1, min(self.threads, torch.get_num_threads())))
        outputs = session.run(list(self.names), {"canvas": array})
        return {
            name: torch.from_numpy(value) for name, value in zip(self.names, outputs, strict=True)
        }
