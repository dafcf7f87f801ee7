"""RGB-D fusion of rendered views with open3d: TSDF surfaces, accumulated-point occupancy, Chamfer checks.

- `fuse_tsdf`: open3d's sparse TSDF integration of the views of one or more viewpoints -> a triangle
  mesh. Our intrinsics put pixel centres at (col + 0.5, row + 0.5); open3d's pinhole model puts them
  at integer (col, row), so its principal point is ours less half a pixel. Extrinsics are ours as they
  are (OpenCV world -> camera), and depth is metres along the camera's z, 0 where nothing was hit
  (open3d skips it).
- `surface_occupancy`: the back-projected depth points of the views with their rendered classes,
  voxelised into a grid with a majority vote per cell: what a depth sensor at the viewpoint sees
  (visible surfaces only), the geometric baseline beside the learned VER.
- `visibility`: each cell of a grid observed (some view's ray reaches its centre: in front of the rendered
  depth, or through open space), occluded (inside some view but behind its surface) or outside every
  view. The rendered depth is the ray cast of each pixel, so comparing a cell centre's depth with it
  is the ray test, done once per cell and view instead of once per ray and cell.
- `visible_surface`, `distance_to_mesh`: scene-mesh points that the views see (projected depth agrees
  with the rendered depth), and exact point-to-surface distances (open3d's ray-casting scene): the
  Chamfer distance both ways between a fused surface and the scene mesh, for checking the depth and
  camera conventions end to end.
"""
from __future__ import annotations

import numpy as np

from . import geometry
from .categories import EMPTY, IGNORE, NUM_CLASSES
from .geometry import GridSpec


def _o3d():
    try:
        import open3d as o3d
    except ImportError as e:                      # pragma: no cover - a dependency of the project
        raise ImportError(f"open3d is needed for RGB-D fusion ({e}); `make setup` installs it "
                          "(Debian also needs libusb-1.0-0)") from None
    return o3d


def _intrinsic(k: np.ndarray) -> np.ndarray:
    """Our 3x3 intrinsic in open3d's pixel convention (centres at integer coordinates)."""
    k = np.array(k, np.float64)
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    return k


def fuse_tsdf(views: list[dict[str, np.ndarray]], voxel: float = 0.02, trunc_voxels: float = 4.0,
              max_depth: float = 10.0) -> dict[str, np.ndarray]:
    """A surface fused from the views of every viewpoint in `views` (Renderer.render dicts) by open3d's
    sparse TSDF (`t.geometry.VoxelBlockGrid`): {"vertices" [N,3], "faces" [F,3], "colors" [N,3] uint8}.

    (open3d-cpu 0.20's legacy `ScalableTSDFVolume` extracts nothing from these images, even from a
    synthetic plane; the tensor grid works. A single view gives each voxel weight 1: the surface is
    extracted at weight 0.5 and above.)"""
    o3d = _o3d()
    o3c = o3d.core
    dev = o3c.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=8, block_count=20000, device=dev)
    for vw in views:
        for i in range(len(vw["depth"])):
            depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(vw["depth"][i], np.float32)))
            color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(vw["rgb"][i], np.float32) / 255.0))
            k = o3c.Tensor(_intrinsic(vw["intrinsic_cv"][i]), o3c.float64)
            ext = np.eye(4)
            ext[:3] = vw["extrinsic_cv"][i]
            e = o3c.Tensor(ext, o3c.float64)
            blocks = grid.compute_unique_block_coordinates(depth, k, e, 1.0, max_depth, trunc_voxels)
            grid.integrate(blocks, depth, color, k, k, e, 1.0, max_depth, trunc_voxels)
    mesh = grid.extract_triangle_mesh(weight_threshold=0.5)
    if "positions" not in mesh.vertex or mesh.vertex.positions.shape[0] == 0:
        return {"vertices": np.zeros((0, 3)), "faces": np.zeros((0, 3), np.int64), "colors": np.zeros((0, 3), np.uint8)}
    col = mesh.vertex.colors.numpy() if "colors" in mesh.vertex else np.zeros_like(mesh.vertex.positions.numpy())
    return {"vertices": mesh.vertex.positions.numpy().astype(np.float64), "faces": mesh.triangle.indices.numpy(),
            "colors": np.clip(np.round(col * 255), 0, 255).astype(np.uint8)}


