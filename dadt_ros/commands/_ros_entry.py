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
    ros_argv)``; a bad bag or option is one line on stderr, code 1.

    Only what follows ``--ros-args`` goes to rclpy: rcl would also take a bare ``FROM:=TO``
    (the deprecated remapping syntax) for itself, and ``--remap FROM:=TO`` is the command's.
    """
    from rclpy.utilities import remove_ros_args  # only this entry needs rclpy before running

    argv = list(sys.argv if args is None else [name, *args])
    start = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    ros_argv = [argv[0], *argv[start:]]
    own = argv[1:start] + remove_ros_args(ros_argv)[1:]  # words after a closing "--"
    parser = argparse.ArgumentParser(prog=f"python -m dadt_ros.commands.{name}")
    add_arguments(parser)
    options = parser.parse_args(own)
    try:
        return run(options, ros_argv)
    except (ValueError, OSError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
