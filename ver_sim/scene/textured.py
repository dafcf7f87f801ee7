"""Textured meshes in the Matterport3D layout: `v1/scans/<scan>/matterport_mesh/<mesh id>/<mesh id>.obj`
with its `.mtl` and `.jpg` textures (reference/sim_render.md §3.1), in the frame of the house-segmentation
PLY (metres, z up).

- `find_textured_mesh`: the OBJ of a scan, with every file it names checked (a missing `.mtl` or texture
  is an error naming the file, not a grey render).
- `write_textured_mesh`: the procedural houses' textured mesh. The segmentation mesh's triangles are kept
  and each gets a deterministic procedural texture by what it is: wooden planks, tiles, carpet, fabric,
  painted plaster, tinted by the part's colour, mapped by projection on the axis plane the triangle faces
  (one texture tile per `TILE_M` metres), so the pictures look like rooms and the textured path is tested
  without licensed data.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import SceneFormatError

TEXTURE_SIDE = 128
TILE_M = {"wood": 1.0, "tiles": 0.6, "carpet": 0.5, "fabric": 0.35, "paint": 1.2}
TEXTURE_VERSION = 1


def mesh_dir(root: str | Path, scan: str) -> Path:
    return Path(root) / "v1" / "scans" / scan / "matterport_mesh"


def find_textured_mesh(root: str | Path, scan: str) -> Path | None:
    """The scan's textured OBJ (`matterport_mesh/<id>/<id>.obj`), or None where the scan has no
    `matterport_mesh/`. Every `mtllib` and `map_Kd` it names must exist."""
    d = mesh_dir(root, scan)
    if not d.is_dir():
        return None
    objs = sorted(d.glob("*/*.obj"))
    if not objs:
        raise SceneFormatError(d, "", "no <mesh id>/<mesh id>.obj inside", "copy the scan's matterport_mesh "
                               "folder whole, or remove it to render the segmentation mesh")
    obj = objs[0]
    for mtl in textured_files(obj)[1:]:
        if not mtl.exists():
            raise SceneFormatError(mtl, "", "file not found", f"{obj.name} names it (mtllib / map_Kd): copy the "
                                   "mesh folder whole")
    return obj


def textured_files(obj: Path) -> list[Path]:
    """The OBJ, the material libraries it names, and the texture images those name (in that order)."""
    out = [obj]
    libs = [obj.parent / line.split(None, 1)[1].strip() for line in _lines(obj) if line.startswith("mtllib ")]
    out += libs
    for lib in libs:
        if lib.exists():
            out += [lib.parent / line.split(None, 1)[1].strip() for line in _lines(lib)
                    if line.split(None, 1)[0:1] == ["map_Kd"]]
    return out


def _lines(path: Path) -> list[str]:
    with open(path, "r", errors="replace") as fh:
        return [line.strip() for line in fh if line.startswith(("mtllib", "map_Kd"))]


# ---- procedural textures -------------------------------------------------------------------


def _noise(rng: np.random.Generator, n: int, scale: int) -> np.ndarray:
    """Smooth value noise [n, n] in [0, 1], periodic (tiles without seams)."""
    g = rng.random((scale, scale))
    x = np.arange(n) * scale / n
    i0 = np.floor(x).astype(int)
    t = x - i0
    t = t * t * (3 - 2 * t)
    i1 = (i0 + 1) % scale
    rows = g[i0] * (1 - t)[:, None] + g[i1] * t[:, None]
    return rows[:, i0] * (1 - t)[None] + rows[:, i1] * t[None]


def pattern(kind: str, seed: int, n: int = TEXTURE_SIDE) -> np.ndarray:
    """A greyscale pattern [n, n] around 1.0 (multiplies a colour), periodic, deterministic."""
    if kind not in TILE_M:
        raise ValueError(f"unknown texture kind {kind!r} (known: {sorted(TILE_M)})")
    rng = np.random.default_rng([TEXTURE_VERSION, seed, list(TILE_M).index(kind)])
    y, x = np.mgrid[0:n, 0:n] / n
    if kind == "wood":                 # planks along x, 5 per tile, with grain and a dark seam
        plank = np.floor(y * 5).astype(int)
        grain = np.sin((x * 3 + _noise(rng, n, 4) * 0.6 + plank * 0.37) * 2 * np.pi * 6) * 0.06
        shade = (rng.random(5)[plank] - 0.5) * 0.18
        seam = np.where((y * 5) % 1.0 < 0.04, -0.35, 0.0)
        return 1.0 + grain + shade + seam + (_noise(rng, n, 16) - 0.5) * 0.08
    if kind == "tiles":                # 2 x 2 tiles with light grout
        grout = ((x * 2) % 1.0 < 0.03) | ((y * 2) % 1.0 < 0.03)
        return np.where(grout, 1.25, 1.0 + (_noise(rng, n, 8) - 0.5) * 0.06)
    if kind == "carpet":               # fine fibre noise and a faint mottle
        return 1.0 + (rng.random((n, n)) - 0.5) * 0.22 + (_noise(rng, n, 8) - 0.5) * 0.12
    if kind == "fabric":               # a weave
        weave = np.sin(x * 2 * np.pi * 32) * np.sin(y * 2 * np.pi * 32) * 0.08
        return 1.0 + weave + (rng.random((n, n)) - 0.5) * 0.08
    return 1.0 + (_noise(rng, n, 6) - 0.5) * 0.08 + (_noise(rng, n, 24) - 0.5) * 0.04     # paint: plaster mottle


def texture_image(kind: str, colour, seed: int, n: int = TEXTURE_SIDE) -> np.ndarray:
    """uint8 [n, n, 3]: the pattern tinted by the colour."""
    p = pattern(kind, seed, n)[..., None]
    return np.clip(np.round(p * np.asarray(colour, np.float64)[None, None]), 0, 255).astype(np.uint8)


FABRIC = {"chair", "sofa", "bed", "cushion", "towel", "curtain", "clothes", "seating"}
WOODEN = {"table", "cabinet", "shelving", "chest_of_drawers", "counter", "door", "stool", "furniture"}


def texture_kind(category: str, region_label: str = "") -> str:
    """What a surface of this mpcat40 category looks like (floors by room: tiles in bathrooms and kitchens,
    carpet in bedrooms, planks elsewhere)."""
    if category == "floor":
        return "tiles" if region_label in ("a", "k", "t", "u") else "carpet" if region_label == "b" else "wood"
    if category in FABRIC:
        return "fabric"
    if category in WOODEN:
        return "wood"
    return "paint"


def _uv(v: np.ndarray, f: np.ndarray, tile: np.ndarray) -> np.ndarray:
    """Per-corner UVs [F, 3, 2]: each triangle projected on the axis plane it faces most, in tiles."""
    tri = v[f].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    uv = np.empty((len(f), 3, 2))
    for a, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):            # facing x: (y, z); y: (x, z); z: (x, y)
        m = axis == a
        uv[m] = tri[m][..., [i, j]]
    return uv / tile[:, None, None]


def write_textured_mesh(vertices: np.ndarray, faces: np.ndarray, face_colours: np.ndarray, face_kinds: list[str],
                        out_dir: str | Path, mesh_id: str, seed: int) -> Path:
    """`<out_dir>/<mesh_id>/<mesh_id>.obj` (+ .mtl + one .jpg per (texture kind, colour)), each file written
    under a temporary name and renamed. Colours are quantised to steps of 16 so that parts of like colour
    share a texture."""
    from PIL import Image

    from ..io import atomic_path, atomic_write_text

    d = Path(out_dir) / mesh_id
    d.mkdir(parents=True, exist_ok=True)
    q = (np.asarray(face_colours, np.int64) // 16) * 16 + 8
    keys = [(k, tuple(int(c) for c in col)) for k, col in zip(face_kinds, q)]
    materials = sorted(set(keys))
    mat_index = {m: i for i, m in enumerate(materials)}
    face_mat = np.array([mat_index[k] for k in keys], np.int64)
    mtl_lines = []
    for i, (kind, col) in enumerate(materials):
        name = f"{mesh_id}_{i:03d}.jpg"
        with atomic_path(d / name) as tmp:
            Image.fromarray(texture_image(kind, col, seed * 1000 + i)).save(tmp, format="JPEG", quality=90)
        mtl_lines += [f"newmtl m{i:03d}", "Ka 1 1 1", "Kd 1 1 1", "Ks 0 0 0", "d 1", "illum 1", f"map_Kd {name}", ""]
    atomic_write_text(d / f"{mesh_id}.mtl", "\n".join(mtl_lines))
    tile = np.array([TILE_M[materials[m][0]] for m in face_mat])
    uv = _uv(np.asarray(vertices), np.asarray(faces), tile).reshape(-1, 2)
    out = [f"# VER-Sim procedural textured mesh (texture version {TEXTURE_VERSION})", f"mtllib {mesh_id}.mtl"]
    out += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in np.asarray(vertices, np.float64)]
    out += [f"vt {u:.5f} {w:.5f}" for u, w in uv]
    order = np.argsort(face_mat, kind="stable")
    last = -1
    for fi in order:
        if face_mat[fi] != last:
            last = face_mat[fi]
            out.append(f"usemtl m{last:03d}")
        a, b, c = faces[fi] + 1
        t = 3 * fi + 1
        out.append(f"f {a}/{t} {b}/{t + 1} {c}/{t + 2}")
    obj = d / f"{mesh_id}.obj"
    atomic_write_text(obj, "\n".join(out) + "\n")
    return obj
