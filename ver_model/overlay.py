"""A perception model's prediction at one viewpoint, in numpy, as the viewer draws it beside the ground truth.

The viewer (ver_sim/viewer.py) knows nothing of torch or of this package: `ver-viewer --ckpt` (ver_cli/viewer.py)
hands it a `PerceptionOverlay`, a callable from the rendered views of a viewpoint to its occupancy, boxes and
layout at one level of the volume."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ver_sim.categories import OBJECT_CLASSES
from ver_sim.geometry import GridSpec
from ver_sim.scene.errors import InputError

from .data import heading_views
from .encoder import level_shapes
from .perception import VERPerception, load_perception
from .train.perception import decode_detections


class PerceptionOverlay:
    """`overlay(views, position, spec)`: the model's prediction at `spec`'s level, or None where the model has
    no level of that shape. views: the rendered views of one viewpoint (rgb (V, H, W, 3) uint8, intrinsic_cv
    (V, 3, 3), extrinsic_cv (V, 4, 4)); position: the viewpoint's (3,) world position. Returns occupancy
    (Z, Y, X) uint8 classes, boxes (N, 7) with score >= `min_score` and their classes, layout (7,), all in the
    volume frame."""

    def __init__(self, model: VERPerception, min_score: float = 0.3, views: list[int] | None = None):
        """views: the indices of the views the model reads (its model.heading_stride; None: all of them)."""
        self.model, self.min_score, self.views = model.eval(), min_score, views
        self.shapes = [tuple(s) for s in level_shapes(model.cfg.model)]

    @classmethod
    def load(cls, path, views=None) -> PerceptionOverlay:
        """The model of perception checkpoint `path`; `views`, a rendered <scan>.h5 it will read, must have been
        rendered with the rig the model was trained on where the checkpoint records it."""
        model = load_perception(path)
        stride, picked = int(model.cfg.model.heading_stride), None
        if views is not None and Path(views).exists():
            from ver_sim.dataset import open_h5, recorded_rig

            from .provenance import check_rig

            with open_h5(views) as f:
                rig = recorded_rig(f)
            check_rig(path, model, rig, f"the views of {views}", "give --views rendered with its rig "
                      "(scripts/render_dataset.py --width --height --headings --elevations) or the checkpoint "
                      "trained on these")
            if stride > 1:
                if rig is None:
                    raise InputError(f"{views}: records no camera rig, and {path} reads every {stride}-th heading "
                                     "(model.heading_stride): render the views again with scripts/render_dataset.py")
                if int(rig["headings"]) % stride:
                    raise InputError(f"{views}: its {rig['headings']} headings are not a multiple of {path}'s "
                                     f"model.heading_stride {stride}: render views with a multiple of it")
                picked = heading_views(int(rig["headings"]), len(rig["elevations"]), stride)
        return cls(model, views=picked)

    def __call__(self, views: dict, position: np.ndarray, spec: GridSpec) -> dict | None:
        if tuple(spec.shape) not in self.shapes:
            return None
        if self.views is not None:
            views = {k: np.asarray(views[k])[self.views] for k in ("rgb", "intrinsic_cv", "extrinsic_cv")}
        batch = {"rgb": torch.from_numpy(np.asarray(views["rgb"]))[None],
                 "intrinsic_cv": torch.from_numpy(np.asarray(views["intrinsic_cv"], np.float32))[None],
                 "extrinsic_cv": torch.from_numpy(np.asarray(views["extrinsic_cv"], np.float32))[None],
                 "position": torch.from_numpy(np.asarray(position, np.float32))[None]}
        with torch.no_grad():
            out = self.model(batch)
        level = self.shapes.index(tuple(spec.shape))
        occ = self.model.classes(out["occupancy"][level])[0].numpy().astype(np.uint8)
        boxes, cls, _ = decode_detections(out["det_logits"][0], out["det_boxes"][0], self.min_score)
        return {"occupancy": occ, "boxes": boxes, "box_classes": cls + OBJECT_CLASSES[0],
                "layout": out["layout"][0].numpy()}
