"""Which device the models run on: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``, chosen at run time.

``auto`` takes the first CUDA GPU when PyTorch sees one *and* the installed spconv is a CUDA build
(the sparse 3D encoder of the SECOND-style models runs in spconv, whose CPU wheel has no CUDA
kernels), else the CPU. Asking for ``cuda`` where either is missing is an error that says which,
never a silent fall-back. The choice comes back as data, with its reason, for the log, the nodes'
``/diagnostics`` and ``dadt doctor``.

Probing imports torch (and spconv) only when a device is chosen, so option modules can import
this one without them. Tests replace :func:`probe_devices`' parts (``torch.cuda.*`` and
:func:`spconv_cuda_support`) to exercise every branch on any machine.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

#: The fixed values; ``cuda:N`` (N a GPU index) is allowed too.
DEVICE_NAMES = ("auto", "cpu", "cuda")
_CUDA_INDEX = re.compile(r"^cuda:(\d+)$")
#: Where the CUDA builds' install is described (the error messages point there).
INSTALL_DOC = "README.md, section 'GPU (optional)', and requirements-cuda.txt"


class DeviceError(ValueError):
    """A device option that cannot be honoured here (or is not a device at all)."""


def check_device(value: str) -> str:
    """``value`` if it is ``auto``, ``cpu``, ``cuda`` or ``cuda:N``; else :class:`DeviceError`."""
    if not isinstance(value, str):
        raise DeviceError(f"device must be a string (auto, cpu, cuda or cuda:N), got {value!r}")
    text = value.strip().lower()
    if text in DEVICE_NAMES or _CUDA_INDEX.match(text):
        return text
    raise DeviceError(f"device must be auto, cpu, cuda or cuda:N (N a GPU index), got {value!r}")


def device_problem(value: Any) -> str | None:
    """Why ``value`` is not a device option, or None (the option tables' check)."""
    try:
        check_device(value)
    except DeviceError as exc:
        return str(exc)
    return None


@dataclass(frozen=True)
class DeviceProbe:
    """What this process can run on. ``torch_cuda`` is the CUDA version torch was built for
    (None: a CPU build); ``spconv_cuda`` whether the installed spconv has CUDA kernels, with
    ``spconv_note`` naming the installed distribution (or why there is none)."""

    torch_version: str
    torch_cuda: str | None
    cuda_available: bool
    gpus: tuple[str, ...]
    spconv_cuda: bool
    spconv_note: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def spconv_cuda_support() -> tuple[bool, str]:
    """``(has CUDA kernels, which spconv)``. The CPU wheel (``spconv``) and the CUDA ones
    (``spconv-cu126`` ...) install the same module; its build constant tells them apart."""
    try:
        from spconv import __version__ as version
        from spconv.cppconstants import CPU_ONLY_BUILD
    except Exception as exc:  # not installed, or a build that does not load (driver, ABI)
        return False, f"spconv does not import ({type(exc).__name__}: {exc})"
    from importlib.metadata import packages_distributions

    names = ",".join(sorted(set(packages_distributions().get("spconv", []))) or ["spconv"])
    build = "CPU-only build" if CPU_ONLY_BUILD else "CUDA build"
    return not CPU_ONLY_BUILD, f"{names} {version}, {build}"


def probe_devices() -> DeviceProbe:
    """This process's devices now (cheap: no kernels run, no memory is allocated)."""
    import torch

    available = bool(torch.cuda.is_available())
    count = int(torch.cuda.device_count()) if available else 0
    gpus = tuple(str(torch.cuda.get_device_name(i)) for i in range(count))
    spconv_cuda, note = spconv_cuda_support()
    return DeviceProbe(
        torch_version=str(torch.__version__),
        torch_cuda=torch.version.cuda,
        cuda_available=available,
        gpus=gpus,
        spconv_cuda=spconv_cuda,
        spconv_note=note,
    )


@dataclass(frozen=True)
class DeviceChoice:
    """``device`` is ``cpu`` or ``cuda:N``; ``requested`` the option's value; ``reason`` why."""

    device: str
    requested: str
    reason: str
    probe: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def cuda(self) -> bool:
        return self.device.startswith("cuda")

    @property
    def torch_device(self) -> torch.device:
        import torch

        return torch.device(self.device)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        return f"{self.device} ({self.reason})"


def _no_torch_cuda(probe: DeviceProbe) -> str:
    if probe.torch_cuda is None:
        return f"torch {probe.torch_version} is a CPU build"
    return f"torch {probe.torch_version} (CUDA {probe.torch_cuda}) sees no usable GPU"


def choose_device(requested: str = "auto", probe: DeviceProbe | None = None) -> DeviceChoice:
    """The device for ``requested`` (``auto|cpu|cuda[:N]``) on this machine, or a
    :class:`DeviceError` saying why an explicit ``cuda`` cannot be had. This is what the CLI and
    the nodes call with their option's plain value."""
    requested = check_device(requested)
    if requested == "cpu":
        return DeviceChoice("cpu", requested, "cpu requested")
    probe = probe or probe_devices()
    facts = probe.as_dict()
    if requested == "auto":
        if not probe.cuda_available or not probe.gpus:
            return DeviceChoice("cpu", requested, f"auto: {_no_torch_cuda(probe)}", facts)
        if not probe.spconv_cuda:
            return DeviceChoice(
                "cpu",
                requested,
                f"auto: GPU {probe.gpus[0]} present, but {probe.spconv_note}: the sparse 3D "
                f"encoder cannot run there (install the CUDA builds: {INSTALL_DOC})",
                facts,
            )
        return DeviceChoice(
            "cuda:0", requested, f"auto: GPU {probe.gpus[0]}, {probe.spconv_note}", facts
        )
    index = 0 if requested == "cuda" else int(requested.split(":", 1)[1])
    if not probe.cuda_available or not probe.gpus:
        raise DeviceError(
            f"device {requested} requested, but {_no_torch_cuda(probe)} "
            f"(install the CUDA builds: {INSTALL_DOC}; or use device auto or cpu)"
        )
    if index >= len(probe.gpus):
        raise DeviceError(
            f"device {requested} requested, but this machine has {len(probe.gpus)} GPU(s): "
            f"cuda:0..cuda:{len(probe.gpus) - 1}"
        )
    if not probe.spconv_cuda:
        raise DeviceError(
            f"device {requested} requested, but {probe.spconv_note}: the sparse 3D encoder has "
            f"no CUDA kernels (install spconv's CUDA build: {INSTALL_DOC}; or use device cpu)"
        )
    return DeviceChoice(
        f"cuda:{index}",
        requested,
        f"{requested} requested: GPU {probe.gpus[index]}, {probe.spconv_note}",
        facts,
    )


_UNSET = DeviceChoice("cpu", "cpu", "no device option applied in this process: the CPU")
_current = _UNSET


def current_device() -> DeviceChoice:
    """The device :func:`dadt_ros.compute.options.apply_compute_options` chose for this process;
    the CPU where nothing chose one (library use, tests), so nothing moves to a GPU unasked."""
    return _current


def set_current_device(choice: DeviceChoice | None) -> None:
    """Record ``choice`` as this process's device (None: back to the unset CPU default)."""
    global _current
    _current = _UNSET if choice is None else choice
