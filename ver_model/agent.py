"""VERAgent: instruction + VER -> volume state -> local actions, episodic memory -> global actions, fused.

Per step (§3.3 "State Transition and Memory Update"): (1) the VER of the current viewpoint
(the frozen encoder's features, from the env's `features` mode); (2) volume state estimation
(state.py, Eq. 3-5) and the local action probabilities over [STOP] + candidates (Eq. 6); (3) the
pillar embeddings of the current viewpoint and its candidates enter the episodic memory (Eq. 7);
(4) global action probabilities over the memory nodes (Eq. 8), fused with the local ones (Eq. 9).
The action is a memory node: the current node means STOP, any other a jump (the env walks it).

REVERIE object grounding (supplementary "Object Prediction"): one token per candidate object joins
every height group of the state MLT, O~ = sum over z of its outputs, p_o = softmax(MLP(O~)). The paper's
object features are ViT-B/16 features of the object's image crop; the `features` mode has no images, so
our object token at height z is the VER pooled over the object's footprint cells at that height plus its
box geometry and orientation (heading, elevation) features, a departure named here.
Pretraining (§3.5): MLM predicts masked words from the text outputs of the global MLT over [E; G]
(`mlm_logits`); SAP and OG reuse `step` on the ground-truth path (ver_model/train/navigation.py).

Heading: the VER is world-aligned (DESIGN.md) while the paper's is egocentric and the instructions
say "left" and "behind"; every volume cell and memory node therefore also gets an embedding of its
position in the agent's egocentric frame (forward, right, up) at the current heading.

Ablations (table_overalldesign): `use_volume_state=False` scores the candidates from their pooled
pillars with an MLP instead of p3d; `use_memory=False` keeps only the local probabilities (W_g = 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from .memory import EpisodicMemory, GlobalActionHead, pillar_embeddings
from .state import VolumeStateEstimator, candidate_cells, egocentric, local_action_probs, p3d
from .text import TextEncoder


@dataclass
class AgentConfig:
    dim: int = 64
    feat_dim: int = 64                 # channels of the exported VER features
    volume_shape: tuple[int, int, int] = (4, 15, 15)
    lo: tuple[float, float, float] = (-6.0, -6.0, -1.5)
    hi: tuple[float, float, float] = (6.0, 6.0, 2.0)
    vocab_size: int = 512
    text_layers: int = 2
    state_layers: int = 2              # paper: 4-layer MLTs
    global_layers: int = 2
    heads: int = 4
    omega: int = 9                     # |Omega_n| (paper: 9)
    height_groups: bool = True         # Eq. (5)
    use_volume_state: bool = True
    use_memory: bool = True
    zero_visual: bool = False          # diagnostic: the VER replaced by zeros (is vision used?)
    dropout: float = 0.1
    grounding: bool = True             # REVERIE object grounding head
    bert: str | None = None            # a local BERT folder (transformers' save_pretrained) for the text encoder
    extra: dict = field(default_factory=dict)


class VERAgent(nn.Module):
    def __init__(self, cfg: AgentConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.bert:
            from .text import BertTextEncoder

            self.text = BertTextEncoder(cfg.bert, cfg.dim)
            self.mask_id, n_words = self.text.mask_id, self.text.vocab_size
        else:
            self.mask_id = cfg.vocab_size             # [MASK] for MLM: one row past the vocabulary
            self.text = TextEncoder(cfg.vocab_size + 1, cfg.dim, cfg.text_layers, cfg.heads, dropout=cfg.dropout)
            n_words = cfg.vocab_size
        self.proj = nn.Conv3d(cfg.feat_dim, cfg.dim, 1)
        self.state = VolumeStateEstimator(cfg.dim, cfg.state_layers, cfg.heads, dropout=cfg.dropout,
                                          height_groups=cfg.height_groups, volume_shape=cfg.volume_shape)
        self.cand_mlp = nn.Sequential(nn.Linear(2 * cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, 1))
        self.node_pos = nn.Linear(4, cfg.dim)          # egocentric position (forward, right, up) / 6 m and visited flag
        self.cand_pos = nn.Linear(3, cfg.dim)          # the no-volume-state ablation's candidate positions (egocentric)
        self.global_head = GlobalActionHead(cfg.dim, cfg.global_layers, cfg.heads, dropout=cfg.dropout)
        self.mlm_head = nn.Linear(cfg.dim, n_words)
        self.obj_geom = nn.Linear(11, cfg.dim)        # box centre/6 m, size, sin/cos yaw, sin/cos heading, sin/cos elevation
        self.obj_mlp = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, 1))

    # ---- per episode ------------------------------------------------------------------
    def attach_encoder(self, perception, level: int = 0) -> None:
        """Live mode: a frozen perception model turns `rgbd` observations into the VER at `level`
        (the same features `eval_perception.py --export-features --level` caches)."""
        for p in perception.parameters():
            p.requires_grad_(False)
        self.__dict__["encoder"] = perception.eval()     # kept out of the agent's parameters and checkpoint
        self.encoder_level = level

    def ver(self, obs) -> torch.Tensor:
        """The VER (1, C, Z, Y, X): cached (`features` mode) or computed live from `rgbd` observations."""
        if "features" in obs:
            return torch.as_tensor(obs["features"])[None]
        enc = self.__dict__.get("encoder")
        if enc is None or "rgb" not in obs:
            raise ValueError("the agent needs obs['features'] (obs_mode='features') or, in 'rgbd' mode, a perception "
                             "model: agent.attach_encoder(load_perception(CKPT)) (train_nav.py/evaluate.py --perception)")
        with torch.no_grad():
            vols = enc.encode(torch.as_tensor(obs["rgb"])[None], torch.as_tensor(obs["intrinsic_cv"])[None],
                              torch.as_tensor(obs["extrinsic_cv"])[None],
                              torch.as_tensor(obs["position"], dtype=torch.float32)[None], max_level=self.encoder_level)
        return vols[self.encoder_level]

    def tokens(self, obs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The instruction's ids (1, L), mask (1, L) and the positions MLM may mask."""
        if self.cfg.bert:
            ids, mask = self.text.encode_text([obs["instruction"]])
            words = torch.arange(1, int(mask.sum()) - 1)              # not [CLS] / [SEP]
        else:
            ids = torch.as_tensor(obs["instruction_tokens"])[None]
            n = max(int((ids[0] != 0).sum()), 1)
            ids = ids[:, :n]                                             # the padding changes nothing but the cost
            mask = ids != 0
            mask[:, 0] = True
            words = torch.arange(int((ids[0] != 0).sum()))
        return ids, mask, words

    def start(self, obs, ids: torch.Tensor | None = None) -> dict:
        """ids: (1, L) token ids to use instead of the observation's (MLM passes the masked ones)."""
        own, mask, _ = self.tokens(obs)
        ids = own if ids is None else ids
        return {"text": self.text(ids, mask), "text_mask": mask, "memory": EpisodicMemory()}

    def mlm_logits(self, ep: dict) -> torch.Tensor:
        """MLM (§3.5): word logits (L, vocab) from the global MLT over [E; G] at the episode's last step."""
        _, txt = self.global_head.mlt(ep["text"], ep["text_mask"], ep["nodes_tensor"], return_text=True)
        return self.mlm_head(txt[0])

    def _object_tokens(self, vol: torch.Tensor, objects: dict, heading: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
        """Object tokens (1, Z, K, C) at every height and their objIds, from obs['objects']."""
        cfg = self.cfg
        k = int(objects["mask"].sum())
        box = torch.as_tensor(objects["box"][:k], dtype=torch.float32)
        _, c, z, ny, nx = vol.shape
        lo, hi = cfg.lo, cfg.hi
        cy = lo[1] + (torch.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny
        cx = lo[0] + (torch.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx
        tokens = []
        for b in box:
            half = torch.maximum(b[3:5].abs() / 2, torch.tensor([(hi[0] - lo[0]) / nx / 2, (hi[1] - lo[1]) / ny / 2]))
            inx = (cx - b[0]).abs() <= half[0]
            iny = (cy - b[1]).abs() <= half[1]
            cell = candidate_cells(b[None, None, :2], lo, hi, (ny, nx))[0, 0]
            m = iny[:, None] & inx[None, :]
            m[cell[0], cell[1]] = True                                     # at least the centre's cell
            tokens.append((vol[0] * m).sum((-1, -2)) / m.sum())             # (C, Z)
        feat = torch.stack(tokens, 0).permute(2, 0, 1) if k else vol.new_zeros(z, 0, c)    # (Z, K, C)
        d = box[:, :3].norm(dim=-1).clamp(min=1e-6)
        head = torch.atan2(box[:, 0], box[:, 1]) - heading                # the object's bearing, relative to the agent
        elev = torch.asin((box[:, 2] / d).clamp(-1, 1))
        geom = torch.cat([box[:, :3] / 6.0, box[:, 3:6], torch.sin(box[:, 6:7]), torch.cos(box[:, 6:7]),
                          torch.sin(head)[:, None], torch.cos(head)[:, None], torch.sin(elev)[:, None]], -1)
        return (feat + self.obj_geom(geom)[None])[None], [int(i) for i in objects["id"][:k]]

    def step(self, ep: dict, obs, info) -> dict:
        """One decision. Returns node ids and the fused probabilities p_hat over them (index of the
        current node = STOP), with the pieces the losses need."""
        cfg = self.cfg
        feats = self.ver(obs)
        if cfg.zero_visual:
            feats = torch.zeros_like(feats)
        vol = self.proj(feats)
        text, tmask = ep["text"], ep["text_mask"]
        node_ids = info["node_ids"]
        cur = info["viewpoint"]
        cand = obs["candidates"]
        k = int(cand["mask"].sum())
        cand_ids = [node_ids[i] for i in cand["node"][:k]]
        rel = np.concatenate([np.zeros((1, 3), np.float32), cand["position"][:k]], 0)        # [current] + candidates
        cells = candidate_cells(torch.as_tensor(rel)[None], cfg.lo, cfg.hi, cfg.volume_shape[1:])
        valid = torch.ones(1, k + 1, dtype=torch.bool)
        heading = torch.as_tensor(obs["heading"], dtype=torch.float32).reshape(1)
        objects = obs.get("objects") if cfg.grounding else None
        obj_tok, obj_ids, obj_logits = None, [], None
        if objects is not None and int(objects["mask"].sum()):
            obj_tok, obj_ids = self._object_tokens(vol, objects, heading)
        if cfg.use_volume_state:
            if obj_tok is not None:
                logits, vol_t, obj_out = self.state(text, tmask, vol, extra=obj_tok, heading=heading, lo=cfg.lo, hi=cfg.hi)
                obj_logits = self.obj_mlp(obj_out[0].sum(0))[:, 0]                          # p_o before the softmax
            else:
                logits, vol_t = self.state(text, tmask, vol, heading=heading, lo=cfg.lo, hi=cfg.hi)
            p2d = local_action_probs(p3d(logits), cells, valid, cfg.omega)[0]                # Eq. (6)
        else:
            logits, vol_t = None, vol
            t = (text * tmask[..., None]).sum(1) / tmask.sum(1, keepdim=True)
            if obj_tok is not None:
                obj_logits = self.obj_mlp(obj_tok[0].mean(0) + t)[:, 0]
        emb = pillar_embeddings(vol_t[0], cells[0], cfg.omega)                               # Eq. (7)
        if not cfg.use_volume_state:            # the ablation scores the candidates from their pillars
            ego = egocentric(torch.as_tensor(rel), heading) / 6.0
            s = self.cand_mlp(torch.cat([emb + self.cand_pos(ego), t.expand(len(emb), -1)], -1))[:, 0]
            p2d = s.softmax(0)
        ep["memory"].update(cur, cand_ids, emb)
        mem = ep["memory"]
        order = mem.ids
        here = np.asarray(obs["position"], np.float32)
        pos_of = {v: obs["nodes"]["position"][i] for i, v in enumerate(node_ids)}
        off = torch.tensor(np.stack([pos_of[v] - here for v in order]), dtype=torch.float32)
        vis = torch.tensor([[float(v in mem.visited)] for v in order])
        npos = torch.cat([egocentric(off, heading) / 6.0, vis], -1)
        nodes = (mem.embeddings() + self.node_pos(npos))[None]
        ep["nodes_tensor"] = nodes
        nmask = torch.ones(1, len(order), dtype=torch.bool)
        idx = {v: i for i, v in enumerate(order)}
        local_on_nodes = torch.zeros(1, len(order))
        is_cand = torch.zeros(1, len(order), dtype=torch.bool)
        for j, v in enumerate([cur] + cand_ids):
            local_on_nodes[0, idx[v]] = p2d[j]
            is_cand[0, idx[v]] = True
        if cfg.use_memory:
            p_g = self.global_head.global_probs(text, tmask, nodes, nmask)                    # Eq. (8)
            p_hat = self.global_head.fuse(p_g, local_on_nodes, is_cand, p2d[:1], nmask)[0]     # Eq. (9)
        else:
            p_g, p_hat = None, local_on_nodes[0]
        return {"nodes": order, "p_hat": p_hat, "p_g": p_g, "p2d": p2d, "state_logits": logits, "cells": cells[0],
                "local_ids": [cur] + cand_ids, "current": cur, "obj_logits": obj_logits, "obj_ids": obj_ids}

    @staticmethod
    def to_env_action(decision: dict, choice: str, node_index: dict) -> int:
        return 0 if choice == decision["current"] else node_index[choice] + 1
