"""Off-screen multi-view RGB-D rendering of a scan with SAPIEN 3 (Vulkan; Mesa lavapipe on a CPU).

A render-only SAPIEN scene (`sapien.Scene([RenderSystem()])`, no physics: `build_static` would abort
at exit, reference/sim_render.md §1.1) with one entity per `.house` object, so the segmentation
picture's entity channel maps to instance and class. SAPIEN's stock shaders ignore vertex colours
(§1.2): we copy the installed `default` shader pack to a temporary folder at run time and patch two
lines so that albedo = base colour x vertex colour. One camera is re-posed for every view.

Conventions (geometry.py): views are indexed `e * n_headings + k`, heading k * 360 / n_headings
(0 faces +y, clockwise), elevations ascending; with the default rig this is the simulator's 36-view
viewIndex. Depth is metres along the camera z axis, 0 = no hit.
"""
from __future__ import annotations

import atexit
import hashlib
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry
from .categories import IGNORE, UNLABELED
from .scene.errors import InputError
from .scene.scan import Scan, split_mesh


MESH_SOURCES = ("segmentation", "textured")


class RenderDeviceError(InputError, RuntimeError):
    """No Vulkan device: SAPIEN cannot render."""


NO_DEVICE_HELP = (
    "SAPIEN found no Vulkan rendering device. On a machine without a GPU install Mesa's software "
    "driver lavapipe (24.3 or newer): on Debian 13 `apt-get install mesa-vulkan-drivers`; on Debian 12 "
    "add the bookworm-backports suite and `apt-get install -t bookworm-backports mesa-vulkan-drivers`. "
    "`make setup` does this for you."
)


@dataclass(frozen=True)
class CameraRig:
    """The views taken at a viewpoint. Angles in degrees; default = the simulator's 36 views."""

    headings: int = 12
    elevations: tuple[float, ...] = (-30.0, 0.0, 30.0)
    width: int = 224
    height: int = 224
    vfov: float = 60.0
    near: float = 0.05
    far: float = 50.0

    def __post_init__(self):
        if self.headings < 1 or self.width < 1 or self.height < 1 or not 0 < self.vfov < 180:
            raise ValueError(f"CameraRig: bad values {self}")
        if not all(abs(e) < 90 for e in self.elevations):        # at or past vertical: no up vector (NaN too)
            raise ValueError(f"CameraRig: every elevation must lie strictly between -90 and 90 degrees, got {self.elevations}")
        geometry.view_angles(self.headings, tuple(np.deg2rad(self.elevations)))   # checks ascending

    @property
    def n_views(self) -> int:
        return self.headings * len(self.elevations)

    def angles(self) -> tuple[np.ndarray, np.ndarray]:
        """(headings, elevations) [V] in radians, in view-index order."""
        return geometry.view_angles(self.headings, tuple(np.deg2rad(self.elevations)))

    @property
    def intrinsic(self) -> np.ndarray:
        return geometry.intrinsic_from_vfov(self.width, self.height, np.deg2rad(self.vfov))


_SHADER_DIR: Path | None = None


def _vertex_colour_shader() -> Path:
    """A patched copy of the installed SAPIEN `default` shader pack that multiplies albedo by the
    vertex colour (reference/sim_render.md §1.2). Made once per process, removed at exit."""
    global _SHADER_DIR
    if _SHADER_DIR is not None:
        return _SHADER_DIR
    import sapien

    src = Path(sapien.__file__).parent / "vulkan_shader" / "default"
    dst = Path(tempfile.mkdtemp(prefix="ver_sim_shader_")) / "default_vc"
    shutil.copytree(src, dst)
    shutil.copytree(src.parent / "common", dst.parent / "common")      # the pack includes ../common/*.glsl
    atexit.register(shutil.rmtree, dst.parent, ignore_errors=True)
    vert = (dst / "gbuffer.vert").read_text()
    frag = (dst / "gbuffer.frag").read_text()
    anchor_v = "layout(location = 4) out mat3 outTbn;"
    anchor_f = "layout(location = 4) in mat3 inTbn;"
    body_f = "    outAlbedo = materialBuffer.baseColor;"
    if anchor_v not in vert or anchor_f not in frag or body_f not in frag or "void main() {" not in vert:
        raise RuntimeError(f"the SAPIEN shader in {src} is not the one we know how to patch (sapien 3.0.x expected)")
    # location 5 of the vertex input is the colour svulkan2 fills from the mesh (1 when absent);
    # output location 7 is free (the mat3 outTbn takes 4-6).
    vert = vert.replace(anchor_v, anchor_v + "\nlayout(location = 5) in vec4 color;\nlayout(location = 7) out vec4 outColor;")
    vert = vert.replace("void main() {", "void main() {\n  outColor = color;", 1)
    frag = frag.replace(anchor_f, anchor_f + "\nlayout(location = 7) in vec4 inColor;")
    frag = frag.replace(body_f, "    outAlbedo = materialBuffer.baseColor * inColor;")
    (dst / "gbuffer.vert").write_text(vert)
    (dst / "gbuffer.frag").write_text(frag)
    _SHADER_DIR = dst
    return dst


