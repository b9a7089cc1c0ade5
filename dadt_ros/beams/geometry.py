"""Where the lasers really are: block apex heights and per-azimuth radial offsets.

Eq. 1 measures every point's inclination from the cloud origin, as if all lasers sat there.
On the real data they do not, and a beam's inclination then drifts with range:

* HDL-64E (KITTI 0005): the lasers sit in two blocks at different heights. A beam's points lie
  on a cone whose apex is ``h`` above the origin, ``z = h + rho * tan(elevation)``; fitting that
  per true ring leaves 0.001-0.004 deg residuals with ``h`` = 0.20 m (upper 32 lasers) and
  0.12 m (lower 32). Seen from the origin, a beam's inclination is ``elevation + h / rho``: up to
  1 deg off for points a few metres away, against 0.33-0.5 deg between beams, so plain K-means
  on eq. 1 puts only 70-78 % of points on their true laser row.
* nuScenes (HDL-32E): the cloud is motion compensated to one timestamp, so the origin each
  point was measured from moved during the sweep (its no-return rows trace 0.45 m). For the near
  ground beams that blurs the inclination by up to 1.6 deg around the circle, more than the
  1.33 deg beam spacing.

:func:`estimate_geometry` fits both effects without knowing the beams, by making the
inclination histogram as sharp as possible: one or two apex heights over inclination bands
(the two HDL-64E blocks) and a radial offset per azimuth sector (where the origin was for that
part of the sweep, smoothed to two harmonics). With them, beams are sharp lines again and 1-D
clustering finds them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dadt_ros.beams.spherical import BeamError

_DEG = np.pi / 180.0
#: Sharpness histograms bin tan(inclination) at about 0.02 deg: beams are <= 0.005 deg wide once
#: corrected on KITTI, 0.33 deg apart at the closest.
_SHARP_BIN = float(np.tan(0.02 * _DEG))
_BAND_WIDTH = 1.0 * _DEG
_MIN_BAND_POINTS = 50
#: Apex heights searched, metres: laser blocks sit within a housing, well inside +-0.3 m.
_HEIGHT_GRID = np.round(np.arange(-0.32, 0.3201, 0.02), 6)
#: A second block must sharpen its bands by this factor on average (KITTI: ~2x; a single-block
#: sensor such as the HDL-32E stays below ~1.15x).
_MIN_SPLIT_GAIN = float(np.log(1.25))
_MIN_SPLIT_BANDS = 3
_MIN_GEOMETRY_POINTS = 2000
#: Offsets are kept to two harmonics in azimuth. A moving origin gives a smooth curve (a shifted
#: origin is the first harmonic); a lone sector that prefers another offset is a scene effect (a
#: slope aligning one ground ring) and, left in, put 5 % of the points of a KITTI raw scan on the
#: wrong beam. A common offset is left out: within a band it acts like an apex height change,
#: and fitted it drifted by 2-5 cm on KITTI (whose true offsets are 0) and split a beam.
_OFFSET_HARMONICS = 2
_MIN_OFFSET_GAIN = 0.2
_BOUNDARY_TOLERANCE = 1e-3


def _sector_weights(azimuth: np.ndarray, sectors: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbouring sector indices and linear weight for a periodic interpolation in azimuth."""
    pos = (azimuth + np.pi) * (sectors / (2.0 * np.pi)) - 0.5
    base = np.floor(pos)
    frac = pos - base
    first = base.astype(np.int64) % sectors
    return first, (first + 1) % sectors, frac


