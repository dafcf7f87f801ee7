"""Provenance that is checked: what made a VER (a perception checkpoint at a level, or the oracle), recorded where
it is written (feature files, navigation checkpoints) and compared where it is used; a mismatch is one
CheckpointError that names both values and the fix.

The identity of a perception checkpoint is `perception_digest`: the sha256 of its weights (every state-dict entry's
name, dtype, shape and bytes, in name order). It changes whenever training goes on; it is the same for a copy that
differs only in what does not touch the weights (`fit_threshold.py --save-best`'s readout, the optimiser state).
A VER source (`source`) is a dict: kind ("perception", "oracle", "oracle_share", "oracle+rooms", or None: unknown),
for a perception source its perception_digest, perception_ckpt and level (and live: True in live mode), its shape
(C, Z, Y, X), and for a feature cache the digest of its files (ver_sim.dataset.feature_source). A field that an old
file or checkpoint lacks is unknown: its comparison is skipped (with one warning)."""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import torch

from .train.checkpoint import CheckpointError

_warned: set[str] = set()


def warn_once(msg: str) -> None:
    if msg not in _warned:
        _warned.add(msg)
        print(f"warning: {msg}", file=sys.stderr)


def perception_digest(model) -> str:
    """The sha256 of a perception model's weights (computed once per model)."""
    have = getattr(model, "_weights_digest", None)
    if have is None:
        h = hashlib.sha256()
        for k, t in sorted(model.state_dict().items()):
            t = t.detach().cpu().contiguous()
            h.update(f"{k}|{t.dtype}|{tuple(t.shape)}|".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        have = model._weights_digest = h.hexdigest()
    return have


def live_source(model, path, level: int) -> dict:
    """The VER source of live mode: the perception model of checkpoint `path` at `level`."""
    from .encoder import level_shapes

    shapes = level_shapes(model.cfg.model)
    if not 0 <= int(level) < len(shapes):
        raise CheckpointError(f"{path}: level {level}: the model has levels 0 to {len(shapes) - 1} ({shapes})")
    return {"kind": "perception", "live": True, "perception_digest": perception_digest(model),
            "perception_ckpt": str(path), "level": int(level),
            "shape": [int(model.cfg.model.dim), *shapes[int(level)]]}


def short(v) -> str:
    return v[:12] if isinstance(v, str) and len(v) == 64 else repr(v)


def describe(src: dict | None) -> str:
    """A source in words: 'perception checkpoint 1a2b3c4d5e6f (runs/p/checkpoint.pt) at level 0', 'oracle', ..."""
    if not src or not src.get("kind"):
        return "unknown features"
    if src["kind"] not in ("perception", "views"):
        return src["kind"]
    d = src.get("perception_digest")
    where = f" ({src['perception_ckpt']})" if src.get("perception_ckpt") else ""
    lvl = "" if src.get("level") is None else f" at level {src['level']}"
    what = "the views of perception checkpoint" if src["kind"] == "views" else "perception checkpoint"
    return f"{what} {short(d) if d else 'of unknown digest'}{where}{lvl}"


def source_mismatch(have: dict | None, given: dict | None) -> str | None:
    """Why the VER source `given` is not the recorded `have` (None: it is, or the record cannot tell). The kinds, and
    for perception the checkpoint digest and the level, are compared; never the folder: features of other scans
    exported by the same checkpoint at the same level are the same source."""
    if not have or not given or not have.get("kind") or not given.get("kind"):
        return None
    if have["kind"] != given["kind"]:
        return f"kind {have['kind']!r} vs {given['kind']!r}"
    if have["kind"] not in ("perception", "views"):
        return None
    a, b = have.get("perception_digest"), given.get("perception_digest")
    if a and b and a != b:
        return f"perception checkpoint digest {short(a)} vs {short(b)}"
    a, b = have.get("level"), given.get("level")
    if a is not None and b is not None and int(a) != int(b):
        return f"level {a} vs {b}"
    return None


def check_source(path, recorded: dict | None, given: dict, what: str, fix: str) -> None:
    """Refuse a VER source other than the one the checkpoint at `path` recorded (config.feature_source); a
    checkpoint or features that record none are not checked (one warning)."""
    if not recorded:
        warn_once(f"{path}: the checkpoint records no feature source (it predates the record): the features' "
                  "source is not checked")
        return
    why = source_mismatch(recorded, given)
    if why:
        raise CheckpointError(f"{path}: trained on {describe(recorded)}, {what} {describe(given)} ({why}): {fix}")
    if recorded.get("kind") == "perception" and (not recorded.get("perception_digest")
                                                 or not given.get("perception_digest")):
        warn_once(f"{path}: the perception checkpoint behind the features is not recorded on both sides "
                  f"({describe(recorded)} vs {describe(given)}): not checked")


def check_shape(path, agent_cfg, shape, what: str) -> None:
    """The features' (C, Z, Y, X) against the agent's (feat_dim, volume_shape); a views agent's (V, C)."""
    if getattr(agent_cfg, "representation", "volume") == "views":
        want, axes = (len(agent_cfg.view_headings), int(agent_cfg.feat_dim)), "(V, C)"
    else:
        want, axes = (int(agent_cfg.feat_dim), *map(int, agent_cfg.volume_shape)), "(C, Z, Y, X)"
    if shape is not None and tuple(map(int, shape)) != want:
        raise CheckpointError(f"{path}: the agent reads features of {axes} {want}, {what} features of "
                              f"{tuple(map(int, shape))}: give features of the channels and grid it was trained on")


def check_export_folder(out: Path, digest: str, level: int, ckpt=None) -> None:
    """Refuse an export into a folder whose feature files or export.json come from another perception checkpoint
    or another level (the same checkpoint and level may replace or complete them)."""
    import json

    from ver_sim.dataset import DatasetError, feature_file_record, source_of

    out = Path(out)
    if not out.is_dir():
        return
    given = {"kind": "perception", "perception_digest": digest, "level": level}
    found = []
    for p in sorted(out.glob("*.h5")):
        try:
            found.append((p, source_of(feature_file_record(p))))
        except DatasetError:            # an unreadable file: its reader names it
            continue
    if (out / "export.json").exists():
        try:
            ex = json.loads((out / "export.json").read_text())
            found.append((out / "export.json", {"kind": "perception", "perception_digest": ex.get("perception_digest"),
                                                "perception_ckpt": ex.get("ckpt"), "level": ex.get("level")}))
        except (OSError, ValueError, AttributeError):
            pass
    for p, src in found:
        why = source_mismatch(src, given) if src.get("kind") else "kind unknown (not an export)"
        if why:
            raise CheckpointError(f"{out}: holds features of {describe(src)} ({p.name}), not of this export's "
                                  f"{describe({**given, 'perception_ckpt': ckpt})} ({why}): export into another folder "
                                  "(or delete those files)")
        if not src.get("perception_digest"):
            warn_once(f"{p}: exported before feature files recorded their checkpoint's digest: cannot tell whether "
                      "this checkpoint made it")


def export_attrs(model, path, level: int) -> dict:
    """What every exported feature file records (HDF5 attributes) and export.json repeats: kind "perception", the
    checkpoint's digest and path, the level, feature_shape (C, Z, Y, X) and the level's grid (grid_lo, grid_hi:
    the volume's metric extent)."""
    src = live_source(model, path, level)
    m = model.cfg.model
    return {"kind": "perception", "perception_digest": src["perception_digest"], "perception_ckpt": str(path),
            "level": int(level), "feature_shape": src["shape"], "grid_lo": [float(x) for x in m.lo],
            "grid_hi": [float(x) for x in m.hi]}


def check_rig(path, model, rig: dict | None, what: str, fix: str) -> None:
    """Refuse views of another rig than the one perception model `model` (of checkpoint `path`) was trained on, in
    the fields both record (a checkpoint that predates the record, or views that record no rig: not checked)."""
    want = (getattr(model, "train_data", None) or {}).get("rig")
    if not want or not rig:
        return
    norm = lambda v: [float(x) for x in v] if isinstance(v, (list, tuple)) else v   # noqa: E731
    diff = [k for k in want if k in rig and norm(rig[k]) != norm(want[k])]
    if diff:
        items = ", ".join(f"{k}: trained on {want[k]!r}, given {rig[k]!r}" for k in diff)
        raise CheckpointError(f"{path}: trained on views of another rig than {what} ({items}): {fix}")


def agent_config_dict(conf: dict, path, what: str) -> dict:
    """A recorded AgentConfig with this version's defaults for the fields it predates (as load_agent reads it)."""
    import dataclasses

    from .agent import AgentConfig

    try:
        return dataclasses.asdict(AgentConfig(**(conf or {})))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: {what}: config.agent does not fit this version's AgentConfig ({e}); train "
                              "again with this version") from None


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def _same_features(a, b) -> bool:
    """Two --features values name the same thing: the same text, or paths to the same file or folder."""
    a, b = str(a), str(b)
    return a == b or (Path(a).exists() and Path(b).exists() and Path(a).resolve() == Path(b).resolve())


