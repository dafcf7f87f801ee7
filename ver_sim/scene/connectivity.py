"""`connectivity/<scan>_connectivity.json` of the Matterport3D Simulator: read and write.

A JSON array, one object per panorama: image_id, pose (16 floats, row-major 4x4, camera centre at
pose[3], pose[7], pose[11]), included, visible [N], unobstructed [N], height (reference/vln_formats.md §2.1).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneFormatError


@dataclass
class Connectivity:
    image_ids: list[str]
    poses: np.ndarray          # [N,16] float64, row-major 4x4
    included: np.ndarray       # [N] bool
    visible: np.ndarray        # [N,N] bool
    unobstructed: np.ndarray   # [N,N] bool
    heights: np.ndarray        # [N] float64

    @property
    def positions(self) -> np.ndarray:
        """Camera centres [N,3]."""
        return self.poses[:, [3, 7, 11]].copy()

    def __len__(self) -> int:
        return len(self.image_ids)


def connectivity_path(root: str | Path, scan: str) -> Path:
    return Path(root) / "connectivity" / f"{scan}_connectivity.json"


def read_connectivity(path: str | Path) -> Connectivity:
    """Read and check a connectivity file; errors name the viewpoint and the field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise SceneFormatError(path, "", "file not found",
                               "the connectivity folder holds <scan>_connectivity.json for each scan") from None
    except json.JSONDecodeError as e:
        raise SceneFormatError(path, f"line {e.lineno} column {e.colno}", f"not valid JSON: {e.msg}",
                               "the file may be truncated") from None
    if not isinstance(data, list) or not data:
        raise SceneFormatError(path, "", "expected a non-empty JSON array of viewpoints")
    n = len(data)
    ids, poses, inc, vis, unob, hts = [], [], [], [], [], []
    for i, d in enumerate(data):
        where = f"viewpoint {i}"
        if not isinstance(d, dict):
            raise SceneFormatError(path, where, "is not an object")
        for key in ("image_id", "pose", "included", "visible", "unobstructed"):
            if key not in d:
                raise SceneFormatError(path, where, f"has no {key!r}")
        where = f"viewpoint {i} ({d['image_id']})"
        pose = d["pose"]
        if not isinstance(pose, list) or len(pose) != 16:
            raise SceneFormatError(path, where, f"'pose' has {len(pose) if isinstance(pose, list) else 'no'} "
                                   "entries, expected 16 (a row-major 4x4)")
        try:
            pose = [float(x) for x in pose]
        except (TypeError, ValueError):
            raise SceneFormatError(path, where, "'pose' holds a value that is not a number") from None
        if not all(math.isfinite(x) for x in pose):
            raise SceneFormatError(path, where, "'pose' holds NaN or infinity")
        for key in ("visible", "unobstructed"):
            row = d[key]
            if not isinstance(row, list) or len(row) != n:
                raise SceneFormatError(path, where, f"lists {len(row) if isinstance(row, list) else 'no'} entries "
                                       f"in {key!r} but the file has {n} viewpoints")
            bad = next((j for j, x in enumerate(row) if not _is_flag(x)), None)
            if bad is not None:
                raise SceneFormatError(path, where, f"{key}[{bad}] is {row[bad]!r}, expected true or false")
        if not _is_flag(d["included"]):
            raise SceneFormatError(path, where, f"'included' is {d['included']!r}, expected true or false")
        ids.append(str(d["image_id"]))
        poses.append(pose)
        inc.append(bool(d["included"]))
        vis.append([bool(x) for x in d["visible"]])
        unob.append([bool(x) for x in d["unobstructed"]])
        hts.append(float(d.get("height", float("nan"))))
    if len(set(ids)) != n:
        dup = next(x for x in ids if ids.count(x) > 1)
        raise SceneFormatError(path, "", f"image_id {dup} appears twice")
    inc_a, unob_a = np.array(inc, dtype=bool), np.array(unob, dtype=bool)
    asym = np.argwhere((unob_a != unob_a.T) & np.outer(inc_a, inc_a))
    if len(asym):
        i, j = (int(x) for x in asym[0])
        raise SceneFormatError(path, f"viewpoint {i} ({ids[i]})", f"unobstructed[{j}] is {bool(unob_a[i, j])} but "
                               f"viewpoint {j} ({ids[j]}) says {bool(unob_a[j, i])} of it: the navigation graph "
                               "is undirected", "make the two entries agree")
    return Connectivity(ids, np.array(poses), inc_a, np.array(vis, dtype=bool), unob_a, np.array(hts))


def _is_flag(x) -> bool:
    """JSON true/false (0 and 1 pass too); a string such as "false" would read as true, so it does not."""
    return isinstance(x, bool) or (type(x) is int and x in (0, 1))


def connectivity_json(c: Connectivity) -> str:
    out = []
    for i, vid in enumerate(c.image_ids):
        out.append({
            "image_id": vid,
            "pose": [float(f"{x:.6g}") + 0.0 for x in c.poses[i]],
            "included": bool(c.included[i]),
            "visible": [bool(x) for x in c.visible[i]],
            "unobstructed": [bool(x) for x in c.unobstructed[i]],
            "height": float(f"{c.heights[i]:.6g}"),
        })
    return json.dumps(out, separators=(",", ":"))


def write_connectivity(c: Connectivity, path: str | Path) -> None:
    from ..io import atomic_write_text

    atomic_write_text(path, connectivity_json(c))
