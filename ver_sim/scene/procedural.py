"""Procedural houses written in the real Matterport3D formats (.house, .ply, connectivity.json).

`generate_house(seed, index)` is deterministic: the same (seed, index) gives byte-identical files.
A house = a floor plan (layout.py) + furniture suited to each room (furniture.py), placed so that
nothing intersects a wall or another object, + a navigation graph of viewpoints in free space.
"""
from __future__ import annotations

import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import geometry
from ..categories import MPCAT40_INDEX
from .connectivity import Connectivity, write_connectivity
from .furniture import BUILDERS, ROOM_CONTENTS, Model
from .house import Category, House, HouseObject, Level, Panorama, Portal, Region, Segment, Surface, Vertex, write_house
from .layout import WALL_T, Plan, Room, make_plan, structure
from .ply import SegmentationMesh, write_ply
from .primitives import Part, part_area, part_mesh
from .viewpoints import MAX_EDGE, Maps, _bridge, _connected, _edges, _Retry, _thin, _viewpoints, pass_through

# Our category_mapping.tsv: raw category name -> mapping index (stable; real scans use theirs).
CATEGORY_MAPPING = {name: i + 1 for i, name in enumerate((
    "wall", "floor", "ceiling", "door", "window", "chair", "table", "sofa", "bed", "cabinet", "plant",
    "sink", "toilet", "tv_monitor", "bathtub", "counter", "stairs"))}


@dataclass
class PlacedObject:
    category: str               # mpcat40 name
    region: int
    parts: list[Part]           # world frame (after placement)
    yaw: float = 0.0            # the placement yaw: the object's box is aligned with it

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        los, his = zip(*(p.bounds() for p in self.parts))
        return np.min(los, axis=0), np.max(his, axis=0)


