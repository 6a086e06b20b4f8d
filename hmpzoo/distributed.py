"""Several processes under torchrun: ranks, the process group, sharding, seeds and collectives.

    torchrun --nproc-per-node N -m hmpzoo train SPEC      # or: python -m torch.distributed.run ...
    torchrun --nproc-per-node N -m hmpzoo eval SPEC

torchrun starts N copies of the command and sets WORLD_SIZE, RANK, LOCAL_RANK, LOCAL_WORLD_SIZE,
MASTER_ADDR and MASTER_PORT in each. `init(device)` joins them in one process group: NCCL when the
rank's device is a GPU, gloo on the CPU (the mujoco backend, warp's CPU device, CI). Without torchrun
(WORLD_SIZE unset or 1) nothing is initialised and every helper here is the identity or a no-op, so
single-process code paths are unchanged bit for bit.

What a rank owns (`shard_run_spec`): `num_envs / N` of the spec's envs (an error unless N divides
it), its own device (`cuda:LOCAL_RANK` for warp on GPUs; the CPU for mujoco), the seed `seed + rank`
(rank 0 keeps the spec's seed), and, for the mujoco backend with `threads: 0`, the host's cores split
between the ranks on it. Global env `rank * (num_envs / N) + i` is env i of that rank (`env_offset`).

Collectives: sums and means in place (`all_reduce_sum_`, `all_reduce_mean_`, `all_reduce_gradients_`),
broadcasts from rank 0 (`broadcast_`, `broadcast_module_`, `broadcast_object`, `agree`), gathers to
rank 0 (`gather_objects`, `gather_tensors`), `barrier` and `shutdown`. Tensors must lie on the device
the group was initialised for (CUDA tensors under NCCL).
"""

from __future__ import annotations

import atexit
import hashlib
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from typing import TYPE_CHECKING, Any, TypeVar

import torch
import torch.distributed as tdist
from torch import Tensor, nn

from hmpzoo.cli.errors import UserError

if TYPE_CHECKING:
    from hmpzoo.sim.config import SimSpec
    from hmpzoo.specs.run import RunSpec

S = TypeVar("S", bound="RunSpec")
TIMEOUT = timedelta(minutes=10)  # a collective that waits longer than this ends the run with an error


class DistributedError(UserError):
    """A torchrun setting or a spec that cannot be split across the ranks; str() is the whole message."""


@dataclass(frozen=True)
class RankInfo:
    """Where this process stands among torchrun's: world size, global rank, rank on this host, ranks on it."""

    world_size: int = 1
    rank: int = 0
    local_rank: int = 0
    local_world_size: int = 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _int_env(name: str, default: int) -> int:
    v = os.environ.get(name)
    if v in (None, ""):
        return default
    try:
        return int(v)
    except ValueError:
        raise DistributedError(f"{name}={v!r} is not an integer (torchrun sets it)") from None


def from_env() -> RankInfo:
    """The RankInfo torchrun's variables describe (WORLD_SIZE, RANK, LOCAL_RANK, LOCAL_WORLD_SIZE)."""
    world = _int_env("WORLD_SIZE", 1)
    info = RankInfo(world, _int_env("RANK", 0), _int_env("LOCAL_RANK", 0), _int_env("LOCAL_WORLD_SIZE", world))
    if world < 1 or not 0 <= info.rank < world:
        raise DistributedError(f"RANK={info.rank} is not in 0..WORLD_SIZE-1 (WORLD_SIZE={world})")
    if not 0 <= info.local_rank < info.local_world_size <= world:
        raise DistributedError(f"LOCAL_RANK={info.local_rank}, LOCAL_WORLD_SIZE={info.local_world_size} "
                               f"do not fit WORLD_SIZE={world}")  # fmt: skip
    return info


def is_initialized() -> bool:
    """True when this process is one rank of an initialised process group."""
    return tdist.is_available() and tdist.is_initialized()


def info() -> RankInfo:
    """This process's RankInfo: the process group's when initialised, else RankInfo() (one process)."""
    if not is_initialized():
        return RankInfo()
    env = from_env()
    return RankInfo(tdist.get_world_size(), tdist.get_rank(), env.local_rank, env.local_world_size)


def world_size() -> int:
    return tdist.get_world_size() if is_initialized() else 1


def rank() -> int:
    return tdist.get_rank() if is_initialized() else 0


def is_main() -> bool:
    """Rank 0 (or the only process): the one that logs and writes checkpoints and results."""
    return rank() == 0


# ----------------------------------------------------------------------------- the process group


