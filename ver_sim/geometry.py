"""Frames, headings, cameras, grids and boxes: every convention of VER-Sim lives here, once.

World: metres, z up (Matterport3D). Heading (Matterport3D simulator): 0 faces +y, positive turns
right (clockwise seen from above), direction (sin h, cos h, 0); elevation positive up.
Cameras: OpenCV axes (x right, y down, z forward); `intrinsic_cv` [3,3], `extrinsic_cv` [3,4]
(world -> camera), `cam2world_gl` [4,4] (camera -> world in OpenGL axes: x right, y up, z back),
the names and meanings of ManiSkill3. A pixel centre (col + 0.5, row + 0.5) equals K @ E @ X.
VER volume: centred on the viewpoint position, axes = world axes. Tensors [B, C, Z, Y, X];
cell centre = lo + (index + 0.5) * (hi - lo) / n.
Boxes: [cx, cy, cz, dx, dy, dz, yaw], yaw about +z counter-clockwise from +x, in [-pi, pi).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# --------------------------------------------------------------------------------------------
# Headings


def heading_to_direction(heading: np.ndarray | float, elevation: np.ndarray | float = 0.0) -> np.ndarray:
    """Unit viewing direction [..., 3] of a simulator heading and elevation (radians)."""
    h = np.asarray(heading, dtype=np.float64)
    e = np.asarray(elevation, dtype=np.float64)
    return np.stack([np.sin(h) * np.cos(e), np.cos(h) * np.cos(e), np.sin(e) * np.ones_like(h)], axis=-1)


def direction_to_heading(d: np.ndarray) -> np.ndarray:
    """Simulator heading in [0, 2pi) of a direction [..., >=2] (only x and y are used)."""
    d = np.asarray(d, dtype=np.float64)
    return np.mod(np.arctan2(d[..., 0], d[..., 1]), 2 * np.pi)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi


def relative_heading_elevation(
    src: np.ndarray, dst: np.ndarray, heading: float = 0.0, elevation: float = 0.0
) -> tuple[float, float, float]:
    """(rel_heading, rel_elevation, distance) of `dst` seen from `src` facing (heading, elevation).

    As MatterSim computes `navigableLocations`: rel_heading = atan2(t.x c.y - t.y c.x, t.x c.x + t.y c.y)
    with t the xy offset and c the horizontal camera direction (positive to the right);
    rel_elevation = atan2(dz, |t_xy|) - elevation; distance is 3D Euclidean.
    """
    t = np.asarray(dst, dtype=np.float64) - np.asarray(src, dtype=np.float64)
    c = np.array([np.sin(heading), np.cos(heading)])
    rel_h = float(np.arctan2(t[0] * c[1] - t[1] * c[0], t[0] * c[0] + t[1] * c[1]))
    rel_e = float(np.arctan2(t[2], np.hypot(t[0], t[1])) - elevation)
    return rel_h, rel_e, float(np.linalg.norm(t))


# --------------------------------------------------------------------------------------------
# Poses of the connectivity files


def position_from_pose(pose: np.ndarray) -> np.ndarray:
    """Camera centre of a connectivity `pose` (16 floats, row-major 4x4): (pose[3], pose[7], pose[11])."""
    p = np.asarray(pose, dtype=np.float64).reshape(-1)
    return p[[3, 7, 11]].copy()


# The skybox camera of a real connectivity pose: OpenCV-like axes, x = (0,-1,0) ... seen in the real
# files: with yaw 0 the rotation columns are x->(0,-1,0), y->(0,0,-1), z->(1,0,0).
_SKYBOX_R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def pose_from_position(position: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """A connectivity pose (16 floats, row-major) with the real files' skybox rotation turned by `yaw` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    m = np.eye(4)
    m[:3, :3] = rz @ _SKYBOX_R0
    m[:3, 3] = position
    return m.reshape(-1)


# --------------------------------------------------------------------------------------------
# Cameras

