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


# The VER levels (DESIGN.md): queries 15x15x4 then x2 on every axis; and the paper's 120x120x35.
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


def box_from_points(points: np.ndarray) -> np.ndarray:
    """Gravity-aligned yaw box [7] enclosing points [N,3]: yaw from the eigenvectors of the xy spread.

    As the paper's annotation (§3.4, after SceneNN): the principal axes of the object's vertices.
    """
    p = np.asarray(points, dtype=np.float64)
    xy = p[:, :2] - p[:, :2].mean(axis=0)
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


def _clip_polygon(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: intersection of convex polygons (counter-clockwise, [K,2])."""
    out = subject
    for i in range(len(clip)):
        if len(out) == 0:
            break
        a, b = clip[i], clip[(i + 1) % len(clip)]
        edge = b - a
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])   # >= 0: inside (left)
        new = []
        for j in range(len(out)):
            p, q = out[j], out[(j + 1) % len(out)]
            sp, sq = side[j], side[(j + 1) % len(out)]
            if sp >= 0:
                new.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                new.append(p + t * (q - p))
        out = np.array(new).reshape(-1, 2)
    return out


def _polygon_area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def box3d_iou(a: np.ndarray, b: np.ndarray, generalized: bool = False) -> np.ndarray:
    """IoU [N, M] of yaw boxes a [N,7] and b [M,7] (GIoU with `generalized`, enclosing box axis-aligned
    to neither: the enclosing volume is the convex hull of both footprints times the joint height)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    ca, cb = box_corners(a)[:, :4, :2], box_corners(b)[:, :4, :2]
    vol_a = a[:, 3] * a[:, 4] * a[:, 5]
    vol_b = b[:, 3] * b[:, 4] * b[:, 5]
    out = np.zeros((len(a), len(b)))
    # only pairs whose bounding circles and z ranges meet can overlap (GIoU needs every pair)
    ra, rb = np.hypot(a[:, 3], a[:, 4]) / 2, np.hypot(b[:, 3], b[:, 4]) / 2
    near = (np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=-1) < ra[:, None] + rb[None]) & \
           (np.abs(a[:, None, 2] - b[None, :, 2]) < (a[:, None, 5] + b[None, :, 5]) / 2)
    for i in range(len(a)):
        za = (a[i, 2] - a[i, 5] / 2, a[i, 2] + a[i, 5] / 2)
        for j in range(len(b)):
            if not generalized and not near[i, j]:
                continue
            zb = (b[j, 2] - b[j, 5] / 2, b[j, 2] + b[j, 5] / 2)
            dz = max(0.0, min(za[1], zb[1]) - max(za[0], zb[0]))
            inter = _polygon_area(_clip_polygon(ca[i], cb[j])) * dz if dz > 0 else 0.0
            union = vol_a[i] + vol_b[j] - inter
            iou = inter / union if union > 0 else 0.0
            if generalized:
                from scipy.spatial import ConvexHull

                pts = np.concatenate([ca[i], cb[j]])
                hull_area = ConvexHull(pts).volume  # 2D hull: .volume is the area
                enclose = hull_area * (max(za[1], zb[1]) - min(za[0], zb[0]))
                iou = iou - (enclose - union) / enclose if enclose > 0 else iou
            out[i, j] = iou
    return out
