"""Viewpoints and navigation graphs of the procedural houses.

A 2D map of the house (5 cm cells) gives the free space of an agent of 0.3 m radius and the line of
sight at camera height. Viewpoints: one in each doorway and one straight in front of it on each
side, then Poisson-disc samples in every room; edges join viewpoints up to 3.5 m apart when the
straight line between them is walkable; components are joined by waypoints along a walkable
grid path (string pulling); viewpoints closer than 1 m to another are dropped where the graph stays
connected; last, an edge that walks within 0.1 m of a viewpoint joined to both its ends is dropped (its
two hops remain: the graph stays connected). Without that rule 15% of the edges passed within 0.3 m of
a common neighbour and 22% of the steps of shortest paths had a second way within 5 cm; the real
scans: 6.1% and 4.6% (diagnostics/graph_stats.py). `visible` is the line of sight at camera height.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .layout import Plan

AGENT_RADIUS = 0.3
MAX_EDGE = 3.5
PASS_THROUGH = 0.1                      # an edge passing this close to a common neighbour is dropped (diagnostics/graph_stats.py)
MAP_RES = 0.05


class Maps:
    """Free space (for the agent) and line of sight (at camera height) on a 2D grid."""

    def __init__(self, plan: Plan, objects: list, cam_z: float):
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


def _viewpoints(rng, plan: Plan, maps: Maps, spacing: float) -> tuple[np.ndarray, list[int]]:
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


def _edges(maps: Maps, xy: np.ndarray, max_edge: float = MAX_EDGE) -> tuple[np.ndarray, np.ndarray]:
    n = len(xy)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    walk = maps.clearance > AGENT_RADIUS
    base = np.zeros((n, n), dtype=bool)
    visible = np.zeros((n, n), dtype=bool)
    for i in range(n):
        for j in range(i + 1, n):
            if maps.sample(maps.sight_free, xy[i], xy[j]).all():
                visible[i, j] = visible[j, i] = True
            if d[i, j] <= max_edge - 0.03 and maps.sample(walk, xy[i], xy[j]).all():   # 3D: z differs by 2 cm at most
                base[i, j] = base[j, i] = True
    return base, visible


def pass_through(pos: np.ndarray, adj: np.ndarray, radius: float = PASS_THROUGH) -> np.ndarray:
    """(N, N) bool: the edges (i, j) of `adj` whose straight walk passes within `radius` of a viewpoint k
    joined to both i and j (k projects inside the segment). Such an edge is the two hops i-k-j made
    one, with a length equal to theirs to within centimetres: a shortest path may take either, and
    the Matterport3D graphs have almost none (diagnostics/graph_stats.py). pos (N, 2 or 3)."""
    n = len(pos)
    out = np.zeros((n, n), dtype=bool)
    for i, j in zip(*np.nonzero(np.triu(adj, 1))):
        ks = np.flatnonzero(adj[i] & adj[j])
        if not len(ks):
            continue
        a, b = pos[i], pos[j]
        ab = b - a
        t = (pos[ks] - a) @ ab / (ab @ ab)
        d = np.linalg.norm(a + t[:, None] * ab - pos[ks], axis=1)
        if ((t > 0) & (t < 1) & (d < radius)).any():
            out[i, j] = out[j, i] = True
    return out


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


def _bridge(plan: Plan, maps: "Maps", xy: np.ndarray, rooms: list[int], adj: np.ndarray):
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


