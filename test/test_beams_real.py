"""Beam clustering against real scans: nuScenes (true ring column) and KITTI 0005 (HDL-64E)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dadt_ros.beams import (
    assign_beams,
    fit_beam_model,
    kitti_scan_rows,
    pseudo_low_beam,
    ring_agreement,
)
from dadt_ros.data.pointfiles import read_kitti_bin, read_nuscenes_bin

KITTI_FRAMES = ("000000", "000060", "000120")


@pytest.fixture(scope="module")
def nuscenes(nuscenes_frame: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points, ring = read_nuscenes_bin(nuscenes_frame)
    far = np.linalg.norm(points[:, :3], axis=1) >= 2.5
    return points, ring, far


def test_nuscenes_near_points_carry_no_beam(nuscenes) -> None:
    """Why clustering ignores points within 2.5 m: a quarter of the frame, on every ring."""
    _points, ring, far = nuscenes
    assert 0.2 < 1 - far.mean() < 0.3
    assert len(np.unique(ring[~far])) == 32


@pytest.mark.parametrize("num_beams", [None, 32])
def test_nuscenes_clustering_recovers_the_rings(nuscenes, num_beams: int | None) -> None:
    points, ring, far = nuscenes
    assignment = assign_beams(points, num_beams)  # the ring column is not used
    assert assignment.num_beams == 32
    agreement = ring_agreement(assignment.labels, ring, far)
    assert agreement >= 0.95, f"{agreement:.3f} of points >= 2.5 m on their ring"


def test_nuscenes_ring_ids_go_up_with_inclination(nuscenes) -> None:
    points, ring, _ = nuscenes
    assignment = assign_beams(points, ring=ring)
    np.testing.assert_array_equal(assignment.rings, np.arange(32))  # nuScenes ring 0 = lowest


def test_nuscenes_plbg_32_to_16(nuscenes) -> None:
    points, ring, _ = nuscenes
    clustered = pseudo_low_beam(points, 16)
    from_rings = pseudo_low_beam(points, 16, ring=ring)
    far = np.linalg.norm(points[:, :3], axis=1) >= 2.5
    assert np.mean(clustered.mask[far] == from_rings.mask[far]) >= 0.95


@pytest.fixture(scope="module")
def kitti_frames(kitti_0005: Path) -> list[np.ndarray]:
    velodyne = kitti_0005 / "training" / "velodyne"
    return [read_kitti_bin(velodyne / f"{frame}.bin") for frame in KITTI_FRAMES]


def test_kitti_finds_64_beams_on_their_rings(kitti_frames: list[np.ndarray]) -> None:
    for points in kitti_frames:
        rows = kitti_scan_rows(points)
        valid = (rows >= 0) & (rows < 64)
        assert valid.mean() > 0.99
        model = fit_beam_model(points)
        assert abs(model.num_beams - 64) <= 2
        agreement = ring_agreement(model.assign(points), rows, valid)
        assert agreement >= 0.98, f"{agreement:.3f} of points on their laser row"
        assert model.geometry.num_blocks == 2  # the HDL-64E's two laser blocks


def test_kitti_paper_inclination_is_worse(kitti_frames: list[np.ndarray]) -> None:
    """Eq. 1 as is (K-means with 64 clusters, no geometry): most but far from all points."""
    points = kitti_frames[0]
    rows = kitti_scan_rows(points)
    valid = (rows >= 0) & (rows < 64)
    plain = assign_beams(points, 64, geometry="none")
    assert ring_agreement(plain.labels, rows, valid) < 0.9


def test_kitti_plbg_keeps_about_half_and_a_quarter(kitti_frames: list[np.ndarray]) -> None:
    for points in kitti_frames:
        assert 0.4 <= pseudo_low_beam(points, 32).mask.mean() <= 0.6
        assert 0.2 <= pseudo_low_beam(points, 16).mask.mean() <= 0.3
        halved = pseudo_low_beam(points, 32, azimuth_stride=2).mask.mean()
        assert 0.2 <= halved <= 0.3
