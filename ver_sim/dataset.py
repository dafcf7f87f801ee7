"""Rendered datasets in HDF5: one file per scan, one group per viewpoint; and the feature cache.

`<out>/<scan>.h5`, group `<viewpoint id>`:
  rgb uint8 [V,H,W,3], depth float32 [V,H,W], semantic uint8 [V,H,W], instance int32 [V,H,W],
  intrinsic_cv [V,3,3], extrinsic_cv [V,3,4], cam2world_gl [V,4,4],
  occupancy/<Z>x<Y>x<X> uint8 [Z,Y,X] (attributes lo, hi, shape), boxes [K,7], box_classes [K],
  box_instances [K] (.house object indices), layout [7]; attributes position, region.
File attributes: `config` (JSON: scan, rig, grids, format version) and, written last, `complete`.
A file is written under a temporary name and renamed when complete, so a killed run leaves no file
that looks finished; a rerun skips complete files and redoes the rest.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from .geometry import GridSpec

FORMAT_VERSION = 1
VIEW_KEYS = ("rgb", "depth", "semantic", "instance", "intrinsic_cv", "extrinsic_cv", "cam2world_gl")
LABEL_KEYS = ("boxes", "box_classes", "box_instances", "layout")


class DatasetError(ValueError):
    pass


def open_h5(path: str | Path, what: str = "dataset file") -> h5py.File:
    """An HDF5 file opened for reading; a truncated or damaged file is a DatasetError that names it."""
    try:
        return h5py.File(path, "r")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such {what}") from None
    except OSError as e:
        raise DatasetError(f"{path}: this {what} is not a readable HDF5 file ({e}); it may be truncated by an "
                           "interrupted copy or write: delete it and make it again") from None


def is_complete(path: str | Path) -> bool:
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except (OSError, KeyError):
        return False


def write_scan(scan, renderer, label_maker, grids: tuple[GridSpec, ...], out: str | Path,
               viewpoints: list[str] | None = None, progress=None) -> Path:
    """Render and label every viewpoint of a scan into `<out>/<scan>.h5` (atomically)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    final = out / f"{scan.id}.h5"
    tmp = out / f".{scan.id}.h5.{os.getpid()}.tmp"
    vids = viewpoints if viewpoints is not None else scan.graph.viewpoints
    config = {"scan": scan.id, "format_version": FORMAT_VERSION, "rig": asdict(renderer.rig),
              "grids": [{"lo": g.lo, "hi": g.hi, "shape": g.shape} for g in grids], "viewpoints": len(vids)}
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["config"] = json.dumps(config)
            for vid in vids:
                views = renderer.render(vid)
                lab = label_maker.viewpoint(vid, grids)
                g = f.create_group(vid)
                for k in VIEW_KEYS:
                    arr = views[k]
                    big = arr.ndim >= 3 and arr.size > 64
                    g.create_dataset(k, data=arr, compression="lzf" if big else None, fletcher32=big)
                occ = g.create_group("occupancy")
                for key, arr in lab.occupancy.items():
                    d = occ.create_dataset(key, data=arr, compression="lzf", fletcher32=True)
                    spec = lab.grids[key]
                    d.attrs["lo"], d.attrs["hi"], d.attrs["shape"] = spec.lo, spec.hi, spec.shape
                g.create_dataset("boxes", data=lab.boxes.astype(np.float32))
                g.create_dataset("box_classes", data=lab.box_classes)
                g.create_dataset("box_instances", data=lab.box_instances)
                g.create_dataset("layout", data=lab.layout.astype(np.float32))
                g.attrs["position"] = scan.viewpoint_position(vid)
                g.attrs["region"] = lab.region
                if progress is not None:
                    progress(1)
            f.attrs["complete"] = True                       # last: the mark of a finished file
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()
    return final


