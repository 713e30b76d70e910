"""train.py on several processes, started by torchrun: one rank per GPU (NCCL), or CPU processes (gloo).

    torchrun --standalone --nproc_per_node 4 train.py config/full_gpu.py

Every rank takes the steps one process would: each epoch walks the same permutation of the whole
training set in steps of batch_size samples, and each rank computes the rows of a step's batch that
it holds (batch_size / WORLD on average). The loss means are taken over the whole batch (its sample
counts summed over the ranks), so the ranks' losses add up to the batch's and the summed gradient
is the one a single process would take: the recipe (batch_size, learning rate, schedule) does not
change with the number of ranks, and two ranks match one (tests/test_distributed.py).

Which rows a rank holds: with fixed shards, every WORLD-th sample of the training split (every
rank reads the same folders); with online data, its share of every epoch's set, which it
generates itself (`swarmsign dataset --shard RANK/WORLD`, online.py).

Rank 0 loads checkpoints for everyone, evaluates, keeps the time (so that the schedule and the
stop come out the same everywhere) and alone writes out_dir; the other ranks print nothing.
Without torchrun (WORLD_SIZE unset or 1) none of this runs and train.py is a plain process.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import sys
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

# A rank waits at its next collective while the others generate or load their data, or while
# rank 0 evaluates: longer than the default timeout when a share of an online set is large.
TIMEOUT = dt.timedelta(hours=1)


class Ranks:
    """This process's place among the ranks and its device; a single process is rank 0 of 1, and
    every method then leaves train.py's single-process steps as they are."""

    def __init__(self, rank: int, world: int, device: torch.device):
        self.rank, self.world = rank, world
        self.device = device              # this rank's; collectives put their tensors there (NCCL takes CUDA ones only)
        self.samples = 0                  # the whole training set (hold)
        self.where: torch.Tensor | None = None

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    # ------------------------------------------------------------------ data

    def strided(self, samples: int) -> np.ndarray:
        """A fixed set's share: every WORLD-th sample from RANK."""
        return np.arange(self.rank, samples, self.world)

    def hold(self, owned: np.ndarray, samples: int) -> None:
        """This rank's rows are the samples `owned` (indices into the whole set of `samples`), in order."""
        if len(owned) == 0:
            raise ValueError(f"rank {self.rank} of {self.world} holds no training sample: fewer samples than ranks")
        self.samples = samples
        self.where = torch.full((samples,), -1, dtype=torch.long)
        self.where[torch.from_numpy(owned)] = torch.arange(len(owned))

    def rows(self, step: torch.Tensor) -> tuple[torch.Tensor, float]:
        """This rank's rows of a step's batch (`step`: indices into the whole set) and their weight.
        A rank that holds none of the batch still runs the step, since DDP sums every rank's
        gradient: on its first row with weight 0 (and not on an empty batch, which some CUDA
        kernels refuse)."""
        if not self.active:
            return step, 1.0
        local = self.where[step]
        local = local[local >= 0]
        return (local, 1.0) if len(local) else (torch.zeros(1, dtype=torch.long), 0.0)

    def totals(self, samples: int, cls: torch.Tensor, weight: float) -> tuple[int, torch.Tensor] | None:
        """The whole step batch's (samples, communicative samples): the loss means' denominators
        (model.losses); None for a single process, whose batch is the whole batch."""
        if not self.active:
            return None
        comm = (cls > 0).sum() * int(weight)
        dist.all_reduce(comm)
        return samples, comm

    # -------------------------------------------------------------- training

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """The module to train through: DDP sums the gradients in backward (it also gives every
        rank rank 0's parameters at the start). Checkpoints keep the bare model's state dict,
        without DDP's `module.` prefix, so they stay interchangeable with single-process ones."""
        if not self.active:
            return model
        return DistributedDataParallel(model, device_ids=[self.device.index] if self.device.type == "cuda" else None)

    def backward(self, loss: torch.Tensor, weight: float) -> None:
        """DDP averages the ranks' gradients; their losses add up to the batch's, so the factor
        WORLD turns the average into the sum."""
        (loss * (self.world * weight) if self.active else loss).backward()

    def sum(self, values: dict[str, float]) -> dict[str, float]:
        """Each key summed over the ranks (float64, so that a sum of losses loses nothing)."""
        if not self.active:
            return values
        t = torch.tensor(list(values.values()), dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return dict(zip(values, t.tolist()))

    def from_rank0(self, compute):
        """`compute()` on rank 0, its result handed to every rank (the others compute nothing)."""
        if not self.active:
            return compute()
        box = [compute() if self.main else None]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def load(self, path: str | Path) -> dict:
        """A checkpoint: read by rank 0 alone (only its machine need hold out_dir) and sent to the
        others, on the CPU, for each to move to its own device."""
        if not self.active:
            return torch.load(path, map_location=self.device, weights_only=False)
        return self.from_rank0(lambda: torch.load(path, map_location="cpu", weights_only=False))

    def check_in_step(self, model: torch.nn.Module) -> list[str]:
        """Every rank's parameter digest (params_digest), after each epoch; fails when they differ:
        the ranks would no longer train one model."""
        digests: list = [None] * self.world
        dist.all_gather_object(digests, params_digest(model))
        if len(set(digests)) > 1:
            raise RuntimeError(f"the ranks' parameters differ: {digests}")
        return digests

    def seed(self, seed: int, epoch: int) -> None:
        """Each rank's own random stream (dropout) for an epoch: the ranks start from one seed, for
        the same initial weights, and would otherwise draw the same masks; per epoch, so that a
        resumed run draws what an unbroken one would."""
        if self.active:
            torch.manual_seed(int(np.random.SeedSequence((seed, epoch, self.rank)).generate_state(1)[0]))


def params_digest(model: torch.nn.Module) -> str:
    """SHA-256 of the parameters' bytes in order: equal only for bit-identical weights."""
    h = hashlib.sha256()
    for p in model.parameters():
        h.update(p.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def start(device: torch.device) -> Ranks:
    """The process group from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR,
    MASTER_PORT) and this rank's device: its own GPU, cuda:LOCAL_RANK; NCCL between GPUs, gloo
    between CPU processes. A single process (no torchrun, or one rank) is rank 0 of 1 on `device`."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return Ranks(0, 1, device)
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))
        torch.cuda.set_device(device)
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=TIMEOUT)
    ranks = Ranks(dist.get_rank(), dist.get_world_size(), device)
    if not ranks.main:
        sys.stdout = open(os.devnull, "w")  # the run's log is rank 0's; errors still reach stderr
    return ranks


def stop(ranks: Ranks) -> None:
    if ranks.active:
        dist.destroy_process_group()
