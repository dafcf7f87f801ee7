"""Mesh primitives with per-vertex colours: the pieces our procedural objects are composed of.

A `Part` is a box, cylinder or sphere with a centre, extents and a yaw: in an object's local frame
(x = width, y = depth with the front at +y, z up from the floor) until the object is placed, then in
the world frame. `part_mesh` turns a part into vertices, normals and triangles. Boxes get per-face normals (24 vertices).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Part:
    kind: str                          # "box" | "cylinder" | "sphere"
    centre: tuple[float, float, float]  # local frame, metres
    size: tuple[float, float, float]    # box: (dx, dy, dz); cylinder: (2r, 2r, h); sphere: (2r, 2r, 2r)
    color: tuple[int, int, int]
    yaw: float = 0.0                    # about +z, counter-clockwise

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo [3], hi [3]) in the frame of `centre`."""
        c, h = np.asarray(self.centre), np.asarray(self.size) / 2
        co, si = abs(np.cos(self.yaw)), abs(np.sin(self.yaw))
        e = np.array([co * h[0] + si * h[1], si * h[0] + co * h[1], h[2]])
        return c - e, c + e


def _box(size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    hx, hy, hz = np.asarray(size, dtype=np.float64) / 2
    verts, norms, faces = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = [a for a in range(3) if a != axis]
            if sign < 0:
                u, v = v, u       # keep the winding counter-clockwise seen from outside
            quad = []
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign
                p[u], p[v] = su, sv
                quad.append(p * (hx, hy, hz))
            base = len(verts)
            verts += quad
            norms += [n] * 4
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(norms), np.array(faces)


def _cylinder(size, segments: int = 16, rows: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r, h = size[0] / 2, size[2] / 2
    a = np.arange(segments) * 2 * np.pi / segments
    ring = np.stack([np.cos(a), np.sin(a)], 1) * r
    verts, norms, faces = [], [], []
    # side: rows + 1 vertices per segment edge, smooth normals
    zs = np.linspace(-h, h, rows + 1)
    for k in range(segments):
        n = np.array([np.cos(a[k]), np.sin(a[k]), 0.0])
        verts += [(*ring[k], z) for z in zs]
        norms += [n] * (rows + 1)
    for k in range(segments):
        i0, i1 = (rows + 1) * k, (rows + 1) * ((k + 1) % segments)
        for m in range(rows):
            faces += [(i0 + m, i1 + m, i1 + m + 1), (i0 + m, i1 + m + 1, i0 + m + 1)]
    for zs, sign in ((-h, -1.0), (h, 1.0)):
        c = len(verts)
        verts.append((0.0, 0.0, zs))
        norms.append((0.0, 0.0, sign))
        for k in range(segments):
            verts.append((*ring[k], zs))
            norms.append((0.0, 0.0, sign))
        for k in range(segments):
            i, j = c + 1 + k, c + 1 + (k + 1) % segments
            faces.append((c, i, j) if sign > 0 else (c, j, i))
    return np.array(verts), np.array(norms), np.array(faces)


def _sphere(size, n_lat: int = 8, n_lon: int = 12) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = np.asarray(size) / 2
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.arange(n_lon) * 2 * np.pi / n_lon
    verts, norms = [], []
    for t in lat:
        for p in lon:
            n = np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])
            verts.append(n * r)
            norms.append(n)
    faces = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            faces += [(a, c, d), (a, d, b)]
    return np.array(verts), np.array(norms), np.array(faces)


def _outward(v: np.ndarray, n: np.ndarray, f: np.ndarray):
    """Wind every triangle counter-clockwise seen from outside (its normal agrees with its vertices'),
    so that back-face culling keeps the outside."""
    g = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = np.einsum("ij,ij->i", g, n[f].sum(1)) < 0
    f = f.copy()
    f[flip] = f[flip][:, ::-1]
    return v, n, f


_BUILDERS = {"box": _box, "cylinder": _cylinder, "sphere": _sphere}


def _box_grid(v: np.ndarray, n: np.ndarray, edge: float, rng, noise: float):
    """A box's six quads (_box's vertex order) as grids of cells at most `edge` on a side; the grid's inner vertices
    moved along the normal by up to `noise`. Two quads meeting at a box edge split it alike (the count of cells
    depends on its length alone) and its vertices do not move, so the box stays closed."""
    verts, norms, faces = [], [], []
    for q in range(6):
        q0, q1, _, q3 = v[4 * q:4 * q + 4]
        nu = max(1, int(np.ceil(np.linalg.norm(q1 - q0) / edge - 1e-9)))
        nv = max(1, int(np.ceil(np.linalg.norm(q3 - q0) / edge - 1e-9)))
        i, j = np.meshgrid(np.arange(nu + 1), np.arange(nv + 1), indexing="ij")
        pts = q0 + (q1 - q0) * (i / nu)[..., None] + (q3 - q0) * (j / nv)[..., None]
        if noise > 0:
            inner = (i > 0) & (i < nu) & (j > 0) & (j < nv)
            pts = pts + inner[..., None] * rng.uniform(-noise, noise, size=inner.shape)[..., None] * n[4 * q]
        base = len(verts) and sum(len(x) for x in verts)
        idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1) + base
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        faces.append(np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]))
        verts.append(pts.reshape(-1, 3))
        norms.append(np.tile(n[4 * q], (len(verts[-1]), 1)))
    return np.concatenate(verts), np.concatenate(norms), np.concatenate(faces)


def part_mesh(part: Part, edge: float | None = None, rng: np.random.Generator | None = None,
              noise: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices [V,3], normals [V,3], faces [F,3]) of a part, in the frame of its centre. `edge` (metres): cells
    about that long, a scan's density (a box's faces as grids whose inner vertices move up to `noise` along the
    normal, drawn from `rng`; a curved part with more segments and rows); None: the part's own triangles."""
    if edge is None:
        v, n, f = _BUILDERS[part.kind](part.size)
    elif part.kind == "box":
        v, n, f = _box_grid(*_box(part.size)[:2], edge, rng if rng is not None else np.random.default_rng(0), noise)
    else:                                       # curved parts: more segments (and rows) on the same surface
        r, ht = max(part.size[:2]) / 2, part.size[2]
        around = max(16 if part.kind == "cylinder" else 12, int(np.ceil(2 * np.pi * r / edge)))
        v, n, f = (_cylinder(part.size, around, max(1, int(np.ceil(ht / edge)))) if part.kind == "cylinder"
                   else _sphere(part.size, max(8, int(np.ceil(np.pi * r / edge))), around))
    v, n, f = _outward(v, n, f)
    c, s = np.cos(part.yaw), np.sin(part.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return v @ rot.T + np.asarray(part.centre), n @ rot.T, f


def part_area(part: Part) -> float:
    """Surface area (m^2), for the .house E line."""
    dx, dy, dz = part.size
    if part.kind == "box":
        return 2 * (dx * dy + dy * dz + dx * dz)
    if part.kind == "cylinder":
        r = dx / 2
        return 2 * np.pi * r * dz + 2 * np.pi * r * r
    return 4 * np.pi * (dx / 2) ** 2
