"""Held-out frames by sequence number, the ring column through the buffer, and the snapshot a
run trains on."""

import numpy as np
from adaptation_frames import filled_buffer, labelled

from dadt_ros.runtime.adaptation.held_out import (
    AdaptationBuffer,
    is_held_out,
    read_frames,
    with_ring_column,
)


def test_held_out_frames_are_spread_evenly_and_never_change():
    fraction = 0.2
    held = np.array([is_held_out(seq, fraction) for seq in range(2000)])
    assert abs(held.mean() - fraction) < 0.005
    for window in (10, 20, 50):  # any stretch of frames holds about its share, +-2
        counts = np.convolve(held, np.ones(window), mode="valid")
        assert np.abs(counts - fraction * window).max() <= 2
    assert [is_held_out(seq, fraction) for seq in range(50)] == list(held[:50])


def test_rings_survive_the_buffer(tmp_path):
    frame = labelled(1)[0]
    AdaptationBuffer(tmp_path).add(with_ring_column(frame))
    (back,) = read_frames(tmp_path)
    assert back.points.shape[1] == 4
    np.testing.assert_array_equal(back.points, frame.points)
    np.testing.assert_array_equal(back.ring, frame.ring)


def test_snapshot_splits_by_sequence_and_outlives_eviction(tmp_path):
    buffer = filled_buffer(tmp_path / "buffer", 10, capacity=10)
    n_train, n_val = buffer.snapshot(tmp_path / "snap", 0.2)
    assert (n_train, n_val) == (8, 2)
    held = [s for s, seq in zip(buffer.stamps(), range(10), strict=True) if is_held_out(seq, 0.2)]
    for frame in labelled(10, start=10):  # evicts every frame of the snapshot
        buffer.add(with_ring_column(frame))
    val = read_frames(tmp_path / "snap" / "val")
    assert [f.stamp_ns for f in val] == held
    assert len(read_frames(tmp_path / "snap" / "train")) == 8
