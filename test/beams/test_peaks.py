"""The histogram peak finder agrees with scipy.signal.find_peaks (which it replaces for speed)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import find_peaks as scipy_find_peaks

from dadt_ros.beams.peaks import find_peaks, local_maxima


@pytest.mark.parametrize("seed", range(40))
@pytest.mark.parametrize("distance", [1, 2, 3.5, 7])
def test_same_peaks_as_scipy(seed, distance):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 6, size=int(rng.integers(3, 300))).astype(float)  # plateaus and ties
    if seed % 2:
        x = np.convolve(x, [1, 4, 6, 4, 1], mode="same")
    expected = scipy_find_peaks(x, distance=distance)[0]
    np.testing.assert_array_equal(find_peaks(x, distance=distance), expected)


def test_plateaus_count_once_at_their_middle_and_edges_never():
    assert local_maxima(np.array([0, 2, 2, 2, 0, 1, 1, 3])).tolist() == [2]
    assert local_maxima(np.array([5.0, 1.0, 5.0])).tolist() == []
    assert find_peaks(np.array([0.0, 1.0]), distance=3).tolist() == []
