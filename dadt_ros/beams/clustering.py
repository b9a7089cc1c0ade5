"""1-D clustering of corrected inclinations into beams: histogram peaks, then k-means.

Initial centres are histogram peaks, so the result is deterministic and needs no random
restarts. The number of beams, when not given, is the number of peaks left after three
clean-ups, each for a failure seen on the real data:

* sub-peaks without a real valley between them are one beam (noise on a wide beam);
* peaks holding under 5 % of the median peak's points are stray returns, not beams;
* two neighbouring peaks that share the azimuth circle between them, one present where the
  other is absent, are one beam split in two: on the motion-compensated nuScenes frame the near
  ground beams sit at one inclination for half the sweep and 0.5-1 deg higher for the other
  half. Two real beams see the same scene and overlap in azimuth (>= 97 % on KITTI and nuScenes).

Refinement is exact 1-D k-means: ``"histogram"`` runs Lloyd's algorithm on a 0.01 deg histogram
(cost independent of the point count), ``"kmeans"`` runs scikit-learn's ``KMeans`` (the paper's
method) on the values, seeded with the same centres and ``n_init=1``.
"""

from __future__ import annotations

import numpy as np

from dadt_ros.beams.peaks import find_peaks

from dadt_ros.beams.spherical import BeamError

METHODS = ("histogram", "kmeans")

_DEG = np.pi / 180.0
_BIN = 0.01 * _DEG
#: The closest beams of common sensors are >= 0.1 deg apart (Pandar64's finest spacing is 0.167).
_MIN_SEPARATION_BINS = 10
_VALLEY_RATIO = 0.5
_MIN_MASS_FRACTION = 0.05
_AZIMUTH_SECTORS = 36
_SPLIT_CONTAINMENT = 0.85
_SMOOTHING = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0


