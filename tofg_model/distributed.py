"""Processes of a run: the device, and under ``torchrun`` the DDP process group (nccl on CUDA,
gloo on CPU) with sum-reductions that work on either."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as torch_dist

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``: CUDA if available, else CPU; ``cuda``: the process's GPU (its local rank)."""
    if name not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: this torch build sees no CUDA device")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


@dataclass(frozen=True)
class Dist:
    """This process's place in the run: rank of world_size (1 without torchrun) and its device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes files and prints."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """``values`` summed over the ranks (as is in a single process), on the CPU."""
        if not self.distributed:
            return values.detach().cpu()
        # nccl reduces CUDA tensors only; gloo takes CPU ones
        buffer = values.detach().to(self.device, copy=True)
        torch_dist.all_reduce(buffer, op=torch_dist.ReduceOp.SUM)
        return buffer.cpu()

    def any(self, flag: bool) -> bool:
        """Whether ``flag`` is set on some rank (every rank gets the same answer)."""
        return bool(self.sum(torch.tensor([float(flag)], dtype=torch.float64)).item() > 0)

    def barrier(self) -> None:
        """Wait until every rank gets here (e.g. until rank 0 has written a checkpoint)."""
        if self.distributed:
            torch_dist.barrier()


def start(device: str = "auto") -> Dist:
    """The process's ``Dist``: under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) the
    process group is initialised, with nccl on CUDA and gloo on CPU."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    resolved = resolve_device(device, local_rank)
    if world_size > 1 and not torch_dist.is_initialized():
        if resolved.type == "cuda":
            torch.cuda.set_device(resolved)
            torch_dist.init_process_group("nccl", device_id=resolved)
        else:
            torch_dist.init_process_group("gloo")
    return Dist(rank, world_size, local_rank, resolved)


def stop(dist: Dist) -> None:
    """Leave the process group (if ``start`` made one)."""
    if dist.distributed and torch_dist.is_initialized():
        torch_dist.destroy_process_group()
