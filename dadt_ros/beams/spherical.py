"""Input checks and the spherical coordinates of eq. 1 of the DADT paper."""

from __future__ import annotations

import numpy as np


class BeamError(ValueError):
    """Bad input to beam assignment or pseudo low-beam generation."""


def check_points(points: np.ndarray, min_points: int = 1) -> np.ndarray:
    """Return ``points`` as an array of shape ``(N, >=3)`` with finite x, y, z, or raise."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise BeamError(f"points must have shape (N, >=3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise BeamError(f"points must be real numbers, got dtype {arr.dtype}")
    if len(arr) < min_points:
        raise BeamError(f"need at least {min_points} point(s), got {len(arr)}")
    bad = ~np.isfinite(arr[:, :3]).all(axis=1)
    if bad.any():
        raise BeamError(
            f"{int(bad.sum())} of {len(arr)} points have non-finite x, y or z "
            f"(first at row {int(np.flatnonzero(bad)[0])})"
        )
    return arr


def xyz64(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z columns as float64 (float32 loses ~1e-7 rad in the angles, noticeable at 0.01 deg)."""
    x, y, z = (np.asarray(points[:, i], dtype=np.float64) for i in range(3))
    return x, y, z


def spherical(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Range ``r``, inclination ``phi`` and azimuth ``theta`` (radians) of each point (eq. 1).

    ``phi = atan2(z, sqrt(x^2 + y^2))`` lies in ``[-pi/2, pi/2]``. The paper writes the azimuth
    as ``arcsin(y / sqrt(x^2 + y^2))``, which only spans ``[-pi/2, pi/2]`` and gives a point
    in front of the sensor and its mirror image behind it the same angle; a rotating LiDAR
    covers the full circle, so ``theta = atan2(y, x)`` in ``(-pi, pi]`` is used instead.
    """
    x, y, z = xyz64(check_points(points))
    rho = np.hypot(x, y)
    return np.hypot(rho, z), np.arctan2(z, rho), np.arctan2(y, x)


def inclination(points: np.ndarray) -> np.ndarray:
    """Inclination ``phi = atan2(z, sqrt(x^2 + y^2))`` in radians, as seen from the origin."""
    x, y, z = xyz64(check_points(points))
    return np.arctan2(z, np.hypot(x, y))


def azimuth(points: np.ndarray) -> np.ndarray:
    """Azimuth ``theta = atan2(y, x)`` in ``(-pi, pi]`` radians (see :func:`spherical`)."""
    x, y, _ = xyz64(check_points(points))
    return np.arctan2(y, x)
