"""The compute options every command and node shares: one definition, read by the CLI
(:func:`add_compute_arguments`), the nodes' parameters and :func:`apply_compute_options`."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from dadt_ros.compute.cpu import probe_cpu
from dadt_ros.compute.precision import PRECISIONS, choose_precision, set_precision_override
from dadt_ros.compute.threads import (
    apply_threads,
    govern_threads,
    resolve_threads,
    threads_follow_load,
)

#: Engines for the dense layers when serving (:mod:`dadt_ros.models.serving`).
BACKENDS = ("auto", "torch", "onnxruntime")

HELP = {
    "precision": "numeric precision of the dense BEV encoder and head: auto uses bf16 only on a "
    "CPU with native bf16 (AVX-512 BF16 or AMX) or a bf16 GPU, else fp32",
    "backend": "engine for the dense layers when serving: auto measures PyTorch (channels-last "
    "and NCHW) against ONNX Runtime once per machine and model and keeps the fastest",
    "threads": "intra-op compute threads (0: decide at run time from the cores this process may "
    "use and what runs beside it)",
}


@dataclass(frozen=True)
class ComputeOptions:
    precision: str = "auto"
    backend: str = "auto"
    threads: int = 0

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        resolve_threads(self.threads, 1)  # validates


def add_compute_arguments(parser: argparse.ArgumentParser, serving: bool = True) -> None:
    """``--precision``, ``--threads`` and (for commands that serve a model) ``--backend``."""
    parser.add_argument("--precision", choices=PRECISIONS, default="auto", help=HELP["precision"])
    if serving:
        parser.add_argument("--backend", choices=BACKENDS, default="auto", help=HELP["backend"])
    parser.add_argument("--threads", type=_threads, default=0, metavar="N", help=HELP["threads"])


def _threads(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def options_from_args(args: argparse.Namespace) -> ComputeOptions | None:
    """The compute options a parsed command line carries (None: the command has none)."""
    if not hasattr(args, "precision"):
        return None
    return ComputeOptions(
        precision=args.precision,
        backend=getattr(args, "backend", "auto"),
        threads=getattr(args, "threads", 0),
    )


_current = ComputeOptions()


def current_options() -> ComputeOptions:
    """What :func:`apply_compute_options` last set in this process (defaults before that)."""
    return _current


def set_current_options(options: ComputeOptions) -> None:
    """Record ``options`` as this process's without applying them (tests restore with it)."""
    global _current
    _current = options


def apply_compute_options(options: ComputeOptions, default_threads: int) -> str:
    """Make this process use ``options`` (threads default to ``default_threads``); returns the
    one line that says what was chosen and why, for the log."""
    global _current
    _current = options
    set_precision_override(options.precision)
    threads = apply_threads(resolve_threads(options.threads, default_threads))
    follow = threads_follow_load(options.threads)
    govern_threads(threads if follow else None)
    choice = choose_precision("auto", "cpu", probe_cpu())
    what = "requested" if options.precision != "auto" else "chosen"
    how = (
        f"up to {threads} threads, fewer while other work uses the cores"
        if follow
        else (f"{threads} threads")
    )
    return f"compute: {choice.precision} {what} ({choice.reason}); {how}"
