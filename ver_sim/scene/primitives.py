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


def _cylinder(size, segments: int = 16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r, h = size[0] / 2, size[2] / 2
    a = np.arange(segments) * 2 * np.pi / segments
    ring = np.stack([np.cos(a), np.sin(a)], 1) * r
    verts, norms, faces = [], [], []
    # side: 2 vertices per segment edge, smooth normals
    for k in range(segments):
        n = np.array([np.cos(a[k]), np.sin(a[k]), 0.0])
        verts += [(*ring[k], -h), (*ring[k], h)]
        norms += [n, n]
    for k in range(segments):
        i0, i1 = 2 * k, 2 * ((k + 1) % segments)
        faces += [(i0, i1, i1 + 1), (i0, i1 + 1, i0 + 1)]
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


def part_mesh(part: Part) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices [V,3], normals [V,3], faces [F,3]) of a part, in the frame of its centre."""
    v, n, f = _outward(*_BUILDERS[part.kind](part.size))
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
