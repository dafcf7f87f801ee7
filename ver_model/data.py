"""Rendered HDF5 datasets as torch samples for the perception model."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ver_sim.categories import OBJECT_CLASSES
from ver_sim.dataset import DatasetError, open_h5, recorded_rig

from .encoder import level_shapes


def occupancy_keys(model_cfg) -> list[str]:
    return [f"{z}x{y}x{x}" for z, y, x in level_shapes(model_cfg)]


def heading_views(headings: int, elevations: int, stride: int) -> list[int]:
    """The views a model with model.heading_stride = `stride` reads of a rig of `headings` x `elevations` views
    (view index e * headings + k, ver_sim/geometry.py): every stride-th heading at every elevation. The dataset,
    the viewer's overlay and live mode (which renders those headings alone) take the same ones."""
    return [e * headings + k for e in range(elevations) for k in range(0, headings, stride)]


class PerceptionDataset(Dataset):
    """Every viewpoint of every complete `<scan>.h5` in a folder (or a list of files)."""

    def __init__(self, path: str | Path | list, model_cfg, limit: int | None = None, visibility: bool = False):
        self.with_visibility = visibility              # items carry the visibility masks (loss.unobserved_weight)
        self.depth = bool(getattr(model_cfg, "depth_input", False) or getattr(model_cfg, "depth_cue", False)
                          or getattr(model_cfg, "surface_lift", False) or getattr(model_cfg, "semantic_lift", False))
        self.semantic = bool(getattr(model_cfg, "image_semantic", False))
        files = sorted(Path(path).glob("*.h5")) if not isinstance(path, list) else [Path(p) for p in path]
        if not files:
            raise DatasetError(f"{path}: no .h5 dataset files (render them with scripts/render_dataset.py)")
        self.keys = occupancy_keys(model_cfg)
        self.items = []
        stride = int(getattr(model_cfg, "heading_stride", 1))
        self.views = None
        rigs = []                                      # the rig of every file (None: not recorded)
        first = None                                   # (file, its views' (V, H, W)): every file's must be the same
        for f in files:
            with open_h5(f) as h:
                if not h.attrs.get("complete", False):
                    raise DatasetError(f"{f}: incomplete (no completion mark): rerun scripts/render_dataset.py")
                rigs.append(recorded_rig(h))
                if stride > 1:
                    rig = json.loads(h.attrs["config"])["rig"]
                    n_h, n_e = int(rig["headings"]), len(rig["elevations"])
                    if n_h % stride:
                        raise DatasetError(f"{f}: model.heading_stride {stride} does not divide the rig's {n_h} headings")
                    views = heading_views(n_h, n_e, stride)
                    if self.views is not None and views != self.views:
                        raise DatasetError(f"{f}: its rig differs from the other files' ({rig})")
                    self.views = views
                vids = list(h.keys())
                g = h[vids[0]]
                if "rgb" in g:                         # a batch stacks the views: one rig for the whole folder
                    shape = tuple(g["rgb"].shape[:3])
                    if first is None:
                        first = (f, shape)
                    elif shape != first[1]:
                        diff = "; ".join(f"{name} {a} here, {b} there" for name, a, b in
                                         zip(("views", "height", "width"), shape, first[1]) if a != b)
                        raise DatasetError(f"{f}: rendered with another rig than {first[0].name} ({diff}); a dataset "
                                           "folder holds one rig: render the scans again with the same --headings, "
                                           "--elevations, --width and --height, or keep the files in separate folders")
                for k in ("rgb", "intrinsic_cv", "extrinsic_cv", "boxes", "box_classes", "layout") + (("depth",) if self.depth else ()):
                    if k not in g:
                        raise DatasetError(f"{f}: viewpoint {vids[0]} lacks {k!r}: render it again with scripts/render_dataset.py")
                for k in self.keys:
                    if f"occupancy/{k}" not in g:
                        have = sorted(g["occupancy"].keys())
                        raise DatasetError(f"{f}: no occupancy grid {k} (it has {have}); the model config's levels "
                                           f"need it: render with the default grids or change model.queries/levels")
            self.items += [(f, v) for v in vids]
        if limit is not None:
            if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
                raise DatasetError(f"limit must be a whole number of 1 or more (None: every viewpoint), got {limit!r}")
            self.items = self.items[:limit]
        # the rig the files were rendered with, where they all record the same one (a perception checkpoint carries
        # it: the viewer and live mode compare their views with it); else None
        self.rig = rigs[0] if rigs and rigs[0] is not None and all(r == rigs[0] for r in rigs) else None
        self._open: dict[Path, h5py.File] = {}

    def __len__(self):
        return len(self.items)

    def _file(self, f):
        if f not in self._open:
            self._open[f] = open_h5(f)
        return self._open[f]

    def visibility(self, i: int, key: str) -> np.ndarray | None:
        """The observed/occluded/outside mask of item i's grid `key` (ver_sim.fusion), None where the file has
        none (rendered before format 2, or a grid larger than the masks are stored for)."""
        f, vid = self.items[i]
        g = self._file(f)[vid]
        return g[f"visibility/{key}"][()] if f"visibility/{key}" in g else None

    def __getitem__(self, i):
        f, vid = self.items[i]
        g = self._file(f)[vid]
        cls = g["box_classes"][()].astype(np.int64) - OBJECT_CLASSES[0]
        layout = g["layout"][()].astype(np.float32)
        sel = slice(None) if self.views is None else self.views
        extra = {"depth": torch.from_numpy(g["depth"][()][sel].astype(np.float32))} if self.depth else {}
        if self.semantic:
            extra["semantic"] = torch.from_numpy(np.ascontiguousarray(g["semantic"][()][sel]))
        if self.with_visibility and all(f"visibility/{k}" in g for k in self.keys):   # ver_sim.fusion's masks
            extra["visibility"] = [torch.from_numpy(g[f"visibility/{k}"][()]) for k in self.keys]
        return {**extra,
            "rgb": torch.from_numpy(np.ascontiguousarray(g["rgb"][()][sel])),
            "intrinsic_cv": torch.from_numpy(g["intrinsic_cv"][()][sel].astype(np.float32)),
            "extrinsic_cv": torch.from_numpy(g["extrinsic_cv"][()][sel].astype(np.float32)),
            "position": torch.from_numpy(np.asarray(g.attrs["position"], np.float32)),
            "occupancy": [torch.from_numpy(g[f"occupancy/{k}"][()].astype(np.int64)) for k in self.keys],
            "boxes": torch.from_numpy(g["boxes"][()].astype(np.float32)),
            "box_classes": torch.from_numpy(cls),
            "layout": torch.from_numpy(layout),
            "layout_valid": bool(np.any(layout[3:6] > 0)),
            "id": f"{f.stem}_{vid}",
        }


