"""What a navigation command builds from its flags: the presets, the agent config, the oracle feature caches,
the feature standardisation and `--init`'s weight transfer. `ver-train-nav` (ver_cli/train_nav.py), `ver-evaluate`
and the diagnostics read them from here."""
from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ver_model.agent import LOCAL_SCORES, NODE_FEATURES, AgentConfig, VERAgent
from ver_model.memory import FUSIONS, PILLAR_POOLS
from ver_model.train.closed_loop import checkpoint_weights
from ver_model.train.navigation import feature_stats
from ver_sim import cli as arg
from ver_sim.env import VLNEnv
from ver_sim.episodes.instructions import tokenize
from ver_sim.scene.errors import InputError


PRESETS = {
    "small": dict(dim=64, layers=2, text_layers=2, heads=4, dropout=0.0, batch=16, pretrain_batch=16,
                  lr=3e-4, pretrain_lr=1e-3, warmup=20, schedule="cosine", fusion="masked", feature_norm="cell",
                  focal_weight=0.1, sigma=1.0, tasks=["sap", "og"], step_embedding=False, local_scores="heatmap",
                  node_features="duet", graph_attention=False, pillar_pool="mean", clause_embedding=False,
                  view_cone=0.0, progress_cue=False),
    "paper": dict(dim=768, layers=4, text_layers=4, heads=12, dropout=0.1, batch=8, pretrain_batch=64,
                  lr=1e-5, pretrain_lr=1e-4, warmup=0, schedule="constant", fusion="paper", feature_norm="none",
                  focal_weight=1.0, sigma=3.0, tasks=["mlm", "sap", "og"], step_embedding=False, local_scores="heatmap",
                  node_features="offset", graph_attention=False, pillar_pool="mean", clause_embedding=False,
                  view_cone=0.0, progress_cue=False),
}


def feature_shape(env: VLNEnv, perception=None, level: int = 0) -> tuple[int, int, int, int]:
    if "features" in env.observation_space.spaces:
        return env.observation_space["features"].shape
    from ver_model.encoder import level_shapes

    return (perception.cfg.model.dim, *level_shapes(perception.cfg.model)[level])


def agent_config(env: VLNEnv, args, perception=None, max_tokens: int | None = None,
                 source: dict | None = None) -> AgentConfig:
    """max_tokens: the longest instruction the agent trains on (default the env's); the text encoder gets
    at least 128 positions, more where the training instructions are longer (R4R's joined ones). source
    (ver_source; default: that of env's feature cache): a views cache (kind views or views_oracle) makes a views agent
    of its views' directions."""
    from ver_model.views import VIEW_KINDS

    shape = feature_shape(env, perception, getattr(args, "level", 0))
    if source is None and getattr(env, "_features", None) is not None:
        from ver_sim.dataset import feature_source

        source = feature_source(env._features.path)
    views = bool(source) and source.get("kind") in VIEW_KINDS
    if views:
        (n_views, c), z, y, x = shape, 4, 15, 15
        if len(source.get("view_headings") or ()) != n_views:
            raise InputError(f"--features: a views cache of {n_views} views whose files record "
                             f"{len(source.get('view_headings') or ())} view headings: export it again with "
                             "ver_cli/export_views.py")
        extra = dict(representation="views", view_headings=tuple(source["view_headings"]),
                     view_elevations=tuple(source["view_elevations"]))
    elif len(shape) != 4:
        raise InputError(f"--features: arrays of shape {tuple(shape)} whose files record no views kind; the VER is "
                         "(C, Z, Y, X): give exported VER features, or a views cache of ver_cli/export_views.py")
    else:
        (c, z, y, x), extra = shape, {}
    return AgentConfig(dim=args.dim, max_text_len=max(128, max_tokens or env.max_tokens), feat_dim=c,
                       volume_shape=(z, y, x), vocab_size=max(len(env.vocab), 2), **extra,
                       text_layers=args.text_layers, state_layers=args.layers, global_layers=args.layers,
                       heads=args.heads, dropout=args.dropout, omega=args.neighbourhood,
                       use_volume_state=not args.no_volume_state, use_memory=not args.no_episodic_memory,
                       zero_visual=args.zero_visual, fusion=args.fusion, bert=args.bert,
                       step_embedding=args.step_embedding, local_scores=args.local_scores,
                       node_features=args.node_features, graph_attention=args.graph_attention,
                       pillar_pool=args.pillar_pool, clause_separators=clause_separators(env, args),
                       view_cone=args.view_cone, progress_cue=words_per_metre(env) if args.progress_cue else 0.0)


