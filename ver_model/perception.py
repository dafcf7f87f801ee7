"""VERPerception: backbone -> environment encoder -> occupancy, detection and layout heads, and the
multi-task criterion. Everything takes plain tensors from ver_sim's arrays; nothing here knows SAPIEN."""
from __future__ import annotations

import torch
from torch import nn

from ver_sim.categories import NUM_CLASSES, OBJECT_CLASSES
from ver_sim.fusion import OBSERVED

from .backbone import build_backbone
from .cva import volume_frame_extrinsics
from .encoder import VEREncoder, level_shapes
from .heads.image_semantic import ImageSemanticHead, image_semantic_loss
from .heads.occupancy import OccupancyHead
from .heads.query import (CentreHeatmapHead, DeformableQueryHead, QueryHead, centre_heatmap_targets, heatmap_seeds,
                          objectness_seeds, transfusion_scores)
from .losses import detection_loss, layout_loss, occupancy_classes, occupancy_loss
from .state import centernet_focal

N_DET_CLASSES = len(OBJECT_CLASSES)      # detection classes 0..10 = our classes 6..16


class VERPerception(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        m = cfg.model
        self.cfg = cfg
        self.backbone = build_backbone(m)
        self.encoder = VEREncoder(m)
        self.shapes = level_shapes(m)
        self.occ = OccupancyHead(m.dim, len(self.shapes))
        # where a split model calls a cell occupied (p_occ > this): 0.5, the decision it is trained for, unless its
        # checkpoint carries a threshold chosen on held-out houses (scripts/fit_threshold.py --save-best)
        self.occupied_above = 0.5
        self.train_data = None       # load_perception: what the checkpoint records of its training data (its rig)
        # one detection head and one layout head, shared by the levels they are supervised at
        if m.det_seeds not in ("learned", "occupancy", "oracle", "heatmap"):
            raise ValueError(f"model.det_seeds must be learned, occupancy, oracle or heatmap, got {m.det_seeds!r}")
        if m.det_seeds != "learned" and m.box_head != "deformable":
            raise ValueError(f"model.det_seeds={m.det_seeds} seeds the deformable head's reference points: "
                             "it needs model.box_head=deformable")
        if m.box_head == "deformable":
            self.det = DeformableQueryHead(m.dim, m.det_queries, N_DET_CLASSES, m.decoder_layers, m.heads, m.points,
                                           m.ffn_dim, m.lo, m.hi, m.queries, m.dropout,
                                           seeded=m.det_seeds != "learned",
                                           seed_classes=N_DET_CLASSES if m.det_seeds == "heatmap" else 0)
            self.layout = DeformableQueryHead(m.dim, 1, 0, m.decoder_layers, m.heads, m.points, m.ffn_dim, m.lo, m.hi,
                                              m.queries, m.dropout, prior_size=4.0)
        elif m.box_head == "dense":
            self.det = QueryHead(m.dim, m.det_queries, N_DET_CLASSES, m.decoder_layers, m.heads, m.ffn_dim, m.lo, m.hi,
                                 m.dropout)
            self.layout = QueryHead(m.dim, 1, 0, m.decoder_layers, m.heads, m.ffn_dim, m.lo, m.hi, m.dropout,
                                    prior_size=4.0)
        else:
            raise ValueError(f"model.box_head must be deformable or dense, got {m.box_head!r}")
        self.image_semantic = ImageSemanticHead(m.dim) if m.image_semantic else None
        if m.semantic_lift and not m.image_semantic:
            raise ValueError("model.semantic_lift lifts the 2D head's classes: it needs model.image_semantic=true")
        # det_seeds=heatmap: CenterPoint's centre heatmap, shared by the levels like the box head
        self.centre = CentreHeatmapHead(m.dim, N_DET_CLASSES) if m.det_seeds == "heatmap" else None
        self.register_buffer("class_weights", torch.ones(NUM_CLASSES))   # set from the training labels (LossConfig.class_weights)

    @property
    def box_levels(self) -> list[int]:
        """The levels detection and layout are supervised at; the last one is the one evaluated."""
        n = len(self.shapes)
        if self.cfg.model.det_all_levels:
            return list(range(n))
        lvl = self.cfg.model.det_level
        if not -n <= lvl < n:
            raise ValueError(f"model.det_level {lvl} is outside the {n} levels")
        return [lvl % n]

    def encode(self, rgb, intrinsic, extrinsic, position, max_level: int | None = None, depth=None,
               return_maps: bool = False):
        """rgb (B, V, H, W, 3) uint8, intrinsic (B, V, 3, 3), extrinsic (B, V, 3, 4) world -> camera,
        position (B, 3), depth (B, V, H, W) metres (with model.depth_input or depth_cue) -> [F3d(0..M)] each
        (B, C, Z, Y, X) in the volume frame of the viewpoint; with return_maps also the backbone's maps
        (B*V, C, H/s, W/s) and the 2D head's logits where model.semantic_lift computed them (else None)."""
        b, v, h, w, _ = rgb.shape
        maps = self.view_maps(rgb, depth)
        logits = sem = None
        if self.cfg.model.semantic_lift:              # the 2D head's classes, lifted to the cells (detached: the
            logits = self.image_semantic(maps)         # 2D head learns from the 2D labels alone)
            sem = logits.detach().float().softmax(1).view(b, v, *logits.shape[1:])
        vols = self.encoder(maps.view(b, v, *maps.shape[1:]), intrinsic, volume_frame_extrinsics(extrinsic, position),
                            (h, w), max_level, depth=depth, sem=sem)
        return (vols, maps, logits) if return_maps else vols

    def view_maps(self, rgb, depth=None) -> torch.Tensor:
        """The backbone's feature maps of every view: rgb (B, V, H, W, 3) uint8, depth (B, V, H, W) metres (read with
        model.depth_input) -> (B*V, C, H/s, W/s). `encode` lifts them into the volume; a views cache
        (ver_cli/export_views.py) pools them per view."""
        b, v, h, w, _ = rgb.shape
        img = rgb.reshape(b * v, h, w, 3).permute(0, 3, 1, 2)
        if self.cfg.model.depth_input:
            if depth is None:
                raise ValueError("model.depth_input: this model reads the depth of every view too (batch['depth'])")
            img = torch.cat([img.float(), depth.reshape(b * v, 1, h, w).float()], 1)
        return self.backbone(img)

    def read_at(self, occupied_above=None):
        """The p_occ threshold `classes` reads at: `occupied_above` where given, else the model's own (a split
        model's self.occupied_above: one number, or a list of NUM_CLASSES, one per class, entry 0 unused; None,
        the argmax, for any other)."""
        if occupied_above is None and self.cfg.model.occupancy_split:
            return self.occupied_above
        return occupied_above

    def classes(self, logits: torch.Tensor, occupied_above=None) -> torch.Tensor:
        """One level's (B, K, ...) occupancy logits -> (B, ...) classes, read at `read_at(occupied_above)`."""
        return occupancy_classes(logits, self.cfg.model.occupancy_split, self.read_at(occupied_above))

    def forward(self, batch: dict) -> dict:
        vols, maps, logits = self.encode(batch["rgb"], batch["intrinsic_cv"], batch["extrinsic_cv"], batch["position"],
                                         depth=batch.get("depth"), return_maps=True)
        out = {"volumes": vols, "occupancy": self.occ(vols), "det_layers": [], "layout_layers": [],
               "centre_heatmaps": []}
        if self.image_semantic is not None:
            out["image_semantic"] = self.image_semantic(maps) if logits is None else logits  # (B*V, 17, H/s, W/s)
        for lvl in self.box_levels:                   # per level, the outputs of every decoder layer, last = prediction
            if self.cfg.model.box_head == "deformable":
                seeds = seed_cls = None
                if self.centre is not None:           # the class-wise peaks of this level's centre heatmap
                    out["centre_heatmaps"].append(self.centre(vols[lvl]))
                    seeds, seed_cls, heat = heatmap_seeds(out["centre_heatmaps"][-1].detach(),
                                                          self.cfg.model.det_queries)
                elif self.det.seeded:                 # the cells this level's occupancy finds most likely objects
                    seeds = objectness_seeds(self._seed_scores(out["occupancy"][lvl], batch, lvl),
                                             self.cfg.model.det_queries, OBJECT_CLASSES)
                det, lay = self.det(vols[lvl], seeds, seed_cls), self.layout(vols[lvl])
            else:
                mem = vols[lvl].flatten(2).transpose(1, 2)
                pos = self.encoder.pos(getattr(self.encoder, f"ref{lvl}"))
                det, lay = [self.det(mem, pos)], [self.layout(mem, pos)]
            out["det_layers"].append(det)
            out["layout_layers"].append([boxes[:, 0] for _, boxes in lay])
        if self.cfg.model.box_head == "deformable":   # where the evaluated level's queries start (a diagnostic)
            b = len(batch["rgb"])
            out["det_refs"] = seeds if self.det.seeded else self.det.learned_refs()[None].expand(b, -1, -1)
        out["det_logits"], out["det_boxes"] = out["det_layers"][-1][-1]
        if self.centre is not None:                   # TransFusion's score: the seed's class, times its heat
            out["det_logits"] = transfusion_scores(out["det_logits"], seed_cls, heat)
            out["det_seed_classes"] = seed_cls
        out["layout"] = out["layout_layers"][-1][-1]
        return out

    def _seed_scores(self, logits: torch.Tensor, batch: dict, lvl: int) -> torch.Tensor:
        """What the seeds are chosen from: the predicted occupancy, or (det_seeds=oracle, a diagnostic upper bound
        that reads the labels and is no model) the ground truth as logits, unlabelled cells empty."""
        if self.cfg.model.det_seeds != "oracle":
            return logits.detach()
        if "occupancy" not in batch:
            raise ValueError("model.det_seeds=oracle reads the occupancy labels: the batch has none")
        gt = batch["occupancy"][lvl].long()
        gt = torch.where((gt >= 0) & (gt < NUM_CLASSES), gt, 0)
        return 10.0 * torch.nn.functional.one_hot(gt, NUM_CLASSES).permute(0, 4, 1, 2, 3).to(logits.dtype)

    def _cell_weights(self, batch: dict, levels) -> list[torch.Tensor] | None:
        """loss.unobserved_weight as per-level (B, Z, Y, X) weights: 1 where the batch's visibility mask says
        observed, the weight elsewhere; None at 1 (every cell alike)."""
        w = self.cfg.loss.unobserved_weight
        if not w >= 0:
            raise ValueError(f"loss.unobserved_weight must be >= 0 (1: every cell alike; 0: observed cells alone), got {w}")
        if w == 1:
            return None
        if batch.get("visibility") is None:
            raise ValueError("loss.unobserved_weight needs the dataset's visibility masks at every supervised level: "
                             "this batch has none (render the data again with scripts/render_dataset.py, which writes "
                             "visibility/<grid> for the grids of up to 16x60x60 cells)")
        return [torch.where(batch["visibility"][i] == OBSERVED, 1.0, w) for i in levels]

    def loss(self, out: dict, batch: dict) -> tuple[torch.Tensor, dict]:
        """The multi-task loss: task weights applied once (LossConfig.effective); detection and layout
        averaged over the levels they are supervised at and the decoder layers of each (Deformable DETR's
        auxiliary losses, averaged so that the task weights keep their meaning)."""
        lc = self.cfg.loss
        (w_occ, w_det, w_lay), det_w = lc.effective()
        parts, total = {}, out["det_boxes"].sum() * 0
        cw = self.class_weights if lc.class_weights != "none" else None
        if "occupancy" in lc.tasks:
            levels = range(len(self.shapes)) if self.cfg.model.supervise_all_levels else [len(self.shapes) - 1]
            l_occ = occupancy_loss([out["occupancy"][i] for i in levels], [batch["occupancy"][i] for i in levels],
                                   lc.focal_gamma, lc.level_weights, cw, lc.scal, self.cfg.model.occupancy_split,
                                   lc.lovasz, lc.lovasz_class, self._cell_weights(batch, levels))
            total = total + w_occ * l_occ
            parts["occupancy"] = float(l_occ.detach())
        if "detection" in lc.tasks:
            dets = [d for level in out["det_layers"] for d in level]
            l_det = 0
            for logits, boxes in dets:
                l, p = detection_loss(logits, boxes, batch["targets"], lc, det_w)
                l_det = l_det + l / len(dets)
            total = total + w_det * l_det
            parts.update(p, detection=float(l_det.detach()))       # the parts: the finest level's last layer
        if out["centre_heatmaps"] and "detection" in lc.tasks:      # CenterNet's focal loss at every box level
            l_hm = 0
            for lvl, logits in zip(self.box_levels, out["centre_heatmaps"]):
                gt = centre_heatmap_targets(batch["targets"], N_DET_CLASSES, self.shapes[lvl], self.det.lo, self.det.hi)
                l_hm = l_hm + centernet_focal(torch.sigmoid(logits.float()), gt) / len(out["centre_heatmaps"])
            total = total + lc.centre_heatmap * l_hm
            parts["centre_heatmap"] = float(l_hm.detach())
        if "layout" in lc.tasks:
            lays = [x for level in out["layout_layers"] for x in level]
            l_lay = 0
            for lay in lays:
                l, p = layout_loss(lay, batch["layout"], batch["layout_valid"], lc)
                l_lay = l_lay + l / len(lays)
            total = total + w_lay * l_lay
            parts.update(p, layout=float(l_lay.detach()))
        if self.image_semantic is not None and lc.image_semantic:
            if "semantic" not in batch:
                raise ValueError("model.image_semantic: the batch has no per-pixel classes (batch['semantic'])")
            l_sem = image_semantic_loss(out["image_semantic"], batch["semantic"], cw)
            total = total + lc.image_semantic * l_sem
            parts["image_semantic"] = float(l_sem.detach())
        parts["total"] = float(total.detach())
        return total, parts


def load_perception(path) -> VERPerception:
    """A trained perception model from its checkpoint (scripts/train_perception.py), in eval mode."""
    from .config import config_from_dict
    from .train import checkpoint

    ck = checkpoint.load(path, "perception")
    model = VERPerception(config_from_dict(ck["config"]))
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise checkpoint.CheckpointError(f"{path}: weights do not fit the model its config builds ({str(e)[:200]})") from None
    readout = ck.get("readout")
    if readout is not None:
        p = readout.get("occupied_above") if isinstance(readout, dict) else None
        if isinstance(p, list) and len(p) == NUM_CLASSES and all(isinstance(x, float) for x in p):
            ok = all(0 < x < 1 for x in p[1:])                  # per-class thresholds, entry 0 (empty) unused
        else:
            ok = isinstance(p, float) and 0 < p < 1
        if not ok or not model.cfg.model.occupancy_split:
            raise checkpoint.CheckpointError(
                f"{path}: field 'readout.occupied_above' must be a number in (0, 1), or a list of {NUM_CLASSES} "
                f"such numbers (one per class), on a model trained with model.occupancy_split, got {readout!r}; "
                "write it with scripts/fit_threshold.py --save-best")
        model.occupied_above = p
    data = ck.get("data")        # what it was trained on (train_perception.py since 2027-01): path, files, rig
    model.train_data = data if isinstance(data, dict) else None
    return model.eval()
