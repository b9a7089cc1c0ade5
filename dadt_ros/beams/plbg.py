"""Pseudo Low-Beam Generation (PLBG): keep a subset of a scan's beams.

Two selections: evenly spaced in inclination order (the paper's rule) or matched to the source
sensor's elevation table (keep, for each source beam, the target beam nearest in elevation).
The second matters when the source's beams are not evenly spaced: a Pandar40 has 0.33 deg
spacing around the horizon and 1-6 deg elsewhere, so an even 64 -> 40 pick of an HDL-64E leaves
the horizon band, where the cars are, at 60 % of the source's density.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dadt_ros.beams.geometry import SensorGeometry
from dadt_ros.beams.model import (
    DEFAULT_MIN_RANGE,
    BeamAssignment,
    BeamModel,
    assign_xyz,
    check_count,
)
from dadt_ros.beams.spherical import BeamError, check_points, xyz64


@dataclass(frozen=True, eq=False)
class PLBGResult:
    """Kept ``points`` (rows of the input, all columns), their boolean ``mask`` over the input,
    the number of beams found and kept, which beams were kept (``kept_beams``, indices in
    inclination order, 0 = lowest) and the full :class:`BeamAssignment`."""

    points: np.ndarray
    mask: np.ndarray
    beams_found: int
    beams_kept: int
    kept_beams: np.ndarray
    assignment: BeamAssignment


def select_beams(num_found: int, target: int) -> np.ndarray:
    """Indices of ``target`` of ``num_found`` beams, evenly spaced in inclination order.

    When ``target`` divides ``num_found`` every ``num_found // target``-th beam is kept, starting
    at the middle of the first group (64 -> 32 keeps 0, 2, ..., 62; 64 -> 16 keeps 1, 5, ..., 61).
    Otherwise ``round(linspace(0, num_found - 1, target))``: both outermost beams, gaps differing
    by at most one beam (64 -> 40).
    """
    num_found = check_count(num_found, "number of beams found")
    target = check_count(target, "target beams")
    if target > num_found:
        raise BeamError(f"cannot keep {target} beams: only {num_found} found")
    if num_found % target == 0:
        stride = num_found // target
        return np.arange(target, dtype=np.int64) * stride + (stride - 1) // 2
    return np.rint(np.linspace(0, num_found - 1, target)).astype(np.int64)


def match_beams(centers_rad: np.ndarray, source_elevations_deg: Sequence[float]) -> np.ndarray:
    """Indices (ascending, unique) of the beams whose inclinations ``centers_rad`` are nearest to
    some elevation of ``source_elevations_deg``. Source beams outside the scan's vertical field
    map to its outermost beam, so at most ``len(source_elevations_deg)`` beams are kept."""
    centers = np.asarray(centers_rad, dtype=np.float64)
    source = np.radians(np.asarray(source_elevations_deg, dtype=np.float64))
    if centers.ndim != 1 or len(centers) == 0:
        raise BeamError("need at least one beam inclination to match")
    if source.ndim != 1 or len(source) == 0 or not np.all(np.isfinite(source)):
        raise BeamError("source elevations must be a non-empty list of finite degrees")
    nearest = np.argmin(np.abs(centers[None, :] - source[:, None]), axis=1)
    return np.unique(nearest).astype(np.int64)


def _every_nth_in_azimuth(
    azimuth: np.ndarray, labels: np.ndarray, mask: np.ndarray, stride: int
) -> None:
    """Within each kept beam, keep every ``stride``-th point in azimuth order (in place)."""
    kept = np.flatnonzero(mask)
    order = np.lexsort((azimuth[kept], labels[kept]))
    beam = labels[kept][order]
    rank = np.arange(len(order)) - np.searchsorted(beam, beam, side="left")
    mask[kept[order[rank % stride != 0]]] = False


def pseudo_low_beam(
    points: np.ndarray,
    target_beams: int | None = None,
    *,
    source_elevations_deg: Sequence[float] | None = None,
    num_beams: int | None = None,
    ring: np.ndarray | None = None,
    azimuth_stride: int = 1,
    method: str = "histogram",
    geometry: str | SensorGeometry = "auto",
    min_range: float = DEFAULT_MIN_RANGE,
    model: BeamModel | None = None,
) -> PLBGResult:
    """Pseudo low-beam copy of ``points`` with ``target_beams`` of its beams, or with the beams
    nearest the source sensor's ``source_elevations_deg`` (give exactly one of the two).

    Beams come from :func:`~dadt_ros.beams.model.assign_beams` (``num_beams``, ``ring``,
    ``method``, ``geometry``, ``min_range``, ``model`` as there); :func:`select_beams` (or
    :func:`match_beams`) picks the kept ones. ``azimuth_stride`` > 1 also keeps only every n-th point of each kept beam in
    azimuth order, lowering the horizontal resolution. Deterministic.
    """
    pts = check_points(points)
    if (target_beams is None) == (source_elevations_deg is None):
        raise BeamError("give either target_beams or source_elevations_deg")
    azimuth_stride = check_count(azimuth_stride, "azimuth_stride")
    x, y, z = xyz64(pts)
    assignment = assign_xyz(x, y, z, num_beams, ring, method, geometry, min_range, model)
    if source_elevations_deg is not None:
        kept_beams = match_beams(assignment.centers, source_elevations_deg)
    else:
        kept_beams = select_beams(assignment.num_beams, check_count(target_beams, "target_beams"))
    keep = np.zeros(assignment.num_beams, dtype=bool)
    keep[kept_beams] = True
    mask = keep[assignment.labels]
    if azimuth_stride > 1:
        _every_nth_in_azimuth(np.arctan2(y, x), assignment.labels, mask, azimuth_stride)
    return PLBGResult(
        pts[mask], mask, assignment.num_beams, len(kept_beams), kept_beams, assignment
    )
