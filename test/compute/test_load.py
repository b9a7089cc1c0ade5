"""Other processes' CPU use on this process's cores, read from /proc/stat."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dadt_ros.compute import load

STAT = """cpu  500 0 100 9000 0 0 0 0 0 0
cpu0 100 10 20 4000 7 3 2 5 0 0
cpu1 400 0 80 5000 0 0 0 0 0 0
intr 12345
cpux 1 2 3
"""


def test_busy_seconds_sum_the_busy_columns_of_the_chosen_cpus(monkeypatch):
    monkeypatch.setattr(load, "_clock_ticks", lambda: 100)
    # cpu0: user 100 + nice 10 + system 20 + irq 3 + softirq 2 + steal 5; idle and iowait left out
    assert load.read_busy_seconds({0}, STAT) == pytest.approx(1.40)
    assert load.read_busy_seconds({0, 1}, STAT) == pytest.approx(1.40 + 4.80)
    assert load.read_busy_seconds({7}, STAT) == 0.0  # not in the file: nothing counted
    assert load.read_busy_seconds({0}, "") == 0.0
    # without the time of niced processes (cpu0's nice column holds 10 ticks)
    assert load.read_busy_seconds({0}, STAT, niced=False) == pytest.approx(1.30)


class _Fake:
    """A /proc/stat whose cpu0 and cpu1 gain ``busy`` ticks per call, with a clock and an own
    CPU time that the test moves."""

    def __init__(self) -> None:
        self.ticks = [0, 0]
        self.now = 0.0
        self.own = 0.0

    def stat(self) -> str:
        return "".join(f"cpu{i} {t} 0 0 0 0 0 0 0\n" for i, t in enumerate(self.ticks))


def test_sample_is_others_cores_over_the_window(monkeypatch):
    monkeypatch.setattr(load, "_clock_ticks", lambda: 100)
    fake = _Fake()
    probe = load.OtherLoad(
        fake.stat, lambda: fake.own, lambda: fake.now, cpus={0, 1}, count_niced=True
    )
    assert probe.cores == 2
    assert probe.sample() is None  # opens the window
    fake.now, fake.ticks, fake.own = 1.0, [100, 50], 0.5  # 1.5 s busy, 0.5 s of it ours
    assert probe.sample() == pytest.approx(1.0)
    fake.now, fake.ticks, fake.own = 2.0, [200, 150], 0.5  # 2 s busy, none ours
    assert probe.sample() == pytest.approx(2.0)
    fake.now, fake.own = 3.0, 1.5  # ours more than the cores' busy time (rounding): no negative
    assert probe.sample() == 0.0
    fake.now = 3.0  # no wall time passed: no rate
    assert probe.sample() is None


def test_lower_priority_work_is_left_out_unless_we_are_niced_too(monkeypatch):
    monkeypatch.setattr(load, "_clock_ticks", lambda: 100)
    ticks = {"user": 0, "nice": 0}

    def stat() -> str:
        return f"cpu0 {ticks['user']} {ticks['nice']} 0 0 0 0 0 0\n"

    now = [0.0]
    ours = load.OtherLoad(stat, lambda: 0.0, lambda: now[0], cpus={0}, count_niced=False)
    peers = load.OtherLoad(stat, lambda: 0.0, lambda: now[0], cpus={0}, count_niced=True)
    ours.sample(), peers.sample()
    now[0], ticks["nice"] = 1.0, 90  # a niced worker filled 0.9 of the core
    assert ours.sample() == 0.0  # it yields to us: the core counts as free
    assert peers.sample() == pytest.approx(0.9)  # for a niced process it is a peer
    monkeypatch.setattr(load.os, "getpriority", lambda *_: 10)
    assert load.OtherLoad(stat, cpus={0}).count_niced
    monkeypatch.setattr(load.os, "getpriority", lambda *_: 0)
    assert not load.OtherLoad(stat, cpus={0}).count_niced


def test_an_unreadable_stat_gives_no_sample():
    def broken() -> str:
        raise OSError("no /proc here")

    probe = load.OtherLoad(broken, cpus={0})
    assert probe.sample() is None
    assert probe.sample() is None


@pytest.mark.skipif(not Path("/proc/stat").is_file(), reason="needs Linux's /proc/stat")
def test_a_busy_child_on_our_cores_is_seen():
    # Other work on the machine can only add to what the probe sees, so the child's own CPU
    # time (from the kernel's accounting of it) is a lower bound that holds on a busy machine.
    # That our own work is left out is checked above with a stat file the test controls.
    probe = load.OtherLoad(count_niced=True)  # the child may inherit a nice value: count it
    child = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        probe.sample()
        started = time.monotonic()
        child_start = _cpu_seconds(child.pid)
        time.sleep(1.0)
        seen = probe.sample()
        child_share = (_cpu_seconds(child.pid) - child_start) / (time.monotonic() - started)
    finally:
        child.kill()
        child.wait()
    assert child_share > 0.1  # the loop ran
    assert seen is not None and seen >= 0.8 * child_share


def _cpu_seconds(pid: int) -> float:
    """User plus system CPU seconds of ``pid`` (fields 14 and 15 of /proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
