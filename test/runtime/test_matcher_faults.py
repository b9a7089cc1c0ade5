"""Fault injection on the cloud/label matcher and the latency statistics: time going backwards
(a looping bag, a /clock jump), labels without their cloud, before it or twice, and floods of
either. Every unpaired item is counted, memory stays bounded, and pairing goes on."""

from __future__ import annotations

import math

from dadt_ros.runtime.latency import LatencyStats
from dadt_ros.runtime.stamp_matcher import StampMatcher

PERIOD = 100_000_000  # 10 Hz
TIMEOUT = 2_000_000_000


def _replay(matcher: StampMatcher, stamps, labels_first: bool = False) -> list:
    pairs = []
    for stamp in stamps:
        first, second = (
            (matcher.add_labels, matcher.add_cloud)
            if labels_first
            else (matcher.add_cloud, matcher.add_labels)
        )
        assert first(stamp, f"first@{stamp}") is None
        pairs.append(second(stamp, f"second@{stamp}"))
    return pairs


def test_a_looping_bag_pairs_every_pass_and_counts_each_jump_back():
    matcher = StampMatcher(tolerance_ns=1_000_000, timeout_ns=TIMEOUT)
    stamps = [10 * TIMEOUT + i * PERIOD for i in range(50)]  # a 5 s bag
    for _ in range(3):  # --loop: the same stamps again
        assert all(pair is not None for pair in _replay(matcher, stamps))
    assert matcher.counts.matched == 150 and matcher.counts.clock_jumps == 2
    assert matcher.pending() == (0, 0)


def test_items_left_before_a_jump_back_are_dropped_and_counted():
    matcher = StampMatcher(tolerance_ns=1_000, timeout_ns=TIMEOUT)
    late = 100 * TIMEOUT
    assert matcher.add_cloud(late, "cloud without labels") is None
    assert matcher.add_labels(late + PERIOD, "labels without cloud") is None
    # /clock restarts at a small time: the waiting items can never pair and must not linger.
    assert matcher.add_cloud(PERIOD, "new timeline") is None
    assert matcher.counts.clock_jumps == 1
    assert (matcher.counts.expired_clouds, matcher.counts.expired_labels) == (1, 1)
    assert matcher.pending() == (1, 0)
    assert matcher.add_labels(PERIOD, "its labels") == ("new timeline", "its labels")


def test_labels_before_after_without_and_twice_are_counted():
    matcher = StampMatcher(tolerance_ns=1_000, timeout_ns=TIMEOUT)
    assert all(_replay(matcher, [PERIOD * i for i in range(1, 4)], labels_first=True))
    assert matcher.add_labels(5 * PERIOD, "twice, first") is None
    assert matcher.add_labels(5 * PERIOD, "twice, second") is None
    assert matcher.counts.duplicates == 1
    assert matcher.add_cloud(5 * PERIOD, "cloud") == ("cloud", "twice, second")  # the newer
    assert matcher.add_labels(6 * PERIOD, "never gets a cloud") is None
    matcher.add_cloud(6 * PERIOD + TIMEOUT + 1_000_000, "much later")
    assert matcher.counts.expired_labels == 1
    assert matcher.counts.matched == 4


def test_a_flood_of_unpaired_items_is_bounded_and_counted():
    matcher = StampMatcher(tolerance_ns=1_000, timeout_ns=TIMEOUT, max_pending=50)
    burst = [i * 1_000_000 for i in range(2_000)]  # 1 kHz of labels, no clouds, 2 s
    for stamp in burst:
        assert matcher.add_labels(stamp, stamp) is None
    clouds, labels = matcher.pending()
    assert clouds == 0 and labels == 50
    assert matcher.counts.overflow_labels == 2_000 - 50
    # The newest are kept: the cloud of the last stamp still pairs.
    assert matcher.add_cloud(burst[-1], "cloud") == ("cloud", burst[-1])
    for stamp in burst:  # and a flood of clouds the other way
        matcher.add_cloud(10 * TIMEOUT + stamp, stamp)
    assert matcher.pending()[0] == 50 and matcher.counts.overflow_clouds == 2_000 - 50


def test_latency_statistics_keep_a_bounded_window():
    """Latency is measured on the monotonic clock (receipt to publication), never on stamps;
    test_faults_stream.py checks it across a looping replay."""
    stats = LatencyStats(window=200)
    assert all(math.isnan(v) for v in stats.percentiles_ms().values())
    for i in range(10_000):
        stats.add(0.010 if i % 20 else 0.100)
    assert stats.count == 10_000 and len(stats._values) == 200
    result = stats.percentiles_ms()
    assert result["p50_ms"] == 10.0 and 10.0 <= result["p95_ms"] <= 100.0
