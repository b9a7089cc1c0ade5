"""How much of this process's cores other work is using right now, from ``/proc/stat``.

OpenMP threads that share cores with other busy processes wait at every barrier for a peer
that the scheduler took away: on 2 cores, 2 threads beside two busy loops ran 23x slower than
quiet where 1 thread ran 2x slower. Knowing the other work's share lets a process pick the
thread count that still gets a core each (:class:`dadt_ros.compute.threads.ThreadGovernor`).

The measure: the busy time of the CPUs in this process's affinity mask (user, system, irq,
softirq and steal, which a hypervisor took) minus this process's own CPU time, over the wall
time since the last sample. Linux only; elsewhere :meth:`OtherLoad.sample` returns None.

Time of processes at a lower priority (positive nice, the ``nice`` column: the adaptation worker
runs so) is left out. The scheduler gives this process's threads a shared core first (CFS
weights 1024 at nice 0 against 110 at nice 10), so that work fills the idle time between frames
rather than stalling the frames. A process that is niced itself counts it: its own time is in
that column, and its niced peers compete with it as equals.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from dadt_ros.compute.cpu import usable_cores

_STAT = Path("/proc/stat")
#: /proc/stat columns after the cpu name: user nice system idle iowait irq softirq steal ...
_BUSY_COLUMNS = (0, 2, 5, 6, 7)
_NICE_COLUMN = 1


def _clock_ticks() -> int:
    try:
        return int(os.sysconf("SC_CLK_TCK"))
    except (AttributeError, ValueError, OSError):
        return 100


def read_busy_seconds(cpus: set[int], text: str, niced: bool = True) -> float:
    """Busy seconds since boot of ``cpus``, from the text of ``/proc/stat``; ``niced``: with the
    time of processes at a positive nice."""
    columns_read = (*_BUSY_COLUMNS, _NICE_COLUMN) if niced else _BUSY_COLUMNS
    ticks = 0
    for line in text.splitlines():
        name, _, rest = line.partition(" ")
        if not name.startswith("cpu") or name == "cpu":
            continue
        try:
            index = int(name[3:])
        except ValueError:
            continue
        if index not in cpus:
            continue
        columns = rest.split()
        ticks += sum(int(columns[i]) for i in columns_read if i < len(columns))
    return ticks / _clock_ticks()


def _niced() -> bool:
    try:
        return os.getpriority(os.PRIO_PROCESS, 0) > 0
    except (AttributeError, OSError):
        return False


def _affinity() -> set[int]:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return set(range(usable_cores()))


class OtherLoad:
    """``sample()``: cores' worth of CPU that other processes used on this process's cores since
    the previous sample (the first call starts the window and returns None)."""

    def __init__(
        self,
        read_stat: Callable[[], str] | None = None,
        own_cpu_s: Callable[[], float] = time.process_time,
        clock: Callable[[], float] = time.monotonic,
        cpus: set[int] | None = None,
        count_niced: bool | None = None,
    ) -> None:
        self.cpus = _affinity() if cpus is None else set(cpus)
        #: whether lower-priority work counts (None: only when this process is niced itself)
        self.count_niced = _niced() if count_niced is None else count_niced
        self._read_stat = read_stat or _STAT.read_text
        self._own_cpu_s, self._clock = own_cpu_s, clock
        self._last: tuple[float, float, float] | None = None

    @property
    def cores(self) -> int:
        """How many cores the measurement covers (at least 1)."""
        return max(1, len(self.cpus))

    def _now(self) -> tuple[float, float, float] | None:
        try:
            busy = read_busy_seconds(self.cpus, self._read_stat(), self.count_niced)
        except (OSError, ValueError, IndexError):
            return None
        return self._clock(), busy, self._own_cpu_s()

    def sample(self) -> float | None:
        """Cores used by other processes since the previous sample, or None when unknown
        (the first call, or no ``/proc/stat``)."""
        now = self._now()
        if now is None:
            return None
        last, self._last = self._last, now
        if last is None or now[0] <= last[0]:
            return None
        wall = now[0] - last[0]
        others = (now[1] - last[1]) - (now[2] - last[2])
        return min(float(self.cores), max(0.0, others / wall))