def rank_device(sim: SimSpec, ranks: RankInfo | None = None) -> str:
    """The device this rank simulates and learns on: the CPU for mujoco and warp-on-CPU; under torchrun
    a warp spec on CUDA gives `cuda:LOCAL_RANK` (whatever index the spec names), else the spec's device."""
    ranks = ranks or from_env()
    if sim.backend == "mujoco" or not sim.device.startswith("cuda"):
        return "cpu"
    return f"cuda:{ranks.local_rank}" if ranks.world_size > 1 else sim.device


def init(device: str | torch.device = "cpu") -> RankInfo:
    """Join torchrun's process group (once; later calls return the same RankInfo). No-op without torchrun.

    Backend: NCCL for a CUDA device (which becomes the current device), gloo otherwise. The group is
    destroyed at interpreter exit if `shutdown` was not called.
    """
    env = from_env()
    if env.world_size == 1:
        return env
    if is_initialized():
        if tdist.get_world_size() != env.world_size:
            raise DistributedError(f"a process group of {tdist.get_world_size()} ranks is initialised, "
                                   f"WORLD_SIZE says {env.world_size}")  # fmt: skip
        return info()
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available() or env.local_rank >= torch.cuda.device_count():
            n = torch.cuda.device_count() if torch.cuda.is_available() else 0
            raise DistributedError(f"rank {env.rank} needs cuda:{env.local_rank}, this host has {n} GPU(s): "
                                   "start at most that many processes a node")  # fmt: skip
        torch.cuda.set_device(device)
        tdist.init_process_group("nccl", rank=env.rank, world_size=env.world_size, timeout=TIMEOUT, device_id=device)
    else:
        tdist.init_process_group("gloo", rank=env.rank, world_size=env.world_size, timeout=TIMEOUT)
    atexit.register(_destroy)
    return env


def _destroy() -> None:
    if is_initialized():
        tdist.destroy_process_group()


def shutdown() -> None:
    """Wait for every rank, then leave the process group (no-op when none is initialised)."""
    if is_initialized():
        tdist.barrier()
        tdist.destroy_process_group()


@contextmanager
def session(device: str | torch.device = "cpu") -> Iterator[RankInfo]:
    """`init(device)` for the block; on a clean exit every rank waits for the others before leaving.

    On an exception the group is torn down without waiting (the other ranks are ended by torchrun).
    """
    ranks = init(device)
    try:
        yield ranks
    except BaseException:
        _destroy()
        raise
    shutdown()


def barrier() -> None:
    if is_initialized():
        tdist.barrier()


# ----------------------------------------------------------------------------- sharding and seeds


