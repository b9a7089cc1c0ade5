"""``dadt beams`` and ``dadt plbg`` on a synthetic 64-beam scan and on the real files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dadt_ros.cli import main
from dadt_ros.data.pointfiles import read_kitti_bin, write_kitti_bin


def fake_64_beam_scan(columns: int = 600, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A spinning 64-laser sensor 1.73 m above flat ground, lasers +2 .. -24.8 deg apart by
    0.33 deg (upper 32) and 0.5 deg (lower 32); some returns from nearer objects."""
    rng = np.random.default_rng(seed)
    elevation = np.radians(np.r_[np.linspace(2.0, -8.3, 32), np.linspace(-8.8, -24.8, 32)])
    ring = np.repeat(np.arange(64), columns)
    el = elevation[ring]
    az = np.tile(np.linspace(-np.pi, np.pi, columns, endpoint=False), 64)
    far = np.where(el < -0.01, 1.73 / np.maximum(-np.sin(el), 1e-9), rng.uniform(5, 60, el.shape))
    distance = np.where(rng.random(el.shape) < 0.3, rng.uniform(3.0, 1.0 + far), far)
    points = np.stack(
        [
            distance * np.cos(el) * np.cos(az),
            distance * np.cos(el) * np.sin(az),
            distance * np.sin(el),
            rng.random(el.shape),
        ],
        axis=1,
    )
    return points.astype(np.float32), ring


@pytest.fixture
def kitti_file(tmp_path: Path) -> tuple[Path, np.ndarray]:
    points, ring = fake_64_beam_scan()
    path = tmp_path / "scan.bin"
    write_kitti_bin(path, points)
    return path, ring


def run_json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_beams_json(
    kitti_file: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, ring = kitti_file
    out = run_json(capsys, ["beams", str(path), "--json"])
    assert out["points"] == len(ring)
    assert out["beams_found"] == 64
    assert sum(out["beam_counts"]) == len(ring)
    assert "ring_agreement" not in out  # a KITTI file has no rings
    assert out["beam_inclinations_deg"][0] == pytest.approx(-24.8, abs=0.05)


def test_beams_given_count_and_method(
    kitti_file: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = kitti_file
    out = run_json(capsys, ["beams", str(path), "--beams", "64", "--method", "kmeans", "--json"])
    assert out["beams_found"] == 64 and out["method"] == "kmeans"


def test_beams_text(
    kitti_file: tuple[Path, np.ndarray], capsys: pytest.CaptureFixture[str]
) -> None:
    path, ring = kitti_file
    assert main(["beams", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"{len(ring)} points, 64 beams" in text


def test_beams_reports_ring_agreement_for_nuscenes_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    points, ring = fake_64_beam_scan()
    raw = np.column_stack([points[:, :3], points[:, 3] * 255.0, ring]).astype("<f4")
    path = tmp_path / "fake__LIDAR_TOP__1.pcd.bin"
    raw.tofile(path)
    out = run_json(capsys, ["beams", str(path), "--json"])
    assert out["format"] == "nuscenes"
    assert out["ring_agreement"] > 0.99 and out["ring_agreement_all"] > 0.99


def test_plbg_writes_the_kept_points(
    kitti_file: tuple[Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, ring = kitti_file
    target = tmp_path / "out" / "low.bin"
    out = run_json(capsys, ["plbg", str(path), "--beams", "32", "--out", str(target), "--json"])
    assert (out["points"], out["beams_found"], out["beams_kept"]) == (len(ring), 64, 32)
    written = read_kitti_bin(target)
    assert len(written) == out["points_kept"] == len(ring) // 2
    assert out["kept_beams"] == list(range(0, 64, 2))


def test_plbg_azimuth_stride_and_text(
    kitti_file: tuple[Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ring = kitti_file
    target = tmp_path / "low.bin"
    argv = ["plbg", str(path), "--beams", "16", "--out", str(target), "--azimuth-stride", "3"]
    assert main(argv) == 0
    assert "16 of 64 beams" in capsys.readouterr().out
    assert len(read_kitti_bin(target)) == 16 * 200  # 600 points per beam, every third kept


def test_plbg_bad_target_is_one_clear_error(
    kitti_file: tuple[Path, np.ndarray], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = kitti_file
    target = tmp_path / "low.bin"
    assert main(["plbg", str(path), "--beams", "100", "--out", str(target)]) == 1
    assert "cannot keep 100 beams: only 64 found" in capsys.readouterr().err
    assert not target.exists()
    assert (
        main(["plbg", str(path), "--beams", "8", "--out", str(target), "--azimuth-stride", "0"])
        == 1
    )
    assert "azimuth_stride must be >= 1" in capsys.readouterr().err


def test_beams_on_the_real_nuscenes_frame(
    nuscenes_frame: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = run_json(capsys, ["beams", str(nuscenes_frame), "--json"])
    assert out["beams_found"] == 32
    assert out["ring_agreement"] >= 0.95


def test_plbg_on_a_real_kitti_frame(
    kitti_0005: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = kitti_0005 / "training" / "velodyne" / "000042.bin"
    target = tmp_path / "000042.bin"
    out = run_json(capsys, ["plbg", str(source), "--beams", "32", "--out", str(target), "--json"])
    assert out["beams_found"] == 64
    assert 0.4 <= out["points_kept"] / out["points"] <= 0.6
    assert len(read_kitti_bin(target)) == out["points_kept"]


def test_plbg_matched_to_a_source_sensor_on_a_real_kitti_frame(
    kitti_0005: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dadt_ros.sensors import PROFILES

    source = kitti_0005 / "training" / "velodyne" / "000042.bin"
    target = tmp_path / "matched.bin"
    argv = ["plbg", str(source), "--match", "pandar40", "--out", str(target), "--json"]
    out = run_json(capsys, argv)
    assert out["matched_to"] == "pandar40" and out["beams_found"] == 64
    # The Pandar40's 25 horizon beams 1/3 deg apart and 15 sparse ones: fewer than 40 distinct
    # HDL-64E beams are nearest, and the HDL-64E's upper block near the horizon is kept whole.
    assert 28 <= out["beams_kept"] < len(PROFILES["pandar40"].elevations_deg)
    assert {60, 61, 62, 63} <= set(out["kept_beams"])
    assert len(read_kitti_bin(target)) == out["points_kept"]
    with pytest.raises(SystemExit):  # --beams and --match exclude each other
        main(["plbg", str(source), "--beams", "32", "--match", "pandar40", "--out", str(target)])