def collate(items: list[dict]) -> dict:
    extra = {k: torch.stack([x[k] for x in items]) for k in ("depth", "semantic") if k in items[0]}
    return {**extra,
        "rgb": torch.stack([x["rgb"] for x in items]),
        "intrinsic_cv": torch.stack([x["intrinsic_cv"] for x in items]),
        "extrinsic_cv": torch.stack([x["extrinsic_cv"] for x in items]),
        "position": torch.stack([x["position"] for x in items]),
        "occupancy": [torch.stack([x["occupancy"][i] for x in items]) for i in range(len(items[0]["occupancy"]))],
        "targets": [(x["box_classes"], x["boxes"]) for x in items],
        "layout": torch.stack([x["layout"] for x in items]),
        "layout_valid": torch.tensor([x["layout_valid"] for x in items]),
        "ids": [x["id"] for x in items],
        "visibility": ([torch.stack([x["visibility"][i] for x in items]) for i in range(len(items[0]["visibility"]))]
                       if all("visibility" in x for x in items) else None),
    }


def to_device(batch: dict, device, zero_images: bool = False) -> dict:
    """A collated batch on `device` (non-blocking from pinned memory); zero_images replaces every view's
    RGB (and depth) by zeros: the diagnostic that shows whether the model reads its images."""
    nb = torch.device(device).type == "cuda"
    mv = lambda t: t.to(device, non_blocking=nb)      # noqa: E731
    out = {k: (mv(v) if torch.is_tensor(v) else v) for k, v in batch.items()}
    out["occupancy"] = [mv(t) for t in batch["occupancy"]]
    out["targets"] = [(mv(c), mv(b)) for c, b in batch["targets"]]
    if batch.get("visibility") is not None:
        out["visibility"] = [mv(t) for t in batch["visibility"]]
    if zero_images:
        out["rgb"] = torch.zeros_like(out["rgb"])
        if "depth" in out:
            out["depth"] = torch.zeros_like(out["depth"])
    return out


def label_counts(dataset: PerceptionDataset, level: int = -1, limit: int | None = 200) -> np.ndarray:
    """Voxel counts per class (NUM_CLASSES,) of the occupancy labels at `level`, over (up to `limit`,
    evenly spaced) samples of the dataset: the class-frequency weights' statistics."""
    from ver_sim.categories import IGNORE, NUM_CLASSES

    n = len(dataset)
    idx = range(n) if not limit or n <= limit else np.linspace(0, n - 1, limit).astype(int)
    key = dataset.keys[level]
    counts = np.zeros(NUM_CLASSES, np.int64)
    for i in idx:
        f, vid = dataset.items[i]
        lab = dataset._file(f)[vid][f"occupancy/{key}"][()]
        counts += np.bincount(lab[lab != IGNORE].ravel(), minlength=NUM_CLASSES)[:NUM_CLASSES]
    return counts
