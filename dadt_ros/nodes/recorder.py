"""Record ROS 2 topics to a bag: generic subscriptions resolved from the graph, bytes as received.

A topic is subscribed once it shows up in ``get_topic_names_and_types`` (so the recorder may start
before the publishers), with ``raw=True`` so messages are written as their CDR bytes without a
decode. The bag's log time is the receive time. Run as ``dadt record`` or
``python -m dadt_ros.commands.record [--ros-args ...]``; the options are a :class:`RecordOptions`.
"""

from __future__ import annotations

import functools
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from dadt_ros.data.bags import open_bag_writer
from dadt_ros.data.ros_types import typestore
from dadt_ros.nodes.bag_qos import offer_of
from dadt_ros.nodes.lifecycle import ros_node, stop_on_signals
from dadt_ros.nodes.ros_cloud import MessageTypeError, msg_class

DISCOVERY_PERIOD_S = 0.1
DRAIN_LIMIT_S = 1.0
QUEUE_DEPTH = 50  # room for bursts while a large message is being written


def recorder_qos(name: str) -> QoSProfile:
    """``auto``: whatever the publishers found offer (rmw's best-available matching),
    ``sensor_data`` (best effort) or ``reliable``."""
    if name == "auto":
        return QoSProfile(
            depth=QUEUE_DEPTH,
            reliability=ReliabilityPolicy.BEST_AVAILABLE,
            durability=DurabilityPolicy.BEST_AVAILABLE,
        )
    if name == "sensor_data":
        return QoSProfile(depth=QUEUE_DEPTH, reliability=qos_profile_sensor_data.reliability)
    if name == "reliable":
        return QoSProfile(depth=QUEUE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    raise ValueError(f"unknown QoS {name!r}; choose auto, sensor_data or reliable")


@dataclass
class RecordOptions:
    """What one recording does (the ``dadt record`` options)."""

    out: Path
    topics: list[str]
    duration: float = 0.0  # seconds; 0: until SIGINT/SIGTERM
    qos: str = "auto"
    overwrite: bool = False


@dataclass
class RecordSummary:
    """What a recording stored: messages and type per topic, topics skipped and why, wall time."""

    counts: dict[str, int] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> why
    wall_s: float = 0.0

    def format(self, path: Path, requested: list[str]) -> str:
        """The lines printed after recording to ``path`` the ``requested`` topics."""
        total = sum(self.counts.values())
        lines = [f"recorded {total} messages in {self.wall_s:.2f} s to {path}"]
        for topic in requested:
            if topic in self.skipped:
                lines.append(f"  {topic:32s} skipped: {self.skipped[topic]}")
            elif topic in self.types:
                lines.append(f"  {topic:32s} {self.counts.get(topic, 0):7d}  {self.types[topic]}")
            else:
                lines.append(f"  {topic:32s} never published")
        return "\n".join(lines)


class TopicRecorder:
    """Subscribes ``topics`` on ``node`` as they appear and writes what arrives to ``writer``
    (a rosbags Writer). Callbacks must run in one thread: the writer is not thread-safe."""

    def __init__(self, node: Node, writer: Any, topics: list[str], qos: str = "auto") -> None:
        self.node, self.writer = node, writer
        self.qos = recorder_qos(qos)
        self.pending = list(dict.fromkeys(topics))
        self.summary = RecordSummary()
        self.subscriptions: list[Any] = []
        self._timer = node.create_timer(DISCOVERY_PERIOD_S, self.discover)

    def discover(self) -> None:
        """Subscribe to every pending topic that now has a publisher (a topic known only from its
        subscribers would leave best-available QoS nothing to match)."""
        if not self.pending:
            return
        graph = dict(self.node.get_topic_names_and_types())
        ready = [t for t in self.pending if graph.get(t) and self.node.count_publishers(t)]
        for topic in ready:
            self.pending.remove(topic)
            self._subscribe(topic, graph[topic])

    def _subscribe(self, topic: str, type_names: list[str]) -> None:
        log = self.node.get_logger()
        if len(type_names) > 1:
            log.warning(f"{topic} has several types {type_names}; recording {type_names[0]}")
        type_name = type_names[0]
        if type_name not in typestore().types:
            self.summary.skipped[topic] = f"type {type_name} has no definition in the typestore"
            log.warning(f"skipping {topic}: {self.summary.skipped[topic]}")
            return
        try:
            cls = msg_class(type_name)
        except MessageTypeError as exc:
            self.summary.skipped[topic] = str(exc)
            log.warning(f"skipping {topic}: {exc}")
            return
        # What the publishers found now offer, stored as rosbag2 does so that a replay can
        # publish like them (latching included); publishers that come later are not listed.
        offers = [offer_of(i.qos_profile) for i in self.node.get_publishers_info_by_topic(topic)]
        connection = self.writer.add_connection(
            topic, type_name, typestore=typestore(), offered_qos_profiles=offers
        )
        self.summary.types[topic] = type_name
        self.summary.counts[topic] = 0
        callback = functools.partial(self._write, connection, topic)
        self.subscriptions.append(
            self.node.create_subscription(cls, topic, callback, self.qos, raw=True)
        )
        print(f"subscribed {topic} ({type_name})", flush=True)

    def _write(self, connection: Any, topic: str, data: bytes, info: dict[str, Any]) -> None:
        received = int(info.get("received_timestamp") or 0) or time.time_ns()
        self.writer.write(connection, received, data)
        self.summary.counts[topic] += 1


def _drain(executor: SingleThreadedExecutor, summary: RecordSummary) -> None:
    """Write what already arrived, so messages delivered just before the stop are kept: spin
    until a few spins in a row bring nothing new (one spin may run the discovery timer
    instead), for at most ``DRAIN_LIMIT_S``."""
    give_up = time.monotonic() + DRAIN_LIMIT_S
    idle = 0
    while idle < 3 and time.monotonic() < give_up:
        before = sum(summary.counts.values())
        executor.spin_once(timeout_sec=0.05)
        idle = idle + 1 if sum(summary.counts.values()) == before else 0


def run_record(options: RecordOptions, ros_args: list[str] | None = None) -> int:
    """Record as ``options`` say until SIGINT/SIGTERM or ``options.duration``;
    the bag is closed (complete and readable) before this returns. Prints the summary."""
    stop = threading.Event()
    start = time.monotonic()
    deadline = start + options.duration if options.duration > 0 else float("inf")
    # The node goes before the writer closes, so no callback can write to a closed bag.
    with (
        stop_on_signals(stop),
        open_bag_writer(options.out, overwrite=options.overwrite) as writer,
        ros_node("dadt_recorder", ros_args) as node,
    ):
        recorder = TopicRecorder(node, writer, options.topics, options.qos)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        print(f"recording {', '.join(options.topics)} to {options.out}", flush=True)
        try:
            recorder.discover()
            while not stop.is_set() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
            _drain(executor, recorder.summary)
        finally:
            executor.shutdown(timeout_sec=1.0)
            for subscription in recorder.subscriptions:
                node.destroy_subscription(subscription)
        recorder.summary.wall_s = time.monotonic() - start
    print(recorder.summary.format(options.out, options.topics), flush=True)
    return 0