def verify_file(path: str | Path) -> list[str]:
    """Problems of one dataset file (empty list: good)."""
    path = Path(path)
    problems = []
    try:
        with h5py.File(path, "r") as f:
            if not f.attrs.get("complete", False):
                return [f"{path}: no completion mark (an interrupted write): render it again"]
            try:
                cfg = json.loads(f.attrs["config"])
            except (KeyError, json.JSONDecodeError):
                return [f"{path}: attribute 'config' is missing or not JSON"]
            if len(f.keys()) != cfg.get("viewpoints"):
                problems.append(f"{path}: {len(f.keys())} viewpoint groups, the config says {cfg.get('viewpoints')}")
            keys = [f"{g['shape'][0]}x{g['shape'][1]}x{g['shape'][2]}" for g in cfg["grids"]]
            v = cfg["rig"]["headings"] * len(cfg["rig"]["elevations"])
            hw = (cfg["rig"]["height"], cfg["rig"]["width"])
            for vid, g in f.items():
                for k in VIEW_KEYS + LABEL_KEYS:
                    if k not in g:
                        problems.append(f"{path}: viewpoint {vid} lacks {k!r}")
                if "rgb" in g and g["rgb"].shape != (v, *hw, 3):
                    problems.append(f"{path}: viewpoint {vid} rgb has shape {g['rgb'].shape}, expected {(v, *hw, 3)}")
                for key in keys:
                    if f"occupancy/{key}" not in g:
                        problems.append(f"{path}: viewpoint {vid} lacks occupancy/{key}")
            arrays = []
            f.visititems(lambda name, obj: arrays.append(name) if isinstance(obj, h5py.Dataset) else None)
            for name in arrays:                               # every array read (the checksums checked where stored)
                try:
                    a = f[name][()]
                except OSError as e:
                    problems.append(f"{path}: array {name} cannot be read ({e}): render this scan again")
                    continue
                if a.dtype.kind == "f" and not np.isfinite(a).all():
                    problems.append(f"{path}: array {name} holds {int((~np.isfinite(a)).sum())} non-finite values")
    except OSError as e:
        return [f"{path}: not a readable HDF5 file ({e})"]
    return problems


def read_viewpoint(path: str | Path, vid: str, keys: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """One viewpoint group as arrays; a missing key is an error that names the file and what to run."""
    with open_h5(path) as f:
        if vid not in f:
            raise DatasetError(f"{path}: no viewpoint {vid}")
        g = f[vid]
        want = keys or tuple(k for k in g.keys() if k != "occupancy") + ("occupancy",)
        out = {}
        for k in want:
            if k == "occupancy":
                out[k] = {key: g["occupancy"][key][()] for key in g["occupancy"]}
            elif k.startswith("occupancy/"):
                if k not in g:
                    raise DatasetError(f"{path}: viewpoint {vid} lacks {k!r}: render the dataset with that grid "
                                       f"(scripts/render_dataset.py)")
                out[k] = g[k][()]
            else:
                if k not in g:
                    raise DatasetError(f"{path}: viewpoint {vid} lacks {k!r}: render it again with scripts/render_dataset.py")
                out[k] = g[k][()]
        return out


class FeatureCache:
    """Per-viewpoint features (the frozen encoder's VER) from HDF5: `<dir>/<scan>.h5` with one dataset
    per viewpoint id, or one file with `<scan>/<viewpoint>` datasets."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._files: dict[str, h5py.File] = {}
        self._memo: dict[tuple[str, str], np.ndarray] = {}
        first = self._open_any()
        self.shape = tuple(first.shape)
        self.dtype = np.float32

    def _file(self, scan: str) -> tuple[h5py.File, str]:
        if self.path.is_dir():
            p = self.path / f"{scan}.h5"
            if scan not in self._files:
                if not p.exists():
                    raise DatasetError(f"{p}: no feature file for scan {scan} (export it with the encoder's --export-features)")
                self._files[scan] = open_h5(p, "feature file")
            return self._files[scan], ""
        if "" not in self._files:
            self._files[""] = open_h5(self.path, "feature file")
        return self._files[""], f"{scan}/"

    def _open_any(self):
        if self.path.is_dir():
            files = sorted(self.path.glob("*.h5"))
            if not files:
                raise DatasetError(f"{self.path}: no .h5 feature files")
            f = open_h5(files[0], "feature file")
            self._files[files[0].stem] = f
            return f[next(iter(f.keys()))]
        f = open_h5(self.path, "feature file")
        self._files[""] = f
        g = f[next(iter(f.keys()))]
        return g[next(iter(g.keys()))]

    def get(self, scan: str, vid: str) -> np.ndarray:
        """(C, Z, Y, X) float32; read once, then served from memory (a split's features are tens of MB)."""
        hit = self._memo.get((scan, vid))
        if hit is not None:
            return hit
        f, prefix = self._file(scan)
        key = prefix + vid
        if key not in f:
            raise DatasetError(f"{f.filename}: no features for viewpoint {vid} of scan {scan}")
        arr = f[key][()].astype(np.float32)
        arr.setflags(write=False)
        self._memo[(scan, vid)] = arr
        return arr
