"""Configs: plain dataclasses, loaded from YAML (ver_model/configs/{tiny,small,paper}.yaml, package data) and
overridden from the command line with `key=value` (nested keys with dots: `model.dim=128`).

The paper (§3.1, "Implementation Details") is the default of every field; where the released code
departs (reference/perception.md §0), the departure is an option with its name, never a default.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ver_sim.scene.errors import InputError

CONFIG_DIR = Path(__file__).resolve().parent / "configs"      # package data: a wheel carries them


class ConfigError(InputError):
    """A config file, a key or an override that cannot be used; the message names the file and the key."""


@dataclass
class ModelConfig:
    dim: int = 768                               # D_e = D_i (paper: 768)
    queries: tuple[int, int, int] = (4, 15, 15)  # (Z, Y, X) volume queries (paper: 15 x 15 x 4)
    lo: tuple[float, float, float] = (-6.0, -6.0, -1.5)
    hi: tuple[float, float, float] = (6.0, 6.0, 2.0)
    cva_layers: int = 6                          # L (paper: 6; released code: 3)
    heads: int = 8                               # attention heads
    points: int = 6                              # S sampling points per head and view (paper: 6; released: 8)
    anchors: int = 1                             # reference points per query, along z in its cell (released: 1)
    ffn_dim: int = 1536
    levels: int = 3                              # M cascaded up-sampling levels (paper: 3)
    upsample: str = "deconv"                     # deconv | trilinear | none (table_coarse2fine)
    cva_after_upsample: bool = True              # paper Eq. 2; the released code has none (`released_no_refine_cva`)
    cva_offsets: str = "query"                   # query: offsets and weights once per query (faster) | group: again
                                                 # per query-view pair in each group (less memory; same function)
    volume_context: int = 0                      # the K coarsest levels get SurroundOcc's 3D convolution after their
                                                 # CVA (2 x [Conv3d 3^3, GN, ReLU] + residual; a departure: our k = 2
                                                 # deconvolution alone lets no cell see its neighbours; encoder)
    supervise_all_levels: bool = True            # paper; the released code supervises the final level only
    backbone: str = "cnn"                        # cnn (from scratch) | vit (ViT-B/16 from a local file)
    backbone_weights: str | None = None          # a local file the user names (vit); nothing is downloaded
    backbone_stride: int = 8
    depth_input: bool = False                    # the rendered depth as a 4th input channel (a departure: the
                                                 # paper's encoder sees RGB; `small` uses it for CPU training)
    depth_cue: bool = False                      # each cell's place against the depth the views see, added to its
                                                 # query at every level (a departure: ver_model.cva.depth_cue)
    surface_lift: bool = False                   # each cell's image feature where the views' depth puts a surface in
                                                 # it, added at every level (a departure: ver_model.cva.surface_lift)
    colour_skip: bool = False                    # every pixel's colour joins its cell's backbone feature (space-to-
                                                 # depth before the last 1x1 projection; a departure: backbone)
    image_semantic: bool = False                 # a 2D semantic head on the backbone's maps, trained on the rendered
                                                 # per-pixel classes (a departure: the paper supervises in 3D alone;
                                                 # MonoOcc's auxiliary semantic loss; heads.image_semantic)
    semantic_lift: bool = False                  # the 2D head's class probabilities where the views' depth puts a
                                                 # surface in a cell, projected and added at every level (needs
                                                 # image_semantic; a departure: ver_model.encoder)
    occupancy_split: bool = False                # the occupancy head's K logits supervised as occupied-or-empty
                                                 # (unweighted) plus the class among occupied cells (class-weighted),
                                                 # and read as such: empty where p_occ <= 0.5 (a departure: the paper
                                                 # has one focal loss over K classes; losses.split_occupancy_focal)
    heading_stride: int = 1                      # read every k-th heading of the rendered rig (2: 6 of 12 headings,
                                                 # 18 of 36 views; live mode renders those alone: nav_setup.live_rig;
                                                 # the viewer's overlay picks them: data.heading_views)
    det_all_levels: bool = True                  # paper: detection and layout supervised at every level,
                                                 # evaluated at the finest; False: at `det_level` only
    det_level: int = 1                           # the one level when det_all_levels is False
    box_head: str = "deformable"                 # deformable: the released code's 3D deformable decoder with reference
                                                 # points and box refinement (BEVFormer); dense: DETR's global attention
    det_queries: int = 100
    det_seeds: str = "learned"                   # learned: each query's reference point is a parameter (paper,
                                                 # released code) | occupancy: the cells the occupancy head finds
                                                 # most likely objects (a departure: heads.query, two-stage
                                                 # Deformable DETR's query selection) | oracle: the
                                                 # same from the labels (an upper bound, no model) |
                                                 # heatmap: the peaks of a centre heatmap per class (a departure:
                                                 # CenterPoint's heatmap, TransFusion's query initialisation)
    decoder_layers: int = 6
    dropout: float = 0.1


@dataclass
class LossConfig:
    task_weights: tuple[float, float, float] = (2.0, 0.25, 0.25)   # occupancy, detection, layout (paper §3.1)
    tasks: tuple[str, ...] = ("occupancy", "detection", "layout")  # drop one for table_jointlearning
    focal_gamma: float = 2.0
    focal_alpha: float = 0.25
    # within detection and layout: the paper balances the tasks with the weight vector alone, so these are 1;
    # `released_weights` uses the released code's instead (occupancy 1, detection 1 with focal 2.0, L1 0.25,
    # GIoU 0.0: BEVFormer's defaults, reference/perception.md §0)
    det_cls: float = 1.0
    det_l1: float = 1.0
    det_giou: float = 1.0
    layout_l1: float = 1.0
    layout_giou: float = 1.0
    released_weights: bool = False
    match_cls: float = 2.0                       # Hungarian matching costs (BEVFormer: focal 2.0, L1 0.25, IoU 0)
    match_l1: float = 0.25
    match_giou: float = 0.0
    level_weights: str = "equal"                 # equal | surroundocc (0.5^(M-i), coarse to fine)
    class_weights: str = "none"                  # none | frequency: 1 / log(count + 0.001) over the training
                                                 # labels (MonoScene / SurroundOcc), normalised to mean 1 |
                                                 # enet: 1 / ln(c + share) (ENet), far stronger
    enet_c: float = 1.02                         # ENet's c (its paper's 1.02: weights bounded by 1 / ln c = 50.5);
                                                 # a larger c is milder (1.10: bound 10.5)
    scal: bool = False                           # MonoScene's geo_scal + sem_scal terms (scene-class affinity)
    lovasz: float = 0.0                          # weight of the Lovasz-softmax term (an IoU surrogate over the K joint
                                                 # probabilities, every level; TPVFormer adds it at weight 1); 0: off
    lovasz_class: float = 0.0                    # weight of a Lovasz-softmax over the class among the occupied cells
                                                 # alone (q = softmax of logits 1..K-1 on cells labelled occupied: the
                                                 # split's class term in IoU form), every level; 0: off
    unobserved_weight: float = 1.0               # weight of the cells no view reaches (the dataset's visibility masks,
                                                 # ver_sim.fusion) in the occupancy focal terms, the observed cells'
                                                 # being 1: 1 every cell alike (the paper); 0 the observed cells alone
                                                 # (Occ3D's camera-mask training); a departure where not 1
    image_semantic: float = 1.0                  # weight of the 2D semantic loss, where model.image_semantic builds its head
    centre_heatmap: float = 1.0                  # weight of CenterNet's focal loss on the centre heatmaps, where
                                                 # model.det_seeds=heatmap builds them (TransFusion's heatmap weight)

    def effective(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(task weights, detection cls/L1/GIoU weights) after `released_weights`."""
        if self.released_weights:
            return (1.0, 1.0, self.task_weights[2]), (2.0, 0.25, 0.0)
        return tuple(self.task_weights), (self.det_cls, self.det_l1, self.det_giou)


