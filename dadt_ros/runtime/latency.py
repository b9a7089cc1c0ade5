"""Rolling latency statistics for diagnostics."""

from __future__ import annotations

import threading
from collections import deque

import numpy as np


class LatencyStats:
    """Latencies of the last ``window`` frames (thread-safe), and how many were measured."""

    def __init__(self, window: int = 200) -> None:
        self._values: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()
        self.count = 0

    def add(self, seconds: float) -> None:
        """Record one latency, seconds."""
        with self._lock:
            self._values.append(seconds)
            self.count += 1

    def percentiles_ms(self) -> dict[str, float]:
        """p50, p90 and p99 of the window in milliseconds (empty: no values yet)."""
        with self._lock:
            values = np.array(self._values)
        if values.size == 0:
            return {"p50_ms": float("nan"), "p95_ms": float("nan")}
        p50, p95 = np.percentile(values * 1e3, [50, 95])
        return {"p50_ms": float(p50), "p95_ms": float(p95)}
