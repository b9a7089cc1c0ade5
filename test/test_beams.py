"""Beam assignment and PLBG on synthetic rotating-LiDAR scans with a known elevation table."""

from __future__ import annotations

import numpy as np
import pytest

from dadt_ros.beams import (
    BeamError,
    SensorGeometry,
    assign_beams,
    azimuth,
    fit_beam_model,
    inclination,
    kitti_scan_rows,
    match_beams,
    pseudo_low_beam,
    ring_agreement,
    select_beams,
    spherical,
)

# A 64-beam table shaped like the KITTI HDL-64E as measured on KITTI 0005: an upper block of 32
# lasers about 1/3 deg apart and a lower block of 32 about 1/2 deg apart, with the apex of each
# block's beam cones 0.20 m / 0.12 m above the cloud origin.
UPPER = np.linspace(2.0, -8.3, 32)
LOWER = np.linspace(-8.8, -24.8, 32)
HDL64_ELEVATIONS = np.r_[UPPER, LOWER]
HDL64_HEIGHTS = np.r_[np.full(32, 0.20), np.full(32, 0.12)]
SENSOR_HEIGHT = 1.73


def synthetic_scan(
    elevations_deg: np.ndarray,
    *,
    heights: np.ndarray | None = None,
    columns: int = 1000,
    origin_xy: tuple[float, float] = (0.0, 0.0),
    near_fraction: float = 0.3,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """A rotating LiDAR's scan: ``(N, 4)`` float32 points and each point's laser (ring) index.

    Laser ``k`` fires ``columns`` times around the circle from the apex
    ``(origin_xy, heights[k])``. Downward beams hit flat ground 1.73 m below the origin or, with
    probability ``near_fraction``, something nearer (so ranges vary within a beam); upward
    beams hit walls 5-60 m away. Ring index 0 is the first row of the table.
    """
    rng = np.random.default_rng(seed)
    elevations = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    heights = (
        np.zeros(len(elevations)) if heights is None else np.asarray(heights, dtype=np.float64)
    )
    ring = np.repeat(np.arange(len(elevations)), columns)
    el = elevations[ring]
    az = np.tile(np.linspace(-np.pi, np.pi, columns, endpoint=False), len(elevations))
    az = az + rng.uniform(0.0, 2 * np.pi / columns, az.shape)
    apex_z = heights[ring]
    ground = (apex_z + SENSOR_HEIGHT) / np.maximum(-np.sin(el), 1e-9)
    distance = np.where(el < -0.01, np.minimum(ground, 90.0), rng.uniform(5.0, 60.0, el.shape))
    near = rng.random(el.shape) < near_fraction
    distance = np.where(near, rng.uniform(3.0, 1.0 + distance), distance)
    distance = distance + rng.normal(0.0, 0.01, el.shape)
    x = origin_xy[0] + distance * np.cos(el) * np.cos(az)
    y = origin_xy[1] + distance * np.cos(el) * np.sin(az)
    z = apex_z + distance * np.sin(el)
    intensity = rng.random(el.shape)
    return np.stack([x, y, z, intensity], axis=1).astype(np.float32), ring


@pytest.fixture(scope="module")
def hdl64() -> tuple[np.ndarray, np.ndarray]:
    return synthetic_scan(HDL64_ELEVATIONS, heights=HDL64_HEIGHTS, columns=900)


def test_spherical_of_known_points() -> None:
    points = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [-1.0, 0.0, 0.0], [3.0, -4.0, -5.0]])
    r, phi, theta = spherical(points)
    np.testing.assert_allclose(r, [1.0, np.sqrt(2.0), 1.0, np.sqrt(50.0)])
    np.testing.assert_allclose(phi, [0.0, np.pi / 4, 0.0, -np.pi / 4])
    # Behind the sensor is pi, not 0 as the paper's arcsin(y / rho) would say.
    np.testing.assert_allclose(theta, [0.0, np.pi / 2, np.pi, np.arctan2(-4.0, 3.0)])
    np.testing.assert_allclose(inclination(points), phi)
    np.testing.assert_allclose(azimuth(points), theta)