def words_per_metre(env: VLNEnv) -> float:
    """--progress-cue: the pace of the training instructions, their words over their reference paths' metres
    (summed over every episode of env, the joined R4R ones included)."""
    words = sum(len(tokenize(e.instruction)) for e in env.episodes)
    metres = sum(env.graph(e.scan).path_length(e.path) for e in env.episodes)
    if words == 0 or metres <= 0:
        raise InputError(f"--progress-cue: the {env.dataset} {env.split} episodes have {words} words over "
                         f"{metres:.1f} m of reference path; the cue needs both")
    return words / metres


CLAUSE_WORDS = (",", ".", "and", "then")       # where the generator's clauses end; R2R's are split the same way


def clause_separators(env: VLNEnv, args) -> tuple[int, ...]:
    """--clause-embedding: the vocabulary ids of CLAUSE_WORDS (those it has); () without the flag."""
    if not getattr(args, "clause_embedding", False):
        return ()
    if args.bert:
        raise InputError("--clause-embedding needs the agent's own text encoder, not --bert")
    ids = tuple(env.vocab.index[w] for w in CLAUSE_WORDS if w in env.vocab.index)
    if not ids:
        raise InputError(f"--clause-embedding: the vocabulary has none of the clause ends {CLAUSE_WORDS}")
    return ids


# oracle kind -> (cache folder tag, room channels, encoding)
_ORACLE_KINDS = {"oracle": ("", False, "one_hot"), "oracle+rooms": ("_rooms", True, "one_hot"),
                 "oracle_share": ("_share", False, "share")}
ORACLES = tuple(_ORACLE_KINDS)


def oracle_features(data: str | Path, scans: list[str], shape=(4, 15, 15), kind: str = "oracle") -> Path:
    """The oracle feature cache of these scans (written where missing): DATA/cache/oracle_ZxYxX/ (kind
    'oracle': one-hot majority classes), with the room channels DATA/cache/oracle_rooms_ZxYxX/ (kind
    'oracle+rooms'), or the class shares of every cell DATA/cache/oracle_share_ZxYxX/ (kind 'oracle_share')."""
    from ver_sim.oracle import write_oracle_features

    if kind not in ORACLES:
        raise ValueError(f"oracle kind must be one of {ORACLES}, got {kind!r}")
    tag, rooms, encoding = _ORACLE_KINDS[kind]
    root = Path(data)
    out = root / "cache" / f"oracle{tag}_{'x'.join(map(str, shape))}"
    return write_oracle_features(root, scans, out, shape, cache_dir=root / "cache", rooms=rooms, encoding=encoding)


def set_feature_norm(agent: VERAgent, env: VLNEnv, scans: list[str], how: str) -> None:
    """--feature-norm: the agent's feature standardisation from every viewpoint of `scans` in env's feature
    cache (cell: per-(channel, cell) mean, per-channel scale; cell_std: per-(channel, cell) std; none: nothing)."""
    if how in ("cell", "cell_std"):
        vps = {s: env.graph(s).viewpoints for s in scans}
        axis = -1 if agent.cfg.representation == "views" else 0
        agent.set_feature_stats(*feature_stats(env._features, vps, scale="cell" if how == "cell_std" else "channel",
                                               channel_axis=axis))


def ver_source(features=None, perception=None, perception_path=None, level: int = 0,
               view_size: int | None = None) -> dict:
    """What the agent's VER comes from, as a navigation checkpoint records it (config.feature_source) and every use
    compares it (ver_model.provenance): a feature cache's source (ver_sim.dataset.feature_source: the perception
    checkpoint's digest and level its files record, or the oracle's kind; shape, the files' digest), or in live mode
    (no features) the perception checkpoint's digest, level and shape; live views of `view_size` pixels must be those
    the perception model was trained on, where its checkpoint records their rig."""
    from ver_model.provenance import check_rig, live_source
    from ver_sim.dataset import feature_source

    if features is None:
        if view_size is not None:
            check_rig(perception_path, perception, {"width": view_size, "height": view_size},
                      f"--view-size {view_size}", "give the --view-size it was trained on")
        return live_source(perception, perception_path, level)
    return feature_source(features)


