"""Rendered datasets in HDF5: one file per scan, one group per viewpoint; and the feature cache.

`<out>/<scan>.h5`, group `<viewpoint id>`:
  rgb uint8 [V,H,W,3], depth float32 [V,H,W], semantic uint8 [V,H,W], instance int32 [V,H,W],
  intrinsic_cv [V,3,3], extrinsic_cv [V,3,4], cam2world_gl [V,4,4],
  occupancy/<Z>x<Y>x<X> uint8 [Z,Y,X] (attributes lo, hi, shape), visibility/<Z>x<Y>x<X> uint8 [Z,Y,X]
  (0 outside every view, 1 occluded, 2 observed; grids of up to 16x60x60 cells), boxes [K,7], box_classes [K],
  box_instances [K] (.house object indices), layout [7]; attributes position, region.
File attributes: `config` (JSON: the request, `request()`: scan, format and label versions, label method
(mesh | accumulate), picture source (segmentation | textured mesh), rig, grids, viewpoint count and a
digest of their ids, and the sha256 of the scene files) and, written last,
`complete`. View arrays are stored a chunk per view, LZF-compressed with fletcher32 checksums, as are
the occupancy grids. A file is written under a temporary name (`.<scan>.h5.<host>-<pid>.tmp`) and
renamed when complete, so a killed run leaves no file that looks finished; a rerun skips the complete
files whose request matches its own and redoes the rest (scripts/render_dataset.py).
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from .fusion import VISIBILITY_MAX_CELLS, visibility_levels
from .geometry import GridSpec
from .io import atomic_path, ensure_space, tmp_tag
from .scene.errors import InputError

FORMAT_VERSION = 2     # 2: visibility/<grid> masks
VIEW_KEYS = ("rgb", "depth", "semantic", "instance", "intrinsic_cv", "extrinsic_cv", "cam2world_gl")
LABEL_KEYS = ("boxes", "box_classes", "box_instances", "layout")


class DatasetError(InputError):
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


REQUEST_DEFAULTS = {"labels": "mesh", "mesh": "segmentation",      # of files made before these fields were recorded
                    "lights": "the first 10 regions"}


def request(scan_id: str, scene_digest: str, rig, grids: tuple[GridSpec, ...], vids: list[str],
            labels: str = "mesh", mesh: str = "segmentation", lights: str = "all") -> dict:
    """What a dataset file is made from and how: stored in the file (attribute `config`) and compared on
    every re-run, so a file made with other settings or from other scene files is never kept as 'done'.
    `labels`: the LabelMaker method (mesh | accumulate); `mesh`: what the pictures are rendered from
    (segmentation: the house-segmentation PLY's vertex colours; textured: matterport_mesh/); `lights`: how the
    point lights are chosen (render.lights_mode), recorded where it is not 'all', so that the files of a scan
    of more regions than the shader draws, rendered before the nearest were chosen, are made again."""
    from .labels import LABEL_VERSION

    out = {"scan": scan_id, "format_version": FORMAT_VERSION, "label_version": LABEL_VERSION,
           "labels": labels, "mesh": mesh,
           "rig": json.loads(json.dumps(asdict(rig))),
           "grids": [{"lo": list(g.lo), "hi": list(g.hi), "shape": list(g.shape)} for g in grids],
           **viewpoint_fields(vids),
           "scene_digest": scene_digest}
    if lights != "all":
        out["lights"] = lights
    return out


def viewpoint_fields(vids: list[str]) -> dict:
    """The request's record of its viewpoints: how many, and the sha256 of their ids in order."""
    return {"viewpoints": len(vids), "viewpoint_ids": hashlib.sha256("\n".join(vids).encode()).hexdigest()}


def request_mismatch(path: str | Path, want: dict) -> list[str]:
    """The fields in which a complete file's recorded request differs from `want` (empty: it matches)."""
    with open_h5(path) as f:
        try:
            have = json.loads(f.attrs["config"])
        except (KeyError, json.JSONDecodeError, TypeError):
            return ["config (missing or not JSON)"]
    have = {**REQUEST_DEFAULTS, **have}
    names = {"viewpoint_ids": "viewpoint list", "scene_digest": "scene files (.house/.ply/connectivity)"}
    return [f"{names.get(k, k)}: {_short(have.get(k))} -> {_short(want[k])}" for k in want if have.get(k) != want[k]]


def _short(v) -> str:
    return v[:12] if isinstance(v, str) and len(v) == 64 else json.dumps(v)


def recorded_rig(f: h5py.File) -> dict | None:
    """The camera rig (CameraRig's fields) a rendered dataset file records in its `config`, or None."""
    try:
        rig = json.loads(f.attrs["config"])["rig"]
    except (KeyError, TypeError, ValueError):
        return None
    return rig if isinstance(rig, dict) else None


def write_scan(scan, renderer, label_maker, grids: tuple[GridSpec, ...], out: str | Path,
               viewpoints: list[str] | None = None, progress=None, final: str | Path | None = None) -> Path:
    """Render and label every viewpoint of a scan (or those of `viewpoints`) into `<out>/<scan>.h5`, or into
    `final` (a part of the scan's file, see merge_parts), atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    final = Path(final) if final is not None else out / f"{scan.id}.h5"
    tmp = final.with_name(f".{final.name}.{tmp_tag()}.tmp")
    vids = viewpoints if viewpoints is not None else scan.graph.viewpoints
    config = request(scan.id, renderer.scene_digest, renderer.rig, grids, vids, label_maker.method, renderer.mesh,
                     renderer.lights)

    def put(f, vid, views):
        lab = label_maker.viewpoint(vid, grids, views)
        vis = visibility_levels(views, scan.viewpoint_position(vid), list(lab.grids.values()))
        arrays = [*views.values(), *lab.occupancy.values(), *vis.values()]
        # room for the arrays uncompressed (an upper bound) and this viewpoint's HDF5 metadata (about 50 kB)
        ensure_space(tmp, sum(np.asarray(a).nbytes for a in arrays) + (64 << 10))
        g = f.create_group(vid)
        for k in VIEW_KEYS:
            arr = views[k]
            if arr.ndim >= 3 and arr.size > 64:     # a chunk per view: one view reads alone; checksummed
                g.create_dataset(k, data=arr, chunks=(1, *arr.shape[1:]), compression="lzf", fletcher32=True)
            else:
                g.create_dataset(k, data=arr)
        occ = g.create_group("occupancy")
        for key, arr in lab.occupancy.items():
            d = occ.create_dataset(key, data=arr, compression="lzf", fletcher32=True)
            spec = lab.grids[key]
            d.attrs["lo"], d.attrs["hi"], d.attrs["shape"] = spec.lo, spec.hi, spec.shape
        for key, v in vis.items():
            g.create_dataset(f"visibility/{key}", data=v, compression="lzf", fletcher32=True)
        g.create_dataset("boxes", data=lab.boxes.astype(np.float32))
        g.create_dataset("box_classes", data=lab.box_classes)
        g.create_dataset("box_instances", data=lab.box_instances)
        g.create_dataset("layout", data=lab.layout.astype(np.float32))
        g.attrs["position"] = scan.viewpoint_position(vid)
        g.attrs["region"] = lab.region
        if progress is not None:
            progress(1)

    try:
        # the labels and the write of one viewpoint run in a thread while the next one renders
        # (the executor is shut down, its last job done, before the file closes)
        with h5py.File(tmp, "w") as f, ThreadPoolExecutor(1, thread_name_prefix="dataset-writer",
                                                          initializer=_signals_to_main) as ex:
            f.attrs["config"] = json.dumps(config)
            pending = None
            for vid in vids:
                views = renderer.render(vid)
                if pending is not None:
                    pending.result()                   # re-raises the writer's error
                pending = ex.submit(put, f, vid, views)
            if pending is not None:
                pending.result()
            f.attrs["complete"] = True                       # last: the mark of a finished file
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()
    return final


def part_path(out: str | Path, scan_id: str, k: int, n: int) -> Path:
    """The file of part k of n of a scan's viewpoints: a temporary of this process (the parent that merges it), so
    that a run that dies leaves it to the next run's sweep."""
    return Path(out) / f".{scan_id}.h5.part{k}of{n}.{tmp_tag()}.tmp"


def merge_parts(parts: list[Path], final: str | Path, vids: list[str]) -> Path:
    """One scan's dataset file from the files of its parts (write_scan's, each holding a share of `vids`): every
    viewpoint's group copied as it is (the same arrays, filters and attributes), in the order of `vids`, under the
    request of the whole list; written under a temporary name and renamed, then the parts removed. Parts whose
    requests differ in anything but their viewpoints, or that lack one of `vids`, are a DatasetError."""
    final = Path(final)
    files = [h5py.File(p, "r") for p in parts]
    try:
        configs = [json.loads(f.attrs["config"]) for f in files]
        strip = lambda c: {k: v for k, v in c.items() if k not in ("viewpoints", "viewpoint_ids")}  # noqa: E731
        if any(strip(c) != strip(configs[0]) for c in configs) or not all(f.attrs.get("complete") for f in files):
            raise DatasetError(f"{final}: its parts {', '.join(p.name for p in parts)} are not complete files of "
                               "one request: render the scan again")
        where = {v: f for f in files for v in f.keys()}
        missing = [v for v in vids if v not in where]
        if missing:
            raise DatasetError(f"{final}: no part holds viewpoints {missing[:3]} ({len(missing)} in all): render "
                               "the scan again")
        with atomic_path(final) as tmp:
            ensure_space(tmp, sum(Path(p).stat().st_size for p in parts) + (1 << 20))
            with h5py.File(tmp, "w") as f:
                f.attrs["config"] = json.dumps({**configs[0], **viewpoint_fields(vids)})
                for v in vids:
                    where[v].copy(where[v][v], f, name=v)
                f.attrs["complete"] = True
    finally:
        for f in files:
            f.close()
    for p in parts:
        Path(p).unlink(missing_ok=True)
    return final


def _signals_to_main() -> None:
    """A helper thread leaves SIGTERM and SIGINT to the main thread, whose handler unwinds the write."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})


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
                want = {"rgb": (v, *hw, 3), "depth": (v, *hw), "semantic": (v, *hw), "instance": (v, *hw),
                        "intrinsic_cv": (v, 3, 3), "extrinsic_cv": (v, 3, 4), "cam2world_gl": (v, 4, 4)}
                for k, shape in want.items():                 # shapes against the recorded request
                    if k in g and g[k].shape != shape:
                        problems.append(f"{path}: viewpoint {vid} {k} has shape {g[k].shape}, the config says {shape}")
                for key, spec in zip(keys, cfg["grids"]):
                    if (cfg.get("format_version", 1) >= 2 and int(np.prod(spec["shape"])) <= VISIBILITY_MAX_CELLS
                            and f"visibility/{key}" not in g):
                        problems.append(f"{path}: viewpoint {vid} lacks visibility/{key}")
                    if f"occupancy/{key}" not in g:
                        problems.append(f"{path}: viewpoint {vid} lacks occupancy/{key}")
                    elif g[f"occupancy/{key}"].shape != tuple(spec["shape"]):
                        problems.append(f"{path}: viewpoint {vid} occupancy/{key} has shape "
                                        f"{g[f'occupancy/{key}'].shape}, the config says {tuple(spec['shape'])}")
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
        want = keys or tuple(g.keys())
        out = {}
        for k in want:
            if k in ("occupancy", "visibility"):           # the groups: {grid key: array}
                out[k] = {key: g[k][key][()] for key in g[k]} if k in g else {}
            elif k.startswith(("occupancy/", "visibility/")):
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
        if arr.shape != self.shape:
            raise DatasetError(f"{f.filename}: features of viewpoint {vid} have shape {arr.shape}, the others "
                               f"{self.shape}: export every split with the same checkpoint and level")
        if not np.isfinite(arr).all():
            raise DatasetError(f"{f.filename}: features of viewpoint {vid} hold non-finite values: export them again")
        arr.setflags(write=False)
        self._memo[(scan, vid)] = arr
        return arr


def _plain_attr(v):
    """An HDF5 attribute as JSON: arrays as lists, numpy scalars as numbers, bytes as text."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return v


def feature_files(path: str | Path) -> list[Path]:
    """The files of a feature cache: `<dir>/*.h5`, or the one .h5 file."""
    path = Path(path)
    return sorted(path.glob("*.h5")) if path.is_dir() else [path]


def feature_file_record(path: str | Path) -> dict:
    """What one feature file records of its making, read from its attributes and its arrays' shapes alone (no array
    is read): {"file", "viewpoints", "shape" (C, Z, Y, X) of its first array, "attrs"}. An export
    (scripts/eval_perception.py --export-features) records kind "perception", perception_digest and perception_ckpt
    (ver_model.provenance), level, feature_shape, grid_lo, grid_hi; the oracle (ver_sim.oracle) oracle_version, shape
    (the grid), rooms, encoding; files made before these fields were recorded (exports before 2027-01) hold only
    `level`, or nothing."""
    path = Path(path)
    with open_h5(path, "feature file") as f:
        attrs = {k: _plain_attr(v) for k, v in sorted(f.attrs.items())}
        first, n = None, 0
        for k in f.keys():
            obj = f[k]
            if isinstance(obj, h5py.Group):                 # one file of <scan>/<viewpoint> datasets
                n += len(obj)
                if first is None and len(obj):
                    first = obj[next(iter(obj.keys()))].shape
            else:
                n += 1
                if first is None:
                    first = obj.shape
    return {"file": path.name, "viewpoints": n, "shape": None if first is None else list(first), "attrs": attrs}


def source_of(rec: dict) -> dict:
    """The source one feature file records: {"kind": "perception" (with perception_digest, perception_ckpt and level
    where recorded), "oracle", "oracle_share", "oracle+rooms", "views" (with perception_digest and perception_ckpt),
    "views_oracle", or None (unknown)}; a views cache (ver_cli/export_views.py) also gives its views' view_headings
    and view_elevations (radians)."""
    a = rec["attrs"]
    if a.get("kind") in ("views", "views_oracle"):
        src = {"kind": a["kind"], "views_version": a.get("views_version"),
               "view_headings": [float(x) for x in np.ravel(a.get("view_headings", []))],
               "view_elevations": [float(x) for x in np.ravel(a.get("view_elevations", []))]}
        if a["kind"] == "views":
            src.update(perception_digest=a.get("perception_digest"), perception_ckpt=a.get("perception_ckpt"))
        return src
    if "oracle_version" in a:
        kind = "oracle_share" if a.get("encoding") == "share" else ("oracle+rooms" if a.get("rooms") else "oracle")
        return {"kind": kind, "oracle_version": a["oracle_version"]}
    if a.get("kind") == "perception" or "level" in a:      # an export; before 2027-01 its level alone
        return {"kind": "perception", "perception_digest": a.get("perception_digest"),
                "perception_ckpt": a.get("perception_ckpt"), "level": a.get("level")}
    return {"kind": None}


def feature_source(path: str | Path) -> dict:
    """What made a feature cache, from its files' attributes (cheap: no array is read, so every run may call it):
    the source the files share (`source_of`: kind, and for an export the perception checkpoint's digest and path and
    the level), `shape` (C, Z, Y, X) of the first file's arrays, `files`, `viewpoints`, and `digest`: the sha256 of
    every file's name, viewpoint count, array shape and attributes (an export's carry its checkpoint's digest), the
    identity of the feature set. It does not cover the arrays' values: a file rewritten by the same checkpoint at the
    same level keeps the digest. Files of two sources in one folder (one folder written by two checkpoints, or at two
    levels) are a DatasetError that names both; a file that records no digest counts as unknown beside the others."""
    path = Path(path)
    files = feature_files(path)
    if not files:
        raise DatasetError(f"{path}: no .h5 feature files")
    recs = [feature_file_record(p) for p in files]
    src, first = {"kind": None}, None
    for rec in recs:
        s = source_of(rec)
        if s["kind"] is None:
            continue
        if first is None:
            src, first = dict(s), rec
            continue
        for k, v in s.items():
            if v is None or k == "perception_ckpt":
                continue
            if src.get(k) is None:
                src[k] = v
            elif src[k] != v:
                raise DatasetError(f"{path}: its feature files come from different sources ({first['file']}: {k} "
                                   f"{_short(src[k])}, {rec['file']}: {k} {_short(v)}): export each checkpoint and "
                                   "level into a folder of its own")
    digest = hashlib.sha256(json.dumps(recs, sort_keys=True).encode()).hexdigest()
    return {**src, "shape": recs[0]["shape"], "files": len(recs), "viewpoints": sum(r["viewpoints"] for r in recs),
            "digest": digest}
