"""Process plumbing shared by the nodes and commands that own their ROS context: signals turned into
a stop event, a node in a context of its own, parameter descriptors, and the start of the managed
(``rclpy.lifecycle``) nodes: ``autostart`` walks them to active, else they wait unconfigured for
a lifecycle manager."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Protocol

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """Set ``stop`` on SIGINT/SIGTERM while inside (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda *_: stop.set())
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextmanager
def ros_node(name: str, ros_args: list[str] | None = None) -> Iterator[Node]:
    """A node in a context of its own, shut down on exit. rclpy's signal handlers stay off:
    the caller turns signals into a clean stop with :func:`stop_on_signals`."""
    context = Context()
    rclpy.init(args=ros_args, context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = Node(name, context=context)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


def parameter_descriptor(
    description: str,
    *,
    float_range: tuple[float, float] | None = None,
    int_range: tuple[int, int] | None = None,
    choices: tuple[str, ...] | None = None,
    read_only: bool = True,
) -> ParameterDescriptor:
    """A declared parameter's descriptor: description, range or choices, read-only by default."""
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if float_range is not None:
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=float_range[0], to_value=float_range[1], step=0.0)
        ]
    if int_range is not None:
        descriptor.integer_range = [
            IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)
        ]
    if choices is not None:
        descriptor.additional_constraints = f"one of: {', '.join(choices)}"
    return descriptor


AUTOSTART = "autostart"


def declare_autostart(node: Node) -> bool:
    """Declare ``autostart`` (read-only, default true) and return it."""
    descriptor = parameter_descriptor(
        "Configure and activate at start (plain ros2 run); false: wait unconfigured for a "
        "lifecycle manager"
    )
    return bool(node.declare_parameter(AUTOSTART, True, descriptor).value)


class ManagedNode(Protocol):
    """What :func:`run_managed` needs of a node: a lifecycle node that says why its last
    transition failed and stops its threads on :meth:`close`."""

    transition_error: str

    def trigger_configure(self) -> TransitionCallbackReturn: ...
    def trigger_activate(self) -> TransitionCallbackReturn: ...
    def get_parameter(self, name: str) -> rclpy.parameter.Parameter: ...
    def close(self) -> None: ...
    def destroy_node(self) -> None: ...


def autostart(node: ManagedNode) -> str | None:
    """configure, then activate; why the first that fails failed (None when both succeed)."""
    for name, trigger in (("configure", node.trigger_configure), ("activate", node.trigger_activate)):
        if trigger() != TransitionCallbackReturn.SUCCESS:
            return node.transition_error or f"{name} failed"
    return None


def transition(ok: bool) -> TransitionCallbackReturn:
    return TransitionCallbackReturn.SUCCESS if ok else TransitionCallbackReturn.FAILURE


def run_managed(
    make_node: Callable[[], ManagedNode],
    name: str,
    args: list[str] | None,
    errors: tuple[type[BaseException], ...],
    threads: int = 2,
) -> int:
    """A node's ``main``: create it, autostart it where asked (exit 1 with the reason when that
    fails), spin until SIGINT/SIGTERM, and stop it cleanly. ``errors`` exit 1 with a message."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = make_node()
        if node.get_parameter(AUTOSTART).value:
            problem = autostart(node)
        else:
            problem = None
            node.get_logger().info("autostart is false: waiting unconfigured (lifecycle services)")
        if problem is not None:
            print(f"{name}: error: {problem}", file=sys.stderr)
            code = 1
        else:
            executor = MultiThreadedExecutor(num_threads=threads)
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGINT / SIGTERM: rclpy has shut the context down; a normal stop
    except errors as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code

