"""What both nodes share about their input: the parameters they both declare, the checkpoint
they start from, the checks a PointCloud2 must pass (with the one set of reason names both
report), and rejections that are counted by reason and logged at most every few seconds.

A bad message never raises out of a callback: :func:`decode_cloud` raises
:class:`CloudRejected` with its reason, the node counts it with :class:`Rejections` and goes on.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from dadt_ros.nodes.lifecycle import declare_autostart, parameter_descriptor
from dadt_ros.nodes.qos import CLOUD_QOS_NAMES
from dadt_ros.pointcloud import PointCloudError, XyziInfo, cloud_to_xyzi
from dadt_ros.runtime.intensity import INTENSITY_MODES, normalise_intensity

WARNING_PERIOD_S = 5.0  # at most one warning per reason this often

#: Why a cloud is refused (the keys of ``rejected/<reason>`` and ``clouds_rejected/<reason>``).
TOO_MANY_POINTS = "too_many_points"  # height * width over max_points: refused unread
EMPTY = "empty"  # the header says 0 points
MALFORMED = "malformed"  # fields, sizes or layout the decoder cannot read
NON_FINITE = "non_finite"  # points, but none with finite x, y and z
CLOUD_REJECTIONS = (TOO_MANY_POINTS, EMPTY, MALFORMED, NON_FINITE)

Parameters = dict[str, tuple[Any, ParameterDescriptor]]

#: The parameters both nodes declare, with the same meaning and default.
SHARED_PARAMETERS: Parameters = {
    "qos": (
        "sensor_data",
        parameter_descriptor("QoS of the input cloud subscription", choices=CLOUD_QOS_NAMES),
    ),
    "max_points": (
        2_000_000,
        parameter_descriptor("Clouds with more points are rejected", int_range=(1, 100_000_000)),
    ),
    "intensity_mode": (
        "unit",
        parameter_descriptor(
            "Intensity scaling: unit (0..1 as is), byte (/255), tanh", choices=INTENSITY_MODES
        ),
    ),
    "checkpoint": (
        "",
        parameter_descriptor("Checkpoint to start from; '' for the shipped model"),
    ),
}
#: The choices :func:`check_choices` enforces for the shared parameters.
SHARED_CHOICES: dict[str, tuple[str, ...]] = {
    "qos": CLOUD_QOS_NAMES,
    "intensity_mode": INTENSITY_MODES,
}


class CloudRejected(ValueError):
    """A cloud the node does not use, with the reason it is counted under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def declare_parameters(node: Node, parameters: Parameters) -> dict[str, Any]:
    """Declare ``parameters`` and ``autostart`` on ``node``; the values it was started with."""
    for name, (default, descriptor) in parameters.items():
        node.declare_parameter(name, default, descriptor)
    declare_autostart(node)
    return {name: node.get_parameter(name).value for name in parameters}


def checkpoint_path(config: dict[str, Any]) -> Path:
    """The ``checkpoint`` parameter's file, or the shipped model's when it is ''."""
    from dadt_ros.models.pretrained import default_checkpoint_path

    named = str(config["checkpoint"])
    return Path(named).expanduser() if named else default_checkpoint_path()


def decode_cloud(msg: Any, max_points: int, intensity_mode: str) -> tuple[np.ndarray, XyziInfo]:
    """``(N, 4)`` finite x, y, z, intensity (scaled by ``intensity_mode``) of a PointCloud2,
    and what the decoder found; :class:`CloudRejected` for a cloud the nodes refuse."""
    # Count from the header first: a huge cloud is refused before its payload is touched.
    num_points = int(msg.height) * int(msg.width)
    if num_points > max_points:
        raise CloudRejected(TOO_MANY_POINTS, f"{num_points} points, max_points is {max_points}")
    if num_points == 0:
        raise CloudRejected(EMPTY, "the cloud has no points")
    try:
        points, info = cloud_to_xyzi(msg)
    except PointCloudError as exc:
        raise CloudRejected(MALFORMED, str(exc)) from exc
    if len(points) == 0:
        raise CloudRejected(NON_FINITE, f"all {num_points} points have non-finite x, y or z")
    normalise_intensity(points, intensity_mode)
    return points, info


class Rejections:
    """Counts by kind (``cloud``, ``labels``, ...) and reason, thread-safe, with one warning per
    kind and reason every :data:`WARNING_PERIOD_S` through ``logger``."""

    def __init__(self, logger: Any, period_s: float = WARNING_PERIOD_S) -> None:
        self._logger = logger
        self._period_s = period_s
        self._counts: dict[str, Counter[str]] = {}
        self._warned_at: dict[str, float] = {}
        self._lock = threading.Lock()

    def add(self, kind: str, reason: str, detail: str) -> int:
        """Count one rejected ``kind`` for ``reason``; returns how many so far."""
        with self._lock:
            counter = self._counts.setdefault(kind, Counter())
            counter[reason] += 1
            total = counter[reason]
        self.warn(f"{kind}/{reason}", f"rejected {kind} ({reason}, {total} so far): {detail}")
        return total

    def counts(self, kind: str) -> dict[str, int]:
        """Reason -> count of ``kind``, sorted by reason."""
        with self._lock:
            return dict(sorted(self._counts.get(kind, Counter()).items()))

    def warn(self, key: str, message: str) -> bool:
        """Log ``message`` unless one with the same ``key`` went out within the period."""
        now = time.monotonic()
        with self._lock:
            if now - self._warned_at.get(key, -self._period_s) < self._period_s:
                return False
            self._warned_at[key] = now
        self._logger.warning(message)
        return True