@dataclass
class _Footprint:
    """An oriented rectangle with a z range, for collision tests."""

    cx: float
    cy: float
    hw: float
    hd: float
    yaw: float
    z0: float
    z1: float

    def corners(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        loc = np.array([[-self.hw, -self.hd], [self.hw, -self.hd], [self.hw, self.hd], [-self.hw, self.hd]])
        return loc @ np.array([[c, s], [-s, c]]) + (self.cx, self.cy)

    def hits(self, o: "_Footprint", gap: float = 0.02) -> bool:
        if self.z1 <= o.z0 + 1e-6 or o.z1 <= self.z0 + 1e-6:
            return False
        a, b = self.corners(), o.corners()
        for poly in (a, b):              # separating axis theorem on the rectangles' edge normals
            for k in range(2):
                e = poly[k + 1] - poly[k]
                n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
                pa, pb = a @ n, b @ n
                if pa.max() + gap <= pb.min() or pb.max() + gap <= pa.min():
                    return False
        return True


@dataclass
class ProceduralHouse:
    scan: str
    plan: Plan
    objects: list[PlacedObject]
    viewpoint_ids: list[str]
    positions: np.ndarray       # [N,3]
    viewpoint_rooms: list[int]
    unobstructed: np.ndarray    # [N,N]
    visible: np.ndarray         # [N,N]
    pose_yaws: np.ndarray       # [N]
    floor_z: np.ndarray | None = None   # [N] the floor under each viewpoint (storeyed houses; None: 0)


# --------------------------------------------------------------------------------------------
# Furniture placement


def _place(model: Model, x: float, y: float, yaw: float, z: float = 0.0) -> list[Part]:
    """The model's parts in the world frame, the model placed at (x, y, z) turned by `yaw`."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = []
    for p in model.parts:
        px, py, pz = p.centre
        out.append(Part(p.kind, (x + c * px - s * py, y + s * px + c * py, pz + z), p.size, p.color,
                        float(geometry.wrap_angle(p.yaw + yaw))))
    return out


class _RoomFiller:
    def __init__(self, rng, room: Room, blocked: list[_Footprint], plan: Plan):
        self.rng, self.room, self.plan = rng, room, plan
        self.blocked = blocked                     # door clearances and placed objects, house-wide
        m = WALL_T / 2 + 0.02
        self.lo = np.array([room.x0 + m, room.y0 + m])
        self.hi = np.array([room.x1 - m, room.y1 - m])
        self.placed: list[tuple[Model, _Footprint, PlacedObject]] = []

    def _fits(self, fp: _Footprint, ignore: _Footprint | None = None) -> bool:
        c = fp.corners()
        if np.any(c < self.lo - 1e-9) or np.any(c > self.hi + 1e-9):
            return False
        return not any(b is not ignore and fp.hits(b) for b in self.blocked)

    def _commit(self, model: Model, fp: _Footprint, x, y, yaw, z=0.0) -> PlacedObject:
        obj = PlacedObject(model.category, self.room.index, _place(model, x, y, yaw, z), float(yaw))
        self.blocked.append(fp)
        self.placed.append((model, fp, obj))
        return obj

    def against_wall(self, model: Model, tries: int = 40) -> PlacedObject | None:
        for _ in range(tries):
            side = int(self.rng.integers(4))
            yaw = (0.0, np.pi, -np.pi / 2, np.pi / 2)[side]
            half_along = model.width / 2
            if side < 2:        # south (y0) / north (y1) wall, runs along x
                x = self.rng.uniform(self.lo[0] + half_along, self.hi[0] - half_along) if self.hi[0] - self.lo[0] > model.width else None
                y = self.lo[1] + model.depth / 2 if side == 0 else self.hi[1] - model.depth / 2
            else:               # west (x0) / east (x1) wall, runs along y
                y = self.rng.uniform(self.lo[1] + half_along, self.hi[1] - half_along) if self.hi[1] - self.lo[1] > model.width else None
                x = self.lo[0] + model.depth / 2 if side == 2 else self.hi[0] - model.depth / 2
            if x is None or y is None:
                continue
            fp = _Footprint(x, y, model.width / 2, model.depth / 2, yaw, 0.0, model.height)
            if self._fits(fp):
                return self._commit(model, fp, x, y, yaw)
        return None

    def free(self, model: Model, tries: int = 40) -> PlacedObject | None:
        for _ in range(tries):
            if self.rng.random() < 0.85:
                yaw = float(self.rng.integers(4)) * np.pi / 2
            else:
                yaw = float(self.rng.uniform(-np.pi, np.pi))
            r = 0.5 * np.hypot(model.width, model.depth)
            if np.any(self.hi - self.lo < 2 * r):
                continue
            x, y = self.rng.uniform(self.lo + r, self.hi - r)
            fp = _Footprint(x, y, model.width / 2, model.depth / 2, yaw, 0.0, model.height)
            if self._fits(fp):
                return self._commit(model, fp, x, y, yaw)
        return None

    def around(self, model: Model, target: str, tries: int = 20) -> PlacedObject | None:
        tables = [(m, fp) for m, fp, o in self.placed if o.category == target]
        if not tables:
            return self.free(model)
        tm, tfp = tables[0]
        for _ in range(tries):
            side = int(self.rng.integers(4))
            c, s = np.cos(tfp.yaw), np.sin(tfp.yaw)
            if side < 2:
                along = self.rng.uniform(-tfp.hw + model.width / 2, tfp.hw - model.width / 2) if tfp.hw * 2 > model.width else 0.0
                off = (tfp.hd + model.depth / 2 - 0.12) * (1 if side == 0 else -1)
                lx, ly = along, off
                yaw = tfp.yaw + (np.pi if side == 0 else 0.0)
            else:
                off = (tfp.hw + model.depth / 2 - 0.12) * (1 if side == 2 else -1)
                lx, ly = off, 0.0
                yaw = tfp.yaw + (np.pi / 2 if side == 2 else -np.pi / 2)
            x, y = tfp.cx + c * lx - s * ly, tfp.cy + s * lx + c * ly
            fp = _Footprint(x, y, model.width / 2, model.depth / 2, float(geometry.wrap_angle(yaw)), 0.0, model.height)
            if self._fits(fp):
                return self._commit(model, fp, x, y, fp.yaw)
        return None

    def on(self, model: Model, support: str) -> PlacedObject | None:
        cands = [(m, fp) for m, fp, o in self.placed if o.category == support and m.width >= model.width + 0.05]
        if not cands:
            return None
        sm, sfp = cands[int(self.rng.integers(len(cands)))]
        c, s = np.cos(sfp.yaw), np.sin(sfp.yaw)
        slack = (sm.width - model.width) / 2 - 0.02
        lx = self.rng.uniform(-slack, slack) if slack > 0 else 0.0
        x, y = sfp.cx + c * lx, sfp.cy + s * lx
        fp = _Footprint(x, y, model.width / 2, model.depth / 2, sfp.yaw, sm.height, sm.height + model.height)
        if self._fits(fp):
            return self._commit(model, fp, x, y, sfp.yaw, z=sm.height)
        return None


def _furnish(rng, plan: Plan) -> list[PlacedObject]:
    blocked: list[_Footprint] = []
    for w, o in plan.doors():       # keep 1.9 m in front of every door free, on both sides
        cu = (o.u0 + o.u1) / 2
        x, y = w.point(cu)
        hw, hd = (o.u1 - o.u0) / 2 + 0.2, 1.9 + WALL_T / 2
        fp = _Footprint(x, y, hw, hd, 0.0, 0.0, 3.0) if w.axis == "x" else _Footprint(x, y, hd, hw, 0.0, 0.0, 3.0)
        blocked.append(fp)
    objects: list[PlacedObject] = []
    for room in plan.rooms:
        filler = _RoomFiller(rng, room, blocked, plan)
        for cat, kind, lo, hi, prob in ROOM_CONTENTS.get(room.label, []):
            if rng.random() >= prob:
                continue
            count = int(rng.integers(lo, hi + 1))
            for _ in range(count):
                support = None
                arg = kind
                if kind and "@" in kind:
                    arg, support = kind.split("@")
                if kind == "around":
                    arg = None
                builder = BUILDERS[cat]
                model = builder(rng, arg) if arg and cat in ("table", "cabinet", "sink", "tv_monitor") else builder(rng)
                if support:
                    obj = filler.on(model, support)
                elif kind == "around":
                    obj = filler.around(model, "table")
                elif model.placement == "wall":
                    obj = filler.against_wall(model)
                else:
                    obj = filler.free(model)
                if obj is not None:
                    objects.append(obj)
    return objects


def _random_id(rng, n: int, alphabet: str) -> str:
    return "".join(alphabet[k] for k in rng.integers(len(alphabet), size=n))


def storey_graph(rng, plan: Plan, maps: Maps, spacings: tuple[float, ...], count: tuple[int, int], max_edge: float = MAX_EDGE):
    """The viewpoints and graph of one floor (scene/viewpoints.py): Poisson-disc viewpoints at the first of `spacings`
    (radii chosen for the real graphs' degree, diagnostics/graph_stats.py) that gives a count within `count`, edges,
    components bridged, close pairs thinned, and an edge through a common neighbour (its two hops made one) dropped.
    Returns (xy [N, 2], rooms, unobstructed [N, N], visible [N, N]); raises _Retry."""
    for spacing in spacings:
        xy, vrooms = _viewpoints(rng, plan, maps, spacing)
        if count[0] <= len(xy) <= count[1]:
            break
    else:
        raise _Retry(f"{len(xy)} viewpoints")
    unob, vis = _edges(maps, xy, max_edge)
    if not _connected(unob):
        xy, vrooms = _bridge(plan, maps, xy, vrooms, unob)
        unob, vis = _edges(maps, xy, max_edge)
    if _connected(unob):
        xy, vrooms, unob, vis = _thin(plan, maps, xy, vrooms, unob, vis, n_fixed=len(plan.doors()))
    if _connected(unob):
        unob = unob & ~pass_through(xy, unob)
    if not _connected(unob) or not count[0] <= len(xy) <= count[1]:
        raise _Retry("navigation graph not connected")
    return xy, vrooms, unob, vis


def generate_house(seed: int, index: int = 0, max_tries: int = 30) -> ProceduralHouse:
    """The `index`-th house of `seed`: deterministic (one floor; scene/shapes.py names the other shape)."""
    rng = np.random.default_rng([seed, index])
    scan = _random_id(rng, 11, string.ascii_letters + string.digits)
    last = ""
    for _ in range(max_tries):
        plan = make_plan(rng)
        if len(plan.doors()) < len(plan.rooms) - 1:
            last = "rooms not all joined by doors"
            continue
        objects = [PlacedObject(c, r, parts) for c, r, parts in structure(rng, plan)]
        objects += _furnish(rng, plan)
        cam_z = float(np.round(rng.uniform(1.42, 1.5), 3))
        maps = Maps(plan, objects, cam_z)
        try:
            xy, vrooms, unob, vis = storey_graph(rng, plan, maps, (1.3, 1.4, 1.55, 1.8, 2.05), (20, 60))
        except _Retry as e:
            last = str(e)
            continue
        n = len(xy)
        z = cam_z + np.round(rng.uniform(-0.01, 0.01, size=n), 3)
        positions = np.concatenate([xy, z[:, None]], axis=1)
        ids = [_random_id(rng, 32, "0123456789abcdef") for _ in range(n)]
        yaws = rng.uniform(-np.pi, np.pi, size=n)
        return ProceduralHouse(scan, plan, objects, ids, positions, vrooms, unob, vis, yaws)
    raise RuntimeError(f"procedural house (seed {seed}, index {index}): no valid house in {max_tries} tries ({last})")


# --------------------------------------------------------------------------------------------
# To the Matterport3D formats


MESH_NOISE = 0.002        # metres: how far a dense mesh's inner vertices move off their flat faces (a scan's surfaces are not flat)


def to_formats(h: ProceduralHouse, edge: float | None = None) -> tuple[House, SegmentationMesh, Connectivity]:
    """The house as the release's records: .house, segmentation mesh, connectivity. `edge` (metres): every part's
    triangles cut to cells about that long, with MESH_NOISE on the faces (primitives.part_mesh; the same noise for
    the same scan), for the face counts of a scan; None: the parts' own few triangles."""
    import hashlib

    plan = h.plan
    noise_rng = np.random.default_rng(int(hashlib.sha256(h.scan.encode()).hexdigest()[:8], 16)) if edge else None
    cats = sorted({o.category for o in h.objects}, key=lambda c: CATEGORY_MAPPING[c])
    cat_index = {c: i for i, c in enumerate(cats)}
    categories = [Category(i, CATEGORY_MAPPING[c], c, MPCAT40_INDEX[c], c) for i, c in enumerate(cats)]
    verts, norms, cols, faces, mat, seg, cat = [], [], [], [], [], [], []
    objects, segments = [], []
    nv = 0
    for oi, obj in enumerate(h.objects):
        lo, hi = obj.bounds()
        centre = (lo + hi) / 2
        objects.append(HouseObject(oi, obj.region, cat_index[obj.category], centre, np.array([1.0, 0, 0]),
                                   np.array([0, 1.0, 0]), (hi - lo) / 2))
        for p in obj.parts:
            sid = len(segments)
            seg_id = 100000 + sid
            v, n, f = part_mesh(p, edge, noise_rng, MESH_NOISE) if edge else part_mesh(p)
            plo, phi = p.bounds()
            segments.append(Segment(sid, oi, seg_id, part_area(p), np.asarray(p.centre, float), np.concatenate([plo, phi])))
            verts.append(v)
            norms.append(n)
            cols.append(np.tile(np.array(p.color, dtype=np.uint8), (len(v), 1)))
            faces.append(f + nv)
            nv += len(v)
            mat.append(np.full(len(f), seg_id))
            seg.append(np.full(len(f), oi))
            cat.append(np.full(len(f), CATEGORY_MAPPING[obj.category]))
    mesh = SegmentationMesh(
        vertices=np.concatenate(verts).astype(np.float32), normals=np.concatenate(norms).astype(np.float32),
        uvs=np.zeros((nv, 2), np.float32), colors=np.concatenate(cols), faces=np.concatenate(faces).astype(np.int32),
        material_id=np.concatenate(mat).astype(np.int32), segment_id=np.concatenate(seg).astype(np.int32),
        category_id=np.concatenate(cat).astype(np.int32))
    # Oriented object boxes, aligned with each object's placement yaw, tight around its vertices.
    for oi, obj in enumerate(h.objects):
        pts = mesh.vertices[np.unique(mesh.faces[mesh.segment_id == oi])].astype(np.float64)
        c, s = np.cos(obj.yaw), np.sin(obj.yaw)
        local = pts[:, :2] @ np.array([[c, -s], [s, c]])          # rows: (p . a0, p . a1)
        lo, hi = local.min(0), local.max(0)
        mid = (lo + hi) / 2
        zlo, zhi = pts[:, 2].min(), pts[:, 2].max()
        objects[oi].centre = np.array([c * mid[0] - s * mid[1], s * mid[0] + c * mid[1], (zlo + zhi) / 2])
        objects[oi].axis0, objects[oi].axis1 = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        objects[oi].radii = np.array([(hi - lo)[0] / 2, (hi - lo)[1] / 2, (zhi - zlo) / 2])
    hgt = plan.height
    regions, surfaces, vertices = [], [], []
    for r in plan.rooms:
        regions.append(Region(r.index, r.level, r.label, np.array([*r.centre, r.z0]),
                              np.array([r.x0, r.y0, r.z0, r.x1, r.y1, r.z0 + hgt]), hgt))
        surfaces.append(Surface(r.index, r.index, "floor", np.array([*r.centre, r.z0]), np.array([0, 0, 1.0]),
                                np.array([r.x0, r.y0, r.z0, r.x1, r.y1, r.z0])))
        for x, y in ((r.x0, r.y0), (r.x1, r.y0), (r.x1, r.y1), (r.x0, r.y1)):
            vertices.append(Vertex(len(vertices), r.index, "floor", np.array([x, y, r.z0]), np.array([0, 0, 1.0])))
    portals = []
    for w, o in plan.doors():
        a, b = w.point(o.u0, -WALL_T / 2), w.point(o.u1, WALL_T / 2)
        z0 = plan.rooms[w.room].z0
        portals.append(Portal(len(portals), w.room, w.other, "door",
                              np.array([min(a[0], b[0]), min(a[1], b[1]), z0, max(a[0], b[0]), max(a[1], b[1]), z0 + o.z1])))
    panos = [Panorama(vid, i, h.viewpoint_rooms[i], h.positions[i]) for i, vid in enumerate(h.viewpoint_ids)]
    levels = []
    for k in sorted({r.level for r in plan.rooms}):                   # one `L` line a storey
        rs = [r for r in plan.rooms if r.level == k]
        z0 = rs[0].z0
        lo = np.array([min(r.x0 for r in rs), min(r.y0 for r in rs), z0 - 0.1]) - [WALL_T / 2, WALL_T / 2, 0]
        hi = np.array([max(r.x1 for r in rs), max(r.y1 for r in rs), z0 + hgt + 0.1]) + [WALL_T / 2, WALL_T / 2, 0]
        levels.append(Level(k, len(rs), "-", np.array([*((lo[:2] + hi[:2]) / 2), z0]), np.concatenate([lo, hi])))
    bbox = np.concatenate([np.min([lv.bbox[:3] for lv in levels], 0), np.max([lv.bbox[3:] for lv in levels], 0)])
    house = House(h.scan, "house", bbox, levels=levels,
                  regions=regions, portals=portals, surfaces=surfaces, vertices=vertices, panoramas=panos,
                  categories=categories, objects=objects, segments=segments)
    poses = np.stack([geometry.pose_from_position(p, y) for p, y in zip(h.positions, h.pose_yaws)])
    floor_z = np.zeros(len(h.positions)) if h.floor_z is None else h.floor_z
    conn = Connectivity(list(h.viewpoint_ids), poses, np.ones(len(poses), bool), h.visible.copy(),
                        h.unobstructed.copy(), h.positions[:, 2] - floor_z)   # height: above the viewpoint's floor
    return house, mesh, conn


def write_house_files(h: ProceduralHouse, root: str | Path, textured: bool = True, edge: float | None = None) -> None:
    """Write one house in the real layout under `root`: .house, .ply, connectivity and (`textured`) the
    textured mesh `matterport_mesh/<mesh id>/` (scene/textured.py); `edge`: a scan's mesh density (to_formats)."""
    root = Path(root)
    house, mesh, conn = to_formats(h, edge)
    seg_dir = root / "v1" / "scans" / h.scan / "house_segmentations"
    write_house(house, seg_dir / f"{h.scan}.house")
    write_ply(mesh, seg_dir / f"{h.scan}.ply")
    if textured:
        write_textured(h, mesh, root)
    write_connectivity(conn, root / "connectivity" / f"{h.scan}_connectivity.json")


def write_textured(h: ProceduralHouse, mesh: SegmentationMesh, root: str | Path) -> Path:
    """The house's textured mesh: its segmentation triangles, each textured by its object's category and room."""
    import hashlib

    from .textured import mesh_dir, texture_kind, write_textured_mesh

    labels = {r.index: r.label for r in h.plan.rooms}
    kinds_of = [texture_kind(o.category, labels.get(o.region, "")) for o in h.objects]
    face_kinds = [kinds_of[i] for i in mesh.segment_id]
    face_colours = mesh.colors[mesh.faces[:, 0]]
    digest = hashlib.sha256(h.scan.encode()).hexdigest()
    mesh_id = digest[:32]                      # Matterport's mesh ids are 32 hex digits
    return write_textured_mesh(mesh.vertices, mesh.faces, face_colours, face_kinds, mesh_dir(root, h.scan), mesh_id,
                               seed=int(digest[:8], 16))


def update_scans_txt(root: str | Path, scans: list[str]) -> None:
    from ..io import atomic_write_text

    path = Path(root) / "connectivity" / "scans.txt"
    have = set(path.read_text().split()) if path.exists() else set()
    atomic_write_text(path, "\n".join(sorted(have | set(scans))) + "\n")
