"""The interactive viewer (viser): a scan, its graph, views, labels, predictions and episodes.

    viewer = SceneViewer(viser.ViserServer(host="127.0.0.1"), root, scan, views=..., predictor=..., episodes=...)

Scene tree (node names are stable; tests and the HTML export rely on them):
- /mesh/colour, /mesh/classes: the house mesh (ceilings left out, so the rooms are seen from above) in
  its vertex colours or in class colours (GUI "mesh").
- /graph/edges, /graph/viewpoints/<vid>: the navigation graph; click a viewpoint to select it.
- /viewpoint/frustum/<i>: the selected viewpoint's cameras with their rendered pictures; the GUI shows
  the picture and the depth of the view picked with the "view" slider.
- /gt/occupancy/<class>: ground-truth occupancy of the selected viewpoint at the level picked in the
  GUI, one batched set of cubes per class (GUI checkboxes toggle classes); /gt/boxes/<k>, /gt/layout.
- /pred/...: the same from a perception checkpoint, drawn beside the ground truth (shifted along +x
  by the volume's width plus 1 m) so both are seen at once.
- /episode/reference, /episode/path, /episode/p3d, /episode/memory/...: an episode played back with
  the "step" slider: the reference path (green), the path taken so far (red), the volume-state
  heatmap p3d averaged over z at that step, the memory graph (visited nodes dark, observed light) and
  the fused action probabilities p_hat as labels.
Frames: world (z up), as docs/design.md ("World and viewpoints", "Cameras"); camera frustums use OpenCV's
convention, as viser does.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from . import geometry
from .categories import CLASS_COLORS, CLASS_NAMES, EMPTY, IGNORE
from .scene.scan import Scan

CEILING = CLASS_NAMES.index("ceiling")
REF_COLOUR = (40, 170, 60)
PATH_COLOUR = (220, 40, 40)


def box_corners_lines(box: np.ndarray) -> np.ndarray:
    """A yaw box [7] -> its 12 edges as line segments (12, 2, 3)."""
    c = geometry.box_corners(np.asarray(box, np.float64)[None])[0]          # (8, 3)
    edges = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.stack([[c[a], c[b]] for a, b in edges]).astype(np.float32)


def _cube():
    v = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], np.float32)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                  [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32)
    return v, f


def load_trajectories(path: str | Path) -> tuple[list[dict], dict]:
    """(records, traces) of an evaluate.py <agent>_trajectories.json and the <agent>_trace.json beside it
    (empty where there is none), checked before the viewer draws anything: a file that is not JSON, not a
    list of records, or a record without a string `instr_id` or a non-empty `trajectory` of viewpoint ids
    ([vid, heading, elevation] or vid) is a SceneFormatError naming the file, the record and the field."""
    from .evaluation import load_results
    from .scene.errors import SceneFormatError

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trajectories file (write one with scripts/evaluate.py)")
    results = load_results(path)                     # valid JSON and a list, else a SceneFormatError
    fix = "give an evaluate.py <agent>_trajectories.json"
    for i, r in enumerate(results):
        if not isinstance(r, dict):
            raise SceneFormatError(path, f"record {i}", f"expected an object, got {type(r).__name__}", fix)
        for key in ("instr_id", "trajectory"):
            if key not in r:
                raise SceneFormatError(path, f"record {i}", f"no {key!r}", fix)
        if not isinstance(r["instr_id"], (str, int)) or isinstance(r["instr_id"], bool):
            raise SceneFormatError(path, f"record {i}", f"'instr_id' {r['instr_id']!r} is not an episode id", fix)
        traj = r["trajectory"]
        if not isinstance(traj, list) or not traj:
            raise SceneFormatError(path, f"record {i}", "'trajectory' is not a non-empty list of viewpoints", fix)
        for k, t in enumerate(traj):
            vid = t[0] if isinstance(t, list) and t else t
            if not isinstance(vid, str):
                raise SceneFormatError(path, f"record {i} trajectory[{k}]", f"{t!r} is not a viewpoint id "
                                       "(or [viewpoint, heading, elevation])", fix)
    trace_path = path.with_name(path.name.replace("_trajectories.json", "_trace.json"))
    traces = {}
    if trace_path.exists() and trace_path != path:
        try:
            traces = json.loads(trace_path.read_text())
        except json.JSONDecodeError as e:
            raise SceneFormatError(trace_path, f"line {e.lineno}", f"not valid JSON: {e.msg}",
                                   "run evaluate.py --trace again, or remove it") from None
        if not isinstance(traces, dict) or not all(isinstance(v, list) for v in traces.values()):
            raise SceneFormatError(trace_path, "", "expected an object of {instr_id: [steps]}",
                                   "run evaluate.py --trace again, or remove it")
    return results, traces


def depth_image(depth: np.ndarray, max_depth: float = 8.0) -> np.ndarray:
    """Depth (H, W) metres -> a grey picture (near = light, no hit = black)."""
    d = np.clip(depth / max_depth, 0, 1)
    img = (255 * (1 - d)).astype(np.uint8)
    img[depth <= 0] = 0
    return np.repeat(img[..., None], 3, -1)


class SceneViewer:
    """Builds and updates the viser scene for one scan. Arguments:
    root: the benchmark or Matterport3D root; views: a folder of rendered <scan>.h5 (render_dataset.py)
    or None to render live with SAPIEN; predictor: the predictions drawn beside the ground truth (needs
    `views`), a callable (views of a viewpoint, its position, a GridSpec) -> dict of occupancy, boxes,
    box_classes and layout in the volume frame, or None where it has no such level (ver_model.overlay's
    PerceptionOverlay; the viewer itself never imports the model);
    episodes: trajectories of scripts/evaluate.py (<agent>_trajectories.json), with its
    <agent>_trace.json beside it when there is one; dataset/split: the episodes' reference paths."""

    def __init__(self, server, root: str | Path, scan: str, views: str | Path | None = None,
                 predictor=None, episodes: str | Path | None = None,
                 dataset: str = "r2r", split: str = "val_unseen", level: int = 1):
        self.server, self.root = server, Path(root)
        self.scan = Scan.load(self.root, scan)
        self.views = Path(views) / f"{scan}.h5" if views else None
        if self.views is not None and not self.views.exists():
            raise FileNotFoundError(f"{self.views}: no rendered views for scan {scan} (run scripts/render_dataset.py)")
        self._renderer = None
        self._labels = None
        if predictor is not None and self.views is None:
            raise ValueError("--ckpt needs --views: the model reads the rendered views it was trained on")
        self.predictor = predictor
        self.level = level
        self.selected: str | None = None
        self.episodes: list[dict] = []
        self.traces: dict = {}
        if episodes:
            self._load_episodes(Path(episodes), dataset, split)
        self._build_static()
        self._build_gui()

    # ---- data -------------------------------------------------------------------------
    def _load_episodes(self, path: Path, dataset: str, split: str):
        from .episodes import load_split

        results, self.traces = load_trajectories(path)
        eps = {e.instr_id: e for e in load_split(self.root, dataset, split)}
        for r in results:
            e = eps.get(str(r.get("instr_id")))
            if e is None or e.scan != self.scan.id:
                continue
            path_taken = [t[0] if isinstance(t, (list, tuple)) else t for t in r["trajectory"]]
            self.episodes.append({"instr_id": e.instr_id, "instruction": e.instruction, "reference": e.path,
                                  "path": path_taken, "trace": self.traces.get(e.instr_id, [])})

    def label_maker(self):
        if self._labels is None:
            from .labels import LabelMaker

            self._labels = LabelMaker(self.scan, cache_dir=self.root / "cache")
        return self._labels

    def render(self, vid: str) -> dict[str, np.ndarray]:
        """The viewpoint's pictures and cameras: from the rendered dataset, else rendered live."""
        if self.views is not None:
            from .dataset import read_viewpoint

            return read_viewpoint(self.views, vid, ("rgb", "depth", "intrinsic_cv", "extrinsic_cv"))
        if self._renderer is None:
            from .render import Renderer

            self._renderer = Renderer(self.scan)
        return self._renderer.render(vid)

    # ---- static scene -----------------------------------------------------------------
    def _build_static(self):
        import trimesh

        sc = self.server.scene
        m = self.scan.mesh
        cls = self.scan.face_classes
        keep = cls != CEILING                  # a doll's house: without ceilings the rooms are seen from above
        # one mesh a storey (the .house L lines; a face belongs to the storey its centre stands in, lifted 0.15 m so
        # that the underside of a floor goes with the floor), so that the storey selector can hide those above
        from .viz import storey_ranges

        self.storeys = storey_ranges(self.scan) if len(self.scan.house.levels) > 1 else [(-np.inf, np.inf)]
        floors = np.array([lo for lo, _ in self.storeys])
        face_storey = np.clip(np.searchsorted(floors, m.vertices[m.faces].mean(1)[:, 2] + 0.15, side="right") - 1, 0, None)
        self.mesh_colour, self.mesh_classes = [], []
        for k in range(len(self.storeys)):
            sel = keep & (face_storey == k)
            suffix = "" if len(self.storeys) == 1 else f"/storey{k}"
            colour = trimesh.Trimesh(m.vertices, m.faces[sel], vertex_colors=m.colors, process=False)
            self.mesh_colour.append(sc.add_mesh_trimesh("/mesh/colour" + suffix, colour))
            classes = trimesh.Trimesh(m.vertices, m.faces[sel], face_colors=CLASS_COLORS[cls[sel]], process=False)
            self.mesh_classes.append(sc.add_mesh_trimesh("/mesh/classes" + suffix, classes, visible=False))
        g = self.scan.graph.graph
        pos = {v: np.asarray(g.nodes[v]["position"], np.float32) for v in g.nodes}
        self.viewpoint_storey = {v: int(np.clip(np.searchsorted(floors, p[2] - 0.5, side="right") - 1, 0, None))
                                 for v, p in pos.items()}
        segs = np.array([[pos[u], pos[v]] for u, v in g.edges], np.float32).reshape(-1, 2, 3)
        sc.add_line_segments("/graph/edges", segs, (30, 30, 30), thickness=0.03)
        self.viewpoint_nodes = {}
        for v in g.nodes:
            h = sc.add_icosphere(f"/graph/viewpoints/{v}", radius=0.12, color=(20, 60, 200), position=pos[v])
            h.on_click(lambda ev, vid=v: self.select(vid))
            self.viewpoint_nodes[v] = h
        self.positions = pos
        lo, hi = m.vertices.min(0), m.vertices.max(0)
        centre = (lo + hi) / 2
        self.server.initial_camera.position = tuple(centre + np.array([0.0, -0.35 * (hi[1] - lo[1]) - 1, 1.1 * max(hi[:2] - lo[:2]) + 4]))
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        ref = self.episodes[0]["reference"] if self.episodes else None
        self._build_paths(ref)

    def _build_paths(self, ref):
        if ref:
            pts = np.array([[self.positions[a], self.positions[b]] for a, b in zip(ref[:-1], ref[1:])], np.float32)
            self.server.scene.add_line_segments("/episode/reference", pts + [0, 0, 0.05], REF_COLOUR, thickness=0.08)

    # ---- GUI --------------------------------------------------------------------------
    def _build_gui(self):
        gui = self.server.gui
        gui.add_markdown(f"**VER-Sim** · scan `{self.scan.id}` · {len(self.positions)} viewpoints")
        self.g_mesh = gui.add_dropdown("mesh", ("colour", "classes", "hidden"), initial_value="colour")
        self.g_mesh.on_update(lambda _: self._update_mesh())
        self.g_storey = None
        if len(self.storeys) > 1:              # show a storey and those below it, with its viewpoints
            self.g_storey = gui.add_dropdown("storey", ("all", *map(str, range(len(self.storeys)))), initial_value="all")
            self.g_storey.on_update(lambda _: self._update_mesh())
        self.g_vp = gui.add_dropdown("viewpoint", tuple(sorted(self.positions)), initial_value=sorted(self.positions)[0])
        self.g_vp.on_update(lambda _: self.select(self.g_vp.value))
        n_views = 36
        self.g_view = gui.add_slider("view", 0, n_views - 1, 1, 0)
        self.g_view.on_update(lambda _: self._update_view_images())
        self.g_rgb = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="picture")
        self.g_depth = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="depth")
        self.g_level = gui.add_dropdown("occupancy level", tuple(g.key() for g in geometry.VER_LEVELS),
                                        initial_value=geometry.VER_LEVELS[self.level].key())
        self.g_level.on_update(lambda _: self._update_labels())
        with gui.add_folder("classes"):
            self.g_classes = {c: gui.add_checkbox(CLASS_NAMES[c], CLASS_NAMES[c] not in ("floor", "ceiling"))
                              for c in range(1, len(CLASS_NAMES))}
        for cb in self.g_classes.values():
            cb.on_update(lambda _: self._update_class_visibility())
        self.g_boxes = gui.add_checkbox("boxes and layout", True)
        self.g_boxes.on_update(lambda _: self._update_class_visibility())
        if self.episodes:
            with gui.add_folder("episode"):
                self.g_ep = gui.add_dropdown("episode", tuple(e["instr_id"] for e in self.episodes),
                                             initial_value=self.episodes[0]["instr_id"])
                self.g_step = gui.add_slider("step", 0, 15, 1, 0)
                self.g_text = gui.add_markdown("")
            self.g_ep.on_update(lambda _: self.show_episode(self.g_ep.value, 0))
            self.g_step.on_update(lambda _: self.show_episode(self.g_ep.value, int(self.g_step.value)))
            self.show_episode(self.episodes[0]["instr_id"], 0)

    def _update_mesh(self):
        top = len(self.storeys) - 1 if self.g_storey is None or self.g_storey.value == "all" else int(self.g_storey.value)
        for k, (colour, classes) in enumerate(zip(self.mesh_colour, self.mesh_classes)):
            colour.visible = self.g_mesh.value == "colour" and k <= top
            classes.visible = self.g_mesh.value == "classes" and k <= top
        every = self.g_storey is None or self.g_storey.value == "all"
        for v, h in self.viewpoint_nodes.items():
            h.visible = every or self.viewpoint_storey[v] == top

    # ---- a viewpoint --------------------------------------------------------------------
    def select(self, vid: str):
        """Show the viewpoint's cameras, pictures and labels (and predictions)."""
        import viser.transforms as vtf

        self.selected = vid
        if self.g_vp.value != vid:
            self.g_vp.value = vid
        for h in self.viewpoint_nodes.values():
            h.color = (20, 60, 200)
        self.viewpoint_nodes[vid].color = (250, 160, 0)
        self._views = self.render(vid)
        k, ext = self._views["intrinsic_cv"], self._views["extrinsic_cv"]
        v, h, w = self._views["rgb"].shape[:3]
        self.g_view.max = v - 1
        for i in range(v):
            r, t = ext[i][:3, :3], ext[i][:3, 3]
            c2w_r, c2w_t = r.T, -r.T @ t
            fov = 2 * np.arctan2(h / 2, k[i][1, 1])
            self.server.scene.add_camera_frustum(f"/viewpoint/frustum/{i}", fov=float(fov), aspect=w / h, scale=0.25,
                                                 image=self._views["rgb"][i], wxyz=vtf.SO3.from_matrix(c2w_r).wxyz,
                                                 position=c2w_t)
        self._update_view_images()
        self._update_labels()

    def _update_view_images(self):
        if self.selected is None:
            return
        i = min(int(self.g_view.value), len(self._views["rgb"]) - 1)
        self.g_rgb.image = self._views["rgb"][i]
        self.g_depth.image = depth_image(self._views["depth"][i])

    def _update_labels(self):
        if self.selected is None:
            return
        spec = next(g for g in geometry.VER_LEVELS if g.key() == self.g_level.value)
        centre = self.scan.viewpoint_position(self.selected)
        lab = self.label_maker().at(centre, (spec,))
        self._draw_volume("/gt", lab.occupancy[spec.key()], spec, centre, lab.boxes, lab.box_classes, lab.layout)
        if self.predictor is not None:
            pred = self.predictor(self._views, self.scan.viewpoint_position(self.selected), spec)
            if pred is None:                  # no such level in the model: the last level's prediction goes
                self._clear("/pred")
            else:
                shift = (spec.hi[0] - spec.lo[0] + 1.0, 0.0, 0.0)
                self._draw_volume("/pred", pred["occupancy"], spec, centre, pred["boxes"], pred["box_classes"],
                                  pred["layout"], offset=shift)
        self._update_class_visibility()

    def _draw_volume(self, root: str, occ: np.ndarray, spec, centre, boxes, box_classes, layout, offset=(0.0, 0.0, 0.0)):
        sc = self.server.scene
        self._clear(root)
        verts, faces = _cube()
        size = (np.array(spec.hi) - np.array(spec.lo)) / np.array(spec.shape[::-1])
        origin = np.asarray(centre) + np.asarray(offset)
        for c in np.unique(occ):
            if c in (EMPTY, IGNORE):
                continue
            z, y, x = np.nonzero(occ == c)
            pts = np.array(spec.lo) + (np.stack([x, y, z], 1) + 0.5) * size + origin
            sc.add_batched_meshes_simple(f"{root}/occupancy/{CLASS_NAMES[c]}", verts * size.astype(np.float32), faces,
                                         batched_wxyzs=np.tile([1.0, 0, 0, 0], (len(pts), 1)),
                                         batched_positions=pts.astype(np.float32), batched_colors=CLASS_COLORS[c],
                                         lod="off")
        for j, (b, c) in enumerate(zip(boxes, box_classes)):
            b = np.array(b, np.float64)
            b[:3] += origin
            sc.add_line_segments(f"{root}/boxes/{j}", box_corners_lines(b), tuple(int(x) for x in CLASS_COLORS[int(c)]),
                                 thickness=0.03)
        if np.any(np.asarray(layout)[3:6] > 0):
            b = np.array(layout, np.float64)
            b[:3] += origin
            sc.add_line_segments(f"{root}/layout", box_corners_lines(b), (250, 120, 0), thickness=0.05)

    def _clear(self, root: str) -> None:
        """Remove every node under `root` (removing a parent removes its children)."""
        nodes = self.server.scene._handle_from_node_name
        for name in sorted(n for n in nodes if n.startswith(root + "/")):
            if name in nodes:
                nodes[name].remove()

    def _update_class_visibility(self):
        sc = self.server.scene
        for name, h in list(sc._handle_from_node_name.items()):
            parts = name.split("/")
            if len(parts) == 4 and parts[2] == "occupancy" and parts[1] in ("gt", "pred"):
                c = CLASS_NAMES.index(parts[3])
                h.visible = bool(self.g_classes[c].value)
            elif len(parts) >= 3 and parts[2] in ("boxes", "layout") and parts[1] in ("gt", "pred"):
                h.visible = bool(self.g_boxes.value)

    # ---- an episode ---------------------------------------------------------------------
    def show_episode(self, instr_id: str, step: int):
        """Draw the episode up to `step`: the reference, the path so far, p3d, the memory graph, p_hat."""
        sc = self.server.scene
        ep = next(e for e in self.episodes if e["instr_id"] == instr_id)
        trace = ep["trace"]
        n_steps = max(len(trace), 1)
        if self.g_step.max != n_steps - 1:
            self.g_step.max = max(n_steps - 1, 1)
        step = min(step, n_steps - 1)
        self._clear("/episode")
        self._build_paths(ep["reference"])
        if trace:
            upto = [trace[0]["viewpoint"]] + [t["choice"] for t in trace[:step]]
            # the taken path between decisions: the env walks the shortest observed route of each jump
            path = ep["path"][: ep["path"].index(upto[-1]) + 1] if upto[-1] in ep["path"] else upto
        else:
            path = ep["path"]
        if len(path) > 1:
            pts = np.array([[self.positions[a], self.positions[b]] for a, b in zip(path[:-1], path[1:])], np.float32)
            sc.add_line_segments("/episode/path", pts + [0, 0, 0.1], PATH_COLOUR, thickness=0.06)
        text = f"**{instr_id}**: {ep['instruction']}"
        if trace:
            t = trace[step]
            here = self.positions[t["viewpoint"]]
            if t.get("p3d_mean_z") is not None:
                ph = np.asarray(t["p3d_mean_z"], np.float32)
                ny, nx = ph.shape
                lo, hi = (-6.0, -6.0), (6.0, 6.0)
                yy, xx = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
                pts = np.stack([lo[0] + (xx + 0.5) * (hi[0] - lo[0]) / nx, lo[1] + (yy + 0.5) * (hi[1] - lo[1]) / ny,
                                np.full_like(xx, -1.3, dtype=np.float64)], -1).reshape(-1, 3) + here
                v = (ph / max(ph.max(), 1e-9)).reshape(-1)
                col = np.stack([255 * v, 60 * (1 - v), 255 * (1 - v)], -1).astype(np.uint8)
                sc.add_point_cloud("/episode/p3d", pts.astype(np.float32), col, point_size=(hi[0] - lo[0]) / nx * 0.5,
                                   point_shape="square")
            for a, b in t["edges"]:
                sc.add_line_segments(f"/episode/memory/edges/{a}_{b}",
                                     np.array([[self.positions[a], self.positions[b]]], np.float32) + [0, 0, 0.3],
                                     (120, 120, 220), thickness=0.02)
            for node, p in zip(t["nodes"], t["p_hat"]):
                visited = node in t["visited"]
                sc.add_icosphere(f"/episode/memory/nodes/{node}", radius=0.08 + 0.25 * p,
                                 color=(40, 40, 120) if visited else (160, 160, 240),
                                 position=self.positions[node] + np.array([0, 0, 0.3]))
                sc.add_label(f"/episode/memory/p_hat/{node}", f"{p:.2f}", position=self.positions[node] + np.array([0, 0, 0.6]))
            text += f"\n\nstep {step}: at `{t['viewpoint'][:8]}`, chose `{t['choice'][:8]}`" + \
                (" (STOP)" if t["choice"] == t["viewpoint"] else "")
        self.g_text.content = text

    def close(self):
        if self._renderer is not None:
            self._renderer.close()


def warn_if_public(host: str) -> None:
    if host not in ("127.0.0.1", "localhost", "::1"):
        warnings.warn(f"the viewer listens on {host}: anyone who can reach this machine can see the scene", stacklevel=2)
