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
from scipy import ndimage

from .. import geometry
from ..categories import MPCAT40_INDEX
from .connectivity import Connectivity, write_connectivity
from .furniture import BUILDERS, ROOM_CONTENTS, Model
from .house import Category, House, HouseObject, Level, Panorama, Portal, Region, Segment, Surface, Vertex, write_house
from .layout import WALL_T, Plan, Room, make_plan, structure
from .ply import SegmentationMesh, write_ply
from .primitives import Part, part_area, part_mesh

AGENT_RADIUS = 0.3
MAX_EDGE = 3.5
MAP_RES = 0.05
# Our category_mapping.tsv: raw category name -> mapping index (stable; real scans use theirs).
CATEGORY_MAPPING = {name: i + 1 for i, name in enumerate((
    "wall", "floor", "ceiling", "door", "window", "chair", "table", "sofa", "bed", "cabinet", "plant",
    "sink", "toilet", "tv_monitor", "bathtub", "counter"))}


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


# --------------------------------------------------------------------------------------------
# Viewpoints and the navigation graph


class _Maps:
    """Free space (for the agent) and line of sight (at camera height) on a 2D grid."""

    def __init__(self, plan: Plan, objects: list[PlacedObject], cam_z: float):
        xs = [r.x0 for r in plan.rooms] + [r.x1 for r in plan.rooms]
        ys = [r.y0 for r in plan.rooms] + [r.y1 for r in plan.rooms]
        self.lo = np.array([min(xs) - 0.5, min(ys) - 0.5])
        hi = np.array([max(xs) + 0.5, max(ys) + 0.5])
        self.shape = tuple(np.ceil((hi - self.lo) / MAP_RES).astype(int))   # (nx, ny)
        inside = np.zeros(self.shape, dtype=bool)
        for r in plan.rooms:
            i0, j0 = self._idx(np.array([r.x0, r.y0]))
            i1, j1 = self._idx(np.array([r.x1, r.y1]))
            inside[i0:i1, j0:j1] = True
        body = np.zeros(self.shape, dtype=bool)
        sight = np.zeros(self.shape, dtype=bool)
        for obj in objects:
            if obj.category in ("floor", "ceiling"):
                continue
            for p in obj.parts:
                lo, hi_ = p.bounds()
                if lo[2] < 1.9 and hi_[2] > 0.02:      # the agent's body: floor to 1.9 m
                    self._fill(body, lo, hi_)
                if lo[2] < cam_z < hi_[2]:
                    self._fill(sight, lo, hi_)
        self.free = inside & ~body
        self.clearance = ndimage.distance_transform_edt(self.free) * MAP_RES
        self.sight_free = ~sight

    def _idx(self, p: np.ndarray) -> tuple[int, int]:
        ij = np.round((p - self.lo) / MAP_RES).astype(int)
        return int(ij[0]), int(ij[1])

    def _fill(self, grid, lo, hi):
        i0, j0 = np.floor((lo[:2] - self.lo) / MAP_RES).astype(int)
        i1, j1 = np.ceil((hi[:2] - self.lo) / MAP_RES).astype(int)
        grid[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)] = True

    def cell_centres(self) -> np.ndarray:
        i, j = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        return np.stack([i, j], -1) * MAP_RES + self.lo + MAP_RES / 2

    def sample(self, grid: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (MAP_RES / 2))) + 1)
        pts = a[None] + np.linspace(0, 1, n)[:, None] * (b - a)[None]
        ij = np.floor((pts - self.lo) / MAP_RES).astype(int)
        ij = np.clip(ij, 0, np.array(self.shape) - 1)
        return grid[ij[:, 0], ij[:, 1]]