_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def view_angles(n_headings: int, elevations: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(headings, elevations) [V] in radians, index = e * n_headings + k, heading k * 2pi / n_headings.

    With 12 headings and elevations (-30, 0, 30) degrees this is the simulator's 36-view viewIndex.
    `elevations` are in radians and must be ascending.
    """
    el = np.asarray(elevations, dtype=np.float64)
    if el.ndim != 1 or len(el) == 0 or np.any(np.diff(el) <= 0):
        raise ValueError(f"elevations must be a non-empty ascending list, got {elevations!r}")
    k = np.arange(n_headings)
    heads = np.tile(k * 2 * np.pi / n_headings, len(el))
    elevs = np.repeat(el, n_headings)
    return heads, elevs


def intrinsic_from_vfov(width: int, height: int, vfov: float) -> np.ndarray:
    """OpenCV intrinsics [3,3] of a pinhole with vertical FOV `vfov` (radians), square pixels, centred."""
    fy = (height / 2.0) / np.tan(vfov / 2.0)
    return np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


def cam2world_cv(position: np.ndarray, heading: float, elevation: float) -> np.ndarray:
    """Camera -> world [4,4] in OpenCV axes for a camera at `position` looking at (heading, elevation)."""
    z = heading_to_direction(heading, elevation)                       # forward
    x = np.array([np.cos(heading), -np.sin(heading), 0.0])             # right (horizontal)
    y = np.cross(z, x)                                                 # down
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, position
    return m


def camera_matrices(
    position: np.ndarray, headings: np.ndarray, elevations: np.ndarray, intrinsic: np.ndarray
) -> dict[str, np.ndarray]:
    """`intrinsic_cv` [V,3,3], `extrinsic_cv` [V,3,4] (world -> camera), `cam2world_gl` [V,4,4]."""
    c2w = np.stack([cam2world_cv(position, h, e) for h, e in zip(headings, elevations)])
    ext = np.linalg.inv(c2w)[:, :3, :]
    return {
        "intrinsic_cv": np.repeat(intrinsic[None], len(c2w), axis=0),
        "extrinsic_cv": ext,
        "cam2world_gl": c2w @ _CV_TO_GL,
    }


def project_points(points: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points [N,3] -> (pixels [N,2] as (u, v) = (col + 0.5, row + 0.5) at centres, depth [N])."""
    cam = points @ extrinsic[:3, :3].T + extrinsic[:3, 3]
    depth = cam[:, 2]
    uvw = cam @ intrinsic.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, depth


def backproject_depth(depth: np.ndarray, intrinsic: np.ndarray, extrinsic: np.ndarray) -> np.ndarray:
    """World points [H,W,3] of a depth image [H,W] (metres along camera z; 0 = no hit gives NaN)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    kinv = np.linalg.inv(intrinsic)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ kinv.T
    cam = rays * depth[..., None]
    r, t = extrinsic[:3, :3], extrinsic[:3, 3]
    world = (cam - t) @ r        # R^T (x - t), row vectors
    world[depth <= 0] = np.nan
    return world


# --------------------------------------------------------------------------------------------
# Grids


@dataclass(frozen=True)
class GridSpec:
    """A box-shaped grid relative to a centre: range lo/hi (x, y, z) metres, shape (Z, Y, X)."""

    lo: tuple[float, float, float] = (-6.0, -6.0, -1.5)
    hi: tuple[float, float, float] = (6.0, 6.0, 2.0)
    shape: tuple[int, int, int] = (32, 120, 120)

    def __post_init__(self):
        if any(h <= l for l, h in zip(self.lo, self.hi)):
            raise ValueError(f"GridSpec: hi {self.hi} must exceed lo {self.lo} on every axis")
        if len(self.shape) != 3 or any(int(n) < 1 for n in self.shape):
            raise ValueError(f"GridSpec: shape must be three positive sizes (Z, Y, X), got {self.shape}")

    @property
    def cell_size(self) -> np.ndarray:
        """(dx, dy, dz) metres."""
        nz, ny, nx = self.shape
        return (np.array(self.hi) - np.array(self.lo)) / np.array([nx, ny, nz])

    def axis_centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell centres along x [X], y [Y], z [Z], relative to the grid centre."""
        nz, ny, nx = self.shape
        out = []
        for lo, hi, n in zip(self.lo, self.hi, (nx, ny, nz)):
            out.append(lo + (np.arange(n) + 0.5) * (hi - lo) / n)
        return tuple(out)

    def cell_centres(self) -> np.ndarray:
        """Cell centres [Z, Y, X, 3] (x, y, z), relative to the grid centre."""
        xs, ys, zs = self.axis_centres()
        z, y, x = np.meshgrid(zs, ys, xs, indexing="ij")
        return np.stack([x, y, z], axis=-1)

    def point_to_index(self, p: np.ndarray) -> np.ndarray:
        """Integer (iz, iy, ix) [..., 3] of points [..., 3] relative to the centre (may be out of range)."""
        p = np.asarray(p, dtype=np.float64)
        idx = np.floor((p - np.array(self.lo)) / self.cell_size).astype(np.int64)
        return idx[..., ::-1]

    def contains(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return np.all((p >= np.array(self.lo)) & (p < np.array(self.hi)), axis=-1)

    def key(self) -> str:
        """A name for this grid, as used for dataset groups: 'Z x Y x X'."""
        return "x".join(str(n) for n in self.shape)


# The VER levels (docs/design.md, "The volume and its grids"): queries 15x15x4 then x2 on every axis;
# and the paper's 120x120x35.
VER_LEVELS: tuple[GridSpec, ...] = tuple(GridSpec(shape=(4 * 2**i, 15 * 2**i, 15 * 2**i)) for i in range(4))
PAPER_GRID = GridSpec(shape=(35, 120, 120))
DEFAULT_LABEL_GRIDS: tuple[GridSpec, ...] = VER_LEVELS + (PAPER_GRID,)


# --------------------------------------------------------------------------------------------
# Boxes


def box_from_obb(centre: np.ndarray, axes: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Gravity-aligned yaw box [7] from an oriented box (centre [3], axes [3,3] as rows, half-extents [3]).

    The axis closest to z becomes the height; the first remaining axis sets the yaw. For an oriented
    box that is not gravity-aligned this is the yaw box of the same extents (an approximation).
    """
    axes = np.asarray(axes, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    up = int(np.argmax(np.abs(axes[:, 2])))
    rest = [i for i in range(3) if i != up]
    a = axes[rest[0]]
    yaw = float(wrap_angle(np.arctan2(a[1], a[0])))
    return np.array([*centre, 2 * radii[rest[0]], 2 * radii[rest[1]], 2 * radii[up], yaw], dtype=np.float64)


def box_from_points(points: np.ndarray, yaw: float | None = None) -> np.ndarray:
    """Gravity-aligned yaw box [7] enclosing points [N,3]: yaw from the eigenvectors of the xy spread
    (or the one given), extents the tightest along it.

    As the paper's annotation (§3.4, after SceneNN): the principal axes of the object's vertices.
    """
    p = np.asarray(points, dtype=np.float64)
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    if yaw is None:
        if len(p) >= 3 and np.linalg.matrix_rank(xy) == 2:
            _, vecs = np.linalg.eigh(xy.T @ xy)
            a = vecs[:, 1]
        else:
            a = np.array([1.0, 0.0])
        yaw = float(wrap_angle(np.arctan2(a[1], a[0])))
    c, s = np.cos(yaw), np.sin(yaw)
    local = xy @ np.array([[c, -s], [s, c]])         # coordinates along (a, a_perp)
    lo, hi = local.min(axis=0), local.max(axis=0)
    mid = (lo + hi) / 2
    centre_xy = p[:, :2].mean(axis=0) + np.array([[c, -s], [s, c]]) @ mid
    zlo, zhi = p[:, 2].min(), p[:, 2].max()
    return np.array([centre_xy[0], centre_xy[1], (zlo + zhi) / 2, *(hi - lo), zhi - zlo, yaw])


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners [N, 8, 3] of yaw boxes [N, 7]: bottom face first, counter-clockwise seen from above."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    sx = np.array([-1, 1, 1, -1, -1, 1, 1, -1]) * 0.5
    sy = np.array([-1, -1, 1, 1, -1, -1, 1, 1]) * 0.5
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1]) * 0.5
    lx = b[:, None, 3] * sx
    ly = b[:, None, 4] * sy
    lz = b[:, None, 5] * sz
    c, s = np.cos(b[:, 6])[:, None], np.sin(b[:, 6])[:, None]
    x = b[:, None, 0] + c * lx - s * ly
    y = b[:, None, 1] + s * lx + c * ly
    z = b[:, None, 2] + lz
    return np.stack([x, y, z], axis=-1)


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Mask [N, M]: point n inside yaw box m (grown by `margin` on every side)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    d = p[:, None, :] - b[None, :, :3]
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    lx = c * d[..., 0] + s * d[..., 1]
    ly = -s * d[..., 0] + c * d[..., 1]
    return (
        (np.abs(lx) <= b[:, 3] / 2 + margin)
        & (np.abs(ly) <= b[:, 4] / 2 + margin)
        & (np.abs(d[..., 2]) <= b[:, 5] / 2 + margin)
    )


def _np_ops():
    return {"stack": np.stack, "cat": np.concatenate, "atan2": np.arctan2, "where": np.where,
            "take": lambda a, i, axis: np.take_along_axis(a, i, axis), "argsort": lambda a, axis: np.argsort(a, axis=axis),
            "clip0": lambda a: np.maximum(a, 0.0), "abs": np.abs, "minimum": np.minimum, "maximum": np.maximum,
            "cos": np.cos, "sin": np.sin, "roll": lambda a, k, axis: np.roll(a, k, axis=axis),
            "amin": lambda a, axis: a.min(axis=axis), "amax": lambda a, axis: a.max(axis=axis)}


def _torch_ops(torch):
    return {"stack": torch.stack, "cat": torch.cat, "atan2": torch.atan2, "where": torch.where,
            "take": lambda a, i, axis: torch.take_along_dim(a, i, dim=axis), "argsort": lambda a, axis: torch.argsort(a, dim=axis),
            "clip0": lambda a: a.clamp(min=0.0), "abs": torch.abs, "minimum": torch.minimum, "maximum": torch.maximum,
            "cos": torch.cos, "sin": torch.sin, "roll": lambda a, k, axis: torch.roll(a, k, dims=axis),
            "amin": lambda a, axis: a.amin(dim=axis), "amax": lambda a, axis: a.amax(dim=axis)}


def _ops_for(x):
    if isinstance(x, np.ndarray):
        return _np_ops()
    import torch  # only when the caller hands us tensors (ver_model's losses): ver_sim itself never imports torch

    return _torch_ops(torch)


def box3d_iou_pairs(a, b, generalized: bool = False):
    """IoU (or GIoU) of yaw boxes a [..., 7] and b [..., 7], element by element -> [...].

    One vectorised implementation for numpy arrays (metrics) and torch tensors (losses, with
    gradients). The footprint intersection is the convex polygon of the corners of each box inside
    the other and the 16 edge-edge crossings, ordered by angle about their mean (the method of
    lilanxiao/Rotated_IoU); its area times the z overlap is the intersection volume. GIoU's enclosing
    volume: the axis-aligned rectangle around both footprints times the joint height.
    """
    o = _ops_for(a)
    ca, cb = _bev_corners(a, o), _bev_corners(b, o)                       # [..., 4, 2]
    ina = _inside(ca, cb, o)                                              # corners of a inside b
    inb = _inside(cb, ca, o)
    pts_x, valid = _edge_crossings(ca, cb, o)                             # [..., 16, 2], [..., 16]
    pts = o["cat"]([ca, cb, pts_x], -2)                                   # [..., 24, 2]
    ok = o["cat"]([ina, inb, valid], -1)                                  # [..., 24]
    okf = ok * 1.0
    n = okf.sum(-1)[..., None]
    centre = (pts * okf[..., None]).sum(-2) / o["maximum"](n, 1.0 + 0 * n)
    rel = pts - centre[..., None, :]
    ang = o["atan2"](rel[..., 1], rel[..., 0])
    ang = o["where"](ok, ang, 10.0 + 0 * ang)                             # invalid points sort last
    idx = o["argsort"](ang, -1)
    srt = o["take"](pts, o["stack"]([idx, idx], -1), -2)
    sok = o["take"](ok, idx, -1)
    first = srt[..., :1, :]
    srt = o["where"](sok[..., None], srt, first + 0 * srt)                # invalid -> the first point: no area
    nxt = o["roll"](srt, -1, -2)
    area = 0.5 * o["abs"]((srt[..., 0] * nxt[..., 1] - srt[..., 1] * nxt[..., 0]).sum(-1))
    area = o["where"](n[..., 0] >= 3, area, 0.0 * area)
    za0, za1 = a[..., 2] - a[..., 5] / 2, a[..., 2] + a[..., 5] / 2
    zb0, zb1 = b[..., 2] - b[..., 5] / 2, b[..., 2] + b[..., 5] / 2
    dz = o["clip0"](o["minimum"](za1, zb1) - o["maximum"](za0, zb0))
    inter = area * dz
    vol_a = a[..., 3] * a[..., 4] * a[..., 5]
    vol_b = b[..., 3] * b[..., 4] * b[..., 5]
    union = vol_a + vol_b - inter
    iou = inter / o["maximum"](union, 1e-9 + 0 * union)
    if not generalized:
        return iou
    allc = o["cat"]([ca, cb], -2)
    ext = (o["amax"](allc[..., 0], -1) - o["amin"](allc[..., 0], -1)) * (o["amax"](allc[..., 1], -1) - o["amin"](allc[..., 1], -1))
    enclose = ext * (o["maximum"](za1, zb1) - o["minimum"](za0, zb0))
    return iou - (enclose - union) / o["maximum"](enclose, 1e-9 + 0 * enclose)


def _bev_corners(b, o):
    c, s = o["cos"](b[..., 6]), o["sin"](b[..., 6])
    hx, hy = b[..., 3] / 2, b[..., 4] / 2
    out = []
    for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):                  # counter-clockwise
        lx, ly = sx * hx, sy * hy
        out.append(o["stack"]([b[..., 0] + c * lx - s * ly, b[..., 1] + s * lx + c * ly], -1))
    return o["stack"](out, -2)


def _inside(p, poly, o):
    """[..., 4] corners p inside the counter-clockwise rectangle poly (with 1e-9 slack)."""
    res = None
    for i in range(4):
        a, b = poly[..., i, :], poly[..., (i + 1) % 4, :]
        e = b - a
        cross = e[..., None, 0] * (p[..., 1] - a[..., None, 1]) - e[..., None, 1] * (p[..., 0] - a[..., None, 0])
        ok = cross >= -1e-9
        res = ok if res is None else res & ok
    return res


def _edge_crossings(ca, cb, o):
    pts, oks = [], []
    for i in range(4):
        p, r = ca[..., i, :], ca[..., (i + 1) % 4, :] - ca[..., i, :]
        for j in range(4):
            q, s_ = cb[..., j, :], cb[..., (j + 1) % 4, :] - cb[..., j, :]
            den = r[..., 0] * s_[..., 1] - r[..., 1] * s_[..., 0]
            safe = o["where"](o["abs"](den) > 1e-12, den, 1.0 + 0 * den)
            qp = q - p
            t = (qp[..., 0] * s_[..., 1] - qp[..., 1] * s_[..., 0]) / safe
            u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / safe
            ok = (o["abs"](den) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
            pts.append(p + t[..., None] * r)
            oks.append(ok)
    return o["stack"](pts, -2), o["stack"](oks, -1)


def box3d_iou(a: np.ndarray, b: np.ndarray, generalized: bool = False) -> np.ndarray:
    """IoU (GIoU with `generalized`) [N, M] of yaw boxes a [N,7] and b [M,7] (see box3d_iou_pairs)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return box3d_iou_pairs(np.broadcast_to(a[:, None], (len(a), len(b), 7)),
                           np.broadcast_to(b[None], (len(a), len(b), 7)), generalized)


def majority(keys: np.ndarray, values: np.ndarray, n_values: int) -> tuple[np.ndarray, np.ndarray]:
    """For each distinct key, the most frequent value (ties: the smaller value): a voxel's class from the classes
    of the samples in it (the labels' scene grid, fusion's point clouds). Returns (keys sorted, values)."""
    u, cnt = np.unique(keys.astype(np.int64) * n_values + values, return_counts=True)
    return majority_of_counts(u, cnt, n_values)


def majority_of_counts(pairs: np.ndarray, counts: np.ndarray, n_values: int) -> tuple[np.ndarray, np.ndarray]:
    """`majority` from distinct (key * n_values + value) pairs, sorted, and the count of each: the same answer for
    samples counted in parts and summed (the labels' scene grid, built a chunk of samples at a time)."""
    u, cnt = pairs, counts
    k, v = u // n_values, u % n_values
    order = np.lexsort((v, -cnt, k))           # per key: highest count first, then smaller value
    k, v = k[order], v[order]
    first = np.ones(len(k), dtype=bool)
    first[1:] = k[1:] != k[:-1]
    return k[first], v[first]
