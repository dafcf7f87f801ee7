"""Episodes in the real formats: R2R, REVERIE (with its per-viewpoint BBoxes), R4R.

R2R record: {distance, scan, path_id, path, heading, instructions[3]}; instruction id "%d_%d" % (path_id, j).
REVERIE record: adds id ("<path_id>_<objId>"), objId; instruction id "%s_%d" % (id, j).
R4R record: R2R fields plus first_path_id, second_path_id, shortest_path, shortest_path_distance.
(reference/vln_formats.md §2.3, §4). Readers expand records into one `Episode` per instruction.
"""
from __future__ import annotations

import json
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
    for k in keys:
        if k not in rec:
            raise SceneFormatError(path, f"record {i}", f"has no {k!r}", f"an episode record needs {', '.join(keys)}")


def load_r2r(path: str | Path) -> list[Episode]:
    """R2R or R4R JSON (a list of path records) -> one Episode per instruction."""
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, list):
        raise SceneFormatError(path, "", "expected a JSON list of path records")
    out = []
    for i, rec in enumerate(data):
        _need(path, i, rec, ("scan", "path_id", "path", "heading", "instructions"))
        if not rec["path"]:
            raise SceneFormatError(path, f"record {i}", "has an empty 'path'")
        for j, text in enumerate(rec["instructions"]):
            out.append(Episode(f"{rec['path_id']}_{j}", rec["scan"], list(rec["path"]), float(rec["heading"]), text,
                               rec["path_id"], rec.get("distance"),
                               extra={k: rec[k] for k in ("first_path_id", "second_path_id") if k in rec}))
    return out


def load_reverie(path: str | Path) -> list[Episode]:
    path = Path(path)
    data = _load_json(path)
    out = []
    for i, rec in enumerate(data):
        _need(path, i, rec, ("scan", "id", "path", "heading", "instructions"))
        for j, text in enumerate(rec["instructions"]):
            out.append(Episode(f"{rec['id']}_{j}", rec["scan"], list(rec["path"]), float(rec["heading"]), text,
                               rec.get("path_id", rec["id"]), rec.get("distance"),
                               obj_id=str(rec["objId"]) if "objId" in rec else None))
    return out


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
            scan = f.stem.rsplit("_", 1)[0]
            for vp, objs in rec.items():
                out[f"{scan}_{vp}"] = objs
        return out
    return _load_json(path)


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