def check_resume(path, have: dict, want: dict) -> None:
    """A run resuming from checkpoint `path` (config `have`) with its own config `want` (agent, vocab, features,
    feature_source): refuse another agent config, vocabulary or VER source before any weight is loaded. The VER
    source is compared by what made it (feature_source: kind, perception checkpoint digest, level); where either
    side records none, by the --features text."""
    h, w = have.get("feature_source"), want.get("feature_source")
    if h and w and h.get("kind") and w.get("kind"):
        why = source_mismatch(h, w)
        if why:
            raise CheckpointError(f"{path}: trained on {describe(h)} ({have.get('features')}), resumed with "
                                  f"{describe(w)} ({want.get('features')}; {why}): give the --features it was "
                                  "trained on or another --out")
    elif "features" in have and "features" in want and not _same_features(have["features"], want["features"]):
        raise CheckpointError(f"{path}: trained on features {have['features']!r}, resumed with {want['features']!r}: "
                              "give the --features it was trained on or another --out")
    if want.get("agent") is not None and have.get("agent") is not None:
        a = agent_config_dict(have["agent"], path, "resuming")
        b = agent_config_dict(want["agent"], path, "resuming")
        diff = [k for k in b if _plain(a.get(k)) != _plain(b[k])]
        if diff:
            items = ", ".join(f"{k}: checkpoint {a.get(k)!r}, here {b[k]!r}" for k in diff[:5])
            raise CheckpointError(f"{path}: resuming needs the agent config it was trained with ({items}); give its "
                                  "flags (see its config.args) or another --out")
    if want.get("vocab") is not None and have.get("vocab") is not None and list(have["vocab"]) != list(want["vocab"]):
        a, b = list(have["vocab"]), list(want["vocab"])
        i = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        at = lambda v: repr(v[i]) if i < len(v) else "none"      # noqa: E731
        raise CheckpointError(f"{path}: resuming with another vocabulary ({len(b)} words, the checkpoint {len(a)}; "
                              f"word {i}: checkpoint {at(a)}, here {at(b)}): give the --vocab it was trained with or "
                              "another --out")
