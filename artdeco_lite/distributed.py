"""Data-parallel training over several processes with ``torch.distributed`` (several GPUs, or several CPU processes).

Launch the usual way; the trainer reads the environment that ``torchrun`` sets (RANK, WORLD_SIZE, LOCAL_RANK,
MASTER_ADDR/PORT) and joins the process group itself::

    torchrun --standalone --nproc_per_node 4 -m artdeco_lite train --prompt "a wooden chair" --set device=cuda

What each of the N processes ("ranks") does, per step (:func:`artdeco_lite.train.train_detailizer`):

* its own random stream: the run's generator is seeded ``seed + rank * RANK_SEED_STRIDE`` (:func:`rank_seed`), so
  every rank draws its own training shape, camera group, background, t and noise; rank 0's stream is the
  one-process run's. The network init uses ``seed`` on every rank and is broadcast from rank 0 anyway;
* forward, render, SDS + mask loss and backward on its own sample, as one process would;
* :func:`average_gradients`: one all-reduce of all gradients (flattened), divided by N; every rank then takes the
  same AdamW step, so the weights stay identical. This is what ``DistributedDataParallel`` computes (it overlaps
  the all-reduce with the backward in buckets); the model is not wrapped so that its ``state_dict`` names and the
  trainer's code stay those of the one-process run;
* the logged losses are the mean over the ranks (:func:`average_scalars`); only rank 0 writes checkpoints,
  previews and the final detailizer (:attr:`DistContext.is_main`). A checkpoint holds every rank's RNG state
  (:func:`gather_rng_states`), so a resume with the same N continues every rank's stream exactly.

One step of N ranks sees N camera groups (the official batch of 8 views is 2 groups): the effective batch grows
with N at the same learning rate. CPU processes use the ``gloo`` backend, CUDA ones ``nccl`` (one GPU per rank,
``LOCAL_RANK``). Without a launcher (WORLD_SIZE unset or 1) every function here is a no-op.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["RANK_SEED_STRIDE", "DistContext", "setup", "shutdown", "is_main_process", "rank_seed",
           "broadcast_parameters", "average_gradients", "average_scalars", "gather_rng_states", "rank_rng_state"]

RANK_SEED_STRIDE = 1_000_003  # rank r seeds its generator with seed + r * this (a prime: runs with seeds 0, 1, ...
# and ranks 0, 1, ... do not share streams)


@dataclass(frozen=True)
class DistContext:
    """Where this process stands: ``rank`` of ``world_size`` (1: a plain one-process run)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes files and shows progress."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1


def setup(device: torch.device) -> DistContext:
    """Join the process group that the launcher's environment describes (idempotent), for a run on ``device``.

    CUDA: each rank uses GPU ``LOCAL_RANK`` and the ``nccl`` backend (so the device must be "cuda" or "auto",
    not "cuda:i"); CPU: ``gloo``. Returns the one-process context when WORLD_SIZE is unset or 1.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if world <= 1 and not dist.is_initialized():
        return DistContext(device=device)
    if device.type == "cuda":
        if device.index is not None:
            raise ValueError(f"device {device} names one GPU, but this is a {world}-process run: use device='cuda' "
                             "or 'auto' (each rank takes the GPU of its LOCAL_RANK)")
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return DistContext(dist.get_rank(), dist.get_world_size(), local, device)


def shutdown() -> None:
    """Leave the process group (at the end of a launched command); nothing without one."""
    if dist.is_initialized():
        dist.destroy_process_group()


def is_main_process() -> bool:
    """True in a one-process run and on rank 0 (for callers outside the trainer, e.g. the CLI writing files)."""
    return not dist.is_initialized() or dist.get_rank() == 0


def rank_seed(seed: int, ctx: DistContext) -> int:
    """The seed of rank ``ctx.rank``'s generator (rank 0: ``seed`` itself, the one-process stream)."""
    return int(seed) + ctx.rank * RANK_SEED_STRIDE


def broadcast_parameters(model: torch.nn.Module, ctx: DistContext) -> None:
    """Copy rank 0's parameters and buffers to every rank (as DDP does when it wraps a model)."""
    if ctx.active:
        with torch.no_grad():
            for t in [*model.parameters(), *model.buffers()]:
                dist.broadcast(t.data, src=0)


def average_gradients(model: torch.nn.Module, ctx: DistContext) -> None:
    """grad <- mean over the ranks of grad, for every parameter: one all-reduce of all gradients, flattened.

    A parameter without a gradient counts as a zero gradient (so every rank sends the same layout).
    """
    if not ctx.active:
        return
    params = [p for p in model.parameters() if p.requires_grad]
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    flat = torch.cat([p.grad.reshape(-1) for p in params])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= ctx.world_size
    offset = 0
    for p in params:
        n = p.grad.numel()
        p.grad.copy_(flat[offset:offset + n].view(p.grad.shape))
        offset += n


def average_scalars(info: dict, keys, ctx: DistContext) -> None:
    """``info[key]`` <- the mean over the ranks, in place, for the float entries ``keys`` (the logged losses)."""
    if not ctx.active:
        return
    vals = torch.tensor([float(info[k]) for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(vals, op=dist.ReduceOp.SUM)
    info.update(zip(keys, (vals / ctx.world_size).tolist()))


def gather_rng_states(state: dict, ctx: DistContext) -> dict:
    """Every rank's RNG ``state`` (:func:`artdeco_lite.checkpointing.capture_rng_state`) for rank 0's checkpoint:
    ``{"world_size": N, "rng_ranks": [state of rank 0, ..., rank N-1]}``; {} in a one-process run. Collective:
    every rank calls it."""
    if not ctx.active:
        return {}
    states = [None] * ctx.world_size
    dist.all_gather_object(states, state)
    return {"world_size": ctx.world_size, "rng_ranks": states}


def rank_rng_state(checkpoint: dict, ctx: DistContext, path) -> dict:
    """This rank's RNG state from a checkpoint; a ValueError if it was written by a run of another size."""
    saved = int(checkpoint.get("world_size", 1))
    if saved != ctx.world_size:
        raise ValueError(f"cannot resume from {path}: it was written by a run of {saved} process(es), this run has "
                         f"{ctx.world_size}; resume with the same --nproc_per_node")
    return checkpoint["rng_ranks"][ctx.rank] if ctx.active else checkpoint["rng"]