@dataclass
class TrainConfig:
    lr: float = 1e-4                             # paper: AdamW 1e-4
    warmup: int = 0                              # linear warm-up steps (the released code: 30 epochs)
    schedule: str = "constant"                   # constant | cosine (the released code: cosine)
    min_lr_ratio: float = 0.1
    amp: bool = False                            # bf16 autocast on CUDA
    weight_decay: float = 0.01
    batch_size: int = 1
    steps: int = 1000
    grad_clip: float = 35.0
    log_every: int = 10
    ckpt_every: int = 200
    seed: int = 0
    workers: int = 0
    time_limit_min: float = 0.0                  # stop (and checkpoint) after this many minutes; 0 = none
    check_sync: bool = False                     # under DDP: compare every rank's weights after each step


@dataclass
class Config:
    name: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


def _build(cls, data: dict, where: str):
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of keys, got {type(data).__name__} {data!r}")
    kw = {}
    names = {f.name: f for f in dataclasses.fields(cls)}
    defaults = cls()
    for k, v in (data or {}).items():
        if k not in names:
            raise ConfigError(f"{where}: unknown key {k!r} (known: {', '.join(names)})")
        sub = {"model": ModelConfig, "loss": LossConfig, "train": TrainConfig}.get(k) if cls is Config else None
        kw[k] = _build(sub, v, f"{where}.{k}") if sub else _typed(getattr(defaults, k), v, f"{where}.{k}")
    return cls(**kw)


