"""DistributedDataParallel plumbing for ``torchrun``: process group, run folder, sampler.

``torchrun --standalone --nproc-per-node=K train.py ...`` starts K processes with
``RANK``/``WORLD_SIZE``/``LOCAL_RANK`` set; gloo serves CPU, nccl CUDA. Rank 0 alone
logs and writes files; every rank reads the same checkpoint on resume.
"""
from __future__ import annotations

import datetime
import math
import os
from dataclasses import dataclass
from typing import Iterator

import torch
import torch.distributed as dist
from torch.utils.data import Dataset, DistributedSampler


@dataclass(frozen=True)
class DistContext:
    """Where this process stands: ``rank`` of ``world_size``, its ``device``."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def world_from_env() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from the torchrun environment; (0, 1, 0) without it."""
    return (int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)),
            int(os.environ.get("LOCAL_RANK", 0)))


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> this process's CUDA device when present, else CPU; or an explicit name."""
    if name == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {name!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but CUDA is not available; use device=auto or cpu")
    if device.type == "cuda" and device.index is None:
        device = torch.device(f"cuda:{local_rank}")
    return device


def init_process_group(device: torch.device | None = None) -> None:
    """Join the torchrun process group once (no-op for a single process)."""
    _, world, _ = world_from_env()
    if world > 1 and not dist.is_initialized():
        cuda = (device.type == "cuda") if device is not None else torch.cuda.is_available()
        dist.init_process_group("nccl" if cuda else "gloo", timeout=datetime.timedelta(minutes=30))


def setup(device_name: str) -> DistContext:
    """The :class:`DistContext` of this process, joining the process group if needed."""
    rank, world, local = world_from_env()
    device = resolve_device(device_name, local)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    init_process_group(device)
    return DistContext(rank, world, local, device)


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def broadcast_object(obj, ctx: DistContext):
    """Rank 0's ``obj`` on every rank."""
    if not ctx.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def all_finite(value: torch.Tensor, ctx: DistContext) -> bool:
    """Whether ``value`` is finite on every rank."""
    ok = torch.isfinite(value.detach()).all().to(torch.float32).reshape(1)
    if ctx.distributed:
        dist.all_reduce(ok, op=dist.ReduceOp.MIN)
    return bool(ok.item() > 0)


def hydra_overrides_for_rank(argv: list[str], now: str | None = None) -> list[str]:
    """Extra Hydra overrides so all torchrun ranks share rank 0's run folder.

    Rank 0 picks ``outputs/train/<date>/<time>`` unless ``hydra.run.dir`` is given, and
    broadcasts it; the other ranks skip Hydra's config copy and job log. The process
    group joined here is reused by :func:`setup`. Empty for a single process.
    """
    rank, world, _ = world_from_env()
    if world <= 1:
        return []
    init_process_group()
    extra = []
    if not any(a.startswith("hydra.run.dir=") for a in argv):
        stamp = now or datetime.datetime.now().strftime("%Y-%m-%d/%H-%M-%S")
        box = [f"outputs/train/{stamp}"]
        dist.broadcast_object_list(box, src=0)
        extra.append(f"hydra.run.dir={box[0]}")
    if rank > 0:
        extra += ["hydra.output_subdir=null", "hydra/job_logging=disabled", "hydra/hydra_logging=disabled"]
    return extra


class ResumableSampler(DistributedSampler):
    """:class:`DistributedSampler` (shuffled by ``seed + epoch``) that can start mid-epoch.

    ``set_position(epoch, batches_done, batch_size)`` skips the batches this rank already
    trained on, so a resumed run sees exactly the samples an uninterrupted one would.
    Works without a process group (``num_replicas=1, rank=0``). ``block=k`` shuffles blocks
    of k consecutive items (``len(dataset)`` a multiple of k) and keeps each block together
    on one rank, in order: the copies of a scene of ``SyntheticPairs(scene_reuse=k)``.
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int, shuffle: bool = True,
                 block: int = 1):
        if isinstance(block, bool) or int(block) != block or block < 1 or len(dataset) % block:
            raise ValueError(f"block must be an integer >= 1 that divides the {len(dataset)} items, got {block!r}")
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed)
        self.skip, self.block = 0, int(block)
        if self.block > 1:    # every rank gets the same number of whole blocks (the first ones repeat)
            self.num_samples = math.ceil(len(dataset) // self.block / num_replicas) * self.block
            self.total_size = self.num_samples * num_replicas

    def set_position(self, epoch: int, batches_done: int, batch_size: int) -> None:
        self.set_epoch(epoch)
        self.skip = batches_done * batch_size

    def __iter__(self) -> Iterator[int]:
        if self.block == 1:
            return iter(list(super().__iter__())[self.skip:])
        n = len(self.dataset) // self.block
        if self.shuffle:
            blocks = torch.randperm(n, generator=torch.Generator().manual_seed(self.seed + self.epoch)).tolist()
        else:
            blocks = list(range(n))
        blocks = (blocks * math.ceil(self.total_size // self.block / n))[:self.total_size // self.block]
        mine = blocks[self.rank::self.num_replicas]
        return iter([b * self.block + j for b in mine for j in range(self.block)][self.skip:])

    def __len__(self) -> int:
        return max(self.num_samples - self.skip, 0)
