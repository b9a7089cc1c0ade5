import numpy as np
import pytest

from dadt_ros.beams import BeamError
from dadt_ros.beams.mounting import estimate_mount_height, ground_height
from dadt_ros.sim import get_profile, simulate


def _street(mount: float, rng: np.random.Generator) -> np.ndarray:
    """A flat road ``mount`` below the sensor, a wall and a car body above it, and noise."""
    r = rng.uniform(2.0, 40.0, 6000)
    a = rng.uniform(-np.pi, np.pi, 6000)
    road = np.column_stack([r * np.cos(a), r * np.sin(a), rng.normal(-mount, 0.02, 6000)])
    wall = np.column_stack(
        [rng.uniform(0, 30, 2000), np.full(2000, 6.0), rng.uniform(-mount, 2, 2000)]
    )
    car = np.column_stack(
        [
            rng.uniform(6, 10, 800),
            rng.uniform(-3, -1.5, 800),
            rng.uniform(-mount + 0.3, -mount + 1.5, 800),
        ]
    )
    return np.vstack([road, wall, car]).astype(np.float32)


def test_ground_of_a_synthetic_street_is_found_under_clutter():
    rng = np.random.default_rng(0)
    for mount in (1.6, 1.9, 2.3):
        assert -ground_height(_street(mount, rng)) == pytest.approx(mount, abs=0.02)


@pytest.mark.parametrize("sensor", ["pandar40", "hdl64", "waymo64"])
def test_simulated_sensors_heights_are_recovered(sensor):
    frames = simulate(sensor, 3, seed=5, frames_per_scene=1)
    # the simulated roads slope and crown a little, and sidewalks sit higher: within 10 cm
    assert estimate_mount_height(f.points for f in frames) == pytest.approx(
        get_profile(sensor).mount_height, abs=0.1
    )


def test_real_kitti_velodyne_sits_173_cm_up(kitti_0005):
    from dadt_ros.data.loading import load_frames

    frames = load_frames(kitti_0005, frame_range=slice(0, 132, 11))
    # KITTI's setup page: the Velodyne HDL-64E is mounted 1.73 m above the ground
    assert estimate_mount_height(f.points for f in frames) == pytest.approx(1.73, abs=0.05)


def test_bad_clouds_are_skipped_or_refused():
    rng = np.random.default_rng(1)
    good = _street(1.7, rng)
    with_nan = good.copy()
    with_nan[::7, 2] = np.nan
    assert -ground_height(with_nan) == pytest.approx(1.7, abs=0.02)
    empty = np.zeros((0, 4), np.float32)
    with pytest.raises(BeamError, match="too few"):
        ground_height(empty)
    with pytest.raises(BeamError, match="shape"):
        ground_height(np.zeros(5))
    assert estimate_mount_height([empty, good, empty]) == pytest.approx(1.7, abs=0.02)
    with pytest.raises(BeamError, match="no cloud"):
        estimate_mount_height([empty])
