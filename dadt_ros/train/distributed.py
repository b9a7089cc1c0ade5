"""torch.distributed set-up for ``torchrun`` launches: gloo on CPU, nccl on CUDA.

``torchrun`` exports RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; without them
(a plain ``dadt train``) everything runs as a single process.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def rank_device(device: torch.device | str, world_size: int, local_rank: int) -> torch.device:
    """The device of one process: ``device`` (resolved by ``--device``) for a single process.
    On CUDA with several processes each rank takes ``cuda:LOCAL_RANK``; a GPU index other than
    0 is refused there rather than shared by every rank."""
    device = torch.device(device)
    if device.type != "cuda" or world_size == 1:
        return device
    if device.index not in (None, 0):
        raise ValueError(
            f"device {device} with {world_size} processes: give device cuda (or auto); each rank "
            "takes cuda:LOCAL_RANK"
        )
    if local_rank >= torch.cuda.device_count():
        raise ValueError(
            f"rank {local_rank} would take cuda:{local_rank}, but this machine has "
            f"{torch.cuda.device_count()} GPU(s): start at most that many processes per node"
        )
    return torch.device("cuda", local_rank)


def init_distributed(backend: str | None = None, device: torch.device | str = "cpu") -> DistInfo:
    """Join the process group described by the environment (no-op for a single process), on
    ``device`` (:func:`rank_device`: a GPU per rank under torchrun)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = rank_device(device, world_size, local_rank)
    use_cuda = device.type == "cuda"
    if use_cuda:
        torch.cuda.set_device(device)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group(
            backend or ("nccl" if use_cuda else "gloo"), rank=rank, world_size=world_size
        )
    return DistInfo(rank, world_size, local_rank, device)


def cleanup_distributed() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_mean(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Average scalar logs over ranks (identity when not distributed)."""
    if not info.enabled or not values:
        return values
    keys = sorted(values)
    device = info.device if dist.get_backend() == "nccl" else torch.device("cpu")
    tensor = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(tensor)
    tensor /= info.world_size
    return dict(zip(keys, tensor.tolist(), strict=True))
