"""The ``dadt`` command. Each subcommand lives in its own module under :mod:`dadt_ros.commands`.

A command module defines ``register(subparsers)``, which adds its parser and sets
``func=handler`` via ``set_defaults``; ``handler(args)`` returns the process exit code.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from dadt_ros import __version__, commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dadt",
        description="DADT: adapt a LiDAR 3D detector to a new sensor from ~100 labelled frames.",
    )
    parser.add_argument("--version", action="version", version=f"dadt_ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        _apply_compute(args)
        return int(args.func(args) or 0)
    except (ValueError, OSError) as exc:
        # Bad input gets one clear line, not a traceback.
        print(f"dadt {args.command}: error: {exc}", file=sys.stderr)
        return 1


def _apply_compute(args: argparse.Namespace) -> None:
    """Commands that take ``--device``/``--precision``/``--threads`` get them applied before
    they run (an unavailable ``--device cuda`` is one error line here): a command alone on the
    machine uses every core it may run on."""
    from dadt_ros.compute.options import apply_compute_options, options_from_args

    options = options_from_args(args)
    if options is None:
        return
    from dadt_ros.compute.cpu import usable_cores

    line = apply_compute_options(options, default_threads=usable_cores())
    if not getattr(args, "json", False):
        print(line, file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
