"""VERAgent: instruction + VER -> volume state -> local actions, episodic memory -> global actions, fused.

One code path for a batch of B episodes (B = 1 is one episode). Per step (§3.3 "State Transition and
Memory Update"): (1) the VER of each current viewpoint (the frozen encoder's features, from the env's
`features` mode, or computed live from `rgbd`); (2) volume state estimation (state.py, Eq. 3-5) and
the local action probabilities over [STOP] + candidates (Eq. 6); (3) the pillar embeddings of the
current viewpoint and its candidates enter the episodic memory (Eq. 7); (4) global action
probabilities over the memory nodes (Eq. 8), fused with the local ones (Eq. 9). The action is a node
slot: the current node means STOP, any other a jump (the env walks it). Inputs are the padded, masked
batch of `ver_sim.vector_env` turned into tensors on the agent's device by `inputs()`.

REVERIE object grounding (supplementary "Object Prediction"): one token per candidate object joins
every height group of the state MLT, O~ = sum over z of its outputs, p_o = softmax(MLP(O~)). The paper's
object features are ViT-B/16 features of the object's image crop; the `features` mode has no images, so
our object token at height z is the VER pooled over the object's footprint cells at that height plus its
box geometry and orientation (heading, elevation) features, a departure named here.
Pretraining (§3.5): MLM predicts masked words from the text outputs of the global MLT over [E; G]
(`mlm_logits`); SAP and OG reuse `step` on the ground-truth path (ver_model/train/navigation.py).

Heading: the VER is world-aligned (docs/design.md, "The volume and its grids") while the paper's is
egocentric and the instructions say "left" and "behind"; every volume cell and memory node therefore also
gets an embedding of its position in the agent's egocentric frame (forward, right, up) at the current heading.

Feature normalisation: the exported VER of a viewpoint-centred, world-aligned volume carries a strong
per-cell constant (0.1-9% of its variance differs between viewpoints), so the agent can
subtract the training split's mean of every (channel, cell) and divide by a standard deviation, each
channel's by default (train_nav.py --feature-norm; `set_feature_stats`, buffers of shape (C, Z, Y, X)
saved with the weights). Identity until stats are set.

The options of AgentConfig that depart from the paper, and the views agent, are described in
ver_model/agent_config.py.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .agent_config import LOCAL_SCORES, NODE_FEATURES, REPRESENTATIONS, AgentConfig  # noqa: F401 (re-exported)
from .memory import BatchMemory, GlobalActionHead, legal_nodes, pillar_embeddings, slot_mask, view_embeddings
from .state import VolumeStateEstimator, candidate_cells, cell_centres, egocentric, local_action_probs
from .text import TextEncoder

MAX_HOPS = 10.0                        # DUET's MAX_STEP: the hop count's scale in the "duet" node features
MAX_STEP_ID = 31                       # visit steps beyond this share the last step embedding
PROGRESS_BIN_M = 1.0                   # the progress cue's bins: 1 m of path ...
PROGRESS_BINS = 8                      # ... from 8 m behind the agent to 8 m ahead (the ends take the rest)

# keys of a vector-env batch the agent reads, and their dtypes on the device
_FLOAT = ("features", "position", "heading", "travelled", "cand_pos", "node_pos", "node_dist", "node_hops",
          "node_pair_dist", "obj_box", "intrinsic_cv", "extrinsic_cv", "depth")
_LONG = ("current", "cand_node", "tokens", "teacher", "obj_id", "obj_target")
_BOOL = ("active", "cand_mask", "node_visited", "node_mask", "obj_mask")


class VERAgent(nn.Module):
    pool_before_projection = True      # False: project every cell, then pool (the same values; a test compares)

    def __init__(self, cfg: AgentConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.bert:
            from .text import BertTextEncoder

            self.text = BertTextEncoder(cfg.bert, cfg.dim)
            self.mask_id, n_words = self.text.mask_id, self.text.vocab_size
        else:
            self.mask_id = cfg.vocab_size             # [MASK] for MLM: one row past the vocabulary
            self.text = TextEncoder(cfg.vocab_size + 1, cfg.dim, cfg.text_layers, cfg.heads, max_len=cfg.max_text_len,
                                    dropout=cfg.dropout, clause_separators=cfg.clause_separators)
            n_words = cfg.vocab_size
        views = cfg.representation == "views"
        shape = (len(cfg.view_headings), cfg.feat_dim) if views else (cfg.feat_dim, *cfg.volume_shape)
        self.register_buffer("feat_mean", torch.zeros(*shape))
        self.register_buffer("feat_std", torch.ones(*shape))
        if views:                                      # the local branch over views (ver_model/views.py)
            from .views import ViewsLocalHead

            self.views = ViewsLocalHead(cfg.feat_dim, cfg.dim, cfg.state_layers, cfg.heads, cfg.dropout,
                                        cfg.view_headings, cfg.view_elevations)
        else:
            self.proj = nn.Conv3d(cfg.feat_dim, cfg.dim, 1)
            self.state = VolumeStateEstimator(cfg.dim, cfg.state_layers, cfg.heads, dropout=cfg.dropout,
                                              height_groups=cfg.height_groups, volume_shape=cfg.volume_shape)
            self.cand_mlp = nn.Sequential(nn.Linear(2 * cfg.dim, cfg.dim), nn.ReLU(inplace=True),
                                          nn.Linear(cfg.dim, 1))
        # "offset": egocentric (forward, right, up) / 6 m and the visited flag; "duet": see node_tokens
        self.node_pos = nn.Linear(4 if cfg.node_features == "offset" else 8, cfg.dim)
        if not views:                                  # the no-volume-state ablation's candidate positions (egocentric)
            self.cand_pos = nn.Linear(3, cfg.dim)
        self.global_head = GlobalActionHead(cfg.dim, cfg.global_layers, cfg.heads, dropout=cfg.dropout,
                                            graph_attention=cfg.graph_attention)
        self.mlm_head = nn.Linear(cfg.dim, n_words)
        self.obj_geom = nn.Linear(11, cfg.dim)        # box centre/6 m, size, sin/cos yaw, sin/cos heading, sin/cos elevation
        self.obj_mlp = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, 1))
        if cfg.step_embedding:                         # 0 = never visited, t = last visited at step t (1-based)
            self.step_emb = nn.Embedding(MAX_STEP_ID + 1, cfg.dim)
        if cfg.view_cone > 0:
            self.view_proj = nn.Linear(cfg.dim, cfg.dim)
        if cfg.progress_cue > 0:                       # zero at first: an agent given the cue starts as it was
            self.progress_emb = nn.Embedding(2 * PROGRESS_BINS + 1, cfg.dim)
            nn.init.zeros_(self.progress_emb.weight)
        if cfg.local_scores == "pillar" and cfg.use_volume_state:
            self.pillar_mlp = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(inplace=True), nn.Linear(cfg.dim, 1))

    @property
    def device(self) -> torch.device:
        return self.feat_mean.device

    def set_feature_stats(self, mean: np.ndarray | torch.Tensor, std: np.ndarray | torch.Tensor) -> None:
        """Per (channel, cell) standardisation of the VER: mean, std (C, Z, Y, X); of a views agent per (view,
        channel): (V, C)."""
        self.feat_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.feat_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp(min=1e-3))

    # ---- inputs -----------------------------------------------------------------------
    def inputs(self, batch: dict) -> dict:
        """A vector-env batch (numpy) -> tensors on the agent's device (pinned copies on CUDA)."""
        dev, pin = self.device, self.device.type == "cuda"
        out = {"instruction": batch["instruction"]}
        for k, v in batch.items():
            if k == "instruction":
                continue
            t = torch.from_numpy(np.ascontiguousarray(v))
            if k in _FLOAT:
                t = t.float()
            elif k in _LONG:
                t = t.long()
            elif k in _BOOL:
                t = t.bool()
            if pin:
                t = t.pin_memory()
            out[k] = t.to(dev, non_blocking=pin)
        return out

    # ---- live mode --------------------------------------------------------------------
    def attach_encoder(self, perception, level: int = 0) -> None:
        """Live mode: a frozen perception model turns `rgbd` observations into the VER at `level`
        (the same features `eval_perception.py --export-features --level` caches)."""
        if self.cfg.representation == "views":
            raise ValueError("a views agent reads a views cache (ver_cli/export_views.py), not a live perception "
                             "model: give --features")
        for p in perception.parameters():
            p.requires_grad_(False)
        self.__dict__["encoder"] = perception.eval().to(self.device)   # kept out of the agent's parameters and checkpoint
        self.encoder_level = level

    def ver(self, obs: dict) -> torch.Tensor:
        """The VER (B, C, Z, Y, X): cached (`features` mode) or computed live from `rgbd` observations."""
        if "features" in obs:
            return obs["features"]
        enc = self.__dict__.get("encoder")
        if enc is None or "rgb" not in obs:
            raise ValueError("the agent needs obs['features'] (obs_mode='features') or, in 'rgbd' mode, a perception "
                             "model: agent.attach_encoder(load_perception(CKPT)) (train_nav.py/evaluate.py --perception)")
        with torch.no_grad():
            vols = enc.encode(obs["rgb"], obs["intrinsic_cv"], obs["extrinsic_cv"], obs["position"],
                              max_level=self.encoder_level, depth=obs.get("depth"))
        return vols[self.encoder_level]

    # ---- per episode ------------------------------------------------------------------
    def tokens(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The instructions' ids (B, L), mask (B, L) and `words` (B, L) bool: the positions MLM may mask."""
        if self.cfg.bert:
            ids, mask = self.text.encode_text([t or "." for t in obs["instruction"]])
            ids, mask = ids.to(self.device), mask.to(self.device)
            words = mask.clone()
            words[:, 0] = False                                                 # [CLS]
            words[torch.arange(len(ids), device=ids.device), mask.sum(1) - 1] = False   # [SEP]
            return ids, mask, words
        ids = obs["tokens"]
        words = ids != 0
        mask = words.clone()
        mask[:, 0] = True                         # an idle slot's empty row still attends to something
        return ids, mask, words

    def start(self, obs: dict, ids: torch.Tensor | None = None) -> dict:
        """The episode state of a batch: encoded instructions and an empty memory. ids (B, L): token ids
        to use instead of the observation's (MLM passes the masked ones)."""
        own, mask, _ = self.tokens(obs)
        ids = own if ids is None else ids
        b = ids.shape[0]
        text = self.text(ids, mask) if self.cfg.bert else self.text(ids, mask, clause_ids=own)
        return {"text": text, "text_mask": mask,
                "memory": BatchMemory(b, self.cfg.dim, device=self.device)}

    def restart_rows(self, state: dict, obs: dict, rows: torch.Tensor) -> None:
        """Slots `rows` (B,) bool start new episodes (closed-loop evaluation that refills finished slots):
        their instructions are encoded afresh and their memory is emptied."""
        fresh = self.start(obs)
        old_t, new_t = state["text"], fresh["text"]
        n = max(old_t.shape[1], new_t.shape[1])
        pad = lambda t, v=0: nn.functional.pad(t, (0, 0, 0, n - t.shape[1]) if t.dim() == 3 else (0, n - t.shape[1]), value=v)  # noqa: E731
        r3 = rows[:, None, None]
        state["text"] = torch.where(r3, pad(new_t), pad(old_t))
        state["text_mask"] = torch.where(rows[:, None], pad(fresh["text_mask"], False), pad(state["text_mask"], False))
        state["memory"].reset_rows(rows)

    def node_tokens(self, state: dict, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Memory node tokens G (B, V, C): the node embeddings (Eq. 7) plus each node's position features
        and visited flag; and the node mask (B, V). Position features ("node_features"): "offset", the
        egocentric offset (forward, right, up) / 6 m; "duet", DUET's gmap position features (its
        graph_utils.get_pos_fts: sin and cos of the bearing and elevation relative to the agent, the
        straight-line distance, the shortest walk on the observed graph in m and in edges), distances
        over 6 m (the volume's half-size) instead of DUET's 30, edges over DUET's 10. The offset form
        carries the bearing only as a ratio of two small numbers (a node 1.5 m away is at 0.25)."""
        nm = obs["node_mask"]
        heading = obs["heading"]
        off = egocentric(obs["node_pos"] - obs["position"][:, None], heading[:, None])
        visited = obs["node_visited"][..., None].float()
        if self.cfg.node_features == "offset":
            npos = torch.cat([off / 6.0, visited], -1)
        else:
            flat = off[..., :2].norm(dim=-1).clamp(min=1e-6)
            dist = off.norm(dim=-1).clamp(min=1e-6)
            here = (dist > 1e-3).float()                              # the current node: all angle terms 0, as DUET's STOP
            sin_e = off[..., 2] / dist
            ang = torch.stack([off[..., 1] / flat, off[..., 0] / flat, sin_e, (1 - sin_e ** 2).clamp(min=0).sqrt()], -1)
            npos = torch.cat([ang * here[..., None], dist[..., None] / 6.0, obs["node_dist"][..., None] / 6.0,
                              obs["node_hops"][..., None] / MAX_HOPS, visited], -1)
        tok = state["memory"].embeddings(nm.shape[1]) + self.node_pos(npos)
        if self.cfg.step_embedding:
            tok = tok + self.step_emb(state["memory"].visit_steps(nm.shape[1]).clamp(max=MAX_STEP_ID))
        return tok, nm

    def _pair_dist(self, obs: dict) -> torch.Tensor | None:
        """The walks between memory nodes (B, V, V) that graph attention needs; None without it."""
        if not self.cfg.graph_attention:
            return None
        if "node_pair_dist" not in obs:
            raise ValueError("this agent has graph attention (AgentConfig.graph_attention) and needs the walks between "
                             "memory nodes: make its env with VectorVLNEnv(env, n, pair_walks=True)")
        return obs["node_pair_dist"]

    def _progress(self, obs: dict, length: int) -> torch.Tensor:
        """The progress cue's bin of every word (B, L), a departure from the paper (AgentConfig.progress_cue).
        At `progress_cue` words per metre, word i of an instruction is where a walk that keeps pace with it
        stands after i / progress_cue metres; its bin is that point against the metres walked so far, in
        PROGRESS_BIN_M bins from PROGRESS_BINS behind to PROGRESS_BINS ahead. A walk at the end of R4R's first
        joined instruction then still has half the words ahead of it, which the agent has no other way to
        count (Zhu et al. 2020, BabyWalk, and the progress monitor of Ma et al. 2019 track the same thing)."""
        if "travelled" not in obs:
            raise ValueError("this agent has the progress cue (AgentConfig.progress_cue) and reads obs['travelled'], "
                             "the metres walked: make its batches with ver_sim.vector_env.VectorVLNEnv")
        at = torch.arange(length, device=self.device, dtype=torch.float32) / self.cfg.progress_cue
        ahead = (at[None] - obs["travelled"].float()[:, None]) / PROGRESS_BIN_M
        return ahead.round().clamp(-PROGRESS_BINS, PROGRESS_BINS).long() + PROGRESS_BINS

    def mlm_logits(self, state: dict, obs: dict) -> torch.Tensor:
        """MLM (§3.5): word logits (B, L, vocab) from the text outputs of the global MLT over [E; G]."""
        nodes, nm = self.node_tokens(state, obs)
        _, txt = self.global_head.mlt(state["text"], state["text_mask"], nodes, nm, return_text=True,
                                      token_bias=self.global_head.bias(self._pair_dist(obs)))
        return self.mlm_head(txt)

    def _object_tokens(self, vol: torch.Tensor, box: torch.Tensor, mask: torch.Tensor, heading: torch.Tensor):
        """Object tokens (B, Z, K, C) at every height from the VER vol (B, C, Z, Y, X) pooled over each
        object's footprint (at least its centre's cell), box (B, K, 7) in the volume frame, mask (B, K)."""
        cfg = self.cfg
        b, c, z, ny, nx = vol.shape
        lo, hi = cfg.lo, cfg.hi
        cy, cx = cell_centres((ny, nx), lo, hi, vol.device)
        half_x = torch.clamp(box[..., 3].abs() / 2, min=(hi[0] - lo[0]) / nx / 2)
        half_y = torch.clamp(box[..., 4].abs() / 2, min=(hi[1] - lo[1]) / ny / 2)
        inx = (cx[None, None] - box[..., :1]).abs() <= half_x[..., None]               # (B, K, X)
        iny = (cy[None, None] - box[..., 1:2]).abs() <= half_y[..., None]              # (B, K, Y)
        m = (iny[..., :, None] & inx[..., None, :]).flatten(2)                          # (B, K, Y*X)
        cell = candidate_cells(box[..., :2], lo, hi, (ny, nx))
        m = m.scatter(2, (cell[..., 0] * nx + cell[..., 1])[..., None], True).float() * mask[..., None]
        feat = torch.einsum("bczn,bkn->bzkc", vol.flatten(3), m) / m.sum(-1).clamp(min=1)[:, None, :, None]
        return feat + self._object_geometry(box, heading)[:, None]

    def _object_geometry(self, box: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
        """The embedding (B, K, C) of each object's box (B, K, 7) and its direction from the agent at `heading`."""
        d = box[..., :3].norm(dim=-1).clamp(min=1e-6)
        bearing = torch.atan2(box[..., 0], box[..., 1]) - heading[:, None]             # relative to the agent
        elev = torch.asin((box[..., 2] / d).clamp(-1, 1))
        geom = torch.cat([box[..., :3] / 6.0, box[..., 3:6], torch.sin(box[..., 6:7]), torch.cos(box[..., 6:7]),
                          torch.sin(bearing)[..., None], torch.cos(bearing)[..., None], torch.sin(elev)[..., None]], -1)
        return self.obj_geom(geom)

    def _volume_state(self, text, tmask, vol, obj_tok, heading, obj_mask, active):
        """The volume-state MLT (Eq. 3-5) on the active rows only: the MLT is most of a step's cost, and
        in a batch whose episodes end at different steps the finished rows would keep paying for it.
        Finished rows get zero logits and their own projected volume (finite, and masked downstream)."""
        cfg = self.cfg
        b = vol.shape[0]
        idx = active.nonzero()[:, 0]
        if idx.numel() in (0, b):
            return self.state(text, tmask, vol, extra=obj_tok, heading=heading, lo=cfg.lo, hi=cfg.hi,
                              extra_mask=obj_mask)
        pick = (lambda t: None if t is None else t.index_select(0, idx))
        res = self.state(pick(text), pick(tmask), pick(vol), extra=pick(obj_tok), heading=pick(heading), lo=cfg.lo,
                         hi=cfg.hi, extra_mask=pick(obj_mask))
        logits = res[0].new_zeros((b, *res[0].shape[1:])).index_copy(0, idx, res[0])
        vol_t = vol.to(res[1].dtype).index_copy(0, idx, res[1])
        if len(res) == 2:
            return logits, vol_t
        ext = res[2].new_zeros((b, *res[2].shape[1:])).index_copy(0, idx, res[2])
        return logits, vol_t, ext

    def step(self, state: dict, obs: dict) -> dict:
        """One decision for the batch. Returns, over node slots (B, V): the fused probabilities `p_hat`
        (zero outside `legal`; the current slot = STOP), the global `p_g`; over [STOP] + candidates
        (B, N+1): `p2d`, their `cells` (B, N+1, 2), `slots` and `valid`; `state_logits` (B, Z, Y, X)
        (Eq. 4 before the softmax); `obj_logits` (B, K) (-inf for padding) on REVERIE."""
        cfg = self.cfg
        feats = self.ver(obs)
        feats = (feats - self.feat_mean) / self.feat_std
        if cfg.zero_visual:
            feats = torch.zeros_like(feats)
        if cfg.representation == "views":
            return self._views_step(state, obs, feats)
        # Without the volume-state MLT the projected volume is read only through the pillar means (Eq. 7): the
        # 1x1x1 projection is affine and a pillar mean a convex combination (its own cell is always in the grid),
        # so the pillars of the raw VER are projected instead of every cell (the same values; bench_nav).
        objects = cfg.grounding and "obj_box" in obs
        pooled_first = (self.pool_before_projection and not cfg.use_volume_state and cfg.pillar_pool == "mean"
                        and cfg.view_cone <= 0 and not objects)
        vol = None if pooled_first else self.proj(feats)
        text, tmask = state["text"], state["text_mask"]
        if cfg.progress_cue > 0:
            text = text + self.progress_emb(self._progress(obs, text.shape[1]))
        b, dev = feats.shape[0], feats.device
        active, current, heading = obs["active"], obs["current"], obs["heading"]
        zeros = torch.zeros(b, 1, 3, device=dev)
        rel = torch.cat([zeros, obs["cand_pos"]], 1)                                      # [current] + candidates
        cells = candidate_cells(rel, cfg.lo, cfg.hi, cfg.volume_shape[1:])
        valid = torch.cat([torch.ones(b, 1, dtype=torch.bool, device=dev), obs["cand_mask"]], 1)
        slots = torch.cat([current[:, None], obs["cand_node"]], 1)
        obj_tok = obj_mask = obj_logits = None
        if objects:
            obj_mask = obs["obj_mask"]
            obj_tok = self._object_tokens(vol, obs["obj_box"], obj_mask, heading)
        t_mean = (text * tmask[..., None]).sum(1) / tmask.sum(1, keepdim=True)
        if cfg.use_volume_state:
            res = self._volume_state(text, tmask, vol, obj_tok, heading, obj_mask, active)
            logits, vol_t = res[0], res[1]
            if obj_tok is not None:
                obj_logits = self.obj_mlp(res[2].sum(1))[..., 0]                             # O~ = sum over z
            if cfg.local_scores == "heatmap":
                p2d = local_action_probs(logits.float().flatten(1).softmax(-1).view_as(logits), cells, valid, cfg.omega)  # Eq. (4), (6)
        else:
            logits, vol_t = None, vol
            if obj_tok is not None:
                obj_logits = self.obj_mlp(obj_tok.mean(1) + t_mean[:, None])[..., 0]
        if pooled_first:                                                                 # Eq. (7), see above
            w = self.proj.weight.flatten(1)                                               # (D, C): the 1x1x1 kernel
            emb = nn.functional.linear(pillar_embeddings(feats, cells, cfg.omega), w, self.proj.bias)
        else:
            emb = pillar_embeddings(vol_t, cells, cfg.omega, cfg.pillar_pool)             # Eq. (7)
        if cfg.view_cone > 0:                   # a departure from Eq. (7): what lies past each candidate
            emb = emb + self.view_proj(view_embeddings(vol_t, rel, cfg.lo, cfg.hi, cfg.view_cone))
        if cfg.use_volume_state and cfg.local_scores == "pillar":   # a departure from Eq. (6), see the module text
            p2d = self.pillar_mlp(emb)[..., 0].float().masked_fill(~valid, float("-inf")).softmax(-1)
        if not cfg.use_volume_state:            # the ablation scores the candidates from their pillars
            ego = egocentric(rel, heading[:, None]) / 6.0
            s = self.cand_mlp(torch.cat([emb + self.cand_pos(ego), t_mean[:, None].expand(-1, emb.shape[1], -1)], -1))[..., 0]
            p2d = s.float().masked_fill(~valid, float("-inf")).softmax(-1)
        if obj_logits is not None:
            obj_logits = obj_logits.float().masked_fill(~obj_mask, float("-inf"))
        return self._decide(state, obs, text, p2d, emb, slots, valid, cells, logits, obj_logits)

    def _views_step(self, state: dict, obs: dict, feats: torch.Tensor) -> dict:
        """`step` of a views agent: the local branch over the views (ver_model/views.py) in the place of Eq. (3)-(7);
        the memory, the global branch and the fusion are the VER agent's (`_decide`)."""
        cfg = self.cfg
        text, tmask = state["text"], state["text_mask"]
        if cfg.progress_cue > 0:
            text = text + self.progress_emb(self._progress(obs, text.shape[1]))
        b, dev = feats.shape[0], feats.device
        current, heading = obs["current"], obs["heading"]
        rel = torch.cat([torch.zeros(b, 1, 3, device=dev), obs["cand_pos"]], 1)
        cells = candidate_cells(rel, cfg.lo, cfg.hi, cfg.volume_shape[1:])          # read by nobody but traces
        valid = torch.cat([torch.ones(b, 1, dtype=torch.bool, device=dev), obs["cand_mask"]], 1)
        slots = torch.cat([current[:, None], obs["cand_node"]], 1)
        objects = cfg.grounding and "obj_box" in obs
        obj = {}
        if objects:
            obj = {"obj_tok": self._object_geometry(obs["obj_box"], heading), "obj_rel": obs["obj_box"][..., :3],
                   "obj_mask": obs["obj_mask"]}
        p2d, emb, obj_out = self.views(text, tmask, feats, heading, obs["cand_pos"], obs["cand_mask"], **obj)
        obj_logits = None
        if obj_out is not None:
            obj_logits = self.obj_mlp(obj_out)[..., 0].float().masked_fill(~obs["obj_mask"], float("-inf"))
        return self._decide(state, obs, text, p2d, emb, slots, valid, cells, None, obj_logits)

    def _decide(self, state, obs, text, p2d, emb, slots, valid, cells, logits, obj_logits) -> dict:
        """The memory update (Eq. 7's embeddings `emb` of [current] + candidates), the global action (Eq. 8) and the
        fusion (Eq. 9) of the local p2d over [STOP] + candidates: `step`'s return value."""
        cfg = self.cfg
        tmask, active, current = state["text_mask"], obs["active"], obs["current"]
        dev = p2d.device
        mem = state["memory"]
        nm = obs["node_mask"]
        mem.update(slots, valid & active[:, None], emb, nm.shape[1])
        mem.visit(current, active, nm.shape[1])
        visited = obs["node_visited"]
        if cfg.use_memory:
            nodes, _ = self.node_tokens(state, obs)
            legal = legal_nodes(nm, visited, current, cfg.fusion)
            p_g = self.global_head.global_probs(text, tmask, nodes, nm, legal, self._pair_dist(obs))  # Eq. (8)
            p_hat, legal = self.global_head.fuse(p_g, p2d, slots, valid, nm, visited, current, cfg.fusion)  # Eq. (9)
        else:                                   # local actions only: [STOP] + candidates on their node slots
            p_g = None
            legal = slot_mask(nm.shape[1], slots, valid)
            p_hat = torch.zeros(nm.shape, device=dev).scatter_add(1, slots.clamp(min=0), p2d * valid)
        return {"p_hat": p_hat, "legal": legal, "p_g": p_g, "p2d": p2d, "state_logits": logits, "cells": cells,
                "slots": slots, "valid": valid, "obj_logits": obj_logits}

    @staticmethod
    def choose(decision: dict, mode: str = "argmax", generator: torch.Generator | None = None) -> torch.Tensor:
        """Node slots (B,) from p_hat: argmax, or a sample."""
        p = decision["p_hat"]
        if mode == "argmax":
            return p.argmax(-1)
        if mode == "sample":
            return torch.multinomial(p.float().clamp(min=0) + 1e-12 * decision["legal"], 1, generator=generator)[:, 0]
        raise ValueError(f"mode must be 'argmax' or 'sample', got {mode!r}")

    @staticmethod
    def to_env_actions(slots: torch.Tensor, current: torch.Tensor) -> np.ndarray:
        """Node slots (B,) -> env actions (B,) numpy: 0 (STOP) at the current slot, else slot + 1."""
        return torch.where(slots == current, 0, slots + 1).cpu().numpy()
