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


class _Load:
    """A load probe that answers what the test queues (None: no sample)."""

    def __init__(self, cores: int, samples: list[float | None]) -> None:
        self.cores = cores
        self.samples = list(samples)

    def sample(self) -> float | None:
        return self.samples.pop(0) if self.samples else None


def _governor(samples: list[float | None], cores: int = 2, ceiling: int = 2):
    applied: list[int] = []
    clock = [0.0]
    probe = _Load(cores, [None, None, *samples])  # opens the window; the first tick's look
    governor = threads.ThreadGovernor(
        ceiling, probe, lambda n: applied.append(n) or n, interval_s=1.0, clock=lambda: clock[0]
    )
    return governor, applied, clock


def test_target_leaves_the_cores_other_work_takes():
    governor, _, _ = _governor([], cores=4, ceiling=4)
    assert governor.target(0.0) == 4
    assert governor.target(0.5) == 3  # half a core taken: that core is not free
    assert governor.target(0.2) == 4  # a little background work still leaves the core usable
    assert governor.target(2.9) == 1
    assert governor.target(4.0) == 1  # never fewer than one
    capped, _, _ = _governor([], cores=8, ceiling=2)
    assert capped.target(0.0) == 2


def test_governor_drops_at_once_and_rises_after_two_agreeing_looks():
    governor, applied, clock = _governor([1.8, 0.0, 1.8, 0.0, 0.0, 0.1])
    assert governor.tick() == 2  # no measurement yet: the ceiling
    clock[0] = 1.0
    assert governor.tick() == 1  # busy: down at once
    assert governor.decision.others == pytest.approx(1.8)
    assert "1.8 cores" in governor.decision.reason
    clock[0] = 1.5
    assert governor.tick() == 1  # between looks nothing is read
    clock[0] = 2.0
    assert governor.tick() == 1  # one quiet look is no trend
    clock[0] = 3.0
    assert governor.tick() == 1  # busy again: the count of quiet looks starts over
    clock[0] = 4.0
    assert governor.tick() == 1
    clock[0] = 5.0
    assert governor.tick() == 2  # two quiet looks in a row: back up
    clock[0] = 6.0
    assert governor.tick() == 2
    assert applied == [2, 1, 2]  # torch is told only when the count changes
    assert governor.decision.changes == 2


def test_governor_sets_each_calling_thread_once():
    import threading as std_threading

    governor, applied, _ = _governor([])
    governor.tick()
    worker = std_threading.Thread(target=governor.tick)
    worker.start()
    worker.join()
    governor.tick()
    assert applied == [2, 2]  # OpenMP's count is per thread: the new thread is set too


def test_no_sample_keeps_the_count(monkeypatch):
    governor, _applied, clock = _governor([None, None])
    for step in range(3):
        clock[0] = float(step)
        assert governor.tick() == 2
    assert governor.decision.reason == "2 threads (no load measured yet)"


def test_threads_follow_the_load_only_when_nothing_fixed_them(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert threads.threads_follow_load(0)
    assert not threads.threads_follow_load(2)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert not threads.threads_follow_load(0)


def test_tick_threads_without_a_governor_is_a_no_op():
    before = threads.current_governor()
    try:
        assert threads.govern_threads(None) is None
        assert threads.tick_threads() is None
        governor = threads.govern_threads(1)
        assert governor is threads.current_governor()
        assert threads.tick_threads() == 1
    finally:
        threads._governor = before
        torch.set_num_threads(1)


def test_threads_status_says_whether_the_count_follows_the_load():
    before = threads.current_governor()
    try:
        threads.govern_threads(None, fixed=3)
        assert threads.threads_status() == {
            "threads": "3",
            "threads_reason": "fixed (threads, --threads or OMP_NUM_THREADS)",
        }
        threads.govern_threads(2)
        status = threads.threads_status()
        assert status["threads"] == "2"
        assert status["threads_reason"].startswith("following the load: 2 threads")
    finally:
        threads._governor = before
        threads._fixed_threads = None
