"""Helpers for tests that run ROS 2 processes: a node or command in a subprocess with the right
environment, and an in-process subscriber that collects messages. Every wait has a timeout.

Import it from node tests as ``from ros_harness import ...`` (pytest's rootdir mode puts each
test file's directory on ``sys.path``). Use the ``ros_domain`` fixture first: the environment
is copied from ``os.environ`` and must carry the test's own ``ROS_DOMAIN_ID``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from dadt_ros.paths import REPO_DIR

SHM_PROFILE = REPO_DIR / "config" / "fastdds_shm.xml"


def scaled(seconds: float) -> float:
    """A wait's upper bound times ``$DADT_TEST_TIMEOUT_SCALE`` (default 3): the bounds only
    cut failing runs short, so they stay generous for a 2-core machine under load."""
    return seconds * float(os.environ.get("DADT_TEST_TIMEOUT_SCALE", "3"))


def ros_env(**extra: str) -> dict[str, str]:
    """``os.environ`` plus the project's DDS settings: localhost only, Fast DDS, the
    shared-memory profile, unbuffered Python output. Refuses the default domain 0."""
    env = dict(os.environ)
    domain = env.get("ROS_DOMAIN_ID", "")
    if not domain or domain == "0":
        raise RuntimeError("set a test-unique ROS_DOMAIN_ID first (use the ros_domain fixture)")
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(SHM_PROFILE),
        PYTHONUNBUFFERED="1",
    )
    env.update(extra)
    return env


def dadt_command(*args: str) -> list[str]:
    """The argv of ``dadt ARGS`` run with this interpreter."""
    return [sys.executable, "-m", "dadt_ros.cli", *args]


def node_command(module: str, *args: str) -> list[str]:
    """The argv of ``python -m dadt_ros.nodes.MODULE ARGS``: a node without the whole CLI
    (quicker to start, and independent of the other subcommands' imports)."""
    return [sys.executable, "-m", f"dadt_ros.nodes.{module}", *args]


def tool_command(command: str, *args: str) -> list[str]:
    """The argv of ``python -m dadt_ros.commands.COMMAND ARGS``: a ROS tool (replay, record)
    without the whole CLI, taking ``--ros-args`` like a node."""
    return [sys.executable, "-m", f"dadt_ros.commands.{command}", *args]


def same_payload(received: bytes, sent: bytes) -> bool:
    """``sent`` byte for byte. Fast DDS may pad a serialised payload with zeros to a multiple
    of 4 bytes (it did over UDP, not over shared memory); CDR readers ignore them."""
    if received == sent:
        return True
    padding = received[len(sent) :]
    return (
        received.startswith(sent)
        and len(received) % 4 == 0
        and len(padding) < 4
        and not any(padding)
    )


class RosProcess:
    """A subprocess whose merged stdout/stderr is read line by line in a thread."""

    def __init__(self, argv: Sequence[str], env: dict[str, str] | None = None) -> None:
        self.argv = list(argv)
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self.proc = subprocess.Popen(
            self.argv,
            env=ros_env() if env is None else env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO_DIR,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._changed:
                self.lines.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def output(self) -> str:
        with self._changed:
            return "\n".join(self.lines)

    def wait_for_line(self, pattern: str, timeout: float = 20.0) -> re.Match:
        """The first output line matching ``pattern``; AssertionError on timeout or exit."""
        regex = re.compile(pattern)
        timeout = scaled(timeout)
        deadline = time.monotonic() + timeout
        seen = 0
        with self._changed:
            while True:
                for line in self.lines[seen:]:
                    match = regex.search(line)
                    if match:
                        return match
                seen = len(self.lines)
                remaining = deadline - time.monotonic()
                exited = self.proc.poll() is not None and not self._reader.is_alive()
                if remaining <= 0 or exited:
                    why = "exited" if exited else f"timed out after {timeout} s"
                    raise AssertionError(
                        f"{self.argv}: no line matching {pattern!r} ({why}); output:\n"
                        + "\n".join(self.lines)
                    )
                self._changed.wait(min(remaining, 0.2))

    def wait(self, timeout: float = 20.0) -> int:
        """The exit code once the process ends by itself; AssertionError (and a kill) on timeout."""
        timeout = scaled(timeout)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(
                f"{self.argv} still running after {timeout} s; output:\n{self.output()}"
            ) from None
        self._reader.join(5.0)
        return code

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` unless it has exited already, then wait for the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.wait(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)
        self._reader.join(5.0)


@contextmanager
def ros_process(
    argv: Sequence[str],
    *,
    ready: str | None = None,
    ready_timeout: float = 20.0,
    stop_signal: int = signal.SIGINT,
    stop_timeout: float = 10.0,
    expect_code: int | None = 0,
    env: dict[str, str] | None = None,
) -> Iterator[RosProcess]:
    """Run ``argv``; wait for an output line matching ``ready``; on leaving, send
    ``stop_signal`` if it still runs and assert it exits with ``expect_code`` (None: any).
    When the block raises, the process is killed and the error propagates."""
    process = RosProcess(argv, env)
    try:
        if ready is not None:
            process.wait_for_line(ready, ready_timeout)
        yield process
    except BaseException:
        process.kill()
        raise
    code = process.stop(stop_signal, stop_timeout)
    if expect_code is not None:
        assert code == expect_code, (
            f"{process.argv} exited with {code}, expected {expect_code}; output:\n"
            f"{process.output()}"
        )


@dataclass
class Received:
    """One collected message: the message (``bytes`` for raw subscriptions) and its times."""

    msg: Any
    received_ns: int  # time.time_ns() in the callback
    source_ns: int  # the publisher's DDS source timestamp


class Collector:
    """Messages collected per topic by :func:`collecting` (thread-safe reads)."""

    def __init__(self) -> None:
        self._messages: dict[str, list[Received]] = {}
        self._changed = threading.Condition()
        self.node: Any = None

    def add(self, topic: str, msg: Any, info: dict) -> None:
        item = Received(msg, time.time_ns(), int(info.get("source_timestamp") or 0))
        with self._changed:
            self._messages.setdefault(topic, []).append(item)
            self._changed.notify_all()

    def messages(self, topic: str) -> list[Received]:
        with self._changed:
            return list(self._messages.get(topic, []))

    def wait_until(self, predicate: Callable[[Collector], bool], timeout: float) -> bool:
        """Wait until ``predicate(self)`` holds; False after ``timeout`` (scaled) seconds."""
        deadline = time.monotonic() + scaled(timeout)
        with self._changed:
            while not predicate(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.1))
        return True

    def wait_for(self, topic: str, count: int, timeout: float = 10.0) -> list[Received]:
        """At least ``count`` messages of ``topic``, or what came within ``timeout``."""
        self.wait_until(lambda c: len(c._messages.get(topic, [])) >= count, timeout)
        return self.messages(topic)


@contextmanager
def collecting(
    topics: dict[str, type],
    *,
    qos: Any = 10,
    raw: bool = False,
    node_name: str = "test_collector",
) -> Iterator[Collector]:
    """Subscribe to ``topics`` (name -> message class) in a context of this block's own, spun
    in a background thread; collected messages are in the yielded :class:`Collector`."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ros_env()  # refuses to run on the default domain
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    collector = Collector()
    stop = threading.Event()
    node = executor = thread = None
    try:
        node = rclpy.create_node(node_name, context=context)
        collector.node = node
        for topic, cls in topics.items():
            node.create_subscription(
                cls, topic, lambda msg, info, t=topic: collector.add(t, msg, info), qos, raw=raw
            )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin() -> None:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.05)

        thread = threading.Thread(target=spin, daemon=True)
        thread.start()
        yield collector
    finally:
        stop.set()
        if thread is not None:
            thread.join(5.0)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def call_service(node: Any, srv_type: type, name: str, request: Any, timeout: float = 15.0) -> Any:
    """The response of ``name`` to ``request``, called from ``node`` (a :func:`collecting`
    node, spun in its thread); AssertionError when the service is absent or does not answer."""
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=scaled(timeout)), f"no service {name}"
        future = client.call_async(request)
        deadline = time.monotonic() + scaled(timeout)
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert future.done(), f"{name} did not answer within {timeout} s"
        return future.result()
    finally:
        node.destroy_client(client)


def namespaced_node(module: str, namespace: str, *params: str) -> list[str]:
    """The argv of node ``module`` in ``namespace`` (its names out of reach of another test on
    the same ROS_DOMAIN_ID) with ``-p`` for each of ``params`` ("name:=value")."""
    args = ["--ros-args", "-r", f"__ns:={namespace}"]
    for param in params:
        args += ["-p", param]
    return node_command(module, *args)
