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
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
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


def check_choices(
    config: dict[str, Any], choices: dict[str, tuple[str, ...]], error: type[Exception]
) -> None:
    """``error`` naming the first parameter whose value is not one of its choices."""
    for name, allowed in choices.items():
        if config[name] not in allowed:
            raise error(f"parameter {name} is {config[name]!r}; choose one of {', '.join(allowed)}")


class ManagedNode(LifecycleNode):
    """The transitions both nodes share. A subclass implements :meth:`_configure` (raising one
    of ``CONFIGURE_ERRORS`` fails the transition, reported in :attr:`transition_error`),
    :meth:`_release` (undoes what configure made, whatever part of it exists) and
    ``on_activate``, keeping its subscriptions in :attr:`active_subscriptions`.
    :meth:`close` does what ``shutdown`` does; call it before destroying the node."""

    CONFIGURE_ERRORS: tuple[type[Exception], ...] = (ValueError, OSError)

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.transition_error = ""  # why the last configure failed, for autostart to report
        self.active = False
        self.active_subscriptions: list[Any] = []

    # The two hooks each node defines (rclpy's LifecycleNode cannot also take ABCMeta).

    def _configure(self) -> None:
        """Check parameters, load the model, create publishers and services (the node's own)."""
        raise NotImplementedError(f"{type(self).__name__} must define _configure")

    def _release(self) -> None:
        """Undo :meth:`_configure`: stop threads, drop the model, publishers and services."""
        raise NotImplementedError(f"{type(self).__name__} must define _release")

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Run :meth:`_configure`; one of ``CONFIGURE_ERRORS`` releases what it made and fails
        the transition (the node stays unconfigured), with the reason logged and kept."""
        try:
            self._configure()
        except self.CONFIGURE_ERRORS as exc:
            self.transition_error = str(exc)
            self.get_logger().error(f"configure failed: {exc}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        self.transition_error = ""
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Mark the node active (it takes requests from now on) and enable its lifecycle
        publishers. A node's own ``on_activate`` subscribes first, then calls this."""
        self.active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the subscriptions :meth:`on_activate` made; the model stays loaded."""
        self._unsubscribe()
        self.get_logger().info("deactivated: no longer subscribed")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release what configure made (:meth:`_release`)."""
        self._release()
        self.get_logger().info("cleaned up: model unloaded")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Unsubscribe and release everything (:meth:`close`)."""
        self.close()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """After a failed transition: release everything and go back to unconfigured."""
        self.close()  # back to unconfigured with nothing running
        return super().on_error(state)

    def _unsubscribe(self) -> None:
        self.active = False
        for subscription in self.active_subscriptions:
            self.destroy_subscription(subscription)
        self.active_subscriptions = []

    def close(self) -> None:
        """Unsubscribe and release everything (the node may then be destroyed)."""
        self._unsubscribe()
        self._release()


def autostart(node: ManagedNode) -> str | None:
    """configure, then activate; why the first that fails failed (None when both succeed)."""
    for name, trigger in (
        ("configure", node.trigger_configure),
        ("activate", node.trigger_activate),
    ):
        if trigger() != TransitionCallbackReturn.SUCCESS:
            return node.transition_error or f"{name} failed"
    return None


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
            try:
                executor.spin()
            except Exception:
                # A SIGTERM that shuts the context down while the executor builds its wait set
                # surfaces as an RCLError ("context is not valid"), not as a shutdown.
                if node.context.ok():
                    raise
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
