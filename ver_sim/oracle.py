"""The oracle VER: the ground-truth occupancy of each viewpoint as one-hot class features, in the shape
of the exported VER (C, Z, Y, X), so that the navigation agent can be trained and evaluated on perfect
perception. It is the upper bound that separates navigation from perception (issue 10).

Channels: one per class id 0..16 (0 = empty); a cell labelled 255 (a category outside our classes) is
all zeros. The grid is the agent's level (default 15 x 15 x 4 over the VER range, 0.8 m cells), with the
label maker's rule: a cell is occupied if any of its sub-samples is, and takes their majority class.

    write_oracle_features(root, scans, out)      # out/<scan>.h5, one dataset per viewpoint, as the export
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .categories import NUM_CLASSES
from .geometry import GridSpec
from .io import atomic_path

ORACLE_VERSION = 1


def one_hot(occupancy: np.ndarray) -> np.ndarray:
    """[Z, Y, X] class ids (255 = ignore) -> (NUM_CLASSES, Z, Y, X) float32."""
    out = np.zeros((NUM_CLASSES, *occupancy.shape), np.float32)
    z, y, x = np.nonzero(occupancy < NUM_CLASSES)
    out[occupancy[z, y, x], z, y, x] = 1.0
    return out


def write_oracle_features(root: str | Path, scans: list[str], out: str | Path,
                          shape: tuple[int, int, int] = (4, 15, 15), cache_dir: str | Path | None = None,
                          log=print) -> Path:
    """Oracle features of every viewpoint of `scans` into out/<scan>.h5 (skipping complete files)."""
    from .labels import LabelMaker
    from .scene.scan import Scan

    out = Path(out)
    spec = GridSpec(shape=tuple(shape))
    for scan_id in scans:
        path = out / f"{scan_id}.h5"
        if path.exists():
            with h5py.File(path, "r") as f:
                if f.attrs.get("oracle_version") == ORACLE_VERSION and tuple(f.attrs.get("shape", ())) == tuple(shape):
                    continue
        scan = Scan.load(root, scan_id)
        lm = LabelMaker(scan, cache_dir=cache_dir)
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["oracle_version"] = ORACLE_VERSION
                f.attrs["shape"] = np.asarray(shape)
                f.attrs["source"] = "ground-truth occupancy (ver_sim.oracle)"
                for vid in scan.graph.viewpoints:
                    occ = lm.occupancy(scan.viewpoint_position(vid), spec)
                    f.create_dataset(vid, data=one_hot(occ), compression="gzip", compression_opts=1)
        log(f"[oracle] {scan_id}: {len(scan.graph.viewpoints)} viewpoints -> {path}")
    return out