def _render_ply(m: dict[str, np.ndarray]) -> bytes:
    """A plain binary PLY (xyz, normal, rgb; triangles) that SAPIEN's assimp loader reads with its
    vertex colours. (The house-segmentation layout, with its extra face properties, crashes it.)

    assimp skips whitespace after `end_header`, so a body whose first byte is 0x0a (the float 8.49
    starts so) is read one byte off. A first vertex at x = 1.0 (bytes 00 00 80 3f), used by no face,
    makes the first byte 0x00.
    """
    nv, nf = len(m["vertices"]) + 1, len(m["faces"])
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {nv}\nproperty float x\nproperty float y\nproperty float z\n"
            "property float nx\nproperty float ny\nproperty float nz\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            f"element face {nf}\nproperty list uchar int vertex_indices\nend_header\n")
    v = np.empty(nv, dtype=[("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3)])
    v[0] = ((1.0, 1.0, 1.0), (0.0, 0.0, 1.0), (0, 0, 0))
    v["p"][1:], v["n"][1:], v["c"][1:] = m["vertices"], m["normals"], m["colors"]
    f = np.empty(nf, dtype=[("k", "u1"), ("i", "<i4", 3)])
    f["k"], f["i"] = 3, m["faces"] + 1
    return head.encode("ascii") + v.tobytes() + f.tobytes()


def _sapien_pose(c2w_cv: np.ndarray):
    """SAPIEN camera entity pose (ROS axes: x forward, y left, z up) of an OpenCV camera -> world."""
    import sapien

    r_cv = c2w_cv[:3, :3]
    r = np.stack([r_cv[:, 2], -r_cv[:, 0], -r_cv[:, 1]], axis=1)
    return sapien.Pose(c2w_cv[:3, 3].astype(np.float32), _quat_wxyz(r))


def _quat_wxyz(r: np.ndarray) -> np.ndarray:
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        q = np.zeros(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    q = np.asarray(q, dtype=np.float64)
    return (q / np.linalg.norm(q)).astype(np.float32)


class Renderer:
    """Renders the views of a rig at any viewpoint of a scan."""

    def __init__(self, scan: Scan, rig: CameraRig = CameraRig(), ambient: float = 0.3, mesh: str = "segmentation",
                 cull: bool | None = None):
        """`mesh`: what the colour pictures show. "segmentation": the house-segmentation PLY's vertex colours;
        "textured": the scan's `matterport_mesh/` OBJ with its textures, drawn in a second scene from the
        same cameras (depth, classes and instances always come from the segmentation mesh, which is
        what the labels are made of). `cull`: each view draws only the objects whose box meets its frustum
        (`in_frustum`); the others could give no pixel, so the pictures are the same, in less time on a big
        mesh (benchmarks/bench_scale.py). None: culling where the mesh has more than CULL_FACES faces (below,
        it buys nothing). The textured mesh is one body and is drawn whole."""
        import sapien

        if mesh not in MESH_SOURCES:
            raise ValueError(f"mesh must be one of {MESH_SOURCES}, got {mesh!r}")
        self.scan, self.rig, self.mesh = scan, rig, mesh
        self.textured_obj = None
        if mesh == "textured":
            from .scene.textured import find_textured_mesh

            self.textured_obj = find_textured_mesh(scan.root, scan.id) if scan.root is not None else None
            if self.textured_obj is None:
                where = scan.root / "v1" / "scans" / scan.id / "matterport_mesh" if scan.root else "(in memory)"
                raise InputError(f"scan {scan.id}: no textured mesh ({where} is missing): copy the scan's "
                                 "matterport_mesh folder there, or render with --mesh segmentation")
        try:
            sapien.render.set_camera_shader_dir(str(_vertex_colour_shader()))
            sapien.render.set_picture_format("Color", "r8g8b8a8unorm")      # uint8 straight from the GPU
            self.scene = sapien.Scene([sapien.render.RenderSystem()])
            self.tex_scene = sapien.Scene([sapien.render.RenderSystem()]) if self.textured_obj else None
        except RuntimeError as e:
            if "device" in str(e).lower():
                raise RenderDeviceError(f"{NO_DEVICE_HELP} (SAPIEN said: {e})") from None
            raise
        self._tmp = Path(tempfile.mkdtemp(prefix=f"ver_sim_{scan.id}_"))
        self._point_lights = []
        self.cull = bool(cull) if cull is not None else len(scan.mesh.faces) > CULL_FACES
        self._build(ambient, self.cull)
        args = ("rig", rig.width, rig.height, float(np.deg2rad(rig.vfov)), rig.near, rig.far)
        self.camera = self.scene.add_camera(*args)
        self.tex_camera = None
        if self.tex_scene is not None:
            self._add_lights(self.tex_scene, ambient)
            body = sapien.render.RenderBodyComponent()
            body.attach(sapien.render.RenderShapeTriangleMesh(str(self.textured_obj), [1.0, 1.0, 1.0]))  # its .mtl
            e = sapien.Entity()
            e.name = "textured_mesh"
            e.add_component(body)
            self.tex_scene.add_entity(e)
            self.tex_camera = self.tex_scene.add_camera(*args)

    @property
    def scene_digest(self) -> str:
        """The scan's digest, and with a textured mesh the bytes of its OBJ, MTL and textures too."""
        return pictures_digest(self.scan.digest, self.textured_obj)

    # ---- scene ------------------------------------------------------------------------
    def _add_lights(self, scene, ambient: float) -> None:
        """Ambient and two directional lights, and a point light under each region's ceiling; where there are more
        regions than the shader's MAX_POINT_LIGHTS, each viewpoint lights the nearest of them (`_light_near`)."""
        scene.set_ambient_light([ambient] * 3)
        scene.add_directional_light([0.3, 0.2, -1.0], [0.55, 0.55, 0.52], shadow=False)
        scene.add_directional_light([-0.4, -0.3, -0.6], [0.2, 0.2, 0.22], shadow=False)
        lights, where = [], []
        for r in self.scan.regions:
            top = r.floor_z + (r.height if r.height > 0 else 2.5)
            c = r.layout()[:2]
            where.append([float(c[0]), float(c[1]), float(top - 0.3)])
            lights.append(scene.add_point_light(where[-1], [1.2, 1.15, 1.05], shadow=False))
        self._point_lights.append((lights, np.array(where, np.float64).reshape(-1, 3)))

    @property
    def lights(self) -> str:
        """How the point lights are chosen (`lights_mode`), recorded in a dataset file's request."""
        return lights_mode(len(self.scan.regions))

    def _light_near(self, pos: np.ndarray) -> None:
        """Of more than MAX_POINT_LIGHTS point lights, turn on the nearest to `pos` and off the others (svulkan2
        would drop those past its limit in the scene's order, leaving the last rooms of a big house dark). Where the
        set changes, every light is turned off and the chosen ones on in the scene's order: the shader sums the lights
        in the order they were turned on, so a viewpoint's pictures do not depend on which viewpoint came before it
        (to the last bit: a scan rendered in parts by several workers is the scan rendered by one)."""
        for lights, where in self._point_lights:
            if len(lights) <= MAX_POINT_LIGHTS:
                continue
            on = np.zeros(len(lights), bool)
            on[np.argsort(np.linalg.norm(where - pos, axis=1), kind="stable")[:MAX_POINT_LIGHTS]] = True
            if [light.is_enabled for light in lights] == on.tolist():
                continue
            for light in lights:
                light.disable()
            for light, want in zip(lights, on):
                if want:
                    light.enable()

    def _build(self, ambient: float, cull: bool) -> None:
        import sapien

        scan = self.scan
        self._add_lights(self.scene, ambient)
        obj_cls = np.array([o.class_id for o in scan.objects], dtype=np.uint8)
        # entity per_scene_id -> instance / class (lights take ids too, so we keep our own map)
        max_id = 0
        entries = []
        self._bodies, lo, hi = [], [], []
        white = sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=0.9, specular=0.1)
        pieces = [(inst, j, p) for inst, m in scan.object_meshes().items()
                  for j, p in enumerate(chunks(m) if cull else [m])]
        for inst, j, m in pieces:
            path = self._tmp / f"obj_{inst + 1}_{j}.ply"
            path.write_bytes(_render_ply(m))
            body = sapien.render.RenderBodyComponent()
            body.attach(sapien.render.RenderShapeTriangleMesh(str(path), [1.0, 1.0, 1.0], white))
            e = sapien.Entity()
            e.name = f"object_{inst}_{j}"
            e.add_component(body)
            self.scene.add_entity(e)
            entries.append((e.per_scene_id, inst))
            self._bodies.append(body)
            lo.append(np.asarray(m["vertices"]).min(0))
            hi.append(np.asarray(m["vertices"]).max(0))
            max_id = max(max_id, e.per_scene_id)
        # lookup tables from the segmentation picture's entity id (0 = background; the last slot
        # catches ids of entities that are not objects, such as lights)
        self._lo, self._hi = np.array(lo, np.float64).reshape(-1, 3), np.array(hi, np.float64).reshape(-1, 3)
        self._shown = np.ones(len(self._bodies), bool)
        self._inst_lut = np.full(max_id + 2, -1, dtype=np.int32)
        self._cls_lut = np.zeros(max_id + 2, dtype=np.uint8)
        self._cls_lut[-1] = IGNORE
        for eid, inst in entries:
            self._inst_lut[eid] = inst
            c = obj_cls[inst] if inst >= 0 else IGNORE
            self._cls_lut[eid] = IGNORE if c == UNLABELED else c

    # ---- pictures ---------------------------------------------------------------------
    def camera_matrices(self, position: np.ndarray) -> dict[str, np.ndarray]:
        heads, elevs = self.rig.angles()
        return geometry.camera_matrices(np.asarray(position, np.float64), heads, elevs, self.rig.intrinsic)

    def render(self, viewpoint: str | np.ndarray, heading_offset: float = 0.0,
               textured_depth: bool = False) -> dict[str, np.ndarray]:
        """All views at a viewpoint id (or a world position [3]).

        Returns rgb uint8 [V,H,W,3], depth float32 [V,H,W] (0 = no hit), semantic uint8 [V,H,W]
        (our classes, 0 where nothing was hit), instance int32 [V,H,W] (.house object index, -1 where
        nothing was hit), intrinsic_cv [V,3,3], extrinsic_cv [V,3,4], cam2world_gl [V,4,4]; with
        `textured_depth` (a textured renderer) also the textured mesh's own depth, depth_textured [V,H,W].
        """
        pos = self.scan.viewpoint_position(viewpoint) if isinstance(viewpoint, str) else np.asarray(viewpoint, np.float64)
        heads, elevs = self.rig.angles()
        heads = heads + heading_offset
        mats = geometry.camera_matrices(pos, heads, elevs, self.rig.intrinsic)
        self._light_near(pos)
        v, h, w = len(heads), self.rig.height, self.rig.width
        rgb = np.empty((v, h, w, 3), np.uint8)
        depth = np.empty((v, h, w), np.float32)
        inst = np.empty((v, h, w), np.int32)
        semantic = np.empty((v, h, w), np.uint8)
        last = len(self._inst_lut) - 1
        extra = {}
        if textured_depth:
            if self.tex_camera is None:
                raise ValueError("textured_depth needs a Renderer(mesh='textured')")
            extra["depth_textured"] = np.empty((v, h, w), np.float32)
        for i in range(v):
            pose = _sapien_pose(mats["cam2world_gl"][i] @ np.diag([1.0, -1.0, -1.0, 1.0]))
            if self.cull:
                self._show(in_frustum(self._lo, self._hi, mats["cam2world_gl"][i], self.rig))
            self.camera.entity.set_pose(pose)
            self.scene.update_render()           # a re-posed camera needs it (sim_render.md §1.4)
            self.camera.take_picture()
            if self.tex_camera is None:
                rgb[i] = self.camera.get_picture("Color")[..., :3]
            else:
                self.tex_camera.entity.set_pose(pose)
                self.tex_scene.update_render()
                self.tex_camera.take_picture()
                rgb[i] = self.tex_camera.get_picture("Color")[..., :3]
                if textured_depth:
                    _depth(self.tex_camera, extra["depth_textured"][i])
            _depth(self.camera, depth[i])
            ids = np.minimum(self.camera.get_picture("Segmentation")[..., 1], last)
            np.take(self._inst_lut, ids, out=inst[i])      # entity id -> .house object index (0 -> -1)
            np.take(self._cls_lut, ids, out=semantic[i])   # entity id -> our class (0 -> 0)
        return {"rgb": rgb, "depth": depth, "semantic": semantic, "instance": inst, **mats, **extra}

    def _show(self, keep: np.ndarray) -> None:
        """Draw the objects in `keep` (bool, one an object body) and none of the others."""
        for k in np.flatnonzero(keep != self._shown):
            self._bodies[k].visibility = 1.0 if keep[k] else 0.0     # 0: svulkan2 draws nothing of the body
        self._shown = keep

    def sapien_camera_matrices(self) -> dict[str, np.ndarray]:
        """SAPIEN's own matrices of the camera as last posed (for checking our conventions)."""
        return {"intrinsic_cv": self.camera.get_intrinsic_matrix(), "extrinsic_cv": self.camera.get_extrinsic_matrix(),
                "cam2world_gl": self.camera.get_model_matrix()}

    def close(self) -> None:
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


CHUNK, CHUNK_FACES = 2.0, 2048     # culled meshes: an object of more faces is cut into pieces of CHUNK metres
CULL_FACES = 100_000                # Renderer(cull=None) culls meshes of more faces (bench_scale.py: at 100 k faces
                                    # culled and unculled views cost the same)


def chunks(m: dict[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """An object's mesh (Scan.object_meshes' form) as pieces that a frustum can cull one by one: its faces grouped
    by the CHUNK-metre cell of their centroid, where it has more than CHUNK_FACES faces and spans more than a cell;
    else the mesh itself. The pieces hold every face once, with its own vertices, normals and colours."""
    v, f = m["vertices"], m["faces"]
    if len(f) <= CHUNK_FACES or np.ptp(v, axis=0).max() <= CHUNK:
        return [m]
    cell = np.floor(v[f].mean(1) / CHUNK).astype(np.int64)
    _, group = np.unique(cell, axis=0, return_inverse=True)
    return list(split_mesh(m, group.ravel()).values())


MAX_POINT_LIGHTS = 10              # the point lights SAPIEN 3.0's default shader draws (NUM_POINT_LIGHTS)


def lights_mode(regions: int) -> str:
    """'all' where a scan's regions' point lights fit the shader, else each viewpoint's nearest MAX_POINT_LIGHTS."""
    return "all" if regions <= MAX_POINT_LIGHTS else f"nearest {MAX_POINT_LIGHTS}"


CULL_MARGIN = np.deg2rad(1.0)       # each side of the frustum widened by this angle: never cull what a pixel shows


def in_frustum(lo: np.ndarray, hi: np.ndarray, cam2world_gl: np.ndarray, rig: CameraRig) -> np.ndarray:
    """(N,) bool: which axis-aligned boxes [lo, hi] (N, 3) meet the view frustum of a camera (OpenGL axes: looking
    along -z, y up) with the rig's field of view, widened by CULL_MARGIN, from the near plane on. A box outside
    one of the five planes (its corner furthest along the plane's inward normal is behind it) cannot be seen."""
    k = rig.intrinsic
    ax = np.arctan(rig.width / 2 / k[0, 0]) + CULL_MARGIN       # half-angles, horizontal and vertical
    ay = np.arctan(rig.height / 2 / k[1, 1]) + CULL_MARGIN
    inward = np.array([[np.cos(ax), 0, -np.sin(ax)], [-np.cos(ax), 0, -np.sin(ax)],
                       [0, np.cos(ay), -np.sin(ay)], [0, -np.cos(ay), -np.sin(ay)], [0, 0, -1.0]])
    r, t = cam2world_gl[:3, :3], cam2world_gl[:3, 3]
    n = inward @ r.T                                             # the normals in the world
    d = -(n @ t)
    d[4] -= rig.near                                             # the near plane is rig.near ahead of the camera
    far_corner = np.where(n[None] > 0, hi[:, None], lo[:, None])    # (N, 5, 3): each plane's furthest corner
    return ((far_corner * n[None]).sum(-1) + d[None] >= 0).all(1)


def pictures_digest(scene_digest: str, textured_obj: Path | None) -> str:
    """What the pictures are made from: the scan's digest, and with a textured mesh the sha256 of it and
    the bytes of its OBJ, MTL and textures."""
    if textured_obj is None:
        return scene_digest
    from .scene.textured import textured_files

    h = hashlib.sha256(scene_digest.encode())
    for f in textured_files(Path(textured_obj)):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _depth(camera, out: np.ndarray) -> None:
    """Metres along the camera's z into `out`, 0 where nothing was hit. SAPIEN's Position picture is in
    OpenGL camera axes (depth = -z); its w is the z-buffer, 1 where nothing was hit."""
    p = camera.get_picture("Position")
    np.negative(p[..., 2], out=out)
    out[p[..., 3] >= 1.0] = 0.0


def panorama(views: np.ndarray, rig: CameraRig, elevation_row: int | None = None) -> np.ndarray:
    """Tile views [V,H,W,(3)] into rows of elevations (top row = highest) and columns of headings."""
    n_e = len(rig.elevations)
    rows = []
    for e in reversed(range(n_e)) if elevation_row is None else [elevation_row]:
        rows.append(np.concatenate([views[e * rig.headings + k] for k in range(rig.headings)], axis=1))
    return np.concatenate(rows, axis=0)
