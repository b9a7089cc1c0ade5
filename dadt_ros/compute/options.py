"""The compute options every command and node shares: one definition, read by the CLI
(:func:`add_compute_arguments`), the nodes' parameters and :func:`apply_compute_options`."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from dadt_ros.compute.cpu import probe_cpu
from dadt_ros.compute.device import DeviceError, check_device, choose_device, set_current_device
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
    "device": "device the models run on: auto takes the first CUDA GPU where torch sees one and "
    "spconv is a CUDA build, else the CPU; cpu; cuda or cuda:N (an error where it is missing)",
    "precision": "numeric precision of the dense BEV encoder and head: auto uses bf16 only on a "
    "CPU with native bf16 (AVX-512 BF16 or AMX) or a bf16 GPU, else fp32",
    "backend": "engine for the dense layers when serving: auto measures PyTorch (channels-last "
    "and NCHW) against ONNX Runtime once per machine and model and keeps the fastest",
    "threads": "intra-op compute threads (0: decide at run time from the cores this process may "
    "use and what runs beside it)",
}


@dataclass(frozen=True)
class ComputeOptions:
    """The compute choices of a command or node: precision, dense-layer backend, threads
    and device (``auto`` or 0: decided for the machine)."""

    precision: str = "auto"
    backend: str = "auto"
    threads: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        check_device(self.device)
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        resolve_threads(self.threads, 1)  # validates


def add_compute_arguments(parser: argparse.ArgumentParser, serving: bool = True) -> None:
    """``--device``, ``--precision``, ``--threads`` and (for commands that serve a model)
    ``--backend``."""
    parser.add_argument(
        "--device", type=device_argument, default="auto", metavar="DEVICE", help=HELP["device"]
    )
    parser.add_argument("--precision", choices=PRECISIONS, default="auto", help=HELP["precision"])
    if serving:
        parser.add_argument("--backend", choices=BACKENDS, default="auto", help=HELP["backend"])
    parser.add_argument("--threads", type=_threads, default=0, metavar="N", help=HELP["threads"])


def device_argument(text: str) -> str:
    """Argparse ``type=`` for ``--device``: the value checked, not yet resolved."""
    try:
        return check_device(text)
    except DeviceError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
        device=getattr(args, "device", "auto"),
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
    one line that says what was chosen and why, for the log. The device is resolved here
    (:func:`~dadt_ros.compute.device.choose_device`: an unavailable ``cuda`` raises
    :class:`~dadt_ros.compute.device.DeviceError` before anything changes) and read back with
    :func:`~dadt_ros.compute.device.current_device`."""
    global _current
    device = choose_device(options.device)
    _current = options
    set_current_device(device)
    set_precision_override(options.precision)
    threads = apply_threads(resolve_threads(options.threads, default_threads))
    follow = threads_follow_load(options.threads)
    govern_threads(threads if follow and not device.cuda else None, fixed=threads)
    features = None if device.cuda else probe_cpu()
    choice = choose_precision("auto", device.device, features)
    what = "requested" if options.precision != "auto" else "chosen"
    how = (
        f"up to {threads} threads, fewer while other work uses the cores"
        if follow and not device.cuda
        else f"{threads} threads"
    )
    return f"compute: device {device.summary()}; {choice.precision} {what} ({choice.reason}); {how}"