def _viewpoints(rng, plan: Plan, maps: _Maps, spacing: float) -> tuple[np.ndarray, list[int]]:
    pts: list[np.ndarray] = []
    rooms: list[int] = []
    ok = maps.clearance > AGENT_RADIUS + 0.05
    def clear_at(p) -> float:
        ij = np.floor((p - maps.lo) / MAP_RES).astype(int)
        if np.any(ij < 0) or np.any(ij >= maps.shape):
            return 0.0
        return float(maps.clearance[ij[0], ij[1]])

    doors = plan.doors()
    for w, o in doors:                         # one in each doorway
        pts.append(w.point((o.u0 + o.u1) / 2))
        rooms.append(w.room)
    # and one straight in front of it on each side, so that the doorway is reached head-on
    for (w, o), door_p in zip(doors, list(pts)):
        for side, room in ((-1.0, None), (1.0, None)):
            for dist in (1.5, 1.65, 1.8, 2.0):
                p = w.point((o.u0 + o.u1) / 2, side * dist)
                if clear_at(p) > AGENT_RADIUS + 0.05 and all(np.hypot(*(p - q)) >= 1.5 for q in pts):
                    pts.append(p)
                    rooms.append(next((r.index for r in plan.rooms if r.x0 < p[0] < r.x1 and r.y0 < p[1] < r.y1), w.room))
                    break
    # room viewpoints only where the doors' walkable region reaches (not in pockets behind furniture)
    walk = maps.clearance > AGENT_RADIUS
    lab, _ = ndimage.label(walk)
    door_ij = [np.floor((p - maps.lo) / MAP_RES).astype(int) for p in pts]
    main = {int(lab[i, j]) for i, j in door_ij} - {0}
    ok = ok & np.isin(lab, list(main))
    centres = maps.cell_centres()
    # Poisson-disc sampling on the map: a taken point blocks the cells within `spacing` of it
    blocked = np.zeros(maps.shape, dtype=bool)
    rad = int(np.ceil(spacing / MAP_RES))
    di, dj = np.meshgrid(np.arange(-rad, rad + 1), np.arange(-rad, rad + 1), indexing="ij")
    disc = (di * MAP_RES) ** 2 + (dj * MAP_RES) ** 2 < spacing ** 2

    def block(p):
        i, j = np.floor((p - maps.lo) / MAP_RES).astype(int)
        i0, j0 = max(i - rad, 0), max(j - rad, 0)
        i1, j1 = min(i + rad + 1, maps.shape[0]), min(j + rad + 1, maps.shape[1])
        blocked[i0:i1, j0:j1] |= disc[i0 - (i - rad):i1 - (i - rad), j0 - (j - rad):j1 - (j - rad)]

    for p in pts:
        block(p)
    for r in plan.rooms:
        m = ok & (centres[..., 0] > r.x0) & (centres[..., 0] < r.x1) & (centres[..., 1] > r.y0) & (centres[..., 1] < r.y1)
        cells = np.argwhere(m)
        if len(cells) == 0:
            raise _Retry(f"room {r.index} has no free space")
        rng.shuffle(cells)
        took = 0
        for i, j in cells:
            if not blocked[i, j]:
                c = centres[i, j]
                pts.append(c)
                rooms.append(r.index)
                block(c)
                took += 1
        if took == 0:                          # at least one per room: the most open cell
            best = centres[m][np.argmax(maps.clearance[m])]
            pts.append(best)
            rooms.append(r.index)
    return np.array(pts), rooms