def view_points(views: dict[str, np.ndarray], max_side: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """World points [N,3] of the hit pixels of a viewpoint's views, with their rendered classes [N] (None
    where the views carry no `semantic`): every pixel or, with `max_side`, a regular subset of pixel
    centres no more than `max_side` a side."""
    pts, per_pixel = _pixels(views, max_side, ("semantic",))
    return pts, per_pixel.get("semantic")


def labelled_points(views: dict[str, np.ndarray], max_side: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points [N,3] of the hit pixels with their rendered class [N] uint8 and instance [N] int32
    (.house object index, -1 none): the 'LiDAR points' of the point-accumulation labels."""
    pts, per_pixel = _pixels(views, max_side, ("semantic", "instance"))
    if len(per_pixel) < 2:
        raise ValueError("labelled_points needs views with 'semantic' and 'instance' (Renderer.render gives them)")
    return pts, per_pixel["semantic"], per_pixel["instance"]


def _pixels(views, max_side, keys) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    depth = views["depth"]
    n, h, w = depth.shape
    s = 1 if max_side is None else max(1, -(-max(h, w) // max_side))
    rows, cols = np.arange(0, h, s), np.arange(0, w, s)
    u, v = np.meshgrid(cols + 0.5, rows + 0.5)                                # pixel centres of the full image
    pix = np.stack([u, v, np.ones_like(u)], axis=-1).reshape(-1, 3)
    keys = [k for k in keys if k in views]
    pts, per = [], {k: [] for k in keys}
    for i in range(n):
        d = depth[i][np.ix_(rows, cols)].reshape(-1)
        hit = d > 0
        cam = (pix[hit] @ np.linalg.inv(views["intrinsic_cv"][i]).T) * d[hit, None]
        r, t = views["extrinsic_cv"][i][:3, :3], views["extrinsic_cv"][i][:3, 3]
        pts.append((cam - t) @ r)                                              # world = R^T (cam - t)
        for k in keys:
            per[k].append(views[k][i][np.ix_(rows, cols)].reshape(-1)[hit])
    return np.concatenate(pts), {k: np.concatenate(a) for k, a in per.items()}


def nearest(reference: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index [M] of the nearest reference point [N,3] of each query point [M,3] (open3d's KD-tree search)."""
    o3d = _o3d()
    if len(query) == 0:
        return np.zeros(0, np.int64)
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(reference, np.float32)))
    nns.knn_index()
    idx, _ = nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(query, np.float32)), 1)
    return idx.numpy().reshape(-1).astype(np.int64)


def principal_yaw(points: np.ndarray) -> float:
    """The yaw of an object's points' principal axes (open3d's oriented box from points): of the box's three
    axes the one nearest the vertical is its height, the longer of the other two sets the yaw."""
    o3d = _o3d()
    p = np.asarray(points, np.float64)
    if len(p) < 4 or np.linalg.matrix_rank(p - p.mean(0)) < 3:
        return geometry.box_from_points(p)[6] if len(p) >= 3 else 0.0
    obb = o3d.geometry.OrientedBoundingBox.create_from_points(o3d.utility.Vector3dVector(p))
    axes = np.asarray(obb.R).T                                               # rows: the box's axes
    up = int(np.argmax(np.abs(axes[:, 2])))
    rest = sorted((i for i in range(3) if i != up), key=lambda i: -obb.extent[i])
    a = axes[rest[0]]
    return float(geometry.wrap_angle(np.arctan2(a[1], a[0])))


def hit_points(views: dict[str, np.ndarray], max_side: int | None = 64) -> np.ndarray:
    """The views' hit points on a pixel subset no more than `max_side` a side (the visibility masks need no finer)."""
    return view_points(views, max_side)[0]


def surface_occupancy(points: np.ndarray, classes: np.ndarray, centre: np.ndarray, spec: GridSpec) -> np.ndarray:
    """[Z,Y,X] uint8: each cell holding points takes their majority class; cells without points are EMPTY.
    Points of no class (IGNORE: surfaces the scene leaves unlabelled) are dropped, so every occupied cell
    has a class the metrics score."""
    nz, ny, nx = spec.shape
    keep = (classes != IGNORE) & (classes != EMPTY)
    rel = (points[keep] - np.asarray(centre, np.float64)) - np.array(spec.lo)
    ijk = np.floor(rel / spec.cell_size).astype(np.int64)                    # (x, y, z)
    ok = np.all((ijk >= 0) & (ijk < np.array([nx, ny, nz])), axis=1)
    ijk, c = ijk[ok], classes[keep][ok].astype(np.int64)
    out = np.zeros(nz * ny * nx, np.uint8)
    if len(c):
        k, v = geometry.majority((ijk[:, 2] * ny + ijk[:, 1]) * nx + ijk[:, 0], c, NUM_CLASSES)
        out[k] = v
    return out.reshape(nz, ny, nx)


