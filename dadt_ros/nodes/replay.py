"""Replay a bag on ROS 2 topics: the recorded CDR bytes, timed as recorded and scaled by a rate.

Publishing the stored bytes (rclpy's ``Publisher.publish`` takes ``bytes`` as a serialised
message) skips a decode/encode per message, so header stamps and frame ids go out exactly as
recorded. Run as ``dadt replay`` or ``python -m dadt_ros.commands.replay [--ros-args ...]``;
the options are a :class:`ReplayOptions` (the command layer parses them).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from dadt_ros.data.bags import (
    RawMessage,
    bag_info,
    bag_topic_qos,
    bag_topic_types,
    read_raw_messages,
)
from dadt_ros.data.ros_types import POINT_CLOUD2
from dadt_ros.nodes.bag_qos import replay_profile
from dadt_ros.nodes.lifecycle import ros_node, stop_on_signals
from dadt_ros.nodes.qos import CLOUD_QOS_NAMES, cloud_qos
from dadt_ros.nodes.ros_cloud import MessageTypeError, msg_class, ns_to_stamp

CLOCK_PERIOD_S = 0.025  # /clock at 40 Hz while waiting, the rate ``ros2 bag play --clock`` uses
CLOCK_TOPIC = "/clock"
#: Why a bag topic is not replayed although asked for (ReplaySummary.skipped).
CLOCK_REPLACED = "the bag's /clock: --clock publishes the bag time instead"
ACK_TIMEOUT_S = 5.0  # how long reliable publishers may take to deliver the last messages
REPLAY_QOS_NAMES = ("bag", *CLOUD_QOS_NAMES)


def _published_names(types: dict[str, str], remap: dict[str, str], bag: Path) -> dict[str, str]:
    """Bag topic -> the name it is published on: ``remap``'s, else its own. Remapping a topic
    the replay does not publish, or two topics onto one name, is an error."""
    unknown = sorted(set(remap) - set(types))
    if unknown:
        raise ReplayError(f"{bag}: cannot remap {', '.join(unknown)}: not replayed")
    names = {topic: remap.get(topic, topic) for topic in types}
    for topic, name in names.items():
        if not name.strip("/") or any(c.isspace() for c in name):
            raise ReplayError(f"cannot remap {topic} to {name!r}: not a topic name")
    clashes = sorted({n for n in names.values() if list(names.values()).count(n) > 1})
    if clashes:
        raise ReplayError(f"several topics would be published on {', '.join(clashes)}")
    return names


class ReplayError(ValueError):
    """Replay options that do not fit the bag (unknown topics, nothing to publish)."""


@dataclass
class ReplayOptions:
    """What one replay does (the ``dadt replay`` options)."""

    bag: Path
    rate: float = 1.0
    loop: bool = False
    topics: list[str] | None = None
    clock: bool = False
    qos: str = "bag"  # the bag's offered QoS per topic (reliable where it has none) or a name
    queue: int = 10
    wait_subscribers: int = 0
    wait_topics: dict[str, int] = field(default_factory=dict)  # topic -> subscribers to wait for
    wait_timeout: float = 0.0
    max_frames: int | None = None
    remap: dict[str, str] = field(default_factory=dict)  # bag topic -> published name
    start_offset: float = 0.0  # seconds into the bag
    summary_json: Path | None = None  # where the summary goes as JSON too (for dadt bringup)


@dataclass
class ReplaySummary:
    """What one replay published."""

    counts: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)  # topic -> why not replayed
    frames: int = 0
    passes: int = 0
    wall_s: float = 0.0
    interrupted: bool = False

    def format(self) -> str:
        total = sum(self.counts.values())
        lines = [
            f"replayed {total} messages ({self.frames} clouds) in {self.wall_s:.2f} s, "
            f"{self.passes} pass(es){', interrupted' if self.interrupted else ''}"
        ]
        lines += [f"  {topic:32s} {count:7d}" for topic, count in sorted(self.counts.items())]
        lines += [f"  {topic:32s} skipped ({kind})" for topic, kind in sorted(self.skipped.items())]
        return "\n".join(lines)


class BagReplayer:
    """Publishes the messages of ``bag`` on ``node`` (the options of :class:`ReplayOptions`)."""

    def __init__(
        self,
        node: Node,
        bag: str | Path,
        *,
        rate: float = 1.0,
        loop: bool = False,
        topics: list[str] | None = None,
        clock: bool = False,
        qos: str = "bag",
        queue: int = 10,
        max_frames: int | None = None,
        remap: dict[str, str] | None = None,
        start_offset: float = 0.0,
        stop: threading.Event | None = None,
    ) -> None:
        if not rate >= 0:
            raise ReplayError(f"rate must be >= 0, got {rate}")
        if not start_offset >= 0:
            raise ReplayError(f"start offset must be >= 0 s, got {start_offset}")
        if qos not in REPLAY_QOS_NAMES:
            raise ReplayError(f"unknown QoS {qos!r}; choose one of {', '.join(REPLAY_QOS_NAMES)}")
        self.node, self.bag, self.rate, self.loop = node, Path(bag), rate, loop
        self.max_frames = max_frames
        self.stop = stop or threading.Event()
        self.summary = ReplaySummary()
        types = bag_topic_types(self.bag)
        if topics:
            missing = sorted(set(topics) - set(types))
            if missing:
                raise ReplayError(
                    f"{self.bag}: no topic {', '.join(missing)} (topics: {sorted(types)})"
                )
            types = {t: types[t] for t in topics}
        if clock and CLOCK_TOPIC in types:
            # As rosbag2 does: with --clock the player is the time source, and a recorded
            # /clock beside it would send every subscriber two times.
            del types[CLOCK_TOPIC]
            self.summary.skipped[CLOCK_TOPIC] = CLOCK_REPLACED
            node.get_logger().info(f"not replaying {CLOCK_TOPIC}: {CLOCK_REPLACED}")
        self.names = _published_names(types, remap or {}, self.bag)  # bag topic -> published
        self.start_ns = bag_info(self.bag)["start_ns"] + round(start_offset * 1e9)
        offers = bag_topic_qos(self.bag) if qos == "bag" else {}
        self.publishers = {}  # by bag topic
        self.reliable: set[str] = set()  # bag topics published reliably
        for topic, type_name in types.items():
            try:
                cls = msg_class(type_name)
            except MessageTypeError as exc:
                node.get_logger().warning(f"skipping {topic}: {exc}")
                self.summary.skipped[self.names[topic]] = type_name
                continue
            # Without recorded offers: reliable (never loses a message to a reliable reader).
            profile = replay_profile(offers.get(topic, []), queue) or cloud_qos(
                "reliable" if qos == "bag" else qos, queue
            )
            if profile.reliability == ReliabilityPolicy.RELIABLE:
                self.reliable.add(topic)
            self.publishers[topic] = node.create_publisher(cls, self.names[topic], profile)
        if not self.publishers:
            raise ReplayError(f"{self.bag}: nothing to replay (topics: {sorted(types)})")
        self.cloud_topics = {t for t in self.publishers if types[t] == POINT_CLOUD2}
        # Reliable matches both reliable subscribers and rclpy's best-effort time source.
        self.clock = node.create_publisher(Clock, "/clock", 10) if clock else None

    @property
    def published_topics(self) -> list[str]:
        """The names the replayed topics go out on (after remapping), sorted."""
        return sorted(self.names[t] for t in self.publishers)

    def wait_for_subscribers(
        self, count: int, timeout_s: float = 0.0, per_topic: dict[str, int] | None = None
    ) -> bool:
        """Block until every replayed topic has ``count`` subscribers, or the number
        ``per_topic`` gives for it (by published name; False on timeout/stop)."""
        unknown = sorted(set(per_topic or {}) - set(self.published_topics))
        if unknown:
            raise ReplayError(f"cannot wait for {', '.join(unknown)}: not replayed")
        publishers = {self.names[t]: p for t, p in self.publishers.items()}
        wanted = {topic: (per_topic or {}).get(topic, count) for topic in publishers}
        deadline = time.monotonic() + timeout_s if timeout_s > 0 else float("inf")
        while not self.stop.is_set():
            if all(p.get_subscription_count() >= wanted[t] for t, p in publishers.items()):
                return True
            if time.monotonic() >= deadline:
                return False
            self.stop.wait(0.02)
        return False

    def run(self) -> ReplaySummary:
        """Replay until the end (every pass with ``loop``), ``max_frames`` or ``stop``."""
        start = time.monotonic()
        try:
            while not self.stop.is_set():
                published = self._one_pass()
                self.summary.passes += 1
                if not (self.loop and published) or self._frames_done():
                    break
            self.summary.interrupted = self.stop.is_set()
            self._deliver()
        finally:
            self.summary.wall_s = time.monotonic() - start
        return self.summary

    def _frames_done(self) -> bool:
        return self.max_frames is not None and self.summary.frames >= self.max_frames

    def _one_pass(self) -> int:
        """Publish the bag once; returns how many messages went out."""
        published = 0
        bag_start = self.start_ns  # the bag time of this pass's first moment
        wall_start = time.monotonic()
        last_frame_time: int | None = None  # log time of the max_frames-th cloud
        for message in read_raw_messages(self.bag, self.publishers, start_ns=self.start_ns):
            if last_frame_time is not None and (
                message.log_time_ns > last_frame_time or message.topic in self.cloud_topics
            ):
                break
            if self.rate > 0:
                due = wall_start + (message.log_time_ns - bag_start) / 1e9 / self.rate
                if not self._wait_until(due, wall_start, bag_start):
                    break
            elif self.stop.is_set():
                break
            self._publish(message)
            published += 1
            if message.topic in self.cloud_topics or not self.cloud_topics:
                self.summary.frames += 1
                if self._frames_done():
                    last_frame_time = message.log_time_ns
        return published

    def _wait_until(self, due: float, wall_start: float, bag_start: int) -> bool:
        """Sleep until monotonic time ``due``, ticking /clock with the bag time of the moment
        (the pass started at ``wall_start``, bag time ``bag_start``); False when stopped."""
        while not self.stop.is_set():
            now = time.monotonic()
            remaining = due - now
            if remaining <= 0:
                return True
            if self.clock is not None:
                bag_now = bag_start + int((now - wall_start) * self.rate * 1e9)
                self.clock.publish(Clock(clock=ns_to_stamp(bag_now)))
                remaining = min(remaining, CLOCK_PERIOD_S)
            self.stop.wait(remaining)
        return False

    def _publish(self, message: RawMessage) -> None:
        if self.clock is not None:
            self.clock.publish(Clock(clock=ns_to_stamp(message.log_time_ns)))
        self.publishers[message.topic].publish(message.data)
        counts, name = self.summary.counts, self.names[message.topic]
        counts[name] = counts.get(name, 0) + 1

    def _deliver(self) -> None:
        """Let reliable subscribers acknowledge the last messages before the node goes away."""
        if not self.stop.is_set():
            for topic in self.reliable:
                self.publishers[topic].wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))


def run_replay(options: ReplayOptions, ros_args: list[str] | None = None) -> int:
    """Replay as ``options`` say and print the summary; 0 when the replay ended or
    SIGINT/SIGTERM stopped it. Raises ReplayError when waiting for subscribers timed out."""
    stop = threading.Event()
    with stop_on_signals(stop), ros_node("dadt_replay", ros_args) as node:
        replayer = BagReplayer(
            node,
            options.bag,
            rate=options.rate,
            loop=options.loop,
            topics=options.topics,
            clock=options.clock,
            qos=options.qos,
            queue=options.queue,
            max_frames=options.max_frames,
            remap=options.remap,
            start_offset=options.start_offset,
            stop=stop,
        )
        topics = ", ".join(replayer.published_topics)
        per_topic = dict(options.wait_topics)
        every_count = options.wait_subscribers
        if every_count > 0 or per_topic:
            every = [f"{every_count} subscriber(s) on {topics}"]
            wanted = "; ".join(
                every * (every_count > 0)
                + [f"{n} subscriber(s) on {t}" for t, n in per_topic.items()]
            )
            print(f"waiting for {wanted}", flush=True)
            found = replayer.wait_for_subscribers(every_count, options.wait_timeout, per_topic)
            if not found and not stop.is_set():
                raise ReplayError(
                    f"not every topic had its subscribers ({wanted}) after "
                    f"{options.wait_timeout:g} s (--wait-timeout)"
                )
        print(f"replaying {options.bag} at rate {options.rate:g} on {topics}", flush=True)
        summary = replayer.run()
    print(summary.format(), flush=True)
    if options.summary_json is not None:
        Path(options.summary_json).write_text(json.dumps(asdict(summary)), encoding="utf-8")
    return 0