@dataclass(frozen=True, eq=False)
class SensorGeometry:
    """Apex heights, block boundary and radial offsets that straighten a sensor's beams.

    ``heights`` holds one apex height (metres above the cloud origin) per laser block, lower
    block first; one or two blocks. ``boundary`` (radians, needed with two blocks) splits them:
    a point is in the upper block when its inclination seen from the upper block's apex is at
    least ``boundary``. ``offsets`` holds, per equal azimuth sector starting at -pi, how much
    nearer (metres) the measuring origin was than the cloud origin; it is interpolated linearly
    between sector centres. The identity geometry (``SensorGeometry()``) is plain eq. 1.
    """

    heights: tuple[float, ...] = (0.0,)
    boundary: float | None = None
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(1))

    def __post_init__(self) -> None:
        offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "heights", tuple(float(h) for h in self.heights))
        if len(self.heights) not in (1, 2) or not np.isfinite(self.heights).all():
            raise BeamError(f"geometry needs one or two finite block heights, got {self.heights}")
        if (len(self.heights) == 2) != (self.boundary is not None):
            raise BeamError("a block boundary is needed exactly when there are two blocks")
        if len(self.heights) == 2 and not self.heights[0] < self.heights[1]:
            raise BeamError(f"the lower block's apex must be below the upper's, got {self.heights}")
        if offsets.size == 0 or not np.isfinite(offsets).all():
            raise BeamError("geometry offsets must be a non-empty finite array")

    @property
    def num_blocks(self) -> int:
        """How many blocks of lasers the geometry has."""
        return len(self.heights)

    def radial_distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Horizontal distance from the measuring origin (cloud distance minus the offset)."""
        rho = np.hypot(x, y)
        if np.all(self.offsets == self.offsets[0]):
            offset = self.offsets[0]
        else:
            first, second, frac = _sector_weights(np.arctan2(y, x), self.offsets.size)
            offset = self.offsets[first] * (1.0 - frac) + self.offsets[second] * frac
        return np.maximum(rho - offset, 1e-6)

    def corrected_tangent(
        self, x: np.ndarray, y: np.ndarray, z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """tan(corrected inclination) and block (0 lower, 1 upper) of each point.

        Tangents are monotonic in the angle, so nearest-centre assignment can compare them
        with the tangents of the angular midpoints and skip the arctan.
        """
        rho = self.radial_distance(x, y)
        # Seen from the higher apex, lower-block points only move down (h_low < h_high), so a
        # threshold in that view separates the blocks.
        tangent = (z - self.heights[-1]) / rho
        if self.boundary is None:
            return tangent, np.zeros(len(tangent), dtype=np.int8)
        upper = tangent >= np.tan(self.boundary)
        lower = ~upper
        tangent[lower] = (z[lower] - self.heights[0]) / rho[lower]
        return tangent, upper.astype(np.int8)

    def correct(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Corrected inclination (radians) and block (0 lower, 1 upper) of each point."""
        tangent, block = self.corrected_tangent(x, y, z)
        return np.arctan(tangent), block

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary: heights (m), boundary (deg), offset range (m)."""
        return {
            "block_heights_m": [round(h, 4) for h in self.heights],
            "block_boundary_deg": None
            if self.boundary is None
            else round(np.degrees(self.boundary), 4),
            "sector_offsets_m": [round(float(o), 4) for o in self.offsets],
        }


def _smooth_offsets(offsets: np.ndarray, harmonics: int = _OFFSET_HARMONICS) -> np.ndarray:
    """Least-squares fit of the first ``harmonics`` harmonics in azimuth (no constant term)."""
    sectors = len(offsets)
    if sectors <= 2 * harmonics:
        return offsets - offsets.mean()
    centre = -np.pi + (np.arange(sectors) + 0.5) * (2 * np.pi / sectors)
    basis = []
    for h in range(1, harmonics + 1):
        basis += [np.cos(h * centre), np.sin(h * centre)]
    design = np.stack(basis, axis=1)
    coef = np.linalg.lstsq(design, offsets, rcond=None)[0]
    return design @ coef


def _argmax_near(scores: np.ndarray, values: np.ndarray, prefer: float) -> int:
    """Index of the best score; ties (flat objective, e.g. no data) go to the value nearest ``prefer``."""
    best = scores.max()
    tied = np.flatnonzero(scores >= best)
    return int(tied[np.argmin(np.abs(values[tied] - prefer))])


class _FitSample:
    """The state of one fit: a subsample, its inclination bands and the current parameters."""

    def __init__(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, sectors: int) -> None:
        rho = np.hypot(x, y)
        raw = np.arctan2(z, rho)
        band = ((raw - raw.min()) / _BAND_WIDTH).astype(np.int64)
        counts = np.bincount(band)
        keep = counts[band] >= _MIN_BAND_POINTS
        self.rho, self.z = rho[keep], z[keep]
        _, self.band = np.unique(band[keep], return_inverse=True)
        self.num_bands = int(self.band.max()) + 1 if keep.any() else 0
        self.log_band_sq = 2.0 * np.log(np.bincount(self.band))
        self.sectors = sectors
        first, second, frac = _sector_weights(np.arctan2(y[keep], x[keep]), sectors)
        self.first, self.frac = first, frac
        self.offsets = np.zeros(sectors)
        # Each point depends on two sector offsets; a sector's members carry their weight.
        self.members = []
        for s in range(sectors):
            in_first, in_second = first == s, second == s
            idx = np.flatnonzero(in_first | in_second)
            weight = np.where(in_first[idx], 1.0 - frac[idx], 0.0) + np.where(
                in_second[idx], frac[idx], 0.0
            )
            self.members.append((idx, weight))
        self.split = self.num_bands  # first upper band; num_bands = one block
        self.heights = [0.0, 0.0]
        self.candidates: set[float] = set()

    def point_offsets(self) -> np.ndarray:
        second = (self.first + 1) % self.sectors
        return self.offsets[self.first] * (1.0 - self.frac) + self.offsets[second] * self.frac

    def point_heights(self) -> np.ndarray:
        return np.where(self.band < self.split, self.heights[0], self.heights[1])

    def objective(self) -> float:
        """Mean band score (see :meth:`_band_scores`) of the current parameters."""
        inv = 1.0 / np.maximum(self.rho - self.point_offsets(), 1e-3)
        tangents = (self.z - self.point_heights()) * inv
        low = float(tangents.min())
        bins = int((float(tangents.max()) - low) / _SHARP_BIN) + 2
        return float(self._band_scores(tangents, low, bins).sum()) / self.num_bands

    def _band_scores(self, tangents: np.ndarray, low: float, bins: int) -> np.ndarray:
        """log(sum of squared histogram counts / n^2) per band: 0 when a band is one spike."""
        idx = ((tangents - low) * (1.0 / _SHARP_BIN)).astype(np.int64)
        key = self.band * bins + np.minimum(np.maximum(idx, 0), bins - 1)
        # The sum of squared counts of a band is the sum, over its points, of their bin's count.
        squares = np.bincount(self.band, weights=np.bincount(key)[key], minlength=self.num_bands)
        return np.log(np.maximum(squares, 1.0)) - self.log_band_sq

    def fit_heights(self, grid: np.ndarray, step: float, min_gain: float = _MIN_SPLIT_GAIN) -> None:
        """Best height per band over ``grid``, the best split into <= 2 blocks (kept if it
        sharpens the bands by ``min_gain`` on average), then each block's height hill-climbed
        by ``step``."""
        inv = 1.0 / np.maximum(self.rho - self.point_offsets(), 1e-3)
        slope = self.z * inv
        reach = float(np.abs(grid).max()) + 4 * step
        low = float((slope - reach * inv).min())
        bins = int((float((slope + reach * inv).max()) - low) / _SHARP_BIN) + 2

        def scores(heights: np.ndarray | float) -> np.ndarray:
            return self._band_scores(slope - heights * inv, low, bins)

        table = np.stack([scores(h) for h in grid], axis=1)
        total = table.sum(axis=0)
        single = _argmax_near(total, grid, 0.0)
        best_score, best = total[single], (self.num_bands, single, single)
        cumulative = np.cumsum(table, axis=0)
        for split in range(_MIN_SPLIT_BANDS, self.num_bands - _MIN_SPLIT_BANDS + 1):
            below = cumulative[split - 1]
            above = cumulative[-1] - below
            lo, hi = _argmax_near(below, grid, 0.0), _argmax_near(above, grid, 0.0)
            if lo < hi and below[lo] + above[hi] > best_score:
                best_score, best = below[lo] + above[hi], (split, lo, hi)
        # A rejected split still names heights worth a look in the next, sharper round.
        self.candidates = {float(grid[i]) for i in best[1:]}
        if (best_score - total[single]) / self.num_bands < min_gain:
            best = (self.num_bands, single, single)
        self.split = best[0]
        self.heights = [float(grid[best[1]]), float(grid[best[2]])]
        lower = self.band < self.split
        blocks = [(0, slice(0, self.split))]
        if self.split < self.num_bands:
            blocks.append((1, slice(self.split, None)))
        for block, bands in blocks:

            def block_score(h: float, block: int = block, bands: slice = bands) -> float:
                trial = list(self.heights)
                trial[block] = h
                if len(blocks) == 1:
                    trial = [h, h]
                return float(scores(np.where(lower, trial[0], trial[1]))[bands].sum())

            current = self.heights[block]
            current_score = block_score(current)
            for _ in range(4):
                tries = [(block_score(current + d), current + d) for d in (-step, step)]
                score, h = max(tries)
                if score <= current_score:
                    break
                current, current_score = h, score
            self.heights[block] = float(current)
        if self.split == self.num_bands:
            self.heights[1] = self.heights[0]

    def local_grid(self, half: float, step: float) -> np.ndarray:
        """Heights within ``half`` of the current and candidate ones (and 0), for a finer round."""
        centres = set(self.heights) | self.candidates
        near = [h + d for h in centres for d in np.arange(-half, half + step / 2, step)]
        return np.unique(np.round(np.r_[near, 0.0], 6))

    def fit_offsets(self, span: float, steps: int) -> None:
        """One coordinate-descent sweep over sectors, each sector's offset making the whole
        histogram sharpest given the others (sharp per sector is not enough: a ground ring at
        one range is sharp for any offset, just in the wrong place), then smoothed."""
        height_free = self.z - self.point_heights()
        offsets = self.point_offsets()
        tangents = height_free / np.maximum(self.rho - offsets, 1e-3)
        margin = 0.05
        low = float(tangents.min()) - margin
        bins = int((float(tangents.max()) + margin - low) / _SHARP_BIN) + 1
        top = bins - 1
        idx = np.minimum(np.maximum(((tangents - low) / _SHARP_BIN).astype(np.int64), 0), top)
        hist = np.bincount(idx, minlength=bins)
        grid = np.linspace(-span, span, steps)
        rows = np.arange(steps)[:, None] * bins
        for s, (members, weight) in enumerate(self.members):
            if members.size == 0:
                continue
            rest = hist - np.bincount(idx[members], minlength=bins)
            base = offsets[members] - weight * self.offsets[s]
            candidates = self.offsets[s] + grid
            denom = self.rho[members] - base - weight * candidates[:, None]
            trial = height_free[members] / np.maximum(denom, 1e-3)
            trial_idx = np.minimum(
                np.maximum(((trial - low) / _SHARP_BIN).astype(np.int64), 0), top
            )
            keys = rows + trial_idx
            own = np.bincount(keys.ravel())
            # sum((rest + c)^2) - sum(rest^2) = sum over the members of 2 rest[bin] + c[bin]
            scores = (2 * rest[trial_idx] + own[keys]).sum(axis=1)
            k = _argmax_near(scores, candidates, self.offsets[s])
            self.offsets[s] = candidates[k]
            offsets[members] = base + weight * candidates[k]
            idx[members] = trial_idx[k]
            hist = rest + np.bincount(trial_idx[k], minlength=bins)
        self.offsets = _smooth_offsets(self.offsets)

    def fit_boundary(self) -> float:
        """Inclination (upper-block view) that best separates the blocks' points.

        Around the split band, the points in upper-view order are cut into a lower part
        (binned with the lower block's height) and an upper part; the cut with the sharpest pair
        of histograms wins (within a tolerance, see below).
        """
        rho = np.maximum(self.rho - self.point_offsets(), 1e-3)
        upper_t = (self.z - self.heights[1]) / rho
        lower_t = (self.z - self.heights[0]) / rho
        upper_view = np.arctan(upper_t)
        near = (self.band >= self.split - 2) & (self.band <= self.split + 1)
        start, stop = np.quantile(upper_view[near], [0.02, 0.98])
        fine = float(np.tan(0.01 * _DEG))
        low = float(min(upper_t.min(), lower_t.min()))
        bins = int((float(max(upper_t.max(), lower_t.max())) - low) / fine) + 1
        upper_bin = ((upper_t - low) / fine).astype(np.int64)
        lower_bin = ((lower_t - low) / fine).astype(np.int64)
        moving = np.flatnonzero((upper_view >= start) & (upper_view <= stop))
        moving = moving[np.argsort(upper_view[moving], kind="stable")]
        fixed_down = np.bincount(lower_bin[upper_view < start], minlength=bins)
        fixed_up = np.bincount(upper_bin[upper_view > stop], minlength=bins)
        down, up = lower_bin[moving], upper_bin[moving]
        # Sum of squared counts of a set grown point by point = sum of (2 * earlier points in
        # the same bin + 1); plus twice the fixed points already in that bin.
        down_gain = 2 * (_earlier_in_same_bin(down) + fixed_down[down]) + 1
        up_gain = (2 * (_earlier_in_same_bin(up[::-1]) + fixed_up[up[::-1]]) + 1)[::-1]
        # Cut k: the first k moving points go down, the rest up.
        score = np.r_[0, np.cumsum(down_gain)] + np.r_[np.cumsum(up_gain[::-1])[::-1], 0]
        total = score + int(fixed_down @ fixed_down) + int(fixed_up @ fixed_up)
        views = np.r_[start, upper_view[moving], stop]
        # Ground rings are about as sharp in either view, so cuts through a ring score within
        # a hair of the best; blocks meet between beams, so take the widest gap among those.
        near_best = np.flatnonzero(total >= total.max() * (1.0 - _BOUNDARY_TOLERANCE))
        k = int(near_best[np.argmax(views[near_best + 1] - views[near_best])])
        return float(0.5 * (views[k] + views[k + 1]))


def _earlier_in_same_bin(bins: np.ndarray) -> np.ndarray:
    """For each position, how many earlier positions hold the same bin."""
    order = np.argsort(bins, kind="stable")
    sorted_bins = bins[order]
    rank = np.arange(len(bins)) - np.searchsorted(sorted_bins, sorted_bins, side="left")
    out = np.empty(len(bins), dtype=np.int64)
    out[order] = rank
    return out


def estimate_geometry(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, *, sectors: int = 24, max_points: int = 10000
) -> SensorGeometry:
    """Fit :class:`SensorGeometry` to points (float64 columns; ego and near-range junk removed).

    Deterministic: a strided subsample of at most ``max_points`` points, grid searches with ties
    broken towards the identity. Heights and offsets blur each other, so they alternate:
    offsets (kept only if they clearly help), heights on a 2 cm grid, offsets, heights near the
    best so far, finer offsets. With fewer than 2000 points, or no inclination band holding 50
    of them, there is too little to fit and the identity geometry is returned.
    """
    if sectors < 1:
        raise BeamError(f"sectors must be >= 1, got {sectors}")
    if len(x) < _MIN_GEOMETRY_POINTS:
        return SensorGeometry()
    step = max(1, len(x) // max_points)
    sample = _FitSample(x[::step], y[::step], z[::step], sectors)
    if sample.num_bands < 2:  # no inclination band dense enough to sharpen: not a spinning LiDAR
        return SensorGeometry()
    # Offsets first, but only if they clearly help: fitted while the heights are still wrong
    # (0 instead of KITTI's 0.12 / 0.2 m) they soak up height error and mislead what follows
    # (gain <= 0.1 on KITTI 0005 frames; >= 0.33 on the motion-compensated nuScenes frame).
    start = sample.offsets.copy()
    before = sample.objective()
    sample.fit_offsets(0.5, 11)
    if sample.objective() - before < _MIN_OFFSET_GAIN:
        sample.offsets = start
    sample.fit_heights(_HEIGHT_GRID, 0.005)
    sample.fit_offsets(0.5, 11)
    sample.fit_heights(sample.local_grid(0.04, 0.01), 0.0025)
    sample.fit_offsets(0.1, 9)
    if sample.split == sample.num_bands:
        return SensorGeometry((sample.heights[0],), None, sample.offsets.copy())
    boundary = sample.fit_boundary()
    return SensorGeometry(tuple(sample.heights), boundary, sample.offsets.copy())
