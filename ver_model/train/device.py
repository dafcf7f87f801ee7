"""Devices for training and evaluation: `--device auto|cpu|cuda[:i]`, bf16 autocast on CUDA, and the
process group under torchrun (nccl on GPUs with one GPU per rank from LOCAL_RANK, gloo on the CPU)."""
from __future__ import annotations

import os
import sys
from contextlib import nullcontext

import torch

from ver_sim.scene.errors import InputError


class DeviceError(InputError):
    """A --device this machine does not have (one line and exit code 2, as every input error)."""


def resolve_device(name: str = "auto") -> torch.device:
    """auto takes CUDA where there is one (LOCAL_RANK's GPU under torchrun), else the CPU; a device the machine
    lacks is a DeviceError."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DeviceError(f"--device {name}: this torch build sees no CUDA device (use --device cpu or auto)")
        if name == "cuda" and "LOCAL_RANK" in os.environ:
            name = f"cuda:{int(os.environ['LOCAL_RANK'])}"
        try:
            dev = torch.device(name)
        except RuntimeError:
            raise DeviceError(f"--device {name!r}: write auto, cpu, cuda or cuda:i (i a GPU index)") from None
        if dev.index is not None and not 0 <= dev.index < torch.cuda.device_count():
            raise DeviceError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA devices "
                              f"(cuda:0 .. cuda:{torch.cuda.device_count() - 1})")
        torch.cuda.set_device(dev)
        return dev
    if name != "cpu":
        raise DeviceError(f"--device must be auto, cpu or cuda[:i], got {name!r}")
    return torch.device("cpu")


def autocast(device: torch.device, amp: bool):
    """bf16 autocast on CUDA when `amp`; nothing on the CPU."""
    if amp and torch.device(device).type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return nullcontext()


def init_distributed(backend: str | None = None) -> tuple[int, int]:
    """(rank, world size) under torchrun, initialising the process group once (default backend: nccl
    with CUDA, else gloo); (0, 1) without it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend or ("nccl" if torch.cuda.is_available() else "gloo"))
    rank = torch.distributed.get_rank() if world > 1 else 0
    return rank, world


def close_distributed() -> None:
    """Destroy the process group, if any, while the interpreter is alive. A gloo rank that exits without it can
    die of SIGABRT at interpreter shutdown (its worker threads still hold tensors: pytorch/pytorch#179291);
    a training script's last act once it has succeeded. After an error the rank just exits and torchrun ends the
    others: a destroy there could wait on a peer blocked in a collective (nccl). Under gloo the ranks first meet
    at a barrier, so that none tears its connections down while a peer still works (a fresh-clone CI run of
    2026-12-18 saw rank 1 of the two-rank perception test abort with "terminate called without an active
    exception" after its last step; once in many runs, not reproduced alone)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        if torch.distributed.get_backend() == "gloo":
            torch.distributed.barrier()
        torch.distributed.destroy_process_group()


def end_distributed_run() -> None:
    """A training script's last act once it has succeeded: nothing without a process group; under nccl,
    close_distributed; under gloo, the ranks meet at a barrier, stdout and stderr are flushed and the process ends
    with status 0 at once (os._exit), neither destroying the group nor finalising the interpreter. The barrier and
    the destroy of close_distributed were not enough: a fresh-clone CI run of 2026-12-24 saw rank 1 of the two-rank
    perception test abort again with "terminate called without an active exception" after all three steps, the
    checkpoint and the log were written (gloo's C++ threads torn down with the interpreter, pytorch/pytorch#179291).
    Every file the scripts write is closed (or written atomically) before this."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return
    if torch.distributed.get_backend() != "gloo":
        close_distributed()
        return
    torch.distributed.barrier()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