OUTSIDE, OCCLUDED, OBSERVED = 0, 1, 2
VISIBILITY_MAX_CELLS = 16 * 60 * 60        # the dataset stores masks of the grids up to this size (0.2 m)


def visibility(views: dict[str, np.ndarray], centre: np.ndarray, spec: GridSpec,
               hits: np.ndarray | None = None) -> np.ndarray:
    """[Z,Y,X] uint8 of OUTSIDE / OCCLUDED / OBSERVED for a grid centred on `centre`, from a viewpoint's views.
    Observed: some view's ray reaches the cell's centre (a centre up to half a cell diagonal behind the
    surface counts), or ends inside the cell (it holds a depth point)."""
    xs, ys, zs = spec.axis_centres()
    zz, yy, xx = np.meshgrid(zs, ys, xs, indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1) + np.asarray(centre, np.float64)
    tol = 0.5 * float(np.linalg.norm(spec.cell_size))
    state = np.zeros(len(pts), np.uint8)
    n, h, w = views["depth"].shape
    for i in range(n):
        uv, z = geometry.project_points(pts, views["intrinsic_cv"][i], views["extrinsic_cv"][i])
        with np.errstate(invalid="ignore"):
            col, row = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        d = np.zeros(len(pts), np.float32)
        d[inside] = views["depth"][i][row[inside].astype(np.int64), col[inside].astype(np.int64)]
        seen = inside & ((d == 0) | (z <= d + tol))          # depth 0: the ray met nothing (open space)
        np.maximum(state, np.where(seen, OBSERVED, np.where(inside, OCCLUDED, OUTSIDE)).astype(np.uint8), out=state)
    if hits is None:                                          # the views' depth points (pass them for many grids)
        hits = hit_points(views)
    nz, ny, nx = spec.shape
    ijk = np.floor((hits - np.asarray(centre, np.float64) - np.array(spec.lo)) / spec.cell_size).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array([nx, ny, nz])), axis=1)
    state[(ijk[ok, 2] * ny + ijk[ok, 1]) * nx + ijk[ok, 0]] = OBSERVED     # a ray ends in the cell
    return state.reshape(spec.shape)


def visibility_levels(views: dict[str, np.ndarray], centre: np.ndarray, specs: list[GridSpec],
                      hits: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Masks of every grid of up to VISIBILITY_MAX_CELLS cells: the largest of each range computed, coarser
    ones whose shape divides it pooled from it by the maximum over each block (a cell is observed if a ray
    reaches any part of it, occluded if none does but one of its parts lies in a view)."""
    hits = hit_points(views) if hits is None else hits
    out, done = {}, []
    for spec in sorted((s for s in specs if int(np.prod(s.shape)) <= VISIBILITY_MAX_CELLS), key=lambda s: -np.prod(s.shape)):
        src = next(((s, a) for s, a in done if s.lo == spec.lo and s.hi == spec.hi
                    and all(n % m == 0 for n, m in zip(s.shape, spec.shape))), None)
        if src is None:
            arr = visibility(views, centre, spec, hits)
        else:
            f = [n // m for n, m in zip(src[0].shape, spec.shape)]
            z, y, x = spec.shape
            arr = src[1].reshape(z, f[0], y, f[1], x, f[2]).max(axis=(1, 3, 5))
        done.append((spec, arr))
        out[spec.key()] = arr
    return out


def visible_surface(points: np.ndarray, views: list[dict[str, np.ndarray]], tol: float = 0.03,
                    max_depth: float = np.inf) -> np.ndarray:
    """Mask [N] of the points that some view sees: inside its image, in front, no deeper than `max_depth`,
    and within `tol` (plus 1%) of the rendered depth at its pixel."""
    seen = np.zeros(len(points), bool)
    for vw in views:
        n, h, w = vw["depth"].shape
        for i in range(n):
            uv, z = geometry.project_points(points, vw["intrinsic_cv"][i], vw["extrinsic_cv"][i])
            with np.errstate(invalid="ignore"):
                col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
            inside = (z > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
            d = np.zeros(len(points))
            d[inside] = vw["depth"][i][row[inside], col[inside]]
            seen |= inside & (d > 0) & (z <= max_depth) & (np.abs(d - z) <= tol + 0.01 * d)
    return seen


def distance_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance [N] of each point to the surface of a triangle mesh (exact, by open3d's RaycastingScene)."""
    o3d = _o3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy().astype(np.float64)
