"""QoS of bag topics: what rosbag2 stores per connection (``offered_qos_profiles``, rosbags'
``Qos``) and the rclpy profiles replay publishes with and the recorder sees on the graph.

A replay publisher follows the offers recorded for its topic the way rosbag2's player adapts
them: reliable only when every recorded offer was reliable, transient local only when every
offer was. A subscriber that matched the recorded publishers then matches the replay too, and a
latched topic such as ``/tf_static`` reaches subscribers that join after it went out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)


def _time(duration: Duration) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


PolicyT = TypeVar("PolicyT", QosHistory, QosReliability, QosDurability, QosLiveliness)


def named(enum: type[PolicyT], policy: object) -> PolicyT:
    """``policy`` (an rclpy policy) as the rosbags member of the same name, else UNKNOWN:
    rclpy and rosbags name the policies alike."""
    members = enum.__members__
    return members.get(getattr(policy, "name", ""), members["UNKNOWN"])


def offer_of(profile: QoSProfile) -> Qos:
    """The rosbag2 metadata entry of one publisher's offered QoS (from the ROS graph)."""
    return Qos(
        history=named(QosHistory, profile.history),
        depth=int(profile.depth),
        reliability=named(QosReliability, profile.reliability),
        durability=named(QosDurability, profile.durability),
        deadline=_time(profile.deadline),
        lifespan=_time(profile.lifespan),
        liveliness=named(QosLiveliness, profile.liveliness),
        liveliness_lease_duration=_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def replay_profile(offers: Sequence[Qos], queue: int) -> QoSProfile | None:
    """The publisher profile for a topic recorded with ``offers``; None when the bag has none.

    The depth is the deepest recorded keep-last depth, at least ``queue``: a transient-local
    publisher hands that many of its last messages to a late subscriber.
    """
    if not offers:
        return None
    reliable = all(o.reliability == QosReliability.RELIABLE for o in offers)
    latched = all(o.durability == QosDurability.TRANSIENT_LOCAL for o in offers)
    depths = [o.depth for o in offers if o.history == QosHistory.KEEP_LAST]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max([queue, *depths]),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
