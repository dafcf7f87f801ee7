"""AgentConfig: the VER agent's settings (ver_model/agent.py), and the options that depart from the paper.

Memory node positions: the paper's node tokens are the pillar embeddings (Eq. 7); ours add each node's
position relative to the agent, by default DUET's gmap position features (`node_features="duet"`: bearing,
elevation, distance and the walk on the observed graph, see node_tokens; the `small` preset's default,
RESULTS "Do the instructions determine the goal?"), or its egocentric offset ("offset", the form before).
`graph_attention` adds DUET's graph-aware attention to the global MLT (memory.GlobalActionHead; off), and
`pillar_pool="max"` pools a node's pillar by its maximum instead of Eq. 7's mean (off): neither helped (RESULTS).

Two options depart from the paper (both off by default, named in docs/departures.md):
`step_embedding` adds to every memory node an embedding of the step of its last visit (0 = never
visited), DUET's graph step ids: without it the global branch knows which nodes were visited but not
in which order, so it cannot tell how far along the instruction the agent is. `local_scores="pillar"`
scores [STOP] + candidates by an MLP over their pillar embeddings of the text-conditioned F~3d (Eq. 7)
instead of summing p3d over Omega_n (Eq. 6): on the 0.8 m grid the 3 x 3 regions of the current node
and of a neighbour 1.5-2 m away overlap, and the teacher-forced replays of the oracle agent picked the
teacher's action from p2d on 41% of steps against 65% from p_g (19% at STOP). The heatmap is still
supervised by the focal term.

`view_cone` (train_nav.py --view-cone DEG; off): every candidate's memory embedding also gets a linear map of
the VER in the cone of that half-angle past it, seen from the current viewpoint (memory.view_embeddings), the
counterpart of DUET's candidate view features: Eq. 7's pillar covers the 3 x 3 cells around a node, while two
edges of one sector differ in what lies beyond them (RESULTS "The first turn is read; the edge within its sector
is not").

`clause_separators` (train_nav.py --clause-embedding; off) give every word an embedding of its clause's index
(text.py), a handle for which clause the agent is at; it did not help (RESULTS "The first step").

`progress_cue` (train_nav.py --progress-cue; off) adds to every word, at every step, an embedding of where it lies
against the metres walked so far (the vector env's `travelled`), at the training instructions' pace in words per
metre (`_progress`): R4R joins two instructions, and at the end of the first the agent could not tell the first
"stop" from the last (RESULTS "R4R on 360 houses": it stops there on 31-41% of episodes).

`representation="views"` (train_nav.py --features VIEWS_CACHE; not in the paper) is the views agent: DUET's view
features in the place of the VER, the local branch of ver_model/views.py in the place of Eq. (3)-(7), the rest of
this agent unchanged (`_views_step`, `_decide`; docs/design.md, "The views agent").

Ablations (table_overalldesign): `use_volume_state=False` scores the candidates from their pooled
pillars with an MLP instead of p3d; `use_memory=False` keeps only the local probabilities (W_g = 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .memory import FUSIONS, PILLAR_POOLS

@dataclass
class AgentConfig:
    dim: int = 64
    feat_dim: int = 64                 # channels of the exported VER features
    volume_shape: tuple[int, int, int] = (4, 15, 15)
    lo: tuple[float, float, float] = (-6.0, -6.0, -1.5)
    hi: tuple[float, float, float] = (6.0, 6.0, 2.0)
    vocab_size: int = 512
    text_layers: int = 2
    max_text_len: int = 128            # the text encoder's positions (train_nav.py: at least the longest instruction)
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
    fusion: str = "masked"             # Eq. (9): "masked" (DUET's legal set) or "paper" (see memory.py)
    step_embedding: bool = False       # memory nodes carry the step of their last visit (DUET's gmap step ids)
    local_scores: str = "heatmap"      # Eq. (6): "heatmap" (p3d summed over Omega_n) or "pillar" (see step)
    node_features: str = "offset"      # memory node positions: "offset" (egocentric offset) or "duet" (see node_tokens)
    graph_attention: bool = False      # DUET's graph-aware attention in the global MLT (memory.GlobalActionHead)
    pillar_pool: str = "mean"          # Eq. (7): "mean" over Omega_n x heights (the paper) or "max"
    bert: str | None = None            # a local BERT folder (transformers' save_pretrained) for the text encoder
    clause_separators: tuple[int, ...] = ()   # token ids ending a clause: words get a clause-index embedding (text.py)
    view_cone: float = 0.0             # > 0: candidates also carry the VER in a cone of this half-angle (deg) past them
    progress_cue: float = 0.0          # > 0: words per metre of reference path; every word is told where it lies
                                       # against the metres walked (see _progress); 0: off (the paper)
    representation: str = "volume"     # "volume": the VER (the paper); "views": one feature per view (ver_model/views.py)
    view_headings: tuple[float, ...] = ()     # representation "views": the views' world headings and elevations
    view_elevations: tuple[float, ...] = ()   # (radians, the cache's view order)
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.fusion not in FUSIONS:
            raise ValueError(f"AgentConfig.fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.pillar_pool not in PILLAR_POOLS:
            raise ValueError(f"AgentConfig.pillar_pool must be one of {PILLAR_POOLS}, got {self.pillar_pool!r}")
        if self.node_features not in NODE_FEATURES:
            raise ValueError(f"AgentConfig.node_features must be one of {NODE_FEATURES}, got {self.node_features!r}")
        if self.local_scores not in LOCAL_SCORES:
            raise ValueError(f"AgentConfig.local_scores must be one of {LOCAL_SCORES}, got {self.local_scores!r}")
        self.volume_shape, self.lo, self.hi = tuple(self.volume_shape), tuple(self.lo), tuple(self.hi)
        self.view_headings = tuple(float(a) for a in self.view_headings)
        self.view_elevations = tuple(float(a) for a in self.view_elevations)
        if self.representation not in REPRESENTATIONS:
            raise ValueError(f"AgentConfig.representation must be one of {REPRESENTATIONS}, got {self.representation!r}")
        if self.representation == "views":
            from .views import check_views_config

            check_views_config(self)
        self.clause_separators = tuple(int(i) for i in self.clause_separators)
        if not (self.progress_cue >= 0.0 and math.isfinite(self.progress_cue)):
            raise ValueError(f"AgentConfig.progress_cue is words per metre (> 0) or 0 (off), got {self.progress_cue}")
        if self.bert and self.progress_cue:
            raise ValueError("AgentConfig.progress_cue counts the agent's own words; a BERT text encoder "
                             "(AgentConfig.bert) has word pieces and a [CLS]: give one or the other")
        if not 0.0 <= self.view_cone < 180.0:
            raise ValueError(f"AgentConfig.view_cone is a half-angle in degrees in [0, 180) (0: off), got {self.view_cone}")
        if self.bert and self.clause_separators:
            raise ValueError("AgentConfig.clause_separators are word ids of the agent's own text encoder; a BERT text "
                             "encoder (AgentConfig.bert) has none: give one or the other")


LOCAL_SCORES = ("heatmap", "pillar")
REPRESENTATIONS = ("volume", "views")
NODE_FEATURES = ("offset", "duet")
