"""Beam assignment and Pseudo Low-Beam Generation (PLBG, DADT paper sec. 3.2, eq. 1).

The paper converts points to spherical coordinates (eq. 1), clusters the inclination with
K-means into beams and keeps an evenly spaced subset of them. Here:

* :func:`spherical`, :func:`inclination`, :func:`azimuth`: eq. 1 (full-circle azimuth).
* :func:`assign_beams` / :func:`fit_beam_model`: beams by 1-D clustering of the inclination,
  after correcting it for where the lasers really are (:class:`SensorGeometry`; without it
  K-means puts only 60-70 % of KITTI points on their true ring, with it 100 %), or from a
  sensor's own ring index.
* :func:`pseudo_low_beam`: PLBG, returning :class:`PLBGResult`.
* :func:`ring_agreement`: labels against a true ring, up to renaming; :func:`kitti_scan_rows`:
  the true laser row of a KITTI raw scan from its point order.

Bad input raises :class:`BeamError` (a ``ValueError``).
"""

from dadt_ros.beams.agreement import kitti_scan_rows, ring_agreement
from dadt_ros.beams.clustering import METHODS
from dadt_ros.beams.geometry import SensorGeometry, estimate_geometry
from dadt_ros.beams.model import (
    DEFAULT_MIN_RANGE,
    BeamAssignment,
    BeamModel,
    assign_beams,
    fit_beam_model,
)
from dadt_ros.beams.plbg import PLBGResult, match_beams, pseudo_low_beam, select_beams
from dadt_ros.beams.spherical import BeamError, azimuth, inclination, spherical

__all__ = [
    "DEFAULT_MIN_RANGE",
    "METHODS",
    "BeamAssignment",
    "BeamError",
    "BeamModel",
    "PLBGResult",
    "SensorGeometry",
    "assign_beams",
    "azimuth",
    "estimate_geometry",
    "fit_beam_model",
    "inclination",
    "kitti_scan_rows",
    "match_beams",
    "pseudo_low_beam",
    "ring_agreement",
    "select_beams",
    "spherical",
]