def live_rig(perception, view_size: int):
    """The views live mode renders at every step: the simulator's 12 headings x 3 elevations at `view_size` pixels,
    or, for a perception model that reads every k-th heading (model.heading_stride), those headings alone: 12 // k
    of them from heading 0, the views its dataset reads of a 36-view rendering (ver_model.data.heading_views)."""
    from ver_sim.render import CameraRig

    stride = int(perception.cfg.model.heading_stride) if perception is not None else 1
    if 12 % stride:
        raise InputError(f"model.heading_stride {stride} of the perception model does not divide the 12 headings live "
                         "mode renders: use a checkpoint trained with a stride of 1, 2, 3, 4, 6 or 12")
    return CameraRig(headings=12 // stride, width=view_size, height=view_size)


def check_ver_source(path, ck: dict, agent_cfg, source: dict, what: str = "evaluated on") -> None:
    """Refuse features (or a live perception model) other than those navigation checkpoint `path` was trained on:
    another perception checkpoint or level, another oracle kind (by what made them, not by folder: features of other
    scans exported by the same checkpoint are the same source), or another (C, Z, Y, X) than the agent reads."""
    from ver_model.provenance import check_shape, check_source

    rec = ck["config"].get("feature_source")
    ckpt = rec.get("perception_ckpt") if rec else None
    hint = f" (those of {ckpt}: --perception it, or its eval_perception.py --export-features)" if ckpt else ""
    check_source(path, rec, source, what, f"give the features it was trained on{hint}, or an agent trained on these")
    check_shape(path, agent_cfg, source.get("shape"), what)


def init_weights(agent: VERAgent, ck: dict, path: str, vocab: list[str], features: str,
                 source: dict | None = None) -> None:
    """--init: load a navigation checkpoint's weights (feature standardisation included) into `agent`. Its agent
    config must equal the agent's but for max_text_len; positions the checkpoint lacks keep their fresh init. A
    field the checkpoint predates counts as its default (as `load_agent` reads it: new fields default to off).
    `source` (ver_source): the VER the agent reads, compared with the checkpoint's record first."""
    if source is not None:
        try:
            ck_cfg = AgentConfig(**(ck["config"].get("agent") or {}))
        except (TypeError, ValueError):
            ck_cfg = None                    # named below
        if ck_cfg is not None:
            check_ver_source(path, ck, ck_cfg, source, "--init with")
    try:
        have = dataclasses.asdict(AgentConfig(**(ck["config"].get("agent") or {})))
    except (TypeError, ValueError) as e:
        raise InputError(f"{path}: --init: config.agent does not fit this version's AgentConfig ({e}); train again "
                         "with this version") from None
    mine = dataclasses.asdict(agent.cfg)
    switched_on = {k for k in SWITCH_ON if not have.get(k) and mine[k]}
    diff = [k for k in mine if k != "max_text_len" and k not in switched_on and _plain(have.get(k)) != _plain(mine[k])]
    if diff:
        items = ", ".join(f"{k}: checkpoint {have.get(k)!r}, here {mine[k]!r}" for k in diff[:5])
        raise InputError(f"{path}: --init needs the agent config the checkpoint was trained with ({items}); "
                         "give its flags (see its config.args) or drop --init")
    if ck["config"].get("vocab") != vocab:
        raise InputError(f"{path}: --init: the checkpoint's vocabulary ({len(ck['config'].get('vocab') or [])} "
                         f"words) is not this benchmark's ({len(vocab)}): train on the benchmark it was trained on, "
                         "or give its vocabulary with --vocab")
    if str(ck["config"].get("features")) != features:
        raise InputError(f"{path}: --init: trained on features {ck['config'].get('features')!r}, not {features!r}; "
                         "give the same --features")
    state = dict(checkpoint_weights(ck, path)[0])     # its weight EMA where it kept one, as evaluate.py reads it
    key = "text.pos.weight"
    if key in state and state[key].shape[0] < agent.state_dict()[key].shape[0]:
        grown = agent.state_dict()[key].clone()
        grown[: state[key].shape[0]] = state[key]
        state[key] = grown
    missing, unexpected = agent.load_state_dict(state, strict=False)
    fresh = [k for k in missing if not any(k.startswith(SWITCH_ON[f]) for f in switched_on)]
    if fresh or unexpected:
        raise InputError(f"{path}: --init: the checkpoint's weights do not fit this agent (missing {fresh[:3]}, "
                         f"unexpected {unexpected[:3]}); train again with this version")


SWITCH_ON = {"progress_cue": "progress_emb."}   # what --init may add to a checkpoint that lacks it: its weights
                                                # start at zero, so the agent starts as the checkpoint's


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def check_level(perception, level: int, path) -> None:
    """--level (live mode): one of the perception checkpoint's encoder levels, named where it is not."""
    if not 0 <= level < len(perception.shapes):
        have = ", ".join(f"{m} ({'x'.join(map(str, s))})" for m, s in enumerate(perception.shapes))
        raise InputError(f"--level {level}: the perception checkpoint {path} has the levels {have}; give one of them")


def check_scans(data, datasets, split, scans) -> None:
    """--scans: every scan named must have episodes in the split of each dataset; the first that has none is
    named with the scans it has (before any work: a typo would otherwise surface as an empty split)."""
    from ver_sim.episodes import dataset_file, load_split

    for d in datasets:
        known = sorted({e.scan for e in load_split(data, d, split)})
        unknown = [s for s in scans if s not in known]
        if unknown:
            shown = ", ".join(known[:6]) + (f", ... ({len(known)} in all)" if len(known) > 6 else "")
            raise InputError(f"--scans: no episodes of scan {unknown[0]!r} in {dataset_file(data, d, split)} "
                             f"(its scans: {shown}); give scans of the split, separated by commas")


def split_scans(data, datasets, split, scans=None) -> list[str]:
    from ver_sim.episodes import load_split

    found = sorted({e.scan for d in datasets for e in load_split(data, d, split)})
    return [s for s in found if s in scans] if scans else found


def add_live_flags(ap: argparse.ArgumentParser) -> None:
    """Live mode's flags beside --perception (train_nav.py and evaluate.py): the level and the views' size."""
    ap.add_argument("--level", type=arg.non_negative_int, default=0, help="live mode: the encoder level the agent reads")
    ap.add_argument("--view-size", type=arg.image_size, default=96, help="live mode: width and height of the rendered "
                                                                         "views (those the perception model was trained on)")


def add_agent_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--preset", choices=sorted(PRESETS), default="small", help="defaults for the flags below")
    ap.add_argument("--dim", type=arg.positive_int)
    ap.add_argument("--layers", type=arg.positive_int, help="depth of the state and global MLTs (paper: 4)")
    ap.add_argument("--text-layers", type=arg.positive_int)
    ap.add_argument("--heads", type=arg.positive_int)
    ap.add_argument("--dropout", type=arg.float_range(0, 1, hi_open=True))
    ap.add_argument("--fusion", choices=FUSIONS, help="Eq. (9): masked (DUET's legal set), paper (as written) or revisit (every "
                    "observed node legal, visited ones too, the local mass only on the candidates; not in the paper; "
                    "R4R's recipe; the teacher then defaults to path)")
    ap.add_argument("--neighbourhood", type=arg.perfect_square, default=9, help="|Omega_n|: 4, 9, 16 or 25")
    ap.add_argument("--step-embedding", action=argparse.BooleanOptionalAction,
                    help="memory nodes carry the step of their last visit (DUET's graph step ids; not in the paper)")
    ap.add_argument("--local-scores", choices=LOCAL_SCORES,
                    help="Eq. (6): heatmap (p3d summed over Omega_n, the paper) or pillar (an MLP over the pillars of F~3d)")
    ap.add_argument("--node-features", choices=NODE_FEATURES,
                    help="memory node positions: offset (egocentric offset / 6 m) or duet (DUET's bearing, elevation, "
                         "distance and observed-graph walk features)")
    ap.add_argument("--graph-attention", action=argparse.BooleanOptionalAction,
                    help="DUET's graph-aware attention in the global MLT: a learnt linear map of the walk between two "
                         "memory nodes biases their attention (not in the paper)")
    ap.add_argument("--clause-embedding", action=argparse.BooleanOptionalAction,
                    help="every word gets an embedding of its clause's index (clauses end at , . and then; "
                         "sub-instructions as in Hong et al. 2020; not in the paper)")
    ap.add_argument("--pillar-pool", choices=PILLAR_POOLS,
                    help="Eq. (7): mean (the paper) or max over a node's pillar of F~3d")
    ap.add_argument("--view-cone", type=arg.float_range(0, 180, hi_open=True, hint="0: off"), metavar="DEG",
                    help="candidates also carry the VER in a cone of this half-angle past them, seen from the current "
                         "viewpoint (DUET's candidate view features; not in the paper; 0: off)")
    ap.add_argument("--progress-cue", action=argparse.BooleanOptionalAction,
                    help="every word gets an embedding of where it lies against the metres walked, at the training "
                         "instructions' words per metre (for R4R's joined instructions; not in the paper; --init "
                         "may add it to a checkpoint without it)")
    ap.add_argument("--no-volume-state", action="store_true")
    ap.add_argument("--no-episodic-memory", action="store_true")
    ap.add_argument("--zero-visual", action="store_true", help="replace the VER by zeros (a diagnostic)")
    ap.add_argument("--vocab", help="a local word vocabulary file (one word a line; default DATA/R2R/vocab.txt)")
    ap.add_argument("--perception", help="live mode: a perception checkpoint; the env renders rgbd and the agent "
                                         "computes the VER itself (instead of --features)")
    add_live_flags(ap)
    ap.add_argument("--bert", help="a local BERT folder (transformers' save_pretrained) as the text encoder; "
                                   "needs the optional `transformers` package")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda[:i]")
    ap.add_argument("--amp", action="store_true", help="bf16 mixed precision on CUDA")
    ap.add_argument("--scans", help="comma-separated scans: only their episodes (e.g. a split of the training houses)")


def apply_preset(args) -> None:
    for k, v in PRESETS[args.preset].items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