def _edges(maps: _Maps, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(xy)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    walk = maps.clearance > AGENT_RADIUS
    base = np.zeros((n, n), dtype=bool)
    visible = np.zeros((n, n), dtype=bool)
    for i in range(n):
        for j in range(i + 1, n):
            if maps.sample(maps.sight_free, xy[i], xy[j]).all():
                visible[i, j] = visible[j, i] = True
            if d[i, j] <= MAX_EDGE - 0.03 and maps.sample(walk, xy[i], xy[j]).all():   # 3D: z differs by 2 cm at most
                base[i, j] = base[j, i] = True
    return base, visible


def _components(adj: np.ndarray) -> np.ndarray:
    from scipy.sparse.csgraph import connected_components

    return connected_components(adj, directed=False)[1]


def _grid_path(walk: np.ndarray, starts: list[tuple[int, int]], goal: np.ndarray) -> list[tuple[int, int]] | None:
    """Breadth-first path on the walkable grid from the nearest of `starts` to any cell where `goal` is True."""
    from collections import deque

    prev = {a: None for a in starts}
    q = deque(starts)
    nx_, ny_ = walk.shape
    while q:
        c = q.popleft()
        if goal[c]:
            out = []
            while c is not None:
                out.append(c)
                c = prev[c]
            return out[::-1]
        i, j = c
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            n = (i + di, j + dj)
            if 0 <= n[0] < nx_ and 0 <= n[1] < ny_ and walk[n] and n not in prev:
                prev[n] = c
                q.append(n)
    return None


def _bridge(plan: Plan, maps: "_Maps", xy: np.ndarray, rooms: list[int], adj: np.ndarray):
    """Join the graph's components: follow a walkable grid path from one component to the rest and
    drop a viewpoint wherever the straight line from the last one would leave free space or pass 2 m."""
    walk = maps.clearance > AGENT_RADIUS
    pts, rooms = [p for p in xy], list(rooms)
    for _ in range(10):
        comp = _components(adj) if len(pts) == len(adj) else None
        if comp is None or comp.max() == 0:
            break
        ij = [tuple(np.floor((p - maps.lo) / MAP_RES).astype(int)) for p in pts]
        goal = np.zeros(walk.shape, dtype=bool)
        for k, c in enumerate(ij):
            if comp[k] != 0:
                goal[c] = True
        starts = [ij[k] for k in np.flatnonzero(comp == 0)]
        # route with 5 cm to spare (a doorway's centre has 10), so lines between waypoints clear corners
        roomy = maps.clearance > AGENT_RADIUS + 0.05
        for c in starts:
            roomy[c] = True
        path = _grid_path(roomy | goal, starts, goal)
        if path is None:
            path = _grid_path(walk, starts, goal)
        if path is None:
            break
        centres = [np.array(c) * MAP_RES + maps.lo + MAP_RES / 2 for c in path]
        last = pts[[k for k in np.flatnonzero(comp == 0) if ij[k] == path[0]][0]]
        end = pts[[k for k, c in enumerate(ij) if c == path[-1]][0]]
        # string pulling: hop to the farthest path cell within 2 m that a straight walkable line reaches
        k = 0
        while not (np.linalg.norm(end - last) <= 2.0 and maps.sample(walk, last, end).all()):
            ahead = [m for m in range(k + 1, len(centres)) if np.linalg.norm(centres[m] - last) <= 2.0]
            reach = [m for m in ahead if maps.sample(walk, last, centres[m]).all()]
            if not reach:
                break
            k = max(reach)
            last = centres[k]
            pts.append(last)
            rooms.append(next((r.index for r in plan.rooms if r.x0 < last[0] < r.x1 and r.y0 < last[1] < r.y1), -1))
        adj, _ = _edges(maps, np.array(pts))
    return np.array(pts), rooms


def _thin(plan, maps, xy, rooms, unob, vis, n_fixed: int, min_gap: float = 1.0):
    """Drop viewpoints closer than `min_gap` to another (bridging can leave such pairs) wherever the
    graph stays connected and every room keeps a viewpoint. The first `n_fixed` (doorways) stay."""
    xy, rooms = np.array(xy), list(rooms)
    while True:
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
        close = [int(k) for k in np.argsort(d.min(1)) if d[k].min() < min_gap and k >= n_fixed]
        for k in close:
            keep = np.r_[0:k, k + 1:len(xy)]
            if rooms[k] >= 0 and rooms.count(rooms[k]) == 1:
                continue
            sub_u, sub_v = unob[np.ix_(keep, keep)], vis[np.ix_(keep, keep)]
            if _connected(sub_u):
                xy, unob, vis = xy[keep], sub_u, sub_v
                rooms = [rooms[i] for i in keep]
                break
        else:
            return xy, rooms, unob, vis


class _Retry(Exception):
    pass


def _connected(adj: np.ndarray) -> bool:
    n = len(adj)
    seen, stack = {0}, [0]
    while stack:
        i = stack.pop()
        for j in np.flatnonzero(adj[i]):
            if j not in seen:
                seen.add(int(j))
                stack.append(int(j))
    return len(seen) == n


def _random_id(rng, n: int, alphabet: str) -> str:
    return "".join(alphabet[k] for k in rng.integers(len(alphabet), size=n))


def generate_house(seed: int, index: int = 0, max_tries: int = 30) -> ProceduralHouse:
    """The `index`-th house of `seed`: deterministic."""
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
        maps = _Maps(plan, objects, cam_z)
        try:
            for spacing in (1.5, 1.65, 1.8, 2.1, 2.4):
                xy, vrooms = _viewpoints(rng, plan, maps, spacing)
                if 20 <= len(xy) <= 60:
                    break
            else:
                raise _Retry(f"{len(xy)} viewpoints")
        except _Retry as e:
            last = str(e)
            continue
        unob, vis = _edges(maps, xy)
        if not _connected(unob):
            xy, vrooms = _bridge(plan, maps, xy, vrooms, unob)
            unob, vis = _edges(maps, xy)
        if _connected(unob):
            xy, vrooms, unob, vis = _thin(plan, maps, xy, vrooms, unob, vis, n_fixed=len(plan.doors()))
        if not _connected(unob) or not 20 <= len(xy) <= 60:
            last = "navigation graph not connected"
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


def to_formats(h: ProceduralHouse) -> tuple[House, SegmentationMesh, Connectivity]:
    plan = h.plan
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
            v, n, f = part_mesh(p)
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
        regions.append(Region(r.index, 0, r.label, np.array([*r.centre, 0.0]),
                              np.array([r.x0, r.y0, 0.0, r.x1, r.y1, hgt]), hgt))
        surfaces.append(Surface(r.index, r.index, "floor", np.array([*r.centre, 0.0]), np.array([0, 0, 1.0]),
                                np.array([r.x0, r.y0, 0.0, r.x1, r.y1, 0.0])))
        for x, y in ((r.x0, r.y0), (r.x1, r.y0), (r.x1, r.y1), (r.x0, r.y1)):
            vertices.append(Vertex(len(vertices), r.index, "floor", np.array([x, y, 0.0]), np.array([0, 0, 1.0])))
    portals = []
    for w, o in plan.doors():
        a, b = w.point(o.u0, -WALL_T / 2), w.point(o.u1, WALL_T / 2)
        portals.append(Portal(len(portals), w.room, w.other, "door",
                              np.array([min(a[0], b[0]), min(a[1], b[1]), 0.0, max(a[0], b[0]), max(a[1], b[1]), o.z1])))
    panos = [Panorama(vid, i, h.viewpoint_rooms[i], h.positions[i]) for i, vid in enumerate(h.viewpoint_ids)]
    lo = np.array([min(r.x0 for r in plan.rooms), min(r.y0 for r in plan.rooms), -0.1]) - [WALL_T / 2, WALL_T / 2, 0]
    hi = np.array([max(r.x1 for r in plan.rooms), max(r.y1 for r in plan.rooms), hgt + 0.1]) + [WALL_T / 2, WALL_T / 2, 0]
    bbox = np.concatenate([lo, hi])
    house = House(h.scan, "house", bbox, levels=[Level(0, len(regions), "-", np.array([*((lo[:2] + hi[:2]) / 2), 0.0]), bbox)],
                  regions=regions, portals=portals, surfaces=surfaces, vertices=vertices, panoramas=panos,
                  categories=categories, objects=objects, segments=segments)
    poses = np.stack([geometry.pose_from_position(p, y) for p, y in zip(h.positions, h.pose_yaws)])
    conn = Connectivity(list(h.viewpoint_ids), poses, np.ones(len(poses), bool), h.visible.copy(),
                        h.unobstructed.copy(), h.positions[:, 2].copy())
    return house, mesh, conn


def write_house_files(h: ProceduralHouse, root: str | Path) -> None:
    """Write one house in the real layout under `root`."""
    root = Path(root)
    house, mesh, conn = to_formats(h)
    seg_dir = root / "v1" / "scans" / h.scan / "house_segmentations"
    write_house(house, seg_dir / f"{h.scan}.house")
    write_ply(mesh, seg_dir / f"{h.scan}.ply")
    write_connectivity(conn, root / "connectivity" / f"{h.scan}_connectivity.json")


def update_scans_txt(root: str | Path, scans: list[str]) -> None:
    from ..io import atomic_write_text

    path = Path(root) / "connectivity" / "scans.txt"
    have = set(path.read_text().split()) if path.exists() else set()
    atomic_write_text(path, "\n".join(sorted(have | set(scans))) + "\n")
