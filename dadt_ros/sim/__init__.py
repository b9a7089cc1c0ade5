"""Sensor-realistic rotating-LiDAR simulator: the project's data factory.

:func:`simulate` yields :class:`~dadt_ros.data.frame.LabelledFrame` scans of a named sensor
(``hdl64``, ``pandar40``, ``waymo64``, ``hdl32``, ``vlp16``) in procedural street scenes;
:mod:`dadt_ros.sim.kitti_writer` stores them in the KITTI object layout. See docs/simulator.md.
"""

from dadt_ros.sensors import PROFILES, SensorError, SensorProfile, get_profile
from dadt_ros.sim.engine import scan_snapshot, simulate
from dadt_ros.sim.errors import SimulatorError
from dadt_ros.sim.scene import resolve_location_shift
from dadt_ros.sim.street import SceneConfig

__all__ = [
    "PROFILES",
    "SceneConfig",
    "SensorError",
    "SensorProfile",
    "SimulatorError",
    "get_profile",
    "resolve_location_shift",
    "scan_snapshot",
    "simulate",
]
