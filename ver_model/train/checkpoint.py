"""Checkpoints: written atomically, loaded with weights_only=True, checked against the config."""
from __future__ import annotations

from pathlib import Path

import torch

from ver_sim.io import atomic_path
from ver_sim.scene.errors import InputError

FORMAT = "ver-sim-checkpoint-1"


class CheckpointError(InputError, RuntimeError):
    pass


def save(path: str | Path, **state) -> None:
    """Write atomically; a failed write (a full disk, say) is the disk's OSError naming `path`: torch's own writer
    reports it as "unexpected pos ...", so the file goes through a Python file object whose error it keeps."""
    with atomic_path(path) as tmp:
        try:
            with open(tmp, "wb") as f:
                torch.save({"format": FORMAT, **state}, f)
        except (OSError, RuntimeError) as e:
            cause = e if isinstance(e, OSError) else e.__context__
            if not isinstance(cause, OSError) or cause.errno is None:
                raise
            raise OSError(cause.errno, cause.strerror, str(path)) from None


def load(path: str | Path, kind: str | None = None, model_config: dict | None = None) -> dict:
    """Load a checkpoint; a truncated file, another kind or another model config is a clear error."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, pickle refused, ...
        raise CheckpointError(f"{path}: cannot be read ({type(e).__name__}: {e}); it may be truncated: "
                              f"delete it and train again ({_restart(path)})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a VER-Sim checkpoint (format {ck.get('format') if isinstance(ck, dict) else type(ck)})")
    if kind and ck.get("kind") != kind:
        raise CheckpointError(f"{path}: a {ck.get('kind')} checkpoint, expected {kind}")
    if kind in ("perception", "navigation"):
        for field, typ in (("config", dict), ("model", dict), ("step", int)):
            if not isinstance(ck.get(field), typ):
                raise CheckpointError(f"{path}: field {field!r} is missing or not a {typ.__name__}: the file was not "
                                      f"written by this project's training; train again")
    if model_config is not None:
        have = ck["config"]["model"]
        if kind == "perception":     # a key the checkpoint predates: the value it was made with
            from ..config import LEGACY_MODEL
            have = {**LEGACY_MODEL, **have}
        diff = {k: (have.get(k), v) for k, v in model_config.items() if _norm(have.get(k)) != _norm(v)}
        if diff:
            items = ", ".join(f"{k}: checkpoint {a!r} vs config {b!r}" for k, (a, b) in list(diff.items())[:5])
            raise CheckpointError(f"{path}: made with another model config ({items}); pass the config it was "
                                  f"trained with (--config {ck['config'].get('name')}) or train a new one")
    return ck


def _restart(path: Path) -> str:
    """What training does once a damaged checkpoint is deleted: a run keeps only its latest checkpoint
    (OUT/checkpoint.pt, replaced atomically), so it starts over; train_nav.py's DAgger stage starts from the
    pretraining checkpoint OUT/pretrain/checkpoint.pt where one exists."""
    pre = path.parent / "pretrain" / "checkpoint.pt"
    if path.name == "checkpoint.pt" and pre.exists():
        return (f"only the latest checkpoint is kept: train_nav.py, given the same --pretrain-steps, starts DAgger "
                f"again from the pretrained weights of {pre}")
    return "only the latest checkpoint is kept: training starts again from scratch"


def _norm(v):
    return list(v) if isinstance(v, tuple) else v
