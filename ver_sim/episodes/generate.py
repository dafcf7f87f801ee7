"""Episode generators for procedural houses, written in the real R2R / REVERIE / R4R formats.

- R2R-style: shortest paths of 4 to 7 viewpoints and 5 to 20 m, three instructions each (instructions.py).
- REVERIE-style: a path whose last viewpoint sees a target object within 3 m; a high-level
  instruction naming the object and its room; the viewpoints that see it within 3 m; and, per
  viewpoint, the REVERIE BBoxes record of the objects it sees within 3 m (2D boxes per view index
  of the 36-view 640x480 rig with VFOV 60 degrees, as the REVERIE release).
- R4R: joined R2R paths as google-research `r4r/r4r_generate_data.py` defines them (the second
  start within 3 m, by shortest path, of the first end; joined by the shortest path).
"""
from __future__ import annotations

import numpy as np

from .. import geometry
from ..categories import CLASS_NAMES
from ..labels import SceneGrid
from ..scene.scan import Scan
from .instructions import OBJECT_WORDS, compose, compose_reverie, path_facts, room_word, visible_objects

REVERIE_RIG = dict(headings=12, elevations=(-30.0, 0.0, 30.0), width=640, height=480, vfov=60.0)


def sample_paths(scan: Scan, rng: np.random.Generator, n: int, exclude: set[tuple[str, str]] = frozenset(),
                 min_len: int = 4, max_len: int = 7, min_dist: float = 5.0, max_dist: float = 20.0) -> list[list[str]]:
    """Up to n distinct shortest paths (start, goal pairs not in `exclude`)."""
    g = scan.graph
    vps = sorted(g.viewpoints)
    pairs = [(a, b) for a in vps for b in vps if a != b and (a, b) not in exclude
             and min_len <= len(g.shortest_path(a, b)) <= max_len and min_dist <= g.distance(a, b) <= max_dist]
    order = rng.permutation(len(pairs))
    out, used_starts = [], {}
    for k in order:
        a, b = pairs[k]
        if used_starts.get(a, 0) >= 2:          # spread the starts over the house
            continue
        used_starts[a] = used_starts.get(a, 0) + 1
        out.append(g.shortest_path(a, b))
        if len(out) == n:
            break
    return out


def r2r_records(scan: Scan, grid: SceneGrid, rng: np.random.Generator, paths: list[list[str]], first_id: int) -> list[dict]:
    recs = []
    for k, path in enumerate(paths):
        heading = float(np.round(rng.uniform(0, 2 * np.pi), 3))
        facts = path_facts(scan, grid, path, heading)
        instr = []
        for _ in range(3):
            for _try in range(5):                 # three different wordings where the templates allow
                s = compose(facts, rng)
                if s not in instr:
                    break
            instr.append(s)
        recs.append({"distance": round(scan.graph.path_length(path), 2), "scan": scan.id, "path_id": first_id + k,
                     "path": path, "heading": heading, "instructions": instr})
    return recs


def object_bboxes(scan: Scan, grid: SceneGrid, vid: str, rig: dict = REVERIE_RIG, max_dist: float = 3.0) -> dict:
    """The REVERIE BBoxes record of a viewpoint: {objId: {name, visible_pos, bbox2d}}."""
    pos = scan.viewpoint_position(vid)
    heads, elevs = geometry.view_angles(rig["headings"], tuple(np.deg2rad(rig["elevations"])))
    k = geometry.intrinsic_from_vfov(rig["width"], rig["height"], np.deg2rad(rig["vfov"]))
    mats = geometry.camera_matrices(pos, heads, elevs, k)
    out = {}
    for oi in visible_objects(scan, grid, pos, max_dist):
        o = scan.objects[oi]
        corners = geometry.box_corners(o.box[None])[0]
        views, boxes = [], []
        for v in range(len(heads)):
            uv, depth = geometry.project_points(corners, k, mats["extrinsic_cv"][v])
            if np.any(depth <= 0.05):
                continue                       # part of the box behind the camera: not framed in this view
            x0, y0 = np.clip(uv.min(0), 0, [rig["width"], rig["height"]])
            x1, y1 = np.clip(uv.max(0), 0, [rig["width"], rig["height"]])
            if x1 - x0 < 2 or y1 - y0 < 2:
                continue
            views.append(v)
            boxes.append([int(x0), int(y0), int(np.ceil(x1 - x0)), int(np.ceil(y1 - y0))])
        if views:
            out[str(oi)] = {"name": OBJECT_WORDS[CLASS_NAMES[o.class_id]], "visible_pos": views, "bbox2d": boxes}
    return out


def reverie_records(scan: Scan, grid: SceneGrid, rng: np.random.Generator, paths: list[list[str]],
                    bboxes: dict[str, dict], first_id: int) -> list[dict]:
    """One REVERIE item per path whose last viewpoint sees an object within 3 m (the target)."""
    recs = []
    for k, path in enumerate(paths):
        seen = bboxes.get(f"{scan.id}_{path[-1]}", {})
        if not seen:
            continue
        obj_id = sorted(seen)[int(rng.integers(len(seen)))]
        o = scan.objects[int(obj_id)]
        room = room_word(scan.regions[o.region].label) if o.region >= 0 else "room"
        others = [scan.objects[int(i)] for i in seen if i != obj_id]
        others.sort(key=lambda x: np.linalg.norm(x.box[:3] - o.box[:3]))
        landmark = OBJECT_WORDS[CLASS_NAMES[others[0].class_id]] if others else None
        word = OBJECT_WORDS[CLASS_NAMES[o.class_id]]
        instr = [compose_reverie(room, word, landmark, rng) for _ in range(3)]
        heading = float(np.round(rng.uniform(0, 2 * np.pi), 3))
        pid = first_id + k
        recs.append({"distance": round(scan.graph.path_length(path), 2), "scan": scan.id, "path_id": pid,
                     "id": f"{pid}_{obj_id}", "objId": int(obj_id), "path": path, "heading": heading,
                     "instructions": instr})
    return recs


def r4r_records(r2r: list[dict], graphs: dict, threshold: float = 3.0) -> list[dict]:
    """Join every ordered pair of R2R records of one scan whose second start lies within
    `threshold` metres (shortest path) of the first end (google-research r4r_generate_data.py)."""
    by_scan: dict[str, list[dict]] = {}
    for rec in r2r:
        by_scan.setdefault(rec["scan"], []).append(rec)
    out = []
    for first in r2r:
        g = graphs[first["scan"]]
        for second in by_scan[first["scan"]]:          # in r2r's order, as a scan over all of r2r would meet them
            if second is first:
                continue
            d = g.distance(first["path"][-1], second["path"][0])
            if d > threshold:
                continue
            sp = g.shortest_path(first["path"][-1], second["path"][0])
            path = first["path"][:-1] + sp + second["path"][1:]
            out.append({
                "path_id": len(out), "scan": first["scan"], "path": path, "heading": first["heading"],
                "distance": first["distance"] + d + second["distance"],
                "instructions": [x + y for x in first["instructions"] for y in second["instructions"]],
                "first_path_id": first["path_id"], "second_path_id": second["path_id"],
                "shortest_path": g.shortest_path(path[0], path[-1]),
                "shortest_path_distance": g.distance(path[0], path[-1]),
            })
    return out
