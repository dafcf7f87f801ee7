"""Rendered HDF5 datasets as torch samples for the perception model."""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from ver_sim.categories import OBJECT_CLASSES
from ver_sim.dataset import DatasetError

from .encoder import level_shapes


def occupancy_keys(model_cfg) -> list[str]:
    return [f"{z}x{y}x{x}" for z, y, x in level_shapes(model_cfg)]


class PerceptionDataset(Dataset):
    """Every viewpoint of every complete `<scan>.h5` in a folder (or a list of files)."""

    def __init__(self, path: str | Path | list, model_cfg, limit: int | None = None):
        files = sorted(Path(path).glob("*.h5")) if not isinstance(path, list) else [Path(p) for p in path]
        if not files:
            raise DatasetError(f"{path}: no .h5 dataset files (render them with scripts/render_dataset.py)")
        self.keys = occupancy_keys(model_cfg)
        self.items = []
        for f in files:
            with h5py.File(f, "r") as h:
                if not h.attrs.get("complete", False):
                    raise DatasetError(f"{f}: incomplete (no completion mark): rerun scripts/render_dataset.py")
                vids = list(h.keys())
                g = h[vids[0]]
                for k in ("rgb", "intrinsic_cv", "extrinsic_cv", "boxes", "box_classes", "layout"):
                    if k not in g:
                        raise DatasetError(f"{f}: viewpoint {vids[0]} lacks {k!r}: render it again with scripts/render_dataset.py")
                for k in self.keys:
                    if f"occupancy/{k}" not in g:
                        have = sorted(g["occupancy"].keys())
                        raise DatasetError(f"{f}: no occupancy grid {k} (it has {have}); the model config's levels "
                                           f"need it: render with the default grids or change model.queries/levels")
            self.items += [(f, v) for v in vids]
        if limit:
            self.items = self.items[:limit]
        self._open: dict[Path, h5py.File] = {}

    def __len__(self):
        return len(self.items)

    def _file(self, f):
        if f not in self._open:
            self._open[f] = h5py.File(f, "r")
        return self._open[f]

    def __getitem__(self, i):
        f, vid = self.items[i]
        g = self._file(f)[vid]
        cls = g["box_classes"][()].astype(np.int64) - OBJECT_CLASSES[0]
        layout = g["layout"][()].astype(np.float32)
        return {
            "rgb": torch.from_numpy(g["rgb"][()]),
            "intrinsic_cv": torch.from_numpy(g["intrinsic_cv"][()].astype(np.float32)),
            "extrinsic_cv": torch.from_numpy(g["extrinsic_cv"][()].astype(np.float32)),
            "position": torch.from_numpy(np.asarray(g.attrs["position"], np.float32)),
            "occupancy": [torch.from_numpy(g[f"occupancy/{k}"][()].astype(np.int64)) for k in self.keys],
            "boxes": torch.from_numpy(g["boxes"][()].astype(np.float32)),
            "box_classes": torch.from_numpy(cls),
            "layout": torch.from_numpy(layout),
            "layout_valid": bool(np.any(layout[3:6] > 0)),
            "id": f"{f.stem}_{vid}",
        }


def collate(items: list[dict]) -> dict:
    return {
        "rgb": torch.stack([x["rgb"] for x in items]),
        "intrinsic_cv": torch.stack([x["intrinsic_cv"] for x in items]),
        "extrinsic_cv": torch.stack([x["extrinsic_cv"] for x in items]),
        "position": torch.stack([x["position"] for x in items]),
        "occupancy": [torch.stack([x["occupancy"][i] for x in items]) for i in range(len(items[0]["occupancy"]))],
        "targets": [(x["box_classes"], x["boxes"]) for x in items],
        "layout": torch.stack([x["layout"] for x in items]),
        "layout_valid": torch.tensor([x["layout_valid"] for x in items]),
        "ids": [x["id"] for x in items],
    }
