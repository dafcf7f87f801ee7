"""Episodes in the real formats: R2R, REVERIE (with its per-viewpoint BBoxes), R4R.

R2R record: {distance, scan, path_id, path, heading, instructions[3]}; instruction id "%d_%d" % (path_id, j).
REVERIE record: adds id ("<path_id>_<objId>"), objId; instruction id "%s_%d" % (id, j).
R4R record: R2R fields plus first_path_id, second_path_id, shortest_path, shortest_path_distance.
(reference/vln_formats.md §2.3, §4). Readers expand records into one `Episode` per instruction.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..scene.errors import SceneFormatError


@dataclass
class Episode:
    instr_id: str
    scan: str
    path: list[str]                 # reference path, start first (test splits: start only)
    heading: float                  # initial heading (radians, simulator convention)
    instruction: str
    path_id: int | str = 0
    distance: float | None = None
    obj_id: str | None = None       # REVERIE target object (the .house object index, as a string)
    extra: dict = field(default_factory=dict)

    @property
    def start(self) -> str:
        return self.path[0]

    @property
    def goal(self) -> str:
        return self.path[-1]


def _load_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SceneFormatError(path, "", "file not found") from None
    except json.JSONDecodeError as e:
        raise SceneFormatError(path, f"line {e.lineno} column {e.colno}", f"not valid JSON: {e.msg}") from None


def _need(path, i, rec, keys):
    if not isinstance(rec, dict):
        raise SceneFormatError(path, f"record {i}", f"is a {type(rec).__name__}, expected an object")
    for k in keys:
        if k not in rec:
            raise SceneFormatError(path, f"record {i}", f"has no {k!r}", f"an episode record needs {', '.join(keys)}")


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_record(path, i, rec, keys) -> None:
    """The fields every reader relies on, with their types: a wrong one is named, never read as something else
    (a string for `instructions` would otherwise be read one character an instruction)."""
    _need(path, i, rec, keys)
    where = f"record {i}"
    if not isinstance(rec["scan"], str) or not rec["scan"]:
        raise SceneFormatError(path, where, f"'scan' is {rec['scan']!r}, expected a scan id string")
    p = rec["path"]
    if not isinstance(p, list) or not p:
        raise SceneFormatError(path, where, "'path' must be a non-empty list of viewpoint ids")
    bad = next((k for k, v in enumerate(p) if not isinstance(v, str) or not v), None)
    if bad is not None:
        raise SceneFormatError(path, f"{where} path[{bad}]", f"is {p[bad]!r}, expected a viewpoint id string")
    if not _number(rec["heading"]):
        raise SceneFormatError(path, where, f"'heading' is {rec['heading']!r}, expected a finite number (radians)")
    ins = rec["instructions"]
    if not isinstance(ins, list) or not ins or not all(isinstance(t, str) for t in ins):
        raise SceneFormatError(path, where, "'instructions' must be a non-empty list of strings")
    for k in ("distance", "shortest_path_distance"):
        if k in rec and rec[k] is not None and (not _number(rec[k]) or rec[k] < 0):
            raise SceneFormatError(path, where, f"{k!r} is {rec[k]!r}, expected a finite number of metres >= 0")
    for k in ("path_id", "id", "objId"):
        if k in rec and (not isinstance(rec[k], (int, str)) or isinstance(rec[k], bool)):
            raise SceneFormatError(path, where, f"{k!r} is {rec[k]!r}, expected an integer or a string")


def _unique(path, out: list["Episode"], records: list[int]) -> list["Episode"]:
    seen: dict[str, int] = {}
    for ep, i in zip(out, records):
        if ep.instr_id in seen:
            raise SceneFormatError(path, f"record {i}", f"instruction id {ep.instr_id} is also that of record "
                                   f"{seen[ep.instr_id]}", "path ids (REVERIE: ids) must be unique")
        seen[ep.instr_id] = i
    return out


def load_r2r(path: str | Path) -> list[Episode]:
    """R2R or R4R JSON (a list of path records) -> one Episode per instruction."""
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise SceneFormatError(path, "", "expected a JSON list of path records")
    out, recs = [], []
    for i, rec in enumerate(data):
        _check_record(path, i, rec, ("scan", "path_id", "path", "heading", "instructions"))
        for j, text in enumerate(rec["instructions"]):
            out.append(Episode(f"{rec['path_id']}_{j}", rec["scan"], list(rec["path"]), float(rec["heading"]), text,
                               rec["path_id"], rec.get("distance"),
                               extra={k: rec[k] for k in ("first_path_id", "second_path_id") if k in rec}))
            recs.append(i)
    return _unique(path, out, recs)


def load_reverie(path: str | Path) -> list[Episode]:
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise SceneFormatError(path, "", "expected a JSON list of REVERIE records")
    out, recs = [], []
    for i, rec in enumerate(data):
        _check_record(path, i, rec, ("scan", "id", "path", "heading", "instructions"))
        for j, text in enumerate(rec["instructions"]):
            out.append(Episode(f"{rec['id']}_{j}", rec["scan"], list(rec["path"]), float(rec["heading"]), text,
                               rec.get("path_id", rec["id"]), rec.get("distance"),
                               obj_id=str(rec["objId"]) if "objId" in rec else None))
            recs.append(i)
    return _unique(path, out, recs)


def load_bboxes(path: str | Path) -> dict[str, dict[str, dict]]:
    """REVERIE object boxes per viewpoint -> {"<scan>_<vp>": {objId: {name, visible_pos, bbox2d}}}.

    Reads the merged `BBoxes.json` (DUET's form) or a folder of `<scan>_<vp>.json` files
    (the REVERIE release's form, each `{vp: {objId: {...}}}`).
    """
    path = Path(path)
    if path.is_dir():
        out = {}
        for f in sorted(path.glob("*.json")):
            rec = _load_json(f)
            if not isinstance(rec, dict):
                raise SceneFormatError(f, "", "expected a JSON object {viewpoint: {objId: {...}}}")
            scan = f.stem.rsplit("_", 1)[0]
            for vp, objs in rec.items():
                out[f"{scan}_{vp}"] = _check_objects(f, vp, objs)
        return out
    data = _load_json(path)
    if not isinstance(data, dict):
        raise SceneFormatError(path, "", 'expected a JSON object {"<scan>_<viewpoint>": {objId: {...}}}')
    for key, objs in data.items():
        if "_" not in key:
            raise SceneFormatError(path, f"key {key!r}", "is not <scan>_<viewpoint>")
        _check_objects(path, key, objs)
    return data


def _check_objects(path, key: str, objs) -> dict:
    """One viewpoint's objects: {objId: {..., visible_pos: [view indices], bbox2d: [[x, y, w, h], ...]}}."""
    if not isinstance(objs, dict):
        raise SceneFormatError(path, f"key {key!r}", f"is a {type(objs).__name__}, expected an object of objIds")
    for oid, o in objs.items():
        if not isinstance(o, dict):
            raise SceneFormatError(path, f"{key} object {oid}", "is not an object")
        vis = o.get("visible_pos", [])
        if not isinstance(vis, list) or not all(type(v) is int for v in vis):
            raise SceneFormatError(path, f"{key} object {oid}", f"'visible_pos' is {vis!r}, expected a list of "
                                   "view indices (integers)")
    return objs


def goal_viewpoints(bboxes: dict, scan: str, obj_id: str) -> set[str]:
    """Viewpoints where the object has a non-empty visible_pos (DUET `load_obj2vps`)."""
    out = set()
    for key, objs in bboxes.items():
        s, vp = key.rsplit("_", 1)
        if s == scan and str(obj_id) in objs and objs[str(obj_id)].get("visible_pos"):
            out.add(vp)
    return out


def dataset_file(root: str | Path, dataset: str, split: str) -> Path:
    """Where a split's episodes live under a benchmark root (the real R2R/REVERIE/R4R names)."""
    names = {"r2r": ("R2R", "R2R_{}.json"), "reverie": ("REVERIE", "REVERIE_{}.json"), "r4r": ("R4R", "R4R_{}.json")}
    if dataset not in names:
        raise ValueError(f"dataset must be one of {sorted(names)}, got {dataset!r}")
    folder, pattern = names[dataset]
    return Path(root) / folder / pattern.format(split)


def load_split(root: str | Path, dataset: str, split: str) -> list[Episode]:
    f = dataset_file(root, dataset, split)
    return load_reverie(f) if dataset == "reverie" else load_r2r(f)
