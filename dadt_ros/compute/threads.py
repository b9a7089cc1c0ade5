"""Thread counts per process. OpenMP threads waiting at barriers for a peer that shares its
core with other work made steps 5-25x slower here, so every process gets a count that fits what
runs beside it: inference gets up to ``INFERENCE_CORES_MAX`` cores, a training worker beside it
the rest (at least one, at a lower scheduling priority so the inference threads win a shared
core). With threads on auto, a :class:`ThreadGovernor` also follows the load other processes put
on the cores, between frames and training steps (:func:`tick_threads`)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from dadt_ros.compute.cpu import usable_cores
from dadt_ros.compute.load import OtherLoad

#: Beyond 4 threads the dense layers of the shipped model gain little (measured: 1 -> 2 threads
#: is 1.6x; docs/performance.md), while a training worker beside it gains almost linearly.
INFERENCE_CORES_MAX = 4
#: ``nice`` increment of a training worker that shares cores with inference.
WORKER_NICE = 10


def inference_threads(cores: int | None = None) -> int:
    """The threads inference uses on ``cores`` usable cores (default: this process's)."""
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


def threads_follow_load(requested: int) -> bool:
    """Auto threads follow the load; a count given as ``requested`` or by ``OMP_NUM_THREADS``
    stays fixed (the user sized it for what runs beside it)."""
    return requested == 0 and resolve_threads(0, 0) == 0


def apply_threads(threads: int) -> int:
    """Set torch's intra-op threads for this process; returns what torch now uses."""
    import torch

    torch.set_num_threads(max(1, threads))
    return torch.get_num_threads()


#: A core counts as free while other work uses less than this share of it: a thread on a core
#: that is 30 % taken already stalls its peers at every barrier.
FREE_CORE_SHARE = 0.7
#: Seconds between two looks at the load (each costs one read of /proc/stat, about 50 us).
GOVERNOR_INTERVAL_S = 1.0


@dataclass(frozen=True)
class ThreadDecision:
    """What the governor last decided: ``threads`` and, for logs and diagnostics, why."""

    threads: int
    others: float | None
    changes: int

    @property
    def reason(self) -> str:
        """Why the governor chose its thread count, in one line."""
        if self.others is None:
            return f"{self.threads} threads (no load measured yet)"
        return f"{self.threads} threads: other work uses {self.others:.1f} cores"


class ThreadGovernor:
    """Between units of work (a frame, a training step), :meth:`tick` sets the intra-op threads
    to the cores other processes leave free, from 1 up to ``ceiling``. It drops at once (a
    contended barrier costs 5-25x) and rises only after two looks agree (one quiet second is no
    trend). OpenMP thread counts belong to the calling thread, so tick where the work runs."""

    def __init__(
        self,
        ceiling: int,
        load: OtherLoad | None = None,
        apply: Callable[[int], int] | None = None,
        interval_s: float = GOVERNOR_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.ceiling = max(1, ceiling)
        self._load = OtherLoad() if load is None else load
        self._apply = apply_threads if apply is None else apply
        self._interval_s, self._clock = interval_s, clock
        self._lock = threading.Lock()
        self._next_look = 0.0
        self._want_more = 0
        self._applied: dict[int, int] = {}  # thread ident -> threads set there
        self.decision = ThreadDecision(self.ceiling, None, 0)
        self._load.sample()  # opens the first window

    def target(self, others: float) -> int:
        """Threads for ``others`` cores' worth of other work on this process's cores."""
        free = self._load.cores - others
        return max(1, min(self.ceiling, int(free + (1.0 - FREE_CORE_SHARE))))

    def tick(self) -> int:
        """The thread count to run the next unit of work with (set in the calling thread)."""
        with self._lock:
            now = self._clock()
            if now >= self._next_look:
                self._next_look = now + self._interval_s
                self._look()
            threads = self.decision.threads
            ident = threading.get_ident()
            if self._applied.get(ident) != threads:
                self._applied[ident] = self._apply(threads)
        return threads

    def _look(self) -> None:
        others = self._load.sample()
        if others is None:
            return
        current, want = self.decision.threads, self.target(others)
        if want < current:
            self._want_more = 0
            self.decision = ThreadDecision(want, others, self.decision.changes + 1)
        elif want > current:
            self._want_more += 1
            if self._want_more >= 2:
                self._want_more = 0
                self.decision = ThreadDecision(want, others, self.decision.changes + 1)
            else:
                self.decision = ThreadDecision(current, others, self.decision.changes)
        else:
            self._want_more = 0
            self.decision = ThreadDecision(current, others, self.decision.changes)


_governor: ThreadGovernor | None = None
_fixed_threads: int | None = None  # the count set without a governor (for diagnostics)


def govern_threads(ceiling: int | None, fixed: int | None = None) -> ThreadGovernor | None:
    """Follow the load with up to ``ceiling`` threads in this process (None: the count ``fixed``
    stays, no governor). Returns the governor now in charge."""
    global _governor, _fixed_threads
    _governor = None if ceiling is None else ThreadGovernor(ceiling)
    _fixed_threads = None if ceiling is not None else fixed
    return _governor


def threads_status() -> dict[str, str]:
    """``threads`` (the count the next frame or step runs with) and ``threads_reason``, for
    diagnostics and ``dadt doctor``; empty strings before compute options were applied."""
    governor = _governor
    if governor is not None:
        decision = governor.decision
        return {
            "threads": str(decision.threads),
            "threads_reason": f"following the load: {decision.reason}",
        }
    if _fixed_threads is None:
        return {"threads": "", "threads_reason": ""}
    return {
        "threads": str(_fixed_threads),
        "threads_reason": "fixed (threads, --threads or OMP_NUM_THREADS)",
    }


def current_governor() -> ThreadGovernor | None:
    """The process's thread governor, or None when none was installed."""
    return _governor


def tick_threads() -> int | None:
    """Call before each frame or training step: the governor's thread count (None when the
    count is fixed, as ``--threads N`` or ``OMP_NUM_THREADS`` fix it)."""
    governor = _governor
    return None if governor is None else governor.tick()