def _typed(default, v, where: str):
    """`v` in the type of the field's default (YAML 1 for 1.0 is fine; "big" for an integer, or 3 for a
    switch, is an error naming the key) — a wrong type would otherwise surface deep inside training."""
    def bad(want):
        return ConfigError(f"{where}: {v!r} is not {want} (default {default!r})")

    if default is None:
        return tuple(v) if isinstance(v, list) else v
    if isinstance(default, bool):
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if isinstance(default, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("an integer")
        return v
    if isinstance(default, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad("a number")
        return float(v)
    if isinstance(default, str):
        if not isinstance(v, str):
            raise bad("a string")
        return v
    if isinstance(default, tuple):
        if not isinstance(v, (list, tuple)):
            raise bad("a list")
        if default and not all(isinstance(x, str) for x in default):
            if len(v) != len(default) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                raise bad(f"a list of {len(default)} numbers")
        return tuple(v)
    return v


def _coerce(old, text: str):
    if isinstance(old, bool):
        if text.lower() in ("1", "true", "yes"):
            return True
        if text.lower() in ("0", "false", "no"):
            return False
        raise ConfigError(f"expected true/false, got {text!r}")
    if isinstance(old, (int, float)):       # a number: never a switch (true is not 1), never 3.7 cut to 3
        val = yaml.safe_load(text)
        if isinstance(val, str):
            val = float(val)                # 1e-3, which YAML 1.1 reads as a string
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ValueError(f"expected a number, got {text!r}")
        if isinstance(old, int) and val != int(val):
            raise ValueError(f"expected an integer, got {text!r}")
        return type(old)(val)
    if isinstance(old, tuple):
        val = yaml.safe_load(text)
        return tuple(val) if isinstance(val, (list, tuple)) else (val,)
    if old is None:
        return None if text.lower() in ("none", "null") else text
    return type(old)(yaml.safe_load(text)) if not isinstance(old, str) else text


def load_config(name_or_path: str, overrides: list[str] = ()) -> Config:
    """A named config (tiny, small, paper) or a YAML path, then `key=value` overrides."""
    path = Path(name_or_path)
    if not path.suffix:
        path = CONFIG_DIR / f"{name_or_path}.yaml"
    if not path.exists():
        raise ConfigError(f"config {name_or_path!r}: no file {path} (the named configs are tiny, small, paper)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    cfg = _build(Config, data or {}, str(path))
    check_ranges(cfg, str(path))                # the file's numbers; an override's below, the keys together at the end
    for ov in overrides:
        if "=" not in ov:
            raise ConfigError(f"override {ov!r}: write key=value, e.g. model.dim=128")
        key, text = ov.split("=", 1)
        target = cfg
        parts = key.split(".")
        for p in parts[:-1]:
            if not hasattr(target, p):
                raise ConfigError(f"override {ov!r}: no section {p!r}")
            target = getattr(target, p)
        if not hasattr(target, parts[-1]):
            raise ConfigError(f"override {ov!r}: no key {parts[-1]!r} in {type(target).__name__}")
        try:
            setattr(target, parts[-1], _coerce(getattr(target, parts[-1]), text))
        except (ValueError, TypeError, yaml.YAMLError) as e:
            raise ConfigError(f"override {ov!r}: {e} (the default is {getattr(target, parts[-1])!r})") from None
        check_ranges(cfg, f"override {ov!r}")
    check_relations(cfg, f"{path} with {' '.join(overrides)}" if overrides else str(path))
    return cfg


# the range of every number of the configs (inclusive; a None end is open); the check names the key, the value and
# the rule, where training would otherwise run with it (train.steps=-1: an untrained checkpoint) or fail deep inside
_GE0, _GE1 = (0, None), (1, None)
RANGES = {
    "model": {"dim": _GE1, "queries": _GE1, "cva_layers": _GE1, "heads": _GE1, "points": _GE1, "anchors": _GE1,
              "ffn_dim": _GE1, "levels": _GE0, "volume_context": _GE0, "heading_stride": _GE1, "det_level": _GE0,
              "det_queries": _GE1, "decoder_layers": _GE1, "dropout": (0, "<1")},
    "loss": {"task_weights": _GE0, "focal_gamma": _GE0, "focal_alpha": (0, 1), "det_cls": _GE0, "det_l1": _GE0,
             "det_giou": _GE0, "layout_l1": _GE0, "layout_giou": _GE0, "match_cls": _GE0, "match_l1": _GE0,
             "match_giou": _GE0, "enet_c": (">1", None), "lovasz": _GE0, "lovasz_class": _GE0,
             "unobserved_weight": _GE0, "image_semantic": _GE0, "centre_heatmap": _GE0},
    "train": {"lr": (">0", None), "warmup": _GE0, "min_lr_ratio": (0, 1), "weight_decay": _GE0, "batch_size": _GE1,
              "steps": _GE1, "grad_clip": _GE0, "log_every": _GE1, "ckpt_every": _GE1, "seed": (0, 2 ** 32 - 1),
              "workers": _GE0, "time_limit_min": _GE0},
}
NOTES = {"train.grad_clip": "0: no clipping", "train.workers": "0: load in the training process",
         "train.time_limit_min": "0: no limit", "loss.unobserved_weight": "0: the observed cells alone",
         "model.levels": "0: the query grid alone", "train.steps": "the total, counted from step 0 on a resume",
         "model.volume_context": "0: none"}
BACKBONE_STRIDES = (4, 8, 16)


def _in_range(v, rule) -> bool:
    lo, hi = rule
    ok_lo = lo is None or (v > float(lo[1:]) if isinstance(lo, str) else v >= lo)
    ok_hi = hi is None or (v < float(hi[1:]) if isinstance(hi, str) else v <= hi)
    return bool(math.isfinite(v) and ok_lo and ok_hi)


def _rule_text(rule) -> str:
    lo, hi = rule
    lo_t = None if lo is None else f"above {lo[1:]}" if isinstance(lo, str) else f"{lo} or more"
    hi_t = None if hi is None else f"below {hi[1:]}" if isinstance(hi, str) else f"at most {hi}"
    return " and ".join(t for t in (lo_t, hi_t) if t)


def check_ranges(cfg: Config, where: str) -> None:
    """Every number of `cfg` in its range (RANGES); a ConfigError naming `where` (the file or the override), the
    key, the value and the rule."""
    for section, rules in RANGES.items():
        sub = getattr(cfg, section)
        for key, rule in rules.items():
            v = getattr(sub, key)
            if not all(_in_range(x, rule) for x in (v if isinstance(v, tuple) else (v,))):
                note = NOTES.get(f"{section}.{key}")
                raise ConfigError(f"{where}: {section}.{key} = {v!r}: must be {_rule_text(rule)}"
                                  + (f" ({note})" if note else ""))


def check_relations(cfg: Config, where: str) -> None:
    """The numbers that depend on another key (model.dim and model.heads, ...), once every override is in."""
    m = cfg.model
    pairs = [(m.dim % m.heads == 0, f"model.dim {m.dim} must be a multiple of model.heads {m.heads}"),
             (m.backbone != "cnn" or m.backbone_stride in BACKBONE_STRIDES,
              f"model.backbone_stride {m.backbone_stride}: the cnn backbone takes {BACKBONE_STRIDES}"),
             (m.det_level <= m.levels, f"model.det_level {m.det_level}: the levels are 0 .. model.levels ({m.levels})"),
             (m.volume_context <= m.levels + 1, f"model.volume_context must be 0..{m.levels + 1} (levels to give the 3D "
                                                f"convolution, from the coarsest), got {m.volume_context}"),
             (all(a < b for a, b in zip(m.lo, m.hi)), f"model.lo {m.lo} must lie below model.hi {m.hi} on every axis")]
    for ok, msg in pairs:
        if not ok:
            raise ConfigError(f"{where}: {msg}")


# model keys added after checkpoints were written, with the value those checkpoints were made with
LEGACY_MODEL = {"box_head": "dense", "depth_cue": False, "surface_lift": False, "image_semantic": False,
                "colour_skip": False, "semantic_lift": False, "occupancy_split": False}


def config_from_dict(d: dict) -> Config:
    """The config saved in a checkpoint; a key it predates takes the value it was made with (LEGACY_MODEL)."""
    if isinstance(d, dict) and isinstance(d.get("model"), dict):
        d = {**d, "model": {**LEGACY_MODEL, **d["model"]}}
    return _build(Config, d, "checkpoint config")
