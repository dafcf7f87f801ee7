"""Ground truth from scene geometry: semantic occupancy, object boxes and room layouts.

The paper's room-object-voxel pipeline (§3.4, "Annotation Generation"), on meshes instead of LiDAR
points:
1. One semantic voxel grid per scan (default 0.05 m), built once and cached: the mesh surface is
   sampled on a regular barycentric lattice finer than half a voxel, and each voxel takes the
   majority class of its samples.
2. Amodal objects: every object (classes 6-16) is filled between its lowest and highest surface
   voxel in each vertical column of its own, so the whole object is occupied, not only its skin.
3. Surfaces whose category is void/unlabeled take the class of the nearest labelled voxel
   ("Nearest Neighbors", §3.4).
4. Per viewpoint and per requested grid (any range and shape, centred on the viewpoint): a cell
   is occupied if any of its sub-samples of the scan grid is; its class is the majority of the
   occupied sub-samples. Coarser levels whose shape divides the finest one are pooled from it.
Boxes: objects of the detection classes in the room holding the viewpoint (occluded ones included,
"permanence"), or, outside any room, those whose centre lies in the volume; from the `.house`
oriented box, else the eigenvectors of the object's vertices. Layout: the cuboid of that room.

`method="accumulate"` is the paper's own recipe (§3.4, "Point Accumulation for Occupancy", after
SurroundOcc and Occ3D) on the rendered depth instead of LiDAR: the back-projected points of the
viewpoint's views (and of any other views passed with them, e.g. the neighbours') with their rendered
classes and instances are voxelised at `res` on the same lattice as the scene grid, each voxel taking
the majority class of its points; voxels whose points have no class take the nearest labelled voxel's. Each
object seen by at least `min_points` points gets a box from the principal axes of its points (open3d's
oriented box, made gravity-aligned); the empty voxels inside it are the "remaining voxels", labelled
by the nearest labelled voxel (open3d's KD-tree over the voxel centres): the amodal object. Nothing unseen is labelled:
objects no view sees have no box and no voxels, and free space is empty. Levels are derived from
this local grid by the rule of step 4.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from . import geometry
from .categories import EMPTY, IGNORE, NUM_CLASSES, OBJECT_CLASSES, UNLABELED
from .geometry import GridSpec
from .scene.scan import Scan

CACHE_VERSION = 1
LABEL_VERSION = 1      # what the labels mean and how they are made; a dataset file records it
METHODS = ("mesh", "accumulate")


@dataclass
class SceneGrid:
    """The semantic voxel grid of a scan: `labels` [Z, Y, X] uint8, voxel centres at lo + (i + 0.5) * res."""

    labels: np.ndarray
    lo: np.ndarray        # (x, y, z) of the grid's corner
    res: float

    def lookup(self, points: np.ndarray) -> np.ndarray:
        """Class at world points [..., 3] (EMPTY outside the grid)."""
        idx = np.floor((points - self.lo) / self.res).astype(np.int64)
        nz, ny, nx = self.labels.shape
        ok = (idx[..., 0] >= 0) & (idx[..., 0] < nx) & (idx[..., 1] >= 0) & (idx[..., 1] < ny) & \
             (idx[..., 2] >= 0) & (idx[..., 2] < nz)
        out = np.zeros(points.shape[:-1], dtype=np.uint8)
        out[ok] = self.labels[idx[ok][:, 2], idx[ok][:, 1], idx[ok][:, 0]]
        return out


def _lattice(n: int) -> np.ndarray:
    """Barycentric weights [K, 3] of a regular lattice with n steps per edge."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    m = i + j <= n
    a, b = i[m] / n, j[m] / n
    return np.stack([1 - a - b, a, b], 1)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on every triangle, no two lattice neighbours further apart than `spacing`.

    Returns (points [P, 3], face index [P]). Deterministic (no random sampling).
    """
    parts = list(surface_chunks(vertices, faces, spacing))
    return np.concatenate([p for p, _ in parts]), np.concatenate([f for _, f in parts])


def surface_chunks(vertices: np.ndarray, faces: np.ndarray, spacing: float, size: int = 2_000_000):
    """sample_surface's points a chunk of about `size` at a time: (points [p, 3], face index [p]), in its order."""
    tri = vertices[faces].astype(np.float64)                                 # [F, 3, 3]
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1), axis=1)
    steps = np.maximum(1, np.ceil(edge / spacing)).astype(np.int64)
    for n in np.unique(steps):
        sel = np.flatnonzero(steps == n)
        w = _lattice(int(n))                                                  # [K, 3]
        for chunk in np.array_split(sel, max(1, len(sel) * len(w) // size + 1)):
            p = np.einsum("kv,fvc->fkc", w, tri[chunk])
            yield p.reshape(-1, 3), np.repeat(chunk, len(w))


def _lattice_lo(p: np.ndarray, res: float) -> np.ndarray:
    """The corner of a grid that holds `p` and whose voxel centres lie on multiples of res (the scene grid's and
    the accumulated grids' common lattice)."""
    return (np.floor(np.asarray(p, np.float64) / res) - 1.5) * res


def build_scene_grid(scan: Scan, res: float = 0.05) -> SceneGrid:
    """Steps 1-3 of the module docstring."""
    v, f = scan.mesh.vertices, scan.mesh.faces
    lo_w = v.min(0).astype(np.float64)
    hi_w = v.max(0).astype(np.float64)
    # voxel centres on multiples of res: a floor at z = 0 lies on a centre, not on a boundary
    lo = _lattice_lo(lo_w, res)
    shape_xyz = np.ceil((hi_w - lo) / res).astype(np.int64) + 2
    nx, ny, nz = (int(s) for s in shape_xyz)
    # the samples a chunk at a time, each reduced to its distinct (voxel, class) pairs with their counts and its
    # distinct (object, voxel) pairs, so that memory holds the voxels, not the samples (a scan-sized mesh has
    # hundreds of millions); the majority of the summed counts is that of all samples at once
    n_vox = nz * ny * nx
    obj_cls = np.array([o.class_id for o in scan.objects], dtype=np.int64)
    pairs, counts, objects = [], [], []
    for pts, fid in surface_chunks(v, f, res / 2):
        cls = scan.face_classes[fid].astype(np.int64)
        inst = scan.mesh.segment_id[fid].astype(np.int64)
        ijk = np.floor((pts - lo) / res).astype(np.int64)
        flat = (ijk[:, 2] * ny + ijk[:, 1]) * nx + ijk[:, 0]
        u, cnt = np.unique(flat * 256 + cls, return_counts=True)
        pairs.append(u), counts.append(cnt)
        is_obj = (inst >= 0)
        is_obj[is_obj] = np.isin(obj_cls[inst[is_obj]], OBJECT_CLASSES)
        objects.append(np.unique(inst[is_obj] * n_vox + flat[is_obj]))
    u, where = np.unique(np.concatenate(pairs), return_inverse=True)
    cnt = np.bincount(where.ravel(), weights=np.concatenate(counts)).astype(np.int64)
    labels = np.zeros(n_vox, dtype=np.uint8)
    k, c = geometry.majority_of_counts(u, cnt, 256)
    labels[k] = c
    labels = labels.reshape(nz, ny, nx)
    # 2. amodal objects: fill each object's own columns between its lowest and highest voxel
    u = np.unique(np.concatenate(objects))
    if len(u):
        oid, vox = u // n_vox, u % n_vox
        col = vox % (ny * nx)
        z = vox // (ny * nx)
        key = oid * (ny * nx) + col
        order = np.argsort(key, kind="stable")
        key, z, col, oid = key[order], z[order], col[order], oid[order]
        first = np.r_[True, key[1:] != key[:-1]]
        starts = np.flatnonzero(first)
        zmin = np.minimum.reduceat(z, starts)
        zmax = np.maximum.reduceat(z, starts)
        ccol, coid = col[starts], oid[starts]
        flat_lab = labels.reshape(nz, -1)
        span = zmax - zmin
        for s in np.unique(span[span > 1]):
            sel = np.flatnonzero(span == s)
            zz = zmin[sel, None] + np.arange(1, s)[None]
            cc = np.repeat(ccol[sel, None], s - 1, axis=1)
            cur = flat_lab[zz, cc]
            fill = np.repeat(obj_cls[coid[sel], None], s - 1, axis=1).astype(np.uint8)
            flat_lab[zz, cc] = np.where(cur == EMPTY, fill, cur)
    # 3. unlabelled surfaces: the class of the nearest labelled voxel
    unl = labels == UNLABELED
    if unl.any():
        known = (labels != EMPTY) & ~unl
        if known.any():
            idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
            labels[unl] = labels[tuple(i[unl] for i in idx)]
        else:
            labels[unl] = IGNORE
    return SceneGrid(labels, lo, res)


def accumulate_grid(points: np.ndarray, classes: np.ndarray, instances: np.ndarray, object_classes: np.ndarray,
                    lo: np.ndarray, hi: np.ndarray, res: float = 0.05,
                    min_points: int = 20) -> tuple[SceneGrid, dict[int, np.ndarray]]:
    """The point-accumulation labels of the module docstring over the box [lo, hi] (world):
    (grid, {object index: gravity-aligned box [7] of its points}). `object_classes[i]` is the class of
    object i of the scan."""
    from .fusion import nearest, principal_yaw

    glo = _lattice_lo(lo, res)
    nx, ny, nz = (int(n) for n in np.ceil((np.asarray(hi, np.float64) - glo) / res).astype(np.int64) + 2)
    inside = np.all((points >= glo) & (points < glo + res * np.array([nx, ny, nz])), axis=1)
    pts, cls, inst = points[inside], classes[inside].astype(np.int64), instances[inside].astype(np.int64)
    ijk = np.floor((pts - glo) / res).astype(np.int64)
    flat = (ijk[:, 2] * ny + ijk[:, 1]) * nx + ijk[:, 0]
    labels = np.zeros(nz * ny * nx, np.uint8)
    k, c = geometry.majority(flat, cls, 256)
    labels[k] = c
    known = np.flatnonzero((labels != EMPTY) & (labels != IGNORE))       # the labelled voxels: the NN references
    if len(known) == 0:
        return SceneGrid(np.zeros((nz, ny, nx), np.uint8), glo, res), {}

    def centres_of(cells):
        return glo + (np.stack([cells % nx, (cells // nx) % ny, cells // (nx * ny)], 1) + 0.5) * res

    ref = centres_of(known)
    unl = np.flatnonzero(labels == IGNORE)      # voxels whose points have no class: the nearest labelled voxel's
    if len(unl):
        labels[unl] = labels[known[nearest(ref, centres_of(unl))]]
    boxes: dict[int, np.ndarray] = {}
    is_obj = inst >= 0
    is_obj[is_obj] = np.isin(object_classes[inst[is_obj]], OBJECT_CLASSES)
    ids, counts = np.unique(inst[is_obj], return_counts=True)
    fill = []
    for oid in ids[counts >= min_points]:
        op = pts[inst == oid]
        box = geometry.box_from_points(op, principal_yaw(op))
        boxes[int(oid)] = box
        # the cells of the box's bounding range whose centres lie in the box and hold no point
        half = 0.5 * np.hypot(box[3], box[4])
        a = np.clip(np.floor((box[:3] - [half, half, box[5] / 2] - glo) / res).astype(np.int64), 0, None)
        b = np.minimum(np.ceil((box[:3] + [half, half, box[5] / 2] - glo) / res).astype(np.int64), [nx, ny, nz])
        if np.any(b <= a):
            continue
        gx, gy, gz = (np.arange(a[i], b[i]) for i in range(3))
        zz, yy, xx = np.meshgrid(gz, gy, gx, indexing="ij")
        centres = glo + (np.stack([xx.ravel(), yy.ravel(), zz.ravel()], 1) + 0.5) * res
        cells = (zz.ravel() * ny + yy.ravel()) * nx + xx.ravel()
        sel = geometry.points_in_boxes(centres, box[None])[:, 0] & (labels[cells] == EMPTY)
        fill.append((cells[sel], centres[sel]))
    if fill:
        cells = np.concatenate([f[0] for f in fill])
        cells, first = np.unique(cells, return_index=True)
        centres = np.concatenate([f[1] for f in fill])[first]
        labels[cells] = labels[known[nearest(ref, centres)]]                # the remaining voxels: nearest label
    return SceneGrid(labels.reshape(nz, ny, nx), glo, res), boxes


@dataclass
class ViewpointLabels:
    occupancy: dict[str, np.ndarray]      # grid key ('ZxYxX') -> [Z, Y, X] uint8
    grids: dict[str, GridSpec]
    boxes: np.ndarray                     # [K, 7] volume frame
    box_classes: np.ndarray               # [K] uint8
    box_instances: np.ndarray             # [K] int32 (.house object index)
    layout: np.ndarray                    # [7] volume frame (zeros when no room holds the viewpoint)
    region: int                           # the room holding the viewpoint, -1 none


def _reduce_occupied(samples: np.ndarray) -> np.ndarray:
    """[N, S] classes -> [N]: EMPTY if all empty, else the majority of the non-empty samples."""
    occ = (samples != EMPTY).any(1)
    out = np.zeros(len(samples), dtype=np.uint8)
    if occ.any():
        s = samples[occ]
        idx = np.where(s == IGNORE, NUM_CLASSES, s).astype(np.int64)       # IGNORE -> slot 17
        rows = np.repeat(np.arange(len(s)) * (NUM_CLASSES + 1), s.shape[1])
        counts = np.bincount(rows + idx.reshape(-1), minlength=len(s) * (NUM_CLASSES + 1)).reshape(len(s), -1)
        counts[:, EMPTY] = 0
        best = counts.argmax(1)
        out[occ] = np.where(best == NUM_CLASSES, IGNORE, best).astype(np.uint8)
    return out


def _reduce_blocks(vals: np.ndarray, f: tuple[int, int, int]) -> np.ndarray:
    """[Z*a, Y*b, X*c] samples -> [Z, Y, X] by the rule of _reduce_occupied over each a x b x c block.
    Only the occupied blocks are gathered (most of a volume is empty)."""
    a, b, c = f
    Z, Y, X = vals.shape[0] // a, vals.shape[1] // b, vals.shape[2] // c
    v6 = vals.reshape(Z, a, Y, b, X, c)
    occ = (v6 != EMPTY).any(axis=(1, 3, 5))
    out = np.zeros((Z, Y, X), dtype=np.uint8)
    zi, yi, xi = np.nonzero(occ)
    if len(zi):
        blocks = v6[zi, :, yi, :, xi, :].reshape(len(zi), a * b * c)
        out[zi, yi, xi] = _reduce_occupied(blocks)
    return out


class LabelMaker:
    """Labels of any viewpoint of a scan. `method="mesh"`: from the scan grid, built once (and cached on disk
    if asked); `method="accumulate"`: from the rendered views passed to `viewpoint`/`at` (module docstring)."""

    def __init__(self, scan: Scan, res: float = 0.05, cache_dir: str | Path | None = None, box_scope: str = "room",
                 method: str = "mesh", min_points: int = 20, max_side: int | None = None):
        if box_scope not in ("room", "range"):
            raise ValueError(f"box_scope must be 'room' or 'range', got {box_scope!r}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.scan, self.res, self.box_scope, self.method = scan, res, box_scope, method
        self.min_points, self.max_side = min_points, max_side
        self.grid = self._load_or_build(cache_dir) if method == "mesh" else None
        self._padded = np.pad(self.grid.labels, 1) if self.grid is not None else None

    def _load_or_build(self, cache_dir) -> SceneGrid:
        if cache_dir is None:
            return build_scene_grid(self.scan, self.res)
        # keyed by the scene's digest: a changed .house/.ply/connectivity file gets a new grid, never a stale one
        stem = f"{self.scan.id}_grid_{self.res:g}_v"
        path = Path(cache_dir) / f"{stem}{CACHE_VERSION}_{self.scan.digest[:16]}.npz"
        if path.exists():
            try:
                z = np.load(path)
                return SceneGrid(z["labels"], z["lo"], float(z["res"]))
            except Exception:
                pass        # a damaged cache is rebuilt
        g = build_scene_grid(self.scan, self.res)
        from .io import atomic_path

        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, labels=g.labels, lo=g.lo, res=g.res)
        for stale in Path(cache_dir).glob(f"{stem}*.npz"):     # grids of this scan's older files or versions
            if stale != path:
                stale.unlink(missing_ok=True)
        return g

    def occupancy(self, centre: np.ndarray, spec: GridSpec, grid: SceneGrid | None = None,
                  padded: np.ndarray | None = None) -> np.ndarray:
        """[Z, Y, X] uint8 for a grid centred on `centre` (world), sampled from the scan grid (or `grid`)."""
        vals, f = self._samples(centre, spec, grid, padded)
        return _reduce_blocks(vals, f)

    def class_shares(self, centre: np.ndarray, spec: GridSpec, grid: SceneGrid | None = None) -> np.ndarray:
        """(NUM_CLASSES, Z, Y, X) float32: the share of each cell's sub-samples in each class (0 = empty), from
        the same samples as `occupancy`. Samples of an ignored category count in no channel, so a cell's shares
        sum to at most 1. Unlike the majority rule it keeps the classes that fill a minority of a cell (doors,
        screens, sinks: issue 10's oracle measurement in RESULTS)."""
        vals, (a, b, c) = self._samples(centre, spec, grid)
        Z, Y, X = vals.shape[0] // a, vals.shape[1] // b, vals.shape[2] // c
        blocks = vals.reshape(Z, a, Y, b, X, c).transpose(0, 2, 4, 1, 3, 5).reshape(Z * Y * X, a * b * c)
        idx = np.where(blocks < NUM_CLASSES, blocks, NUM_CLASSES).astype(np.int64)    # ignored -> one extra slot
        rows = np.arange(len(blocks))[:, None] * (NUM_CLASSES + 1)
        counts = np.bincount((rows + idx).reshape(-1), minlength=len(blocks) * (NUM_CLASSES + 1))
        counts = counts.reshape(len(blocks), NUM_CLASSES + 1)[:, :NUM_CLASSES]
        return (counts.T / float(a * b * c)).reshape(NUM_CLASSES, Z, Y, X).astype(np.float32)

    def _samples(self, centre: np.ndarray, spec: GridSpec, grid: SceneGrid | None = None,
                 padded: np.ndarray | None = None) -> tuple[np.ndarray, tuple[int, int, int]]:
        """The labels sampled at the scan grid's resolution over a grid centred on `centre`:
        [Z*a, Y*b, X*c] uint8 and the samples per cell (a, b, c) along (z, y, x)."""
        g = self.grid if grid is None else grid
        lab = self._padded if grid is None else (np.pad(g.labels, 1) if padded is None else padded)
        cell = spec.cell_size
        sub = np.maximum(1, np.round(cell / self.res)).astype(int)          # samples per axis (x, y, z)
        xs, ys, zs = spec.axis_centres()
        offs = [(np.arange(n) + 0.5) / n - 0.5 for n in sub]
        px = (xs[:, None] + offs[0][None] * cell[0]).reshape(-1) + centre[0]
        py = (ys[:, None] + offs[1][None] * cell[1]).reshape(-1) + centre[1]
        pz = (zs[:, None] + offs[2][None] * cell[2]).reshape(-1) + centre[2]
        ix = np.floor((px - g.lo[0]) / g.res).astype(np.int64)
        iy = np.floor((py - g.lo[1]) / g.res).astype(np.int64)
        iz = np.floor((pz - g.lo[2]) / g.res).astype(np.int64)
        nz, ny, nx = g.labels.shape
        # one empty voxel on every side: out-of-range samples read EMPTY
        ix, iy, iz = np.clip(ix + 1, 0, nx + 1), np.clip(iy + 1, 0, ny + 1), np.clip(iz + 1, 0, nz + 1)
        vals = lab[iz[:, None, None], iy[None, :, None], ix[None, None, :]]   # [Z*sz, Y*sy, X*sx]
        return vals, (int(sub[2]), int(sub[1]), int(sub[0]))

    def occupancy_levels(self, centre: np.ndarray, specs: tuple[GridSpec, ...],
                         grid: SceneGrid | None = None) -> dict[str, np.ndarray]:
        """Occupancy of several grids: the finest of each family sampled, coarser ones pooled from it
        where ranges match and shapes divide (the same rule as sampling, applied to sub-cells)."""
        padded = None if grid is None else np.pad(grid.labels, 1)
        out: dict[str, np.ndarray] = {}
        todo = sorted(specs, key=lambda s: -int(np.prod(s.shape)))
        done: list[tuple[GridSpec, np.ndarray]] = []
        for spec in todo:
            src = next(((s, a) for s, a in done if s.lo == spec.lo and s.hi == spec.hi
                        and all(n % m == 0 for n, m in zip(s.shape, spec.shape))), None)
            if src is not None:
                f = tuple(n // m for n, m in zip(src[0].shape, spec.shape))
                arr = _reduce_blocks(src[1], f)
            else:
                arr = self.occupancy(centre, spec, grid, padded)
            done.append((spec, arr))
            out[spec.key()] = arr
        return out

    def boxes(self, centre: np.ndarray, region: int, spec: GridSpec,
              point_boxes: dict[int, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes in the volume frame of the objects in scope: their `.house` boxes, or, given `point_boxes`
        (object index -> box from its accumulated points), those objects only, with those boxes."""
        objs = [o for o in self.scan.objects if o.class_id in OBJECT_CLASSES]
        if point_boxes is not None:
            objs = [o for o in objs if o.index in point_boxes]
        if self.box_scope == "room" and region >= 0:
            objs = [o for o in objs if o.region == region]
        world = {o.index: (o.box if point_boxes is None else point_boxes[o.index]) for o in objs}
        rel = [o for o in objs if spec.contains(world[o.index][:3] - centre)]
        if not rel:
            return np.zeros((0, 7)), np.zeros(0, np.uint8), np.zeros(0, np.int32)
        b = np.stack([world[o.index] for o in rel]).astype(np.float64)
        b[:, :3] -= centre
        b[:, 6] = geometry.wrap_angle(b[:, 6])
        return b, np.array([o.class_id for o in rel], np.uint8), np.array([o.index for o in rel], np.int32)

    def viewpoint(self, vid: str, grids: tuple[GridSpec, ...] = geometry.DEFAULT_LABEL_GRIDS,
                  views: dict | list[dict] | None = None) -> ViewpointLabels:
        centre = self.scan.viewpoint_position(vid)
        return self.at(centre, grids, views)

    def at(self, centre: np.ndarray, grids: tuple[GridSpec, ...] = geometry.DEFAULT_LABEL_GRIDS,
           views: dict | list[dict] | None = None) -> ViewpointLabels:
        """Labels of a volume centred on `centre`. `views` (Renderer.render dicts: this viewpoint's, and any
        others to accumulate with them) are what `method="accumulate"` labels from; the mesh method ignores them."""
        centre = np.asarray(centre, dtype=np.float64)
        region = self.scan.region_of(centre)
        widest = max(grids, key=lambda s: np.prod(np.array(s.hi) - np.array(s.lo)))
        if self.method == "mesh":
            occ = self.occupancy_levels(centre, grids)
            boxes, cls, inst = self.boxes(centre, region, widest)
        else:
            grid, point_boxes = self.accumulate(centre, grids, views)
            occ = self.occupancy_levels(centre, grids, grid)
            boxes, cls, inst = self.boxes(centre, region, widest, point_boxes)
        if region >= 0:
            layout = self.scan.regions[region].layout()
            layout[:3] -= centre
        else:
            layout = np.zeros(7)
        return ViewpointLabels(occ, {g.key(): g for g in grids}, boxes, cls, inst, layout, region)

    def accumulate(self, centre: np.ndarray, grids: tuple[GridSpec, ...],
                   views: dict | list[dict] | None) -> tuple[SceneGrid, dict[int, np.ndarray]]:
        """The point-accumulation grid over the union of the grids' volumes, and the boxes of the seen objects."""
        from .fusion import labelled_points

        if views is None or (isinstance(views, list) and not views):
            raise ValueError("LabelMaker(method='accumulate') labels from rendered views: pass the viewpoint's "
                             "Renderer.render(...) dict (or a list of them) as `views`")
        parts = [labelled_points(v, self.max_side) for v in ([views] if isinstance(views, dict) else views)]
        pts, cls, inst = (np.concatenate([p[i] for p in parts]) for i in range(3))
        lo = centre + np.min([g.lo for g in grids], axis=0)
        hi = centre + np.max([g.hi for g in grids], axis=0)
        obj_cls = np.array([o.class_id for o in self.scan.objects] or [0], dtype=np.int64)
        return accumulate_grid(pts, cls, inst, obj_cls, lo, hi, self.res, self.min_points)
