"""The ``python -m dadt_ros.commands.X [--ros-args ...]`` entry of a command that is also a ROS
process (replay, record): ROS arguments go to rclpy, the rest to the command's parser."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable


def ros_entry_point(
    name: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace, list[str]], int],
    args: list[str] | None = None,
) -> int:
    """Parse ``args`` (default ``sys.argv[1:]``) less the ROS arguments, then ``run(options,
    argv)`` with the full argv for rclpy; a bad bag or option is one line on stderr, code 1."""
    from rclpy.utilities import remove_ros_args  # only this entry needs rclpy before running

    argv = list(sys.argv if args is None else [name, *args])
    parser = argparse.ArgumentParser(prog=f"python -m dadt_ros.commands.{name}")
    add_arguments(parser)
    options = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        return run(options, argv)
    except (ValueError, OSError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
