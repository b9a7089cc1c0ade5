"""The ONNX Runtime dense engine follows torch's thread count (the thread governor lowers it under
load) with one session per count, each giving the same outputs."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from dadt_ros.compute.onnx_dense import OnnxDense, onnxruntime_available

pytestmark = pytest.mark.skipif(not onnxruntime_available(), reason="onnxruntime not installed")


class _Head(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(4, 3, 3, padding=1)

    def forward(self, canvas: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"heatmap": self.conv(canvas).sigmoid()}


def test_sessions_follow_torch_threads_up_to_the_engines_count():
    torch.manual_seed(0)
    head = _Head().eval()
    canvas = torch.randn(1, 4, 8, 8)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        engine = OnnxDense(head, canvas, threads=2)
        two = engine(canvas)["heatmap"]
        torch.set_num_threads(1)  # as the governor does under load
        one = engine(canvas)["heatmap"]
        torch.set_num_threads(8)  # never more than the engine was made for
        again = engine(canvas)["heatmap"]
    finally:
        torch.set_num_threads(before)
    assert sorted(engine._sessions) == [1, 2]
    with torch.no_grad():
        expected = head(canvas)["heatmap"]
    for out in (two, one, again):
        torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-4)
