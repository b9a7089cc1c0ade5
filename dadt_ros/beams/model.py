"""Beam models (geometry + beam centres): fit once, assign any cloud of the same sensor."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from dadt_ros.beams.clustering import METHODS, BlockClusters
from dadt_ros.beams.geometry import SensorGeometry, estimate_geometry
from dadt_ros.beams.spherical import BeamError, check_points, xyz64

#: Points nearer than this (metres) are not used to fit: on nuScenes a quarter of the frame lies
#: within 1 m (no-return rows placed at the moving origin) or hits the ego vehicle (<= 2.3 m).
DEFAULT_MIN_RANGE = 2.5
_MAX_FIT_POINTS = 20000


def check_count(value: object, name: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum`` (bools and non-integral numbers are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise BeamError(f"{name} must be an integer, got {value!r}")
    if value < minimum:
        raise BeamError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


@dataclass(frozen=True, eq=False)
class BeamModel:
    """Beam centres of one sensor, in the corrected inclination of its :class:`SensorGeometry`.

    ``centers`` (radians) and ``blocks`` (laser block of each beam) are ordered by block, lower
    block first, then by inclination: beam 0 is the lowest beam. ``method`` is the clustering
    method that produced them.
    """

    geometry: SensorGeometry
    centers: np.ndarray
    blocks: np.ndarray
    method: str

    @property
    def num_beams(self) -> int:
        """How many beams the model has."""
        return len(self.centers)

    def assign(self, points: np.ndarray) -> np.ndarray:
        """Beam index (int64, ``0 .. num_beams - 1``) of every point: the nearest centre."""
        x, y, z = xyz64(check_points(points))
        return self.assign_xyz(x, y, z)

    def assign_xyz(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`assign` for float64 coordinate columns already checked."""
        tangent, block = self.geometry.corrected_tangent(x, y, z)
        if self.geometry.num_blocks == 1:
            return self._nearest(np.arange(self.num_beams), tangent)
        labels = np.empty(len(tangent), dtype=np.int64)
        for b in range(self.geometry.num_blocks):
            members = np.flatnonzero(block == b)
            ids = np.flatnonzero(self.blocks == b)
            if ids.size == 0:  # a block without beams: nearest beam of any block
                ids = np.argsort(self.centers, kind="stable")
            labels[members] = self._nearest(ids, tangent[members])
        return labels

    def _nearest(self, ids: np.ndarray, tangent: np.ndarray) -> np.ndarray:
        centres = self.centers[ids]
        return ids[np.searchsorted(np.tan(0.5 * (centres[1:] + centres[:-1])), tangent)]


@dataclass(frozen=True, eq=False)
class BeamAssignment:
    """Beam label of every point, beam 0 lowest; ``centers`` in radians (see below).

    From clustering, ``model`` is the fitted :class:`BeamModel` and ``centers`` its corrected
    beam inclinations. From a ``ring`` array, ``model`` is None, ``rings`` holds the ring id of
    each beam and ``centers`` the median eq. 1 inclination of each ring.
    """

    labels: np.ndarray
    centers: np.ndarray
    model: BeamModel | None = None
    rings: np.ndarray | None = None

    @property
    def num_beams(self) -> int:
        """How many beams the model has."""
        return len(self.centers)

    @property
    def counts(self) -> np.ndarray:
        """Points per beam."""
        return np.bincount(self.labels, minlength=self.num_beams)


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise BeamError(f"method must be one of {METHODS}, got {method!r}")
    return method


def _share_beams(total: int, natural: list[int]) -> list[int]:
    """Split ``total`` beams over blocks in proportion to the counts found (largest remainder)."""
    weights = np.asarray(natural, dtype=np.float64)
    exact = total * weights / weights.sum()
    shares = np.floor(exact).astype(int)
    for i in np.argsort(-(exact - shares), kind="stable")[: total - shares.sum()]:
        shares[i] += 1
    return [int(s) for s in shares]


def fit_beam_model(
    points: np.ndarray,
    num_beams: int | None = None,
    *,
    method: str = "histogram",
    geometry: str | SensorGeometry = "auto",
    min_range: float = DEFAULT_MIN_RANGE,
    max_fit_points: int = _MAX_FIT_POINTS,
) -> BeamModel:
    """Find the beams of a scan.

    ``num_beams`` fixes the count; None estimates it (histogram peaks, see
    :mod:`dadt_ros.beams.clustering`). ``geometry`` is ``"auto"`` (estimate apex heights and
    offsets, :func:`~dadt_ros.beams.geometry.estimate_geometry`), ``"none"`` (plain eq. 1
    inclination, as in the paper) or a :class:`SensorGeometry` to reuse. Only points at least
    ``min_range`` metres away are used to fit, at most ``max_fit_points`` of them (a fixed
    stride, so the result is deterministic).
    """
    x, y, z = xyz64(check_points(points))
    return _fit(x, y, z, num_beams, method, geometry, min_range, max_fit_points)


