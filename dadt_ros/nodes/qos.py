"""QoS profiles of the dadt_ros topics, one function per kind of topic.

Publisher and subscriber of a topic must use the same function: a reliable or transient-local
reader never matches a best-effort or volatile writer (the DDS request/offered rules), and that
mismatch is silent apart from an "incompatible QoS" event.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

#: Checkpoints are large (~10 MB); keeping more than a few in the writer's history costs memory
#: on the publisher for every late joiner to come, and only the newest is ever loaded.
MODEL_UPDATE_MAX_DEPTH = 5
CLOUD_QOS_NAMES = ("sensor_data", "reliable")


class QosConfigError(ValueError):
    """A QoS name or depth that dadt_ros topics do not support."""


def _check_depth(depth: int, low: int, high: int | None, what: str) -> None:
    if isinstance(depth, bool) or not isinstance(depth, int):
        raise QosConfigError(f"{what} depth must be an int, got {depth!r}")
    if depth < low or (high is not None and depth > high):
        bound = f"{low}..{high}" if high is not None else f">= {low}"
        raise QosConfigError(f"{what} depth must be {bound}, got {depth}")


def model_update_qos(depth: int = 1) -> QoSProfile:
    """``dadt_interfaces/ModelUpdate``: reliable, transient local, keep last ``depth`` (1..5).

    Transient local makes the publisher keep its last ``depth`` checkpoints and hand them to a
    detector node that starts (or restarts, or reconnects) later.
    """
    _check_depth(depth, 1, MODEL_UPDATE_MAX_DEPTH, "model update")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def detections_qos(depth: int = 10) -> QoSProfile:
    """``vision_msgs/Detection3DArray``: reliable, volatile, keep last ``depth`` (>= 1).

    Detections are small and consumers (planner, recorder, adaptation) want every frame; old
    frames are worthless to a subscriber that joins late, hence volatile.
    """
    _check_depth(depth, 1, None, "detections")
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def cloud_qos(name: str = "sensor_data", depth: int = 10) -> QoSProfile:
    """``sensor_msgs/PointCloud2``: ``"sensor_data"`` (best effort, keep last 5, what drivers
    publish) or ``"reliable"`` (keep last ``depth``, for replaying bags without losses)."""
    if name == "sensor_data":
        # The values of rmw's sensor_data preset, built anew so callers may change the copy.
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=5,
            reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
        )
    if name == "reliable":
        _check_depth(depth, 1, None, "cloud")
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
    raise QosConfigError(f"unknown cloud QoS {name!r}; choose one of {', '.join(CLOUD_QOS_NAMES)}")


def status_qos() -> QoSProfile:
    """The adaptation node's ``~/status`` (JSON): reliable, transient local, keep last 1, so a
    tool that starts later still gets the last status."""
    return QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
