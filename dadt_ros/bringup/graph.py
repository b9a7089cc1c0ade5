"""What a bringup learns from the ROS graph, on a node of its own process: whether each child is
ready (its publishers, subscriptions and services are up, and the replay's readers matched),
the nodes' ``/diagnostics``, the adaptation ``~/status`` and the published model updates.

Readiness goes by message and service types on a node of a known name, not by topic names, so
remapped or namespaced topics do not change it.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

ADAPTATION_STATUS = "/dadt_adaptation/status"
ADAPT_SERVICE = "/dadt_adaptation/adapt"
MODEL_UPDATES = "/dadt/model_update"
FRESH_TIMEOUT_S = 5.0  # the nodes report once a second
POLL_S = 0.1

CLOUD = "sensor_msgs/msg/PointCloud2"
DETECTIONS = "vision_msgs/msg/Detection3DArray"
TRIGGER = "std_srvs/srv/Trigger"


@dataclass(frozen=True)
class Endpoints:
    """What node ``name`` shows on the graph once it is up: publishers and subscriptions of
    these message types, services of these types."""

    name: str
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    services: tuple[str, ...] = ()


INFERENCE = Endpoints(
    "dadt_inference", publishes=(DETECTIONS,), subscribes=(CLOUD,), services=(TRIGGER,)
)
ADAPTATION = Endpoints("dadt_adaptation", subscribes=(CLOUD, DETECTIONS), services=(TRIGGER,))
RECORDER = Endpoints("dadt_recorder")  # subscribes as publishers appear: being there is ready
REPLAY = Endpoints("dadt_replay", publishes=(CLOUD,))


def _types(pairs: list[tuple[str, list[str]]]) -> set[str]:
    return {type_name for _, types in pairs for type_name in types}


def missing_endpoints(node: Node, wanted: Endpoints) -> list[str]:
    """What ``wanted`` lacks on the graph as ``node`` sees it (empty: ready)."""
    namespaces = [ns for name, ns in node.get_node_names_and_namespaces() if name == wanted.name]
    if not namespaces:
        return [f"node {wanted.name}"]
    ns = namespaces[0]
    try:
        have = {
            "publisher": _types(node.get_publisher_names_and_types_by_node(wanted.name, ns)),
            "subscription": _types(node.get_subscriber_names_and_types_by_node(wanted.name, ns)),
            "service": _types(node.get_service_names_and_types_by_node(wanted.name, ns)),
        }
    except Exception:  # the node went away between the two calls (NodeNameNonExistentError)
        return [f"node {wanted.name}"]
    wanted_by_kind = {
        "publisher": wanted.publishes,
        "subscription": wanted.subscribes,
        "service": wanted.services,
    }
    return [
        f"{kind} {t}"
        for kind, types in wanted_by_kind.items()
        for t in types
        if t not in have[kind]
    ]


def matched(node: Node, readers: dict[str, int]) -> bool:
    """Whether each topic has a publisher and at least its number of subscribers."""
    return all(
        node.count_publishers(topic) > 0 and node.count_subscribers(topic) >= count
        for topic, count in readers.items()
    )


class Monitor:
    """Diagnostics, adaptation status and model updates as they arrive, and the graph queries
    above; callbacks run on the executor that spins ``node``."""

    def __init__(self, node: Node) -> None:
        from dadt_interfaces.msg import ModelUpdate
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from dadt_ros.nodes.qos import model_update_qos

        self.node = node
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.status: dict[str, Any] = {}
        self.updates: list[Any] = []
        self.received = {"diagnostics": 0, "status": 0}
        self._changed = threading.Condition()
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 20)
        node.create_subscription(String, ADAPTATION_STATUS, self._on_status, latched)
        node.create_subscription(ModelUpdate, MODEL_UPDATES, self._on_update, model_update_qos())
        self._adapt = node.create_client(Trigger, ADAPT_SERVICE)
        self._trigger = Trigger

    def _on_diagnostics(self, msg: Any) -> None:
        with self._changed:
            self.received["diagnostics"] += 1
            for status in msg.status:
                self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
            self._changed.notify_all()

    def _on_status(self, msg: Any) -> None:
        with self._changed:
            self.received["status"] += 1
            self.status = json.loads(msg.data)
            self._changed.notify_all()

    def _on_update(self, msg: Any) -> None:
        with self._changed:
            self.updates.append(msg)
            self._changed.notify_all()

    def values(self, name_prefix: str) -> dict[str, str]:
        """The key-values of the newest diagnostic status whose name starts with the prefix."""
        with self._changed:
            return next((v for n, v in self.diagnostics.items() if n.startswith(name_prefix)), {})

    def wait_until(
        self, predicate: Callable[[], bool], timeout: float, stop: threading.Event
    ) -> bool:
        """Spin until ``predicate()`` holds (True), ``timeout`` seconds pass or ``stop`` is
        set (False)."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                if stop.is_set() or time.monotonic() >= deadline:
                    return False
                self._changed.wait(0.2)
        return True

    def wait_fresh(self, kind: str, count: int, stop: threading.Event) -> bool:
        """Wait for ``count`` more ``diagnostics`` or ``status`` messages (state after now)."""
        with self._changed:
            target = self.received[kind] + count
        return self.wait_until(lambda: self.received[kind] >= target, FRESH_TIMEOUT_S, stop)

    def wait_for_graph(
        self,
        ready: Callable[[], bool],
        timeout: float,
        stop: threading.Event,
        alive: Callable[[], bool] = lambda: True,
    ) -> bool:
        """Poll the graph until ``ready()``; False on timeout, on stop or once ``alive()``
        (the child's process runs) turns False."""
        deadline = time.monotonic() + timeout
        while not stop.is_set() and alive():
            if ready():
                return True
            if time.monotonic() >= deadline:
                return False
            stop.wait(POLL_S)
        return False

    def request_adaptation(self, timeout: float = 10.0) -> tuple[bool, str]:
        """Call the adaptation node's ``~/adapt`` service: whether it started a run, and its
        message."""
        if not self._adapt.wait_for_service(timeout_sec=timeout):
            return False, "the adaptation node offers no ~/adapt service"
        future = self._adapt.call_async(self._trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not future.done():
            return False, "~/adapt did not answer"
        return future.result().success, future.result().message
