"""The house-segmentation `.ply` of Matterport3D (binary little-endian): read and write.

Layout per habitat-sim `Mp3dInstanceMeshData::loadMp3dPLY` (reference/sim_render.md §3.2):
  vertex: float x y z, float nx ny nz, float tx ty, uchar red green blue
  face:   list uchar int vertex_indices, int material_id (segment id = E line `id`),
          int segment_id (object instance = .house object index), int category_id (C line mapping index)
Only triangle faces are read (the real files have no others).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SceneFormatError

VERTEX_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
    ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
    ("tx", "<f4"), ("ty", "<f4"),
    ("red", "u1"), ("green", "u1"), ("blue", "u1"),
])
FACE_DTYPE = np.dtype([
    ("n", "u1"), ("vertex_indices", "<i4", (3,)),
    ("material_id", "<i4"), ("segment_id", "<i4"), ("category_id", "<i4"),
])
_VERTEX_PROPS = [("float", n) for n in ("x", "y", "z", "nx", "ny", "nz", "tx", "ty")] + \
                [("uchar", n) for n in ("red", "green", "blue")]
_FACE_PROPS = [("list uchar int", "vertex_indices"), ("int", "material_id"), ("int", "segment_id"),
               ("int", "category_id")]
_TYPE_ALIASES = {"float32": "float", "uint8": "uchar", "int32": "int"}


@dataclass
class SegmentationMesh:
    """A house-segmentation mesh: V vertices, F triangles, per-face labels."""

    vertices: np.ndarray      # [V,3] float32
    normals: np.ndarray       # [V,3] float32
    uvs: np.ndarray           # [V,2] float32
    colors: np.ndarray        # [V,3] uint8
    faces: np.ndarray         # [F,3] int32
    material_id: np.ndarray   # [F] int32: segment id (.house E line `id`)
    segment_id: np.ndarray    # [F] int32: object instance (.house object index), -1 none
    category_id: np.ndarray   # [F] int32: category mapping index (.house C line), -1 none


def _norm_type(t: str) -> str:
    parts = t.split()
    return " ".join(_TYPE_ALIASES.get(p, p) for p in parts)


def _parse_header(path: Path, data: bytes) -> tuple[int, int, int]:
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") and not data.startswith(b"ply\r\n"):
        raise SceneFormatError(path, "header", "does not start with 'ply'", "not a PLY file")
    if end < 0:
        raise SceneFormatError(path, "header", "no 'end_header' line", "the file is truncated or not a PLY file")
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = end + len(b"end_header\n")
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for i, line in enumerate(header[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else ""
        elif tok[0] == "element":
            try:
                elements.append((tok[1], int(tok[2]), []))
            except (IndexError, ValueError):
                raise SceneFormatError(path, f"header line {i}", f"bad element line {line!r}") from None
        elif tok[0] == "property":
            if not elements:
                raise SceneFormatError(path, f"header line {i}", "property before any element")
            elements[-1][2].append((_norm_type(" ".join(tok[1:-1])), tok[-1]))
    if fmt != "binary_little_endian":
        raise SceneFormatError(path, "header", f"format is {fmt!r}, expected 'binary_little_endian'",
                               "house_segmentations meshes are binary little-endian")
    names = [e[0] for e in elements]
    if names != ["vertex", "face"]:
        raise SceneFormatError(path, "header", f"elements are {names}, expected ['vertex', 'face']")
    for (name, _, props), want in ((elements[0], _VERTEX_PROPS), (elements[1], _FACE_PROPS)):
        if props != want:
            got = ", ".join(f"{t} {n}" for t, n in props)
            exp = ", ".join(f"{t} {n}" for t, n in want)
            raise SceneFormatError(path, f"header, element {name}", f"properties are [{got}], expected [{exp}]",
                                   "this is not a Matterport3D house_segmentations PLY")
    return elements[0][1], elements[1][1], body


def read_ply(path: str | Path) -> SegmentationMesh:
    """Read a house-segmentation PLY; a malformed one raises SceneFormatError naming what is wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SceneFormatError(path, "", "file not found") from None
    nv, nf, body = _parse_header(path, data)
    need = nv * VERTEX_DTYPE.itemsize + nf * FACE_DTYPE.itemsize
    if len(data) - body < need:
        raise SceneFormatError(path, "body", f"has {len(data) - body} bytes, the header's {nv} vertices and "
                               f"{nf} triangles need {need}", "the file is truncated")
    if len(data) - body > need:
        raise SceneFormatError(path, "body", f"has {len(data) - body - need} bytes more than the header's {nv} "
                               f"vertices and {nf} triangles need", "the header's element counts are wrong: "
                               "they would drop the rest of the mesh")
    v = np.frombuffer(data, dtype=VERTEX_DTYPE, count=nv, offset=body)
    f = np.frombuffer(data, dtype=FACE_DTYPE, count=nf, offset=body + nv * VERTEX_DTYPE.itemsize)
    if nf and np.any(f["n"] != 3):
        bad = int(np.flatnonzero(f["n"] != 3)[0])
        raise SceneFormatError(path, f"face {bad}", f"has {int(f['n'][bad])} vertices; only triangles are read")
    faces = f["vertex_indices"].astype(np.int32)
    if nf and (faces.min() < 0 or faces.max() >= nv):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= nv).any(1))[0])
        raise SceneFormatError(path, f"face {bad}", f"vertex_indices {faces[bad].tolist()} point past the "
                               f"{nv} vertices")
    xyz = np.stack([v["x"], v["y"], v["z"]], 1)
    if not np.all(np.isfinite(xyz)):
        bad = int(np.flatnonzero(~np.isfinite(xyz).all(1))[0])
        raise SceneFormatError(path, f"vertex {bad}", "position is not finite")
    return SegmentationMesh(
        vertices=xyz.astype(np.float32),
        normals=np.stack([v["nx"], v["ny"], v["nz"]], 1).astype(np.float32),
        uvs=np.stack([v["tx"], v["ty"]], 1).astype(np.float32),
        colors=np.stack([v["red"], v["green"], v["blue"]], 1).astype(np.uint8),
        faces=faces,
        material_id=f["material_id"].astype(np.int32),
        segment_id=f["segment_id"].astype(np.int32),
        category_id=f["category_id"].astype(np.int32),
    )


def ply_bytes(m: SegmentationMesh) -> bytes:
    nv, nf = len(m.vertices), len(m.faces)
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {nv}"]
    head += [f"property {t} {n}" for t, n in _VERTEX_PROPS]
    head += [f"element face {nf}"] + [f"property {t} {n}" for t, n in _FACE_PROPS] + ["end_header"]
    v = np.empty(nv, dtype=VERTEX_DTYPE)
    for i, k in enumerate(("x", "y", "z")):
        v[k] = m.vertices[:, i]
    for i, k in enumerate(("nx", "ny", "nz")):
        v[k] = m.normals[:, i]
    v["tx"], v["ty"] = m.uvs[:, 0], m.uvs[:, 1]
    for i, k in enumerate(("red", "green", "blue")):
        v[k] = m.colors[:, i]
    f = np.empty(nf, dtype=FACE_DTYPE)
    f["n"] = 3
    f["vertex_indices"] = m.faces
    f["material_id"], f["segment_id"], f["category_id"] = m.material_id, m.segment_id, m.category_id
    return ("\n".join(head) + "\n").encode("ascii") + v.tobytes() + f.tobytes()


def write_ply(m: SegmentationMesh, path: str | Path) -> None:
    """Write atomically (temporary name, then rename)."""
    from ..io import atomic_write_bytes

    atomic_write_bytes(path, ply_bytes(m))
