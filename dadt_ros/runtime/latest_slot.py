"""A one-element mailbox: the producer overwrites, the consumer takes the newest item.

When inference is slower than the sensor, the node must work on the newest cloud and count the
ones it skipped, never queue up latency.
"""

from __future__ import annotations

import threading
from typing import Any


class LatestSlot:
    """A one-item queue that keeps the newest item: a put replaces an item not yet taken
    (counted in ``skipped``), so a slow consumer always gets the latest frame."""

    def __init__(self) -> None:
        self._item: Any = None
        self._full = False
        self._closed = False
        self._cond = threading.Condition()
        self.skipped = 0

    def put(self, item: Any) -> None:
        """Offer ``item``, replacing the one waiting if any."""
        with self._cond:
            if self._full:
                self.skipped += 1
            self._item, self._full = item, True
            self._cond.notify()

    def take(self, timeout: float | None = None) -> Any:
        """The newest item, or ``None`` after ``timeout`` seconds or once closed."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._full or self._closed, timeout):
                return None
            if not self._full:
                return None
            item, self._item, self._full = self._item, None, False
            return item

    def close(self) -> None:
        """Wake every waiting consumer; the slot gives nothing more."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
