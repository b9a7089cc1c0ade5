"""What the CPU under PyTorch can do natively. bf16 is fast only with native bf16 dot products
(AVX-512 BF16 or AMX); elsewhere PyTorch emulates it, several times slower than fp32."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

# oneDNN ISA caps (ONEDNN_MAX_CPU_ISA) that still allow native bf16 convolutions and matmuls.
_ONEDNN_BF16_ISAS = {
    "AVX512_CORE_BF16",
    "AVX10_1_512",
    "AVX512_CORE_AMX",
    "AVX10_1_512_AMX",
    "AVX512_CORE_AMX_FP16",
    "AVX10_1_512_AMX_FP16",
    "ALL",
}


@dataclass(frozen=True)
class CpuFeatures:
    """``capability`` is ATen's kernel dispatch level (``ATEN_CPU_CAPABILITY`` can lower it);
    ``avx512_bf16`` and ``amx_tile`` are what the hardware reports; ``onednn_max_isa`` is the
    cap set by ``ONEDNN_MAX_CPU_ISA`` (None: no cap)."""

    model_name: str
    cores: int
    capability: str
    avx512_bf16: bool
    amx_tile: bool
    onednn_max_isa: str | None

    @property
    def native_bf16(self) -> bool:
        """bf16 runs on native instructions in both ATen's kernels and oneDNN's."""
        hardware = self.avx512_bf16 or self.amx_tile
        aten = self.capability.upper().startswith("AVX512")
        onednn = self.onednn_max_isa is None or self.onednn_max_isa.upper() in _ONEDNN_BF16_ISAS
        return hardware and aten and onednn

    def as_dict(self) -> dict[str, object]:
        """The fields, and whether the CPU computes bf16 natively, JSON-ready."""
        return {**asdict(self), "native_bf16": self.native_bf16}


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, which containers and taskset narrow)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def _model_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def probe_cpu() -> CpuFeatures:
    """The features of this machine's CPU as PyTorch sees them now (cheap: no measurement)."""
    import torch  # here, so that option modules can import this package without torch

    return CpuFeatures(
        model_name=_model_name(),
        cores=usable_cores(),
        capability=str(torch.backends.cpu.get_cpu_capability()),
        avx512_bf16=bool(torch.cpu._is_avx512_bf16_supported()),
        amx_tile=bool(torch.cpu._is_amx_tile_supported()),
        onednn_max_isa=os.environ.get("ONEDNN_MAX_CPU_ISA") or None,
    )
