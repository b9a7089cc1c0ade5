"""The sensor catalogue under its former path, for importers not yet moved to
:mod:`dadt_ros.sensors` (which holds it and loads no simulator code)."""

from dadt_ros.sensors import PROFILES, SensorError, SensorProfile, get_profile

__all__ = ["PROFILES", "SensorError", "SensorProfile", "get_profile"]