@pytest.mark.parametrize(
    "points, message",
    [
        (np.zeros((5, 2)), "shape"),
        (np.zeros(6), "shape"),
        (np.array([["a", "b", "c"]]), "real numbers"),
        (np.array([[1.0, np.nan, 0.0], [1.0, 2.0, 3.0]]), "non-finite"),
        (np.array([[1.0, 0.0, np.inf]]), "non-finite"),
        (np.zeros((0, 3)), "at least"),
    ],
)
def test_bad_points_are_refused(points: np.ndarray, message: str) -> None:
    with pytest.raises(BeamError, match=message):
        inclination(points)
    with pytest.raises(BeamError, match=message):
        pseudo_low_beam(points, 1)


def test_bad_arguments_are_refused(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    with pytest.raises(BeamError, match="num_beams must be >= 1"):
        assign_beams(points, num_beams=0)
    with pytest.raises(BeamError, match="num_beams must be an integer"):
        assign_beams(points, num_beams=True)
    with pytest.raises(BeamError, match="num_beams must be an integer"):
        assign_beams(points, num_beams=3.5)
    with pytest.raises(BeamError, match="method"):
        assign_beams(points, method="dbscan")
    with pytest.raises(BeamError, match="geometry"):
        assign_beams(points, geometry="guess")
    with pytest.raises(BeamError, match="min_range"):
        assign_beams(points, min_range=-1.0)
    with pytest.raises(BeamError, match="ring must have shape"):
        assign_beams(points, ring=ring[:-1])
    with pytest.raises(BeamError, match="whole numbers"):
        assign_beams(points, ring=ring + 0.5)
    with pytest.raises(BeamError, match="holds 64 rings"):
        assign_beams(points, num_beams=32, ring=ring)
    with pytest.raises(BeamError, match="cannot keep 65 beams: only 64 found"):
        pseudo_low_beam(points, 65, ring=ring)
    with pytest.raises(BeamError, match="target_beams must be >= 1"):
        pseudo_low_beam(points, 0, ring=ring)
    with pytest.raises(BeamError, match="azimuth_stride must be >= 1"):
        pseudo_low_beam(points, 32, ring=ring, azimuth_stride=0)


def test_too_few_far_points_is_an_error() -> None:
    points = np.random.default_rng(0).uniform(-1.0, 1.0, (500, 3))
    with pytest.raises(BeamError, match=r"only 0 points at >= 2.5 m"):
        fit_beam_model(points)


def test_geometry_checks_its_fields() -> None:
    with pytest.raises(BeamError, match="one or two"):
        SensorGeometry(heights=(0.0, 0.1, 0.2), boundary=0.0)
    with pytest.raises(BeamError, match="boundary is needed"):
        SensorGeometry(heights=(0.1, 0.2))
    with pytest.raises(BeamError, match="below the upper"):
        SensorGeometry(heights=(0.2, 0.1), boundary=0.0)
    with pytest.raises(BeamError, match="offsets"):
        SensorGeometry(offsets=np.array([np.nan]))


def test_select_beams() -> None:
    np.testing.assert_array_equal(select_beams(64, 32), np.arange(0, 64, 2))
    np.testing.assert_array_equal(select_beams(64, 16), np.arange(1, 64, 4))
    np.testing.assert_array_equal(select_beams(64, 64), np.arange(64))
    forty = select_beams(64, 40)
    assert len(forty) == 40 and forty[0] == 0 and forty[-1] == 63
    assert set(np.diff(forty)) <= {1, 2}
    np.testing.assert_array_equal(select_beams(32, 1), [15])
    with pytest.raises(BeamError, match="only 16 found"):
        select_beams(16, 32)


def test_clustering_finds_the_hdl64_beams(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    assignment = assign_beams(points)
    assert assignment.num_beams == 64
    assert ring_agreement(assignment.labels, ring) > 0.995
    lower, upper = assignment.model.geometry.heights
    assert lower == pytest.approx(0.12, abs=0.02) and upper == pytest.approx(0.20, abs=0.02)
    # Beam 0 is the lowest: ring 63 of the table (-24.8 deg).
    assert np.bincount(ring[assignment.labels == 0]).argmax() == 63
    np.testing.assert_allclose(np.degrees(assignment.centers), np.sort(HDL64_ELEVATIONS), atol=0.05)


def test_plain_inclination_mixes_the_blocks_beams(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    """Without the apex correction (the paper's eq. 1 as is), near points land on other beams."""
    points, ring = hdl64
    plain = assign_beams(points, 64, method="kmeans", geometry="none")
    corrected = assign_beams(points, 64, method="kmeans")
    assert ring_agreement(plain.labels, ring) < ring_agreement(corrected.labels, ring) - 0.1


def test_methods_agree_and_are_deterministic(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, _ = hdl64
    first = assign_beams(points, 64)
    again = assign_beams(points, 64)
    kmeans = assign_beams(points, 64, method="kmeans")
    np.testing.assert_array_equal(first.labels, again.labels)
    np.testing.assert_array_equal(first.centers, again.centers)
    assert np.mean(first.labels == kmeans.labels) > 0.999


def test_moving_origin_is_corrected() -> None:
    """A 32-beam scan measured 0.2 m off the cloud origin (as after motion compensation)."""
    elevations = np.linspace(10.67, -30.67, 32)
    points, ring = synthetic_scan(elevations, columns=1000, origin_xy=(0.1, -0.2), seed=1)
    assignment = assign_beams(points)
    assert assignment.num_beams == 32
    assert ring_agreement(assignment.labels, ring) > 0.995
    offsets = assignment.model.geometry.offsets
    # The radial offset of the sector at azimuth a is about 0.1 cos a - 0.2 sin a.
    centres = -np.pi + (np.arange(len(offsets)) + 0.5) * 2 * np.pi / len(offsets)
    np.testing.assert_allclose(offsets, 0.1 * np.cos(centres) - 0.2 * np.sin(centres), atol=0.06)


@pytest.mark.parametrize(
    "lower, upper, origin",
    [(0.07, 0.15, (0.1, 0.1)), (0.02, 0.11, (-0.2, 0.05)), (0.13, 0.21, (0.0, 0.0))],
)
def test_two_blocks_off_the_search_grid_and_moving(
    lower: float, upper: float, origin: tuple[float, float]
) -> None:
    heights = np.r_[np.full(32, upper), np.full(32, lower)]
    # Near returns are what reveal an apex height; with half of them (KITTI's lower block sees
    # cars and kerbs at all ranges) the second block is found, with 30 % it can be missed.
    points, ring = synthetic_scan(
        HDL64_ELEVATIONS, heights=heights, origin_xy=origin, near_fraction=0.5, seed=6
    )
    assignment = assign_beams(points)
    assert assignment.num_beams == 64
    assert ring_agreement(assignment.labels, ring) > 0.99
    np.testing.assert_allclose(assignment.model.geometry.heights, (lower, upper), atol=0.01)


def test_given_count_differs_from_estimate(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, _ = hdl64
    assert assign_beams(points, 60).num_beams == 60
    assert assign_beams(points, 70).num_beams == 70


def test_ring_is_used_instead_of_clustering(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    ids = 100 + ring[::-1].copy()  # arbitrary ring ids, unrelated to height order
    assignment = assign_beams(points, ring=ids)
    assert assignment.model is None and assignment.num_beams == 64
    assert np.all(np.diff(assignment.centers) > 0)
    np.testing.assert_array_equal(assignment.rings[assignment.labels], ids)


def test_plbg_keeps_whole_beams(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    result = pseudo_low_beam(points, 32, ring=ring)
    assert (result.beams_found, result.beams_kept) == (64, 32)
    np.testing.assert_array_equal(result.points, points[result.mask])
    kept_rings = set(result.assignment.rings[result.kept_beams])
    np.testing.assert_array_equal(result.mask, np.isin(ring, list(kept_rings)))
    assert result.mask.mean() == pytest.approx(0.5)


def test_plbg_clustered_matches_plbg_from_rings(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    clustered = pseudo_low_beam(points, 16)
    from_rings = pseudo_low_beam(points, 16, ring=ring)
    assert np.mean(clustered.mask == from_rings.mask) > 0.995
    forty = pseudo_low_beam(points, 40)
    assert forty.beams_kept == 40 and 0.55 < forty.mask.mean() < 0.7


def test_plbg_azimuth_stride(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    every = pseudo_low_beam(points, 32, ring=ring)
    half = pseudo_low_beam(points, 32, ring=ring, azimuth_stride=2)
    assert not np.any(half.mask & ~every.mask)
    per_beam_all = np.bincount(ring[every.mask], minlength=64)
    per_beam_half = np.bincount(ring[half.mask], minlength=64)
    np.testing.assert_array_equal(per_beam_half, (per_beam_all + 1) // 2)
    # Kept points alternate around the circle, so their azimuth gaps double.
    beam = ring == ring[half.mask][0]
    kept_az = np.sort(azimuth(points[half.mask & beam]))
    all_az = np.sort(azimuth(points[beam]))
    assert np.median(np.diff(kept_az)) == pytest.approx(2 * np.median(np.diff(all_az)), rel=0.1)


def test_plbg_reuses_a_model(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, _ = hdl64
    model = fit_beam_model(points)
    other, _ = synthetic_scan(HDL64_ELEVATIONS, heights=HDL64_HEIGHTS, columns=700, seed=5)
    reused = pseudo_low_beam(other, 32, model=model)
    fresh = pseudo_low_beam(other, 32)
    assert np.mean(reused.mask == fresh.mask) > 0.995
    with pytest.raises(BeamError, match="model has 64 beams"):
        assign_beams(other, 32, model=model)


def test_ring_agreement() -> None:
    ring = np.array([0, 0, 1, 1, 2, 2])
    assert ring_agreement(np.array([5, 5, 3, 3, 9, 9]), ring) == 1.0
    assert ring_agreement(np.array([5, 5, 3, 5, 9, 9]), ring) == pytest.approx(5 / 6)
    mask = np.array([True, True, True, False, True, True])
    assert ring_agreement(np.array([5, 5, 3, 5, 9, 9]), ring, mask) == 1.0
    with pytest.raises(BeamError, match="differ in length"):
        ring_agreement(np.zeros(3), np.zeros(4))


def test_kitti_scan_rows_follow_the_point_order() -> None:
    # Two lasers, each from azimuth 0 counter-clockwise round to just below 0.
    az = np.r_[np.linspace(0.01, 6.2, 50), np.linspace(0.01, 6.2, 50)]
    az = np.where(az > np.pi, az - 2 * np.pi, az)
    points = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)
    np.testing.assert_array_equal(kitti_scan_rows(points), np.repeat([0, 1], 50))


PANDAR40_LIKE = np.r_[
    -25.0, -19.0, np.arange(-14.0, -6.0, 1.0), np.linspace(-6.0, 2.0, 25), 3, 5, 8, 11, 15
]


def test_match_beams_keeps_the_nearest_beam_of_each_source_elevation() -> None:
    centers = np.radians(HDL64_ELEVATIONS[::-1])  # ascending, as assignments give them
    kept = match_beams(centers, PANDAR40_LIKE)
    assert np.all(np.diff(kept) > 0) and len(kept) <= len(PANDAR40_LIKE)
    for elevation in PANDAR40_LIKE:
        assert np.argmin(np.abs(np.degrees(centers) - elevation)) in kept
    # The dense horizon band of the source keeps (nearly) every beam of the upper block there,
    # which an even 64 -> 40 pick does not.
    band = np.flatnonzero((np.degrees(centers) > -6.0) & (np.degrees(centers) < 2.0))
    assert np.isin(band, kept).mean() > 0.9
    assert np.isin(band, select_beams(64, 40)).mean() < 0.7
    # Source beams above the scan's field all map to its top beam, kept once.
    assert kept[-1] == 63 and np.sum(kept == 63) == 1
    with pytest.raises(BeamError, match="source elevations"):
        match_beams(centers, [])
    with pytest.raises(BeamError, match="source elevations"):
        match_beams(centers, [0.0, np.nan])


def test_plbg_matched_to_source_elevations(hdl64: tuple[np.ndarray, np.ndarray]) -> None:
    points, ring = hdl64
    result = pseudo_low_beam(points, ring=ring, source_elevations_deg=PANDAR40_LIKE)
    kept_rings = result.assignment.rings[result.kept_beams]
    np.testing.assert_array_equal(result.mask, np.isin(ring, kept_rings))
    assert result.beams_kept == len(match_beams(result.assignment.centers, PANDAR40_LIKE))
    # Clustering corrects for the lasers' mounting offsets, so it matches the true elevations
    # (ring medians of eq. 1 are biased by those offsets and may pick neighbouring beams).
    clustered = pseudo_low_beam(points, source_elevations_deg=PANDAR40_LIKE)
    true_match = match_beams(np.radians(np.sort(HDL64_ELEVATIONS)), PANDAR40_LIKE)
    np.testing.assert_array_equal(clustered.kept_beams, true_match)
    with pytest.raises(BeamError, match="either target_beams or source_elevations_deg"):
        pseudo_low_beam(points, 40, ring=ring, source_elevations_deg=PANDAR40_LIKE)
    with pytest.raises(BeamError, match="either target_beams or source_elevations_deg"):
        pseudo_low_beam(points, ring=ring)
