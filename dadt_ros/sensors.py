"""The sensor catalogue: rotating-LiDAR profiles built from published specifications.

It imports nothing of the simulator, so the nodes and commands that only need a sensor's beam
table read it without loading the ray caster (:mod:`dadt_ros.sim` re-exports it for the
simulator's users).

Every profile lists its beam elevations in ascending order, so ``ring`` 0 is the lowest beam (the
order of the true ``ring`` column in the nuScenes frame under ``../shared/data``). Values that no
public source gives are marked *assumed* and were chosen to be plausible, not measured.

Return model shared by all profiles (see :mod:`dadt_ros.sim.raycast`): a surface of reflectivity
``rho`` hit at incidence ``theta`` and range ``r`` returns when
``rho * cos(theta) ** incidence_exponent / r**2 >= reference_reflectivity / reference_range**2``,
i.e. ``reference_range`` is the spec sheet's "range at reflectivity ``reference_reflectivity``".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class SensorError(ValueError):
    """An unknown sensor name, or a profile whose beam table or range limits make no sense."""


@dataclass(frozen=True)
class SensorProfile:
    """One spinning LiDAR: beam table, scan pattern, range model, noise and intensity channel."""

    name: str
    description: str
    source: str
    #: Beam elevations in degrees, ascending (ring 0 = lowest beam).
    elevations_deg: tuple[float, ...]
    #: Firings per revolution per beam (360 / azimuth resolution).
    azimuth_steps: int
    rotation_hz: float
    max_range: float
    reference_range: float
    reference_reflectivity: float
    #: 1-sigma range noise in metres.
    range_noise: float
    #: Probability that a return that should be there is lost anyway.
    dropout: float
    #: Height of the optical centre above the road, metres.
    mount_height: float
    #: Full scale of the intensity channel in the dataset's own files (1 for 0..1, 255 for 0..255).
    intensity_scale: float
    #: Quantum of the normalised intensity (0.01 for KITTI's 0.00..0.99, 1/255 for byte
    #: channels, 0 for continuous).
    intensity_step: float
    #: Normalised intensity = ``intensity_gain * response ** intensity_gamma`` with response
    #: ``rho * cos(theta) ** incidence_exponent``; gamma < 1 compresses like an auto-gain channel.
    intensity_gain: float
    intensity_gamma: float = 1.0
    #: Log-normal sigma of per-return intensity speckle (before the gamma).
    intensity_speckle: float = 0.25
    min_range: float = 1.0
    incidence_exponent: float = 0.3

    def __post_init__(self) -> None:
        elev = np.asarray(self.elevations_deg)
        if elev.ndim != 1 or len(elev) < 2 or np.any(np.diff(elev) <= 0):
            raise SensorError(f"{self.name}: elevations must be strictly ascending")
        if self.azimuth_steps < 8 or self.max_range <= self.min_range:
            raise SensorError(f"{self.name}: bad azimuth steps or range limits")

    @property
    def beams(self) -> int:
        """How many beams the sensor has."""
        return len(self.elevations_deg)

    @property
    def azimuth_resolution_deg(self) -> float:
        """Degrees between two firings of a beam."""
        return 360.0 / self.azimuth_steps

    @property
    def frame_period_ns(self) -> int:
        """One revolution: a frame is one sweep."""
        return int(round(1e9 / self.rotation_hz))

    @property
    def vertical_fov_deg(self) -> tuple[float, float]:
        """The lowest and highest beam elevations, degrees."""
        return float(self.elevations_deg[0]), float(self.elevations_deg[-1])


def _ascending(values: np.ndarray | Sequence[float]) -> tuple[float, ...]:
    return tuple(float(round(v, 3)) for v in np.sort(np.asarray(values, dtype=np.float64)))


# Velodyne HDL-64E S2 (KITTI). Source: Velodyne "HDL-64E S2 and S2.1 User's Manual" (specifications:
# vertical FOV +2 to -24.8 deg, upper block of 32 lasers at ~1/3 deg spacing, lower block of 32 at
# ~1/2 deg; range 50 m pavement / 120 m cars and foliage; accuracy < 2 cm 1-sigma; Appendix I
# angular resolution 0.1728 deg at 600 RPM). Nominal block tables, not one unit's db.xml calibration.
# Mounting 1.73 m: KITTI setup page (cvlibs.net/datasets/kitti/setup.php). KITTI .bin reflectance is
# 0..1 in steps of 0.01 (checked on the shared drive 0005 scans: median azimuth step 0.18 deg too).
HDL64 = SensorProfile(
    name="hdl64",
    description="Velodyne HDL-64E S2 as mounted on the KITTI car",
    source="Velodyne HDL-64E S2 user's manual (spec + App. I); KITTI setup page (1.73 m)",
    elevations_deg=_ascending(
        np.concatenate([np.linspace(2.0, -8.333, 32), np.linspace(-8.833, -24.333, 32)])
    ),
    azimuth_steps=2083,
    rotation_hz=10.0,
    max_range=120.0,
    reference_range=50.0,
    reference_reflectivity=0.10,
    range_noise=0.02,
    dropout=0.02,
    mount_height=1.73,
    intensity_scale=1.0,
    intensity_step=0.01,
    # KITTI reflectance barely separates asphalt from walls (median 0.28 vs 0.30 on drive 0005):
    # a strongly compressive response fitted to those two medians.
    intensity_gain=0.47,
    intensity_gamma=0.25,
    intensity_speckle=0.8,
)

# Hesai Pandar40 / Pandar40P (ONCE). Source: Hesai Pandar40 user's manual, Appendix I "Channel
# Distribution" (channels 1..40: 15, 11, 8, 5, 3, 2, then 1/3 deg steps from 1.67 to -6, then -7..-14
# in 1 deg steps, -19, -25; range 200 m at 20 % reflectivity); Pandar40P manual: 0.2 deg azimuth at
# 10 Hz, +-2 cm accuracy, reflectivity byte 0..255 (0..100 diffuse). Mounting height *assumed* 1.6 m:
# ONCE_Benchmark issue #13 shifts ONCE clouds by +1.6 m to put the road near z = 0.
PANDAR40 = SensorProfile(
    name="pandar40",
    description="Hesai Pandar40(P) roof LiDAR of the ONCE dataset",
    source="Hesai Pandar40 user's manual App. I; Pandar40P user's manual; ONCE_Benchmark #13",
    elevations_deg=_ascending(
        np.concatenate(
            [
                [15.0, 11.0, 8.0, 5.0, 3.0],
                np.linspace(2.0, -6.0, 25),
                np.arange(-7.0, -14.5, -1.0),
                [-19.0, -25.0],
            ]
        )
    ),
    azimuth_steps=1800,
    rotation_hz=10.0,
    max_range=200.0,
    reference_range=200.0,
    reference_reflectivity=0.20,
    range_noise=0.02,
    dropout=0.02,
    mount_height=1.6,
    intensity_scale=255.0,
    intensity_step=1.0 / 255.0,
    intensity_gain=100.0 / 255.0,
)

# Waymo top LiDAR. Beam inclinations: context.laser_calibrations[TOP].beam_inclinations of the real
# Waymo Open Dataset v1 frame in ../shared/data/waymo/val.tfrecord (64 non-uniform values, -17.61 to
# +2.34 deg; the same record's extrinsic puts the sensor 2.184 m above the vehicle frame origin,
# which Waymo defines on the ground). Range 75 m and vertical FOV [-17.6, +2.4]: Sun et al., "Scalability
# in Perception for Autonomous Driving: Waymo Open Dataset", CVPR 2020, Table 2; range image width
# 2650. Noise and dropout *assumed*. Intensity: tanh-squashed 0..1 as OpenPCDet feeds it.
# fmt: off
WAYMO_TOP_INCLINATIONS_DEG = (
    -17.609, -16.985, -16.381, -15.789, -15.182, -14.612, -14.082, -13.535,
    -12.998, -12.472, -11.941, -11.433, -10.946, -10.461, -9.991, -9.537,
    -9.088, -8.635, -8.218, -7.787, -7.389, -6.992, -6.602, -6.209,
    -5.841, -5.481, -5.147, -4.814, -4.511, -4.185, -3.901, -3.612,
    -3.328, -3.074, -2.829, -2.562, -2.335, -2.114, -1.895, -1.691,
    -1.526, -1.328, -1.160, -0.991, -0.818, -0.656, -0.517, -0.329,
    -0.163, 0.004, 0.185, 0.354, 0.474, 0.672, 0.838, 0.979,
    1.182, 1.350, 1.491, 1.666, 1.827, 2.014, 2.186, 2.343,
)
# fmt: on
WAYMO64 = SensorProfile(
    name="waymo64",
    description="Waymo Open Dataset top LiDAR (64 beams, 75 m)",
    source="Waymo OD v1 frame calibration (shared val.tfrecord); Sun et al. CVPR 2020 Table 2",
    elevations_deg=_ascending(WAYMO_TOP_INCLINATIONS_DEG),
    azimuth_steps=2650,
    rotation_hz=10.0,
    max_range=75.0,
    reference_range=75.0,
    reference_reflectivity=0.05,
    range_noise=0.02,
    dropout=0.01,
    mount_height=2.184,
    intensity_scale=1.0,
    intensity_step=0.0,
    intensity_gain=0.6,
)

# Velodyne HDL-32E (nuScenes). Source: Velodyne HDL-32E datasheet (32 lasers, +10.67 to -30.67 deg,
# 1.33 deg spacing, range up to 100 m, < 2 cm accuracy); nuScenes runs it at 20 Hz, where the shared
# nuScenes frame shows 1084 firings per ring (0.33 deg). Mounting ~1.84 m: nuScenes LIDAR_TOP
# calibrated_sensor translation z. Range-at-reflectivity *assumed* (70 m at 10 %).
HDL32 = SensorProfile(
    name="hdl32",
    description="Velodyne HDL-32E as on the nuScenes car (20 Hz)",
    source="Velodyne HDL-32E datasheet; nuScenes LIDAR_TOP calibration and shared frame",
    elevations_deg=_ascending(np.linspace(-30.67, 10.67, 32)),
    azimuth_steps=1084,
    rotation_hz=20.0,
    max_range=100.0,
    reference_range=70.0,
    reference_reflectivity=0.10,
    range_noise=0.02,
    dropout=0.02,
    mount_height=1.84,
    intensity_scale=255.0,
    intensity_step=1.0 / 255.0,
    intensity_gain=0.45,
)

# Velodyne VLP-16 (Puck). Source: Velodyne VLP-16 datasheet / user manual (16 channels, +-15 deg at
# 2 deg spacing, 0.2 deg azimuth at 600 RPM, 100 m range, +-3 cm typical accuracy, calibrated
# reflectivity 0..100 diffuse, 101..255 retro-reflective). Mounting height *assumed* (car roof).
VLP16 = SensorProfile(
    name="vlp16",
    description="Velodyne VLP-16 Puck on a car roof",
    source="Velodyne VLP-16 datasheet and user manual",
    elevations_deg=_ascending(np.arange(-15.0, 15.5, 2.0)),
    azimuth_steps=1800,
    rotation_hz=10.0,
    max_range=100.0,
    reference_range=100.0,
    reference_reflectivity=0.30,
    range_noise=0.03,
    dropout=0.02,
    mount_height=1.8,
    intensity_scale=255.0,
    intensity_step=1.0 / 255.0,
    intensity_gain=100.0 / 255.0,
)

PROFILES: dict[str, SensorProfile] = {p.name: p for p in (HDL64, PANDAR40, WAYMO64, HDL32, VLP16)}


def get_profile(sensor: str | SensorProfile) -> SensorProfile:
    """The profile called ``sensor`` (or ``sensor`` itself), raising :class:`SensorError` if unknown."""
    if isinstance(sensor, SensorProfile):
        return sensor
    try:
        return PROFILES[str(sensor).lower()]
    except KeyError:
        raise SensorError(
            f"unknown sensor {sensor!r}; choose one of {', '.join(PROFILES)}"
        ) from None
