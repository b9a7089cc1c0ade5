"""Pair clouds with their labels by header stamp, within a tolerance, dropping stale ones."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any


@dataclass
class MatcherCounts:
    """What the matcher did: pairs made, and clouds and labels that expired unmatched."""

    matched: int = 0
    expired_clouds: int = 0
    expired_labels: int = 0
    duplicates: int = 0
    overflow_clouds: int = 0  # dropped, oldest first, because max_pending were waiting
    overflow_labels: int = 0
    clock_jumps: int = 0  # arrivals stamped more than the timeout before the newest seen


class StampMatcher:
    """Holds unpaired clouds and labels; ``add_*`` return the completed ``(cloud, label)`` pair.

    Stamps are integer nanoseconds. An item waits at most ``timeout_ns`` (measured on the stamps
    of newer arrivals, so replayed bags behave like live data) before it is dropped and counted.
    At most ``max_pending`` of each kind wait (labels that never get their cloud must not grow
    memory); more drop the oldest stamp. When time goes backwards by more than the timeout (a
    bag replayed in a loop, a ``/clock`` jump), what waits from the old timeline can no longer
    pair: it is dropped as expired, and the jump is counted. Thread-safe: callbacks may come
    from several executor threads.
    """

    def __init__(
        self, tolerance_ns: int = 1_000_000, timeout_ns: int = 2_000_000_000, max_pending: int = 50
    ) -> None:
        if tolerance_ns < 0 or timeout_ns <= 0 or max_pending < 1:
            raise ValueError("tolerance must be >= 0, timeout > 0 and max_pending >= 1")
        self.tolerance_ns = tolerance_ns
        self.timeout_ns = timeout_ns
        self.max_pending = max_pending
        self.counts = MatcherCounts()
        self._clouds: dict[int, Any] = {}
        self._labels: dict[int, Any] = {}
        self._newest: int | None = None
        self._lock = threading.Lock()

    def add_cloud(self, stamp_ns: int, cloud: Any) -> tuple[Any, Any] | None:
        """Add a cloud: ``(cloud, labels)`` when labels with its stamp are waiting, else None."""
        with self._lock:
            return self._add(stamp_ns, cloud, self._clouds, self._labels, cloud_first=True)

    def add_labels(self, stamp_ns: int, labels: Any) -> tuple[Any, Any] | None:
        """Add labels: ``(cloud, labels)`` when a cloud with their stamp is waiting, else None."""
        with self._lock:
            return self._add(stamp_ns, labels, self._labels, self._clouds, cloud_first=False)

    def pending(self) -> tuple[int, int]:
        """How many clouds and labels wait for their partner."""
        with self._lock:
            return len(self._clouds), len(self._labels)

    def _add(
        self,
        stamp: int,
        item: Any,
        mine: dict[int, Any],
        theirs: dict[int, Any],
        *,
        cloud_first: bool,
    ) -> tuple[Any, Any] | None:
        if self._newest is not None and stamp < self._newest - self.timeout_ns:
            self.counts.clock_jumps += 1
            self._newest = stamp  # the new timeline; _expire drops the old one's items
        else:
            self._newest = stamp if self._newest is None else max(self._newest, stamp)
        self._expire(stamp)
        partner = self._closest(theirs, stamp)
        if partner is not None:
            other = theirs.pop(partner)
            self.counts.matched += 1
            return (item, other) if cloud_first else (other, item)
        if stamp in mine:
            self.counts.duplicates += 1  # the newer message replaces the older one
        mine[stamp] = item
        if len(mine) > self.max_pending:
            del mine[min(mine)]
            name = "overflow_clouds" if cloud_first else "overflow_labels"
            setattr(self.counts, name, getattr(self.counts, name) + 1)
        return None

    def _closest(self, items: dict[int, Any], stamp: int) -> int | None:
        best, best_gap = None, self.tolerance_ns + 1
        for other in items:
            gap = abs(other - stamp)
            if gap < best_gap:
                best, best_gap = other, gap
        return best

    def _expire(self, now: int) -> None:
        """Drop what waited longer than the timeout, and what lies more than the timeout after
        ``now`` (left from before time went backwards)."""
        for items, counter in ((self._clouds, "expired_clouds"), (self._labels, "expired_labels")):
            stale = [s for s in items if abs(now - s) > self.timeout_ns]
            for s in stale:
                del items[s]
            setattr(self.counts, counter, getattr(self.counts, counter) + len(stale))