def _fit(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    num_beams: int | None,
    method: str,
    geometry: str | SensorGeometry,
    min_range: float,
    max_fit_points: int = _MAX_FIT_POINTS,
) -> BeamModel:
    _check_method(method)
    if num_beams is not None:
        num_beams = check_count(num_beams, "num_beams")
    max_fit_points = check_count(max_fit_points, "max_fit_points", 100)
    if not np.isfinite(min_range) or min_range < 0:
        raise BeamError(f"min_range must be a finite distance >= 0, got {min_range}")
    far = np.flatnonzero(x * x + y * y + z * z >= min_range * min_range)
    needed = max(50, 5 * (num_beams or 1))
    if far.size < needed:
        raise BeamError(
            f"only {far.size} points at >= {min_range} m; need at least {needed} to find beams"
        )
    if isinstance(geometry, SensorGeometry):
        geo = geometry
    elif geometry == "auto":
        geo = estimate_geometry(x[far], y[far], z[far])
    elif geometry == "none":
        geo = SensorGeometry()
    else:
        raise BeamError(f"geometry must be 'auto', 'none' or a SensorGeometry, got {geometry!r}")
    sample = far[:: max(1, far.size // max_fit_points)]
    xs, ys = x[sample], y[sample]
    corrected, block = geo.correct(xs, ys, z[sample])
    azimuth = np.arctan2(ys, xs)
    present = [b for b in range(geo.num_blocks) if np.any(block == b)]
    clusters = [BlockClusters(corrected[block == b], azimuth[block == b]) for b in present]
    natural = [len(c.natural) for c in clusters]
    counts = natural if num_beams is None else _share_beams(num_beams, natural)
    centres, blocks = [], []
    for b, cluster, count in zip(present, clusters, counts, strict=True):
        if count:
            centres.append(cluster.fit(count, method))
            blocks.append(np.full(count, b, dtype=np.int8))
    return BeamModel(geo, np.concatenate(centres), np.concatenate(blocks), method)


def _ring_assignment(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, ring: np.ndarray, num_beams: int | None
) -> BeamAssignment:
    values = np.asarray(ring)
    if values.shape != x.shape:
        raise BeamError(f"ring must have shape ({len(x)},), got {values.shape}")
    if not np.issubdtype(values.dtype, np.number) or not np.isfinite(values).all():
        raise BeamError("ring must hold finite numbers")
    if np.any(values != np.round(values)):
        raise BeamError("ring must hold whole numbers (laser indices)")
    ids, inverse = np.unique(values.astype(np.int64), return_inverse=True)
    if num_beams is not None and check_count(num_beams, "num_beams") != len(ids):
        raise BeamError(f"num_beams={num_beams} but the ring array holds {len(ids)} rings")
    phi = np.arctan2(z, np.hypot(x, y))
    order = np.lexsort((phi, inverse))
    starts = np.searchsorted(inverse[order], np.arange(len(ids)))
    sizes = np.bincount(inverse, minlength=len(ids))
    medians = phi[order][starts + sizes // 2]
    by_height = np.argsort(medians, kind="stable")
    rank = np.empty(len(ids), dtype=np.int64)
    rank[by_height] = np.arange(len(ids))
    return BeamAssignment(rank[inverse], medians[by_height], None, ids[by_height])


def assign_beams(
    points: np.ndarray,
    num_beams: int | None = None,
    ring: np.ndarray | None = None,
    method: str = "histogram",
    *,
    geometry: str | SensorGeometry = "auto",
    min_range: float = DEFAULT_MIN_RANGE,
    model: BeamModel | None = None,
) -> BeamAssignment:
    """Label every point with its beam (0 = lowest inclination).

    With ``ring`` (the sensor's own laser index per point) that is used instead of clustering,
    beams ordered by their median inclination. With ``model`` (from :func:`fit_beam_model` on
    another scan of the sensor) points are only assigned. Otherwise a model is fitted to these
    points (see :func:`fit_beam_model` for ``num_beams``, ``method``, ``geometry``,
    ``min_range``). Points nearer than ``min_range`` get the nearest beam too, but their beam is
    unreliable (ego-vehicle returns, no-return rows).
    """
    x, y, z = xyz64(check_points(points))
    return assign_xyz(x, y, z, num_beams, ring, method, geometry, min_range, model)


def assign_xyz(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    num_beams: int | None,
    ring: np.ndarray | None,
    method: str,
    geometry: str | SensorGeometry,
    min_range: float,
    model: BeamModel | None,
) -> BeamAssignment:
    """:func:`assign_beams` for float64 coordinate columns already checked."""
    _check_method(method)
    if ring is not None:
        if model is not None:
            raise BeamError("give either ring or model, not both")
        return _ring_assignment(x, y, z, ring, num_beams)
    if model is None:
        model = _fit(x, y, z, num_beams, method, geometry, min_range)
    elif num_beams is not None and check_count(num_beams, "num_beams") != model.num_beams:
        raise BeamError(f"num_beams={num_beams} but the model has {model.num_beams} beams")
    return BeamAssignment(model.assign_xyz(x, y, z), model.centers, model, None)
