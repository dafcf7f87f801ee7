"""2D features per view.

Default: a compact CNN trained from scratch (the paper uses an ImageNet ViT-B/16; nothing may be
downloaded here). `ViTBackbone` builds a ViT-B/16 and loads a local file the user names.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _block(cin, cout, stride):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.GroupNorm(min(8, cout), cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.GroupNorm(min(8, cout), cout), nn.ReLU(inplace=True))


class CNNBackbone(nn.Module):
    """Images (B*V, 3, H, W) uint8 or float in [0, 255] -> features (B*V, dim, H/stride, W/stride).
    colour_skip: the normalised colour of every pixel of a cell (space-to-depth, stride^2 x 3 values) joins the
    body's features before the last 1x1 projection, so each cell's feature can read its pixels' colours directly
    (a departure, model.colour_skip)."""

    def __init__(self, dim: int, stride: int = 8, depth_input: bool = False, colour_skip: bool = False):
        super().__init__()
        n = {4: 2, 8: 3, 16: 4}[stride]
        chans = [max(16, dim // 2 ** (n - 1 - i)) for i in range(n)]
        layers, cin = [], 3 + int(depth_input)
        for c in chans:
            layers.append(_block(cin, c, 2))
            cin = c
        self.body = nn.Sequential(*layers)
        self.colour_skip = colour_skip
        self.proj = nn.Conv2d(cin + (3 * stride ** 2 if colour_skip else 0), dim, 1)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255, persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255, persistent=False)
        self.stride = stride

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        """img (B*V, 3 or 4, H, W): RGB in [0, 255] (and depth in metres as a 4th channel, scaled by 1/3)."""
        x = img.float()
        rgb = (x[:, :3] - self.mean) / self.std
        inp = torch.cat([rgb, x[:, 3:] / 3.0], 1) if x.shape[1] > 3 else rgb
        f = self.body(inp)
        if self.colour_skip:
            if x.shape[-2] % self.stride or x.shape[-1] % self.stride:
                raise ValueError(f"model.colour_skip: the views' size {tuple(x.shape[-2:])} must be a multiple of "
                                 f"model.backbone_stride {self.stride} (render at another size or turn colour_skip off)")
            f = torch.cat([f, F.pixel_unshuffle(rgb, self.stride)], 1)
        return self.proj(f)


class ViTBackbone(nn.Module):
    """ViT-B/16 patch tokens as a feature map (B*V, dim, H/16, W/16); weights from a local file.

    The file is a state dict with timm's `vit_base_patch16_224` key names (as VER and HAMT use); it
    is loaded with weights_only=True. The CLS token is dropped, as the released VER code does.
    """

    def __init__(self, dim: int, weights: str | None):
        super().__init__()
        if weights is None:
            raise ValueError("backbone=vit needs model.backbone_weights=<a local ViT-B/16 state dict file> "
                             "(nothing is downloaded); use backbone=cnn to train from scratch")
        self.patch = nn.Conv2d(3, 768, 16, 16)
        self.pos = nn.Parameter(torch.zeros(1, 197, 768))
        layer = nn.TransformerEncoderLayer(768, 12, 3072, 0.0, activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, 12)
        self.norm = nn.LayerNorm(768)
        self.proj = nn.Conv2d(768, dim, 1)
        sd = torch.load(weights, map_location="cpu", weights_only=True)
        sd = sd.get("state_dict", sd.get("model", sd))
        mapped = {_TIMM.get(k.split(".", 2)[-1] if k.startswith("blocks.") else k, "").format(*k.split(".")[1:2]) or None: v
                  for k, v in sd.items()}
        mapped.pop(None, None)
        missing = [k for k in self.state_dict() if k not in mapped and not k.startswith("proj.")]
        if missing:
            raise ValueError(f"{weights}: not a timm ViT-B/16 state dict: {len(missing)} weights missing, e.g. "
                             f"{missing[:3]} (expected keys such as 'blocks.0.attn.qkv.weight')")
        self.load_state_dict({**self.state_dict(), **mapped}, strict=True)
        self.stride = 16
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1) * 255, persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1) * 255, persistent=False)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        x = (img.float() - self.mean) / self.std
        t = self.patch(x)
        b, c, h, w = t.shape
        t = t.flatten(2).transpose(1, 2)
        pos = self.pos[:, 1:]
        if pos.shape[1] != h * w:
            g = int(pos.shape[1] ** 0.5)
            pos = nn.functional.interpolate(pos.reshape(1, g, g, c).permute(0, 3, 1, 2), (h, w), mode="bilinear").flatten(2).transpose(1, 2)
        t = self.norm(self.blocks(t + pos))
        return self.proj(t.transpose(1, 2).reshape(b, c, h, w))


_TIMM = {
    "patch_embed.proj.weight": "patch.weight", "patch_embed.proj.bias": "patch.bias", "pos_embed": "pos",
    "norm.weight": "norm.weight", "norm.bias": "norm.bias",
    **{f"{a}.{w}": f"blocks.layers.{{}}.{b}.{w}" for a, b in (("norm1", "norm1"), ("norm2", "norm2"),
                                                                ("mlp.fc1", "linear1"), ("mlp.fc2", "linear2"),
                                                                ("attn.proj", "self_attn.out_proj"))
       for w in ("weight", "bias")},
    "attn.qkv.weight": "blocks.layers.{}.self_attn.in_proj_weight", "attn.qkv.bias": "blocks.layers.{}.self_attn.in_proj_bias",
}


def build_backbone(cfg) -> nn.Module:
    if cfg.backbone == "cnn":
        return CNNBackbone(cfg.dim, cfg.backbone_stride, depth_input=cfg.depth_input,
                           colour_skip=cfg.colour_skip)
    if cfg.colour_skip:
        raise ValueError("model.colour_skip needs backbone=cnn (the ViT-B/16 has its own patch embedding)")
    if cfg.depth_input:
        raise ValueError("model.depth_input needs backbone=cnn (the ViT-B/16 takes RGB)")
    if cfg.backbone == "vit":
        return ViTBackbone(cfg.dim, cfg.backbone_weights)
    raise ValueError(f"model.backbone must be cnn or vit, got {cfg.backbone!r}")
