import numpy as np
import pytest

from dadt_ros.sensors import HDL64, PROFILES, SensorError, SensorProfile, get_profile

# name -> (beams, lowest elevation, highest elevation) from the specifications cited in dadt_ros/sensors.py
EXPECTED = {
    "hdl64": (64, -24.33, 2.0),
    "pandar40": (40, -25.0, 15.0),
    "waymo64": (64, -17.61, 2.34),
    "hdl32": (32, -30.67, 10.67),
    "vlp16": (16, -15.0, 15.0),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_beam_count_and_elevation_range(name):
    profile = get_profile(name)
    beams, low, high = EXPECTED[name]
    assert profile.beams == beams
    assert profile.vertical_fov_deg == pytest.approx((low, high), abs=0.01)
    assert np.all(np.diff(profile.elevations_deg) > 0)  # ring 0 is the lowest beam


def test_all_five_profiles_and_their_channels():
    assert set(PROFILES) == set(EXPECTED)
    assert get_profile("pandar40").intensity_scale == 255.0
    assert get_profile("hdl64").intensity_scale == 1.0
    assert get_profile("hdl64").mount_height == pytest.approx(1.73)
    assert get_profile("waymo64").max_range == 75.0


def test_hdl64_has_denser_upper_block():
    spacing = np.diff(HDL64.elevations_deg)
    assert spacing[-31:] == pytest.approx(1 / 3, abs=0.01)  # upper block, +2 .. -8.33
    assert spacing[:31] == pytest.approx(0.5, abs=0.01)  # lower block, -8.83 .. -24.33


def test_pandar40_dense_centre_band():
    elev = np.asarray(get_profile("pandar40").elevations_deg)
    centre = elev[(elev >= -6.01) & (elev <= 2.01)]
    assert len(centre) == 25
    assert np.diff(centre) == pytest.approx(1 / 3, abs=0.01)
    assert np.diff(elev[elev < -6.5]).min() >= 0.99  # 1 deg or coarser below the band


def test_waymo_inclinations_are_not_uniform():
    spacing = np.diff(get_profile("waymo64").elevations_deg)
    assert spacing.max() > 2 * spacing.min()


def test_unknown_sensor_is_a_clear_error():
    with pytest.raises(SensorError, match=r"unknown sensor 'hdl65'.*hdl64"):
        get_profile("hdl65")


def test_profile_rejects_unsorted_elevations():
    with pytest.raises(SensorError, match="ascending"):
        SensorProfile(
            name="bad", description="", source="", elevations_deg=(1.0, 0.0), azimuth_steps=100,
            rotation_hz=10.0, max_range=100.0, reference_range=50.0, reference_reflectivity=0.1,
            range_noise=0.02, dropout=0.0, mount_height=1.7, intensity_scale=1.0,
            intensity_step=0.0, intensity_gain=1.0,
        )  # fmt: skip