def shard_num_envs(num_envs: int, world: int | None = None) -> int:
    """num_envs / world, the envs of one rank; DistributedError unless world divides num_envs."""
    world = world_size() if world is None else world
    if num_envs % world:
        hint = max(world, num_envs // world * world)
        raise DistributedError(f"num_envs {num_envs} cannot be split across {world} ranks: choose a multiple "
                               f"of {world} (e.g. {hint})")  # fmt: skip
    return num_envs // world


def env_offset(local_num_envs: int) -> int:
    """The global index of this rank's env 0: rank * local_num_envs."""
    return rank() * local_num_envs


def rank_seed(seed: int) -> int:
    """This rank's seed: seed + rank (rank 0, and a single process, keep `seed`)."""
    return seed + rank()


def shard_sim(sim: SimSpec) -> SimSpec:
    """This rank's part of a simulation spec: num_envs / N envs on `rank_device`; mujoco `threads: 0`
    (one a core) becomes the host's cores / ranks on the host. The spec itself when there is one process."""
    ranks = info()
    if ranks.world_size == 1:
        return sim
    update: dict[str, Any] = {"num_envs": shard_num_envs(sim.num_envs, ranks.world_size),
                              "device": rank_device(sim, ranks)}  # fmt: skip
    if sim.backend == "mujoco" and sim.threads == 0:
        update["threads"] = max(1, (os.cpu_count() or 1) // ranks.local_world_size)
    return type(sim).model_validate({**sim.model_dump(), **update})


def shard_run_spec(spec: S) -> S:
    """This rank's copy of a run spec: `shard_sim(spec.sim)` and `rank_seed(spec.seed)`. Identity alone."""
    if world_size() == 1:
        return spec
    return spec.model_copy(update={"sim": shard_sim(spec.sim), "seed": rank_seed(spec.seed)})


def multi_gpu_cfg() -> dict | None:
    """rsl-rl-lib's `multi_gpu` configuration for this rank (None for one process): rsl-rl's PPO then
    all-reduces gradients and the KL and broadcasts the learning rate through the process group."""
    ranks = info()
    if ranks.world_size == 1:
        return None
    return {"global_rank": ranks.rank, "local_rank": ranks.local_rank, "world_size": ranks.world_size}


# ----------------------------------------------------------------------------- collectives


def all_reduce_sum_(t: Tensor) -> Tensor:
    """Sum t over the ranks, in place; returns t."""
    if is_initialized():
        tdist.all_reduce(t, op=tdist.ReduceOp.SUM)
    return t


def all_reduce_mean_(t: Tensor) -> Tensor:
    """Mean of t over the ranks, in place (floating t); returns t."""
    if is_initialized():
        tdist.all_reduce(t, op=tdist.ReduceOp.SUM)
        t.div_(tdist.get_world_size())
    return t


def all_reduce_gradients_(params: Iterable[nn.Parameter]) -> None:
    """Average the gradients of `params` over the ranks (one flat all-reduce); parameters without a
    gradient are skipped (every rank must skip the same ones)."""
    if not is_initialized():
        return
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    all_reduce_mean_(flat)
    for g, v in zip(grads, flat.split([g.numel() for g in grads]), strict=True):
        g.copy_(v.view_as(g))


def broadcast_(t: Tensor, src: int = 0) -> Tensor:
    """Overwrite t with rank `src`'s value, in place (bool tensors travel as uint8); returns t."""
    if not is_initialized():
        return t
    if t.dtype == torch.bool:
        u = t.to(torch.uint8)
        tdist.broadcast(u, src=src)
        t.copy_(u.bool())
    elif t.is_contiguous():
        tdist.broadcast(t, src=src)
    else:
        c = t.contiguous()
        tdist.broadcast(c, src=src)
        t.copy_(c)
    return t


@torch.no_grad()
def broadcast_module_(module: nn.Module, src: int = 0) -> nn.Module:
    """Give every rank rank `src`'s parameters and buffers (the whole state dict), in place."""
    if is_initialized():
        for t in module.state_dict(keep_vars=True).values():
            broadcast_(t.data if isinstance(t, nn.Parameter) else t, src)
    return module


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank `src`'s (picklable) object, on every rank."""
    if not is_initialized():
        return obj
    box = [obj]
    tdist.broadcast_object_list(box, src=src)
    return box[0]


def agree(flag: bool) -> bool:
    """Rank 0's flag on every rank: decisions that must be the same everywhere (stop on a time budget)."""
    return bool(broadcast_object(bool(flag))) if is_initialized() else bool(flag)


def gather_objects(obj: Any) -> list[Any] | None:
    """[rank 0's obj, rank 1's, ...] on rank 0, None on the others; [obj] for one process."""
    if not is_initialized():
        return [obj]
    out: list[Any] | None = [None] * tdist.get_world_size() if is_main() else None
    tdist.gather_object(obj, out, dst=0)
    return out


def gather_tensors(t: Tensor) -> Tensor | None:
    """The ranks' tensors concatenated along dim 0 in rank order, on rank 0 (None on the others).

    The ranks' tensors may differ in their first dimension, not in the others (nor in dtype or device).
    """
    if not is_initialized():
        return t
    world = tdist.get_world_size()
    n = torch.tensor([t.shape[0]], device=t.device, dtype=torch.long)
    sizes = [torch.zeros_like(n) for _ in range(world)]
    tdist.all_gather(sizes, n)
    counts = [int(s) for s in sizes]
    padded = t.new_zeros((max(counts), *t.shape[1:]))
    padded[: t.shape[0]] = t
    parts = [torch.empty_like(padded) for _ in range(world)]
    tdist.all_gather(parts, padded)
    if not is_main():
        return None
    return torch.cat([p[:c] for p, c in zip(parts, counts, strict=True)])


# ----------------------------------------------------------------------------- consistency


def state_sha256(modules: dict[str, nn.Module]) -> str:
    """sha256 over the modules' state dicts: names, dtypes, shapes and the tensors' bytes (CPU copies), in
    state-dict order. Equal digests mean bitwise-equal parameters and buffers."""
    h = hashlib.sha256()
    for name, mod in modules.items():
        for k, v in mod.state_dict().items():
            t = v.detach().cpu().contiguous()
            h.update(f"{name}.{k}:{t.dtype}:{tuple(t.shape)};".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def check_same(digest: str, what: str) -> str:
    """Raise DistributedError unless every rank holds the same digest (of `what`); returns it."""
    if not is_initialized():
        return digest
    digests = [None] * tdist.get_world_size()
    tdist.all_gather_object(digests, digest)
    if len(set(digests)) > 1:
        ranks = ", ".join(f"rank {r}: {d[:12]}" for r, d in enumerate(digests))
        raise DistributedError(f"{what} differ across ranks ({ranks}): the ranks fell out of step")
    return digest
