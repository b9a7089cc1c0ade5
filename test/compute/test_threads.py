from __future__ import annotations

import pytest
import torch

from dadt_ros.compute import threads


def test_inference_takes_up_to_four_cores_and_a_worker_the_rest():
    assert threads.inference_threads(1) == 1
    assert threads.inference_threads(2) == 2
    assert threads.inference_threads(16) == threads.INFERENCE_CORES_MAX
    assert threads.worker_threads(2) == 1  # never zero: it shares a core at lower priority
    assert threads.worker_threads(16) == 12
    assert threads.worker_threads(16, beside_inference=False) == 16


def test_zero_means_decide_and_negative_is_refused(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert threads.resolve_threads(0, 3) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # what the environment says wins over the guess
    assert threads.resolve_threads(0, 3) == 1
    assert threads.resolve_threads(2, 3) == 2  # an explicit count wins over both
    monkeypatch.setenv("OMP_NUM_THREADS", "lots")
    assert threads.resolve_threads(0, 3) == 3
    assert threads.resolve_threads(5, 3) == 5
    with pytest.raises(ValueError, match=">= 0"):
        threads.resolve_threads(-1, 3)


def test_apply_sets_torch():
    before = torch.get_num_threads()
    try:
        assert threads.apply_threads(1) == 1
    finally:
        torch.set_num_threads(before)
