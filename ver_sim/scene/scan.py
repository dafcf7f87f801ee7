"""A scan: the `.house`, the segmentation `.ply` and the navigation graph, as one object.

The same loader reads real Matterport3D `house_segmentations` and our procedural houses: both are
`<root>/v1/scans/<scan>/house_segmentations/<scan>.{house,ply}` and
`<root>/connectivity/<scan>_connectivity.json`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .. import geometry
from ..categories import IGNORE, UNLABELED, class_from_mpcat40
from ..graph import NavGraph
from .connectivity import connectivity_path, read_connectivity
from .errors import SceneFormatError
from .house import House, read_house
from .ply import SegmentationMesh, read_ply


@dataclass
class SceneObject:
    index: int                # instance id = .house object index = PLY face segment_id
    region: int
    category: str             # category_mapping name
    mpcat40: int
    class_id: int             # our class (categories.CLASS_NAMES), IGNORE outside the set
    box: np.ndarray           # [7] world frame: [cx, cy, cz, dx, dy, dz, yaw]


@dataclass
class SceneRegion:
    index: int
    label: str
    bbox: np.ndarray          # [6]
    height: float
    polygon: np.ndarray       # [K,2] floor polygon (may be empty)

    @property
    def floor_z(self) -> float:
        return float(self.bbox[2])

    def contains(self, p: np.ndarray, z_slack: float = 0.5) -> bool:
        x, y, z = p
        top = self.floor_z + (self.height if self.height > 0 else self.bbox[5] - self.bbox[2])
        if not self.floor_z - z_slack <= z <= top + z_slack:
            return False
        if len(self.polygon) >= 3:
            return _point_in_polygon(x, y, self.polygon)
        b = self.bbox
        return b[0] <= x <= b[3] and b[1] <= y <= b[4]

    def layout(self) -> np.ndarray:
        """The region's cuboid [7] in the world frame: the minimum-area rectangle of its floor
        polygon (or its bbox), from the floor to floor + height."""
        top = self.height if self.height > 0 else self.bbox[5] - self.bbox[2]
        z0 = self.floor_z
        if len(self.polygon) >= 3:
            cx, cy, dx, dy, yaw = _min_area_rect(self.polygon)
        else:
            b = self.bbox
            cx, cy, dx, dy, yaw = (b[0] + b[3]) / 2, (b[1] + b[4]) / 2, b[3] - b[0], b[4] - b[1], 0.0
        return np.array([cx, cy, z0 + top / 2, dx, dy, top, yaw])


def _point_in_polygon(x: float, y: float, poly: np.ndarray) -> bool:
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y):
            xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
            if xc > x:
                inside = not inside
    return inside


def _min_area_rect(poly: np.ndarray) -> tuple[float, float, float, float, float]:
    from scipy.spatial import ConvexHull

    pts = np.asarray(poly, dtype=np.float64)
    try:
        hull = pts[ConvexHull(pts).vertices]
    except Exception:
        hull = pts
    best = None
    for i in range(len(hull)):
        e = hull[(i + 1) % len(hull)] - hull[i]
        if np.linalg.norm(e) < 1e-9:
            continue
        a = np.arctan2(e[1], e[0])
        c, s = np.cos(a), np.sin(a)
        loc = hull @ np.array([[c, -s], [s, c]])
        lo, hi = loc.min(0), loc.max(0)
        area = np.prod(hi - lo)
        if best is None or area < best[0] - 1e-9:
            mid = (lo + hi) / 2
            best = (area, c * mid[0] - s * mid[1], s * mid[0] + c * mid[1], *(hi - lo), a)
    _, cx, cy, dx, dy, yaw = best
    # canonical: yaw in [-pi/4, pi/4) with dx, dy swapped as needed (a rectangle has 4 equivalent yaws)
    k = np.round(yaw / (np.pi / 2))
    yaw -= k * np.pi / 2
    if int(k) % 2:
        dx, dy = dy, dx
    return float(cx), float(cy), float(dx), float(dy), float(yaw)


def source_files(root: str | Path, scan: str) -> list[Path]:
    """The files a scan is made from, in a fixed order: .house, .ply, connectivity."""
    seg = Path(root) / "v1" / "scans" / scan / "house_segmentations"
    return [seg / f"{scan}.house", seg / f"{scan}.ply", connectivity_path(root, scan)]


def scene_digest(root: str | Path, scan: str) -> str:
    """sha256 (hex) of a scan's source files, names and bytes; read without parsing, so cheap to check."""
    h = hashlib.sha256()
    for p in source_files(root, scan):
        h.update(p.name.encode() + b"\0")
        try:
            with open(p, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 22), b""):
                    h.update(block)
        except FileNotFoundError:
            raise SceneFormatError(p, "", "file not found", f"scan {scan} needs its .house, .ply and "
                                   "connectivity files") from None
    return h.hexdigest()


