"""The numeric precision of the dense layers (BEV encoder and head), chosen at run time.

A model config's ``runtime.precision`` states a preference (``auto`` by default); a process-wide
override (``--precision`` on the CLI, the nodes' ``precision`` parameter) wins over it. ``auto``
is bf16 only where the device computes bf16 natively, else fp32. The sparse 3D encoder always
runs in fp32 (spconv has no bf16 CPU kernels).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from dadt_ros.compute.cpu import CpuFeatures, probe_cpu

if TYPE_CHECKING:
    import torch

PRECISIONS = ("auto", "fp32", "bf16")

_override: str = "auto"


@dataclass(frozen=True)
class PrecisionChoice:
    precision: str  # "fp32" or "bf16"
    reason: str

    @property
    def bf16(self) -> bool:
        return self.precision == "bf16"


def check_precision(value: str) -> str:
    if value not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {value!r}")
    return value


def set_precision_override(value: str) -> None:
    """Make every model built from now on in this process use ``value`` (``auto``: defer to the
    model config's preference, then to the machine)."""
    global _override
    _override = check_precision(value)


def precision_override() -> str:
    return _override


def config_preference(runtime: Mapping[str, Any]) -> str:
    """The preference a model config's ``runtime`` section states. Configs and checkpoints from
    before run-time selection say ``bf16: true``: that was a speed choice measured on one CPU, so
    it reads as ``auto``; ``bf16: false`` still asks for fp32."""
    if "precision" in runtime:
        return check_precision(str(runtime["precision"]))
    if "bf16" in runtime:
        return "auto" if runtime["bf16"] else "fp32"
    return "auto"


def choose_precision(
    preference: str = "auto",
    device: torch.device | str = "cpu",
    features: CpuFeatures | None = None,
) -> PrecisionChoice:
    """fp32 or bf16 for ``device``. The process override, when not ``auto``, replaces
    ``preference``; ``auto`` asks the device whether it has native bf16."""
    import torch  # here: importing the option names must not need torch

    wanted = _override if _override != "auto" else check_precision(preference)
    source = "override" if _override != "auto" else "requested"
    device = torch.device(device)
    if wanted == "fp32":
        return PrecisionChoice("fp32", f"fp32 {source}")
    if device.type == "cuda":
        # Not counting emulation: pre-Ampere GPUs "support" bf16 by running it slower than fp32.
        native = torch.cuda.is_available() and torch.cuda.is_bf16_supported(
            including_emulation=False
        )
        what = "the GPU has native bf16" if native else "the GPU lacks native bf16 (pre-Ampere)"
    else:
        features = features or probe_cpu()
        native = features.native_bf16
        what = (
            f"the CPU has native bf16 ({'AMX' if features.amx_tile else 'AVX-512 BF16'})"
            if native
            else f"the CPU lacks native bf16 (capability {features.capability}"
            + (f", oneDNN capped at {features.onednn_max_isa}" if features.onednn_max_isa else "")
            + ")"
        )
    if wanted == "bf16":
        note = "" if native else ", emulated: several times slower than fp32"
        return PrecisionChoice("bf16", f"bf16 {source}{note} ({what})")
    return PrecisionChoice("bf16" if native else "fp32", f"auto: {what}")
