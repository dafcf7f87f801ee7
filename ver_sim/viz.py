"""Pictures for people: a top-down map of a scan with its navigation graph, label slices."""
from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from .categories import CEILING_ID, CLASS_COLORS, EMPTY
from .labels import SceneGrid
from .scene.scan import Scan


def topdown_classes(grid: SceneGrid, z_max: float, z_min: float | None = None) -> np.ndarray:
    """[Y, X] class of the highest occupied voxel below `z_max` (and above `z_min`; world z) in each column."""
    lab = grid.labels
    nz = lab.shape[0]
    top = int(np.clip(np.floor((z_max - grid.lo[2]) / grid.res), 0, nz))
    bottom = 0 if z_min is None else int(np.clip(np.floor((z_min - grid.lo[2]) / grid.res), 0, top))
    sub = lab[:top].copy()
    sub[:bottom] = EMPTY
    occ = (sub != EMPTY) & (sub != CEILING_ID)
    idx = np.where(occ.any(0), top - 1 - np.argmax(occ[::-1], axis=0), -1)
    out = np.zeros(lab.shape[1:], dtype=np.uint8)
    ok = idx >= 0
    yy, xx = np.nonzero(ok)
    out[yy, xx] = sub[idx[ok], yy, xx]
    return out


def storey_ranges(scan: Scan) -> list[tuple[float, float]]:
    """(lowest, highest) world z of each storey: the boxes of the .house file's `L` lines."""
    return [(float(lv.bbox[2]), float(lv.bbox[5])) for lv in scan.house.levels]


def topdown_map(scan: Scan, grid: SceneGrid, scale: int = 4, paths: list[tuple[list[str], tuple[int, int, int]]] = (),
                storey: int | None = None) -> Image.Image:
    """Class colours seen from above (ceilings removed), the graph's edges and viewpoints, and paths
    drawn over it (each a list of viewpoint ids and a colour). North (+y) is up. `storey` (an index of
    storey_ranges) draws that storey alone: its rooms below their ceilings, its viewpoints, and the edges that
    leave it (the stairs) as far as it; None: every viewpoint over the lowest ceiling's cut."""
    regions, z_min, keep = scan.regions, None, None
    if storey is not None:
        ranges = storey_ranges(scan)
        if not 0 <= storey < len(ranges):
            raise ValueError(f"{scan.id}: storey {storey} of {len(ranges)} (the .house file's L lines)")
        lo, hi = ranges[storey]
        regions = [r for r in scan.regions if lo - 0.05 <= r.floor_z <= hi] or scan.regions
        z_min = lo
        keep = {v for v in scan.graph.viewpoints if lo < scan.graph.position(v)[2] <= hi}
    z_max = min(r.floor_z + (r.height if r.height > 0 else 2.5) for r in regions) - 0.05 if regions else 2.5
    cls = topdown_classes(grid, z_max, z_min)
    rgb = CLASS_COLORS[cls]
    rgb[cls == EMPTY] = (255, 255, 255)
    img = Image.fromarray(np.kron(rgb[::-1], np.ones((scale, scale, 1), dtype=np.uint8)))
    draw = ImageDraw.Draw(img)
    ny = cls.shape[0]

    def px(p):
        x = (p[0] - grid.lo[0]) / grid.res * scale
        y = (ny - (p[1] - grid.lo[1]) / grid.res) * scale
        return float(x), float(y)

    g = full = scan.graph.graph
    if keep is not None:
        g = g.subgraph(set(keep) | {n for v in keep for n in g.neighbors(v)})
    for u, v in g.edges:
        draw.line([px(g.nodes[u]["position"]), px(g.nodes[v]["position"])], fill=(60, 60, 60), width=max(1, scale // 2))
    for path, colour in paths:
        pts = [px(full.nodes[v]["position"]) for v in path]
        if len(pts) > 1:
            draw.line(pts, fill=colour, width=max(2, scale))
    r = max(2, scale)
    for n in g.nodes if keep is None else keep:
        x, y = px(g.nodes[n]["position"])
        draw.ellipse([x - r, y - r, x + r, y + r], fill=(20, 20, 20))
    for path, colour in paths:
        if path:
            x, y = px(full.nodes[path[0]]["position"])
            draw.rectangle([x - 2 * r, y - 2 * r, x + 2 * r, y + 2 * r], outline=colour, width=2)
            x, y = px(full.nodes[path[-1]]["position"])
            draw.ellipse([x - 2 * r, y - 2 * r, x + 2 * r, y + 2 * r], outline=colour, width=2)
    return img


def occupancy_slices(occ: np.ndarray, n: int = 4) -> Image.Image:
    """n horizontal slices [Y, X] of an occupancy grid [Z, Y, X] side by side (low to high)."""
    zs = np.linspace(0, occ.shape[0] - 1, n).round().astype(int)
    tiles = []
    for z in zs:
        rgb = CLASS_COLORS[occ[z]][::-1].copy()
        rgb[occ[z][::-1] == EMPTY] = 255
        tiles.append(np.pad(rgb, ((2, 2), (2, 2), (0, 0))))
    return Image.fromarray(np.concatenate(tiles, axis=1))