class BlockClusters:
    """Histogram of one laser block's corrected inclinations and the beams found in it."""

    def __init__(self, values: np.ndarray, azimuth: np.ndarray) -> None:
        if values.size == 0:
            raise BeamError("no points to cluster")
        self.values = values
        self.azimuth = azimuth
        self.low = float(values.min())
        bins = int((float(values.max()) - self.low) / _BIN) + 1
        self.counts = np.bincount(
            ((values - self.low) / _BIN).astype(np.int64), minlength=bins
        ).astype(np.float64)
        self.bin_centres = self.low + (np.arange(bins) + 0.5) * _BIN
        self.natural = self._natural_centres()

    def _natural_centres(self) -> np.ndarray:
        smooth = np.convolve(np.pad(self.counts, 2), _SMOOTHING, mode="valid")
        peaks = list(find_peaks(np.r_[0.0, smooth, 0.0], distance=_MIN_SEPARATION_BINS) - 1)
        if not peaks:
            return np.array([float(self.values.mean())])
        # Merge neighbours whose valley is more than half the lower peak: one noisy beam.
        while len(peaks) > 1:
            p = np.asarray(peaks)
            valleys = np.minimum.reduceat(smooth, p)[:-1]
            ratios = valleys / np.minimum(smooth[p[:-1]], smooth[p[1:]])
            i = int(np.argmax(ratios))
            if ratios[i] <= _VALLEY_RATIO:
                break
            del peaks[i + 1 if smooth[p[i]] >= smooth[p[i + 1]] else i]
        p = np.asarray(peaks)
        bounds = np.r_[0, (p[1:] + p[:-1] + 1) // 2]
        mass = np.add.reduceat(self.counts, bounds)
        p = p[mass >= max(5.0, _MIN_MASS_FRACTION * float(np.median(mass)))]
        return self._merge_azimuth_splits(self.bin_centres[p])

    def _sector_counts(self, centres: np.ndarray) -> np.ndarray:
        labels = np.searchsorted(0.5 * (centres[1:] + centres[:-1]), self.values)
        sector = ((self.azimuth + np.pi) * (_AZIMUTH_SECTORS / (2 * np.pi))).astype(
            np.int64
        ) % _AZIMUTH_SECTORS
        table = np.bincount(
            labels * _AZIMUTH_SECTORS + sector, minlength=len(centres) * _AZIMUTH_SECTORS
        )
        return table.reshape(len(centres), _AZIMUTH_SECTORS).astype(np.float64)

    def _merge_azimuth_splits(self, centres: np.ndarray) -> np.ndarray:
        """Merge neighbours that take turns around the circle (see the module docstring)."""
        if len(centres) < 2:
            return centres
        table = self._sector_counts(centres)
        merged = list(centres)
        while len(merged) > 1:
            total = table.sum(axis=1)
            present = table >= np.maximum(2.0, 0.1 * total[:, None] / _AZIMUTH_SECTORS)
            first_smaller = total[:-1] <= total[1:]
            # Share of the smaller peak's points lying where its neighbour also has points.
            contained = np.where(
                first_smaller,
                (table[:-1] * present[1:]).sum(axis=1) / np.maximum(total[:-1], 1.0),
                (table[1:] * present[:-1]).sum(axis=1) / np.maximum(total[1:], 1.0),
            )
            split = np.flatnonzero(contained < _SPLIT_CONTAINMENT)
            if split.size == 0:
                break
            i = int(split[np.argmin(np.diff(merged)[split])])
            merged[i] = (merged[i] * total[i] + merged[i + 1] * total[i + 1]) / max(
                total[i] + total[i + 1], 1.0
            )
            table[i] += table[i + 1]
            del merged[i + 1]
            table = np.delete(table, i + 1, axis=0)
        return np.asarray(merged)

    def _with_count(self, num_beams: int) -> np.ndarray:
        """Natural centres merged (closest pair first) or split (widest beam first) to a count."""
        centres = np.sort(self.natural)
        while len(centres) > num_beams:
            i = int(np.argmin(np.diff(centres)))
            centres = np.r_[centres[:i], 0.5 * (centres[i] + centres[i + 1]), centres[i + 2 :]]
        while len(centres) < num_beams:
            cut = np.searchsorted(self.bin_centres, 0.5 * (centres[1:] + centres[:-1]))
            bounds = np.r_[0, cut, len(self.counts)]
            spread = np.array(
                [
                    np.average((self.bin_centres[a:b] - c) ** 2, weights=self.counts[a:b] + 1e-9)
                    if b > a
                    else 0.0
                    for a, b, c in zip(bounds[:-1], bounds[1:], centres, strict=True)
                ]
            )
            i = int(np.argmax(spread))
            half = max(0.5 * float(np.sqrt(spread[i])), _BIN)
            centres = np.sort(np.r_[np.delete(centres, i), centres[i] - half, centres[i] + half])
        return centres

    def _lloyd(self, centres: np.ndarray, max_iter: int = 200) -> np.ndarray:
        """Exact 1-D k-means on the histogram (bins 0.01 deg; cost independent of points)."""
        counts = np.r_[0.0, np.cumsum(self.counts)]
        moments = np.r_[0.0, np.cumsum(self.counts * self.bin_centres)]
        for _ in range(max_iter):
            cut = np.searchsorted(self.bin_centres, 0.5 * (centres[1:] + centres[:-1]))
            bounds = np.r_[0, cut, len(self.counts)]
            n = np.diff(counts[bounds])
            updated = np.where(n > 0, np.diff(moments[bounds]) / np.maximum(n, 1e-12), centres)
            updated = np.sort(updated)
            if np.max(np.abs(updated - centres)) < 1e-10:
                return updated
            centres = updated
        return centres

    def _sklearn(self, centres: np.ndarray) -> np.ndarray:
        from sklearn.cluster import KMeans

        k = len(centres)
        if len(np.unique(self.values)) < k:
            raise BeamError(
                f"only {len(np.unique(self.values))} distinct inclinations for {k} beams"
            )
        model = KMeans(n_clusters=k, init=centres.reshape(-1, 1), n_init=1, max_iter=300, tol=1e-12)
        model.fit(self.values.reshape(-1, 1))
        return np.sort(model.cluster_centers_.ravel())

    def fit(self, num_beams: int | None = None, method: str = "histogram") -> np.ndarray:
        """Sorted beam centres (radians): ``num_beams`` of them, or the estimated count."""
        if method not in METHODS:
            raise BeamError(f"method must be one of {METHODS}, got {method!r}")
        centres = self._with_count(num_beams) if num_beams is not None else np.sort(self.natural)
        return self._lloyd(centres) if method == "histogram" else self._sklearn(centres)