class Scan:
    """Everything about one scan that comes from its files."""

    def __init__(self, scan: str, house: House, mesh: SegmentationMesh, graph: NavGraph, root: Path | None = None):
        self.id, self.house, self.mesh, self.graph, self.root = scan, house, mesh, graph, root
        self._check_mesh()

    @classmethod
    def load(cls, root: str | Path, scan: str) -> "Scan":
        root = Path(root)
        house_file, ply_file, conn_file = source_files(root, scan)
        return cls(scan, read_house(house_file), read_ply(ply_file), NavGraph(read_connectivity(conn_file), scan), root)

    @property
    def ply_path(self) -> Path | None:
        return None if self.root is None else source_files(self.root, self.id)[1]

    def source_files(self) -> list[Path]:
        """The files this scan was read from: .house, .ply, connectivity (none for a scan built in memory)."""
        return [] if self.root is None else source_files(self.root, self.id)

    @cached_property
    def digest(self) -> str:
        """sha256 (hex) of what the labels and pictures are made from: the bytes of the source files, or for
        a scan built in memory its mesh arrays, house and graph. Datasets and label caches record it, so a
        changed scene file is noticed instead of served stale."""
        if self.root is not None:
            return scene_digest(self.root, self.id)
        h = hashlib.sha256()
        m = self.mesh
        for a in (m.vertices, m.normals, m.uvs, m.colors, m.faces, m.material_id, m.segment_id, m.category_id):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr(self.house).encode())
        g = self.graph.graph
        for vid in sorted(g.nodes):
            h.update(vid.encode() + np.asarray(g.nodes[vid]["position"], np.float64).tobytes())
        h.update(repr(sorted(tuple(sorted(e)) for e in g.edges)).encode())
        return h.hexdigest()

    def _check_mesh(self) -> None:
        n = len(self.house.objects)
        seg = self.mesh.segment_id
        bad = np.flatnonzero((seg < -1) | (seg >= n))
        if len(bad):
            f = int(bad[0])
            raise SceneFormatError(self.ply_path or f"{self.id}.ply", f"face {f}",
                                   f"segment_id {int(seg[f])} points at an object the .house does not have "
                                   f"(it has {n} objects)", "the .ply and .house must come from the same scan")

    # ---- objects and regions ----------------------------------------------------------
    @cached_property
    def objects(self) -> list[SceneObject]:
        out = []
        cats = self.house.categories
        for o in self.house.objects:
            c = cats[o.category] if o.category >= 0 else None
            mp = c.mpcat40_index if c else 0
            if np.all(o.radii > 0):
                box = geometry.box_from_obb(o.centre, o.axes, o.radii)
            else:
                pts = self.object_vertices(o.index)
                box = geometry.box_from_points(pts) if len(pts) else np.zeros(7)
            out.append(SceneObject(o.index, o.region, c.mapping_name if c else "unknown", mp,
                                   class_from_mpcat40(mp), box))
        return out

    @cached_property
    def regions(self) -> list[SceneRegion]:
        return [SceneRegion(r.index, r.label, r.bbox, r.height, self.house.region_polygon(r.index))
                for r in self.house.regions]

    def region_of(self, p: np.ndarray) -> int:
        """Index of the region holding point p (camera height allowed above the floor), -1 if none."""
        for r in self.regions:
            if r.contains(np.asarray(p)):
                return r.index
        return -1

    # ---- per-face labels and per-object meshes ----------------------------------------
    @cached_property
    def face_classes(self) -> np.ndarray:
        """Our class id per face [F] uint8: through the face's category_id (C line mapping index ->
        mpcat40), else the face's object; UNLABELED where neither names a category."""
        lut = {c.mapping_index: class_from_mpcat40(c.mpcat40_index) for c in self.house.categories}
        cat = self.mesh.category_id
        out = np.full(len(cat), UNLABELED, dtype=np.uint8)
        uniq, inv = np.unique(cat, return_inverse=True)
        vals = np.array([lut.get(int(u), -1) for u in uniq])
        known = vals[inv] >= 0
        out[known] = vals[inv][known]
        obj_cls = np.array([o.class_id for o in self.objects] + [UNLABELED], dtype=np.int64)
        seg = self.mesh.segment_id
        from_obj = obj_cls[np.where(seg >= 0, seg, len(obj_cls) - 1)]
        out[~known] = from_obj[~known]
        out[(out != UNLABELED) & (out > 16) & (out != IGNORE)] = IGNORE
        return out

    def object_vertices(self, index: int) -> np.ndarray:
        f = self.mesh.faces[self.mesh.segment_id == index]
        return self.mesh.vertices[np.unique(f)] if len(f) else np.zeros((0, 3), np.float32)

    def object_meshes(self) -> dict[int, dict[str, np.ndarray]]:
        """The .ply split by instance: {object index (-1 = no object): vertices, normals, colors, faces}."""
        m = self.mesh
        return split_mesh({"vertices": m.vertices, "normals": m.normals, "colors": m.colors, "faces": m.faces},
                          m.segment_id)

    def viewpoint_position(self, vid: str) -> np.ndarray:
        return self.graph.position(vid)


def split_mesh(m: dict[str, np.ndarray], key: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
    """A mesh {vertices, normals, colors, faces} split by an integer `key` a face: {key: the mesh of its faces, in
    their order, with only the vertices they use}, keys ascending."""
    out = {}
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    for group in np.split(order, bounds):
        if not len(group):
            continue
        used, inv = np.unique(m["faces"][group], return_inverse=True)
        out[int(key[group[0]])] = {"vertices": m["vertices"][used], "normals": m["normals"][used],
                                   "colors": m["colors"][used], "faces": inv.reshape(-1, 3).astype(np.int32)}
    return out
