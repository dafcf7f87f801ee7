"""Train the VER navigation agent: offline pretraining, then DAgger in closed loop, on batches of episodes.

    python scripts/train_nav.py --data BENCH --features FEATURES --out runs/nav [--dataset r2r reverie]
        [--pretrain-steps 300] [--tasks mlm sap og] [--steps 200] [--batch 16] [--device auto|cpu|cuda] [--amp]
        [--no-volume-state] [--no-episodic-memory] [--neighbourhood 9] [--zero-visual] [--preset small|paper]
    torchrun --nproc_per_node 2 scripts/train_nav.py ...   (gloo on CPU, nccl on GPUs; gradients averaged over ranks)

FEATURES: a folder of <scan>.h5 from `scripts/eval_perception.py --export-features` covering the split's
scans, or `oracle`: the ground-truth occupancy of every viewpoint as one-hot classes (ver_sim.oracle,
written once to BENCH/cache/oracle_<shape>/), the upper bound of perfect perception. Live mode:
`--perception CKPT` instead renders rgbd views (`--view-size`) and computes the VER with the frozen
perception model at every step (slower; the same modules). `--init CKPT` starts from another navigation
checkpoint's weights (an R2R agent fine-tuned on R4R, say): the same agent flags, vocabulary and features;
the text positions grow where the new instructions are longer. Pretraining (§3.5: MLM, SAP, and OG on
REVERIE, one task per mini-batch at equal ratios) writes OUT/pretrain/; DAgger starts from it and writes
OUT/. Both resume from their checkpoints. The checkpoint carries the agent config, the word vocabulary
and the feature standardisation, so `evaluate.py` needs nothing else. `--ema DECAY` also keeps an exponential
moving average of the weights (not in the paper); the checkpoint carries it beside the trained weights, and
`evaluate.py` (and `--init`) read it unless given `--weights raw`.

Presets: `small` (default) is the recipe measured on this machine (benchmarks/RESULTS.md);
`paper` sets the paper's values (§3.5: D = 768, 4-layer MLTs, pretraining batch 64 at lr 1e-4, DAgger
batch 8 at lr 1e-5, Eq. (9) as written, sigma 3 and an unweighted focal term, raw features). Any flag
given on the command line overrides its preset.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from ver_model.agent import LOCAL_SCORES, NODE_FEATURES, AgentConfig, VERAgent
from ver_model.memory import FUSIONS, PILLAR_POOLS
from ver_model.train import checkpoint
from ver_model.train.closed_loop import checkpoint_weights
from ver_model.train.device import end_distributed_run
from ver_model.train.navigation import LossConfig, OptimConfig, feature_stats, resolve_device, train_nav
from ver_sim.dataset import DatasetError
from ver_sim.env import VLNEnv
from ver_sim.episodes.instructions import tokenize
from ver_sim.scene.errors import InputError, SceneFormatError
from ver_sim.vector_env import TEACHERS, VectorVLNEnv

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


def agent_config(env: VLNEnv, args, perception=None, max_tokens: int | None = None) -> AgentConfig:
    """max_tokens: the longest instruction the agent trains on (default the env's); the text encoder gets
    at least 128 positions, more where the training instructions are longer (R4R's joined ones)."""
    c, z, y, x = feature_shape(env, perception, getattr(args, "level", 0))
    return AgentConfig(dim=args.dim, max_text_len=max(128, max_tokens or env.max_tokens), feat_dim=c,
                       volume_shape=(z, y, x), vocab_size=max(len(env.vocab), 2),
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
        agent.set_feature_stats(*feature_stats(env._features, vps, scale="cell" if how == "cell_std" else "channel"))


def init_weights(agent: VERAgent, ck: dict, path: str, vocab: list[str], features: str) -> None:
    """--init: load a navigation checkpoint's weights (feature standardisation included) into `agent`. Its agent
    config must equal the agent's but for max_text_len; positions the checkpoint lacks keep their fresh init. A
    field the checkpoint predates counts as its default (as `load_agent` reads it: new fields default to off)."""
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


def _rank() -> int:
    return torch.distributed.get_rank() if torch.distributed.is_initialized() else 0


def _plain(v):
    return list(v) if isinstance(v, tuple) else v


def split_scans(data, datasets, split, scans=None) -> list[str]:
    from ver_sim.episodes import load_split

    found = sorted({e.scan for d in datasets for e in load_split(data, d, split)})
    return [s for s in found if s in scans] if scans else found


def add_agent_flags(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--preset", choices=sorted(PRESETS), default="small", help="defaults for the flags below")
    ap.add_argument("--dim", type=int)
    ap.add_argument("--layers", type=int, help="depth of the state and global MLTs (paper: 4)")
    ap.add_argument("--text-layers", type=int)
    ap.add_argument("--heads", type=int)
    ap.add_argument("--dropout", type=float)
    ap.add_argument("--fusion", choices=FUSIONS, help="Eq. (9): masked (DUET's legal set), paper (as written) or revisit (every "
                    "observed node legal, visited ones too, the local mass only on the candidates; not in the paper; "
                    "R4R's recipe; the teacher then defaults to path)")
    ap.add_argument("--neighbourhood", type=int, default=9, help="|Omega_n|: 4, 9, 16 or 25")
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
    ap.add_argument("--view-cone", type=float, metavar="DEG",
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
    ap.add_argument("--level", type=int, default=0, help="live mode: the encoder level the agent reads")
    ap.add_argument("--view-size", type=int, default=96, help="live mode: width and height of the 36 rendered views "
                                                               "(those the perception model was trained on)")
    ap.add_argument("--bert", help="a local BERT folder (transformers' save_pretrained) as the text encoder; "
                                   "needs the optional `transformers` package")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda[:i]")
    ap.add_argument("--amp", action="store_true", help="bf16 mixed precision on CUDA")
    ap.add_argument("--scans", help="comma-separated scans: only their episodes (e.g. a split of the training houses)")


def apply_preset(args) -> None:
    for k, v in PRESETS[args.preset].items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--features", help="exported VER features, or 'oracle' (ground-truth occupancy, one-hot), "
                                       "'oracle_share' (the class shares of every cell), 'oracle+rooms' (and room "
                                       "types; a diagnostic), or give --perception (live mode)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--dataset", nargs="+", default=["r2r"], choices=["r2r", "reverie", "r4r"])
    ap.add_argument("--split", default="train")
    ap.add_argument("--pretrain-steps", type=int, default=0, help="offline pretraining mini-batches (0: none)")
    ap.add_argument("--tasks", nargs="+", choices=["mlm", "sap", "og"], help="pretraining tasks (small: sap og; paper: mlm sap og)")
    ap.add_argument("--pretrain-lr", type=float)
    ap.add_argument("--pretrain-batch", type=int)
    ap.add_argument("--steps", type=int, default=200, help="DAgger mini-batches")
    ap.add_argument("--batch", type=int, help="DAgger episodes per mini-batch")
    ap.add_argument("--lr", type=float)
    ap.add_argument("--warmup", type=int, help="linear learning-rate warm-up steps (each stage)")
    ap.add_argument("--schedule", choices=["constant", "cosine"])
    ap.add_argument("--ema", type=float, default=0.0,
                    help="also keep an exponential moving average of the weights with this decay (e.g. 0.999; "
                         "0: off; not in the paper); the checkpoint carries both, evaluate.py reads the EMA unless "
                         "given --weights raw")
    ap.add_argument("--focal-weight", type=float, help="weight of the volume-state heatmap focal term")
    ap.add_argument("--sigma", type=float, help="heatmap sigma in cells (paper: 3)")
    ap.add_argument("--tf-weight", type=float, default=0.25,
                    help="DAgger: weight of the teacher-forced term against the student's (paper: 0.25)")
    ap.add_argument("--student", choices=["sample", "argmax"], default="sample",
                    help="DAgger: the student's rollout samples its actions (paper, DUET) or takes the argmax")
    ap.add_argument("--feature-norm", choices=["cell", "cell_std", "none"],
                    help="cell: subtract the training mean of every (channel, cell), divide by each channel's std; "
                         "cell_std: divide by every (channel, cell)'s own std (before 2026-12-16); none: raw")
    ap.add_argument("--time-limit", type=float, help="minutes per stage (stops early, checkpoint kept)")
    ap.add_argument("--teacher", choices=TEACHERS,
                    help="the expert (default: path under --fusion revisit, else first_visits): first_visits (the "
                         "reference's viewpoints in the order of their first "
                         "visits, so where an R4R reference goes back no visited node is named; on R2R's and REVERIE's "
                         "references followed one viewpoint per action, the path teacher), path (the reference path "
                         "while the walk follows it, then the goal; DUET's R4R teacher; the default before 2026-12-21) "
                         "or goal (the shortest way to the goal from anywhere; before 2026-12-17)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--check-sync", action="store_true", help="under torchrun: compare the ranks' weights every step")
    ap.add_argument("--init", help="a navigation checkpoint whose weights the agent starts from (a fresh optimiser "
                                   "and schedule; the same agent flags, vocabulary and features)")
    add_agent_flags(ap)
    args = ap.parse_args(argv)
    apply_preset(args)
    if args.teacher is None:      # where visited nodes are targets the reference itself is the label
        args.teacher = "path" if args.fusion == "revisit" else "first_visits"
    try:
        res = _run(args)
    except (SceneFormatError, DatasetError, checkpoint.CheckpointError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2)
    end_distributed_run()
    return res


def _run(args) -> dict:
    if args.threads:
        torch.set_num_threads(args.threads)
    if not (args.features or args.perception):
        raise InputError("give --features (exported VER, or 'oracle') or --perception (live mode)")
    device = resolve_device(args.device)
    perception = None
    if args.perception:
        from ver_model.perception import load_perception

        perception = load_perception(args.perception)
    scans = args.scans.split(",") if args.scans else None
    features = args.features
    if features in ORACLES:
        features = oracle_features(args.data, split_scans(args.data, args.dataset, args.split, scans), kind=features)
    mode = "features" if features else "rgbd"
    from ver_sim.episodes import load_split
    from ver_sim.render import CameraRig

    rig = CameraRig(width=args.view_size, height=args.view_size)
    envs = {}
    for d in args.dataset:
        eps = load_split(args.data, d, args.split)
        if scans:
            eps = [e for e in eps if e.scan in scans]
        envs[d] = VLNEnv(args.data, d, args.split, obs_mode=mode, features=features, vocab=args.vocab, rig=rig,
                         episodes=eps)
    first = envs[args.dataset[0]]
    cfg = agent_config(first, args, perception, max(e.max_tokens for e in envs.values()))
    init = checkpoint.load(args.init, "navigation") if args.init else None
    if init is not None:     # keep every position the checkpoint learned
        cfg.max_text_len = max(cfg.max_text_len, int(init["config"].get("agent", {}).get("max_text_len", 0)))
    print(f"[train_nav] agent config: {json.dumps(dataclasses.asdict(cfg))} ({mode} mode, {device})")
    torch.manual_seed(args.seed)
    agent = VERAgent(cfg).to(device)
    if perception is not None:
        agent.attach_encoder(perception, args.level)
    if mode == "features":
        set_feature_norm(agent, first, sorted({e.scan for env in envs.values() for e in env.episodes}), args.feature_norm)
    if init is not None:     # after the feature norm: the weights were trained with the checkpoint's own
        init_weights(agent, init, args.init, list(first.vocab.words), str(args.features))
    out = Path(args.out)
    meta = {"agent": dataclasses.asdict(cfg), "args": vars(args), "vocab": list(first.vocab.words),
            "features": str(args.features)}
    loss = LossConfig(focal_weight=args.focal_weight, sigma=args.sigma, tf_weight=args.tf_weight, student=args.student)
    res = {}
    exclude_visited = cfg.fusion != "revisit"    # the goal-directed expert may name a visited node where it is legal
    if args.pretrain_steps:
        venvs = {d: VectorVLNEnv(e, args.pretrain_batch, pair_walks=cfg.graph_attention, teacher=args.teacher,
                                 exclude_visited=exclude_visited)
                 for d, e in envs.items()}
        oc = OptimConfig(lr=args.pretrain_lr, warmup=args.warmup, schedule=args.schedule, ema=args.ema)
        res["pretrain"] = train_nav(agent, venvs, out / "pretrain", args.pretrain_steps, "pretrain", oc, args.seed,
                                    config=meta, tasks=tuple(args.tasks), loss_cfg=loss, amp=args.amp,
                                    check_sync=args.check_sync, time_limit_min=args.time_limit)
        # the agent now holds the pretrained weights (trained, or loaded from OUT/pretrain on a resume);
        # DAgger starts from them (the trained ones, not their EMA) unless OUT/checkpoint.pt resumes it
    if args.steps:
        venvs = {d: VectorVLNEnv(e, args.batch, pair_walks=cfg.graph_attention, teacher=args.teacher,
                                 exclude_visited=exclude_visited)
                 for d, e in envs.items()}
        oc = OptimConfig(lr=args.lr, warmup=args.warmup, schedule=args.schedule, ema=args.ema)
        res["dagger"] = train_nav(agent, venvs, out, args.steps, "dagger", oc, args.seed, config=meta, loss_cfg=loss,
                                  amp=args.amp, check_sync=args.check_sync, time_limit_min=args.time_limit)
    elif args.pretrain_steps and _rank() == 0:   # pretraining only: its weights (and weight EMA) are the agent's
        pre = checkpoint.load(out / "pretrain" / "checkpoint.pt", "navigation")
        extra = {"model_ema": pre["model_ema"]} if "model_ema" in pre else {}
        checkpoint.save(out / "checkpoint.pt", kind="navigation", config={**meta, "loss": dataclasses.asdict(loss)},
                        model=agent.state_dict(), step=0, **extra)
    print(f"[train_nav] {res} -> {out / 'checkpoint.pt'}")
    return res


if __name__ == "__main__":
    from ver_sim.cli import run

    run(main)
