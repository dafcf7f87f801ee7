"""Every number and path checked at the edge ("nothing lost, nothing silently wrong"): the tables are the
specification. A bad count, size, limit, seed, level, angle, batch or worker count ends where it is parsed, before
any work, with one line that names the input and the fix (exit code 2 for a command; the exception type and
message for a Python API); a valid value keeps its meaning.

Part 1 runs in this process: the argparse types of ver_sim/cli.py, the config ranges of ver_model/config.py and
the Python APIs (the env, the vector env, the perception dataset, the viewer's trajectories, the device). Part 2
is the commands: FLAGS calls each command's main() here through ver_sim.cli.run, as its console command does (every
flag wired to its type), and COMMANDS runs the scripts as a user does (`python scripts/NAME.py ...`): exit code 2,
no traceback, the needle in the last line of stderr, nothing written. Last, a valid value keeps its meaning: a
batch larger than the episodes is the episodes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ver_sim import cli as arg

# ---- part 1: in this process ------------------------------------------------------------------------------------
# (type, text, the error's needle; None: valid, and `want` is what it parses to)
TYPES = [
    (arg.positive_int, "0", "must be 1 or more, got 0", None),
    (arg.positive_int, "-3", "must be 1 or more", None),
    (arg.positive_int, "2.5", "expected a whole number", None),
    (arg.positive_int, "1", None, 1),
    (arg.non_negative_int, "-1", "must be 0 or more", None),
    (arg.non_negative_int, "0", None, 0),
    (arg.limit, "0", "leave the flag out for all", None),
    (arg.limit, "-1", "must be 1 or more", None),
    (arg.seed, "-1", "in 0 .. 4294967295", None),
    (arg.seed, str(2 ** 32), "in 0 .. 4294967295", None),
    (arg.seed, "0", None, 0),
    (arg.positive_float, "0", "must be above 0", None),
    (arg.positive_float, "nan", "finite", None),
    (arg.positive_float, "inf", "finite", None),
    (arg.positive_float, "0.02", None, 0.02),
    (arg.non_negative_float, "-0.5", "0 or more", None),
    (arg.non_negative_float, "0", None, 0.0),
    (arg.image_size, "100000", "in 1 .. 4096", None),
    (arg.image_size, "0", "in 1 .. 4096", None),
    (arg.image_size, "4096", None, 4096),
    (arg.headings, "0", "in 1 .. 360", None),
    (arg.vfov, "180", "between 0 and 180", None),
    (arg.port, "70000", "0: any free port", None),
    (arg.port, "0", None, 0),
    (arg.perfect_square, "8", "square number", None),
    (arg.perfect_square, "25", None, 25),
    (arg.elevations, "0,95", "strictly between -90 and 90", None),
    (arg.elevations, "-90", "strictly between -90 and 90", None),
    (arg.elevations, "30,0", "ascending", None),
    (arg.elevations, "up,down", "separated by commas", None),
    (arg.elevations, "-30,0,30", None, (-30.0, 0.0, 30.0)),
    (arg.float_range(0, 1, hi_open=True, hint="0: off"), "1", "0: off", None),
]


@pytest.mark.parametrize("kind,text,needle,want", TYPES, ids=[f"{t[0].__name__}-{t[1]}-{i}" for i, t in enumerate(TYPES)])
def test_argparse_types(kind, text, needle, want):
    if needle is None:
        assert kind(text) == want
        return
    with pytest.raises(argparse.ArgumentTypeError) as e:
        kind(text)
    assert needle in str(e.value), str(e.value)


def test_a_type_error_is_argparse_one_line_naming_the_flag(capsys):
    ap = argparse.ArgumentParser(prog="x.py")
    ap.add_argument("--limit", type=arg.limit)
    with pytest.raises(SystemExit) as e:
        ap.parse_args(["--limit", "0"])
    assert e.value.code == 2
    assert "x.py: error: argument --limit: must be 1 or more, got 0" in capsys.readouterr().err.splitlines()[-1]


# (override, needle): a count or size out of its range is refused when the config is loaded
CONFIG = [
    ("model.dim=-4", "model.dim = -4: must be 1 or more"),
    ("train.steps=-1", "train.steps = -1: must be 1 or more"),
    ("train.steps=0", "train.steps = 0"),
    ("train.batch_size=0", "train.batch_size = 0"),
    ("train.log_every=0", "train.log_every"),
    ("train.workers=-1", "train.workers = -1: must be 0 or more (0: load in the training process)"),
    ("train.seed=-1", "train.seed = -1"),
    ("train.lr=0", "train.lr = 0.0: must be above 0"),
    ("train.time_limit_min=-5", "train.time_limit_min"),
    ("model.queries=[4,0,15]", "model.queries = (4, 0, 15)"),
    ("model.dropout=1", "model.dropout = 1.0"),
    ("model.dropout=nan", "model.dropout = nan"),
    ("model.heads=3", "model.dim 64 must be a multiple of model.heads 3"),
    ("model.det_level=5", "model.det_level 5"),
    ("model.backbone_stride=3", "model.backbone_stride 3"),
    ("loss.enet_c=1", "loss.enet_c = 1.0: must be above 1"),
    ("loss.focal_alpha=2", "loss.focal_alpha"),
    ("loss.task_weights=[1,-1,1]", "loss.task_weights"),
    ("model.dim=3.7", "expected an integer"),                  # no longer cut to 3
    ("loss.lovasz=true", "expected a number"),                 # a switch is no weight
]


@pytest.mark.parametrize("override,needle", CONFIG, ids=[c[0] for c in CONFIG])
def test_config_ranges(override, needle):
    from ver_model.config import ConfigError, load_config

    with pytest.raises(ConfigError) as e:
        load_config("small", [override])
    assert needle in str(e.value) and override.split("=")[0] in str(e.value), str(e.value)


def test_config_valid_values_keep_their_meaning(tmp_path):
    from ver_model.config import ConfigError, load_config

    for name in ("tiny", "small", "paper"):
        load_config(name)
    cfg = load_config("small", ["model.heads=3", "model.dim=96", "train.time_limit_min=0", "train.workers=0",
                                "train.grad_clip=0", "train.lr=1e-3", "model.dim=96.0", "loss.unobserved_weight=0"])
    assert (cfg.model.dim, cfg.model.heads, cfg.train.lr, cfg.train.time_limit_min) == (96, 3, 1e-3, 0.0)
    path = tmp_path / "c.yaml"
    path.write_text("train:\n  steps: -1\n")                    # a file's number is checked too, and named
    with pytest.raises(ConfigError) as e:
        load_config(str(path))
    assert str(e.value).startswith(str(path)) and "train.steps = -1" in str(e.value)


@pytest.fixture(scope="module")
def graph_env(benchmark_dir):
    from ver_sim.env import VLNEnv

    return VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph")


def _vector(env, n):
    from ver_sim.vector_env import VectorVLNEnv

    return VectorVLNEnv(env, n)


# (name, call on the graph-mode env, exception type, needle)
ENV = [
    ("misspelt option", lambda e: e.reset(options={"episod": 3}), ValueError, "unknown key 'episod'; the keys VLNEnv reads: 'episode'"),
    ("episode True", lambda e: e.reset(options={"episode": True}), ValueError, "episode True is neither"),
    ("episode 1.0", lambda e: e.reset(options={"episode": 1.0}), ValueError, "episode 1.0 is neither"),
    ("episode past the end", lambda e: e.reset(options={"episode": 10 ** 6}), ValueError, "no episode 1000000"),
    ("options a list", lambda e: e.reset(options=[1]), ValueError, "takes a dict"),
    ("vector 2.5 slots", lambda e: _vector(e, 2.5), ValueError, "num_envs must be an integer of 1 or more, got 2.5"),
    ("vector 0 slots", lambda e: _vector(e, 0), ValueError, "num_envs must be an integer of 1 or more, got 0"),
    ("vector True slots", lambda e: _vector(e, True), ValueError, "got True"),
    ("vector of a string", lambda e: _vector("env", 2), TypeError, "takes a VLNEnv"),
    ("too few actions", lambda e: (lambda v: (v.reset([0, 1]), v.step([0])))(_vector(e, 2)), ValueError,
     "1 actions for 2 slots"),
    ("episode index 0.5", lambda e: _vector(e, 1).reset([0.5]), ValueError, "an episode index must be an integer"),
    ("slot past the end", lambda e: _vector(e, 2).reset_slot(5, 0), ValueError, "slot 5: there are 2 slots"),
]


@pytest.mark.parametrize("name,call,exc,needle", ENV, ids=[c[0] for c in ENV])
def test_env_and_vector_env(graph_env, name, call, exc, needle):
    with pytest.raises(exc) as e:
        call(graph_env)
    assert needle in str(e.value), str(e.value)


@pytest.mark.parametrize("kw,needle", [({"max_steps": 0}, "max_steps"), ({"max_nodes": 2.5}, "max_nodes"),
                                       ({"max_candidates": -1}, "max_candidates"), ({"max_objects": True}, "max_objects"),
                                       ({"max_instruction_tokens": 0}, "max_instruction_tokens")])
def test_env_counts(benchmark_dir, kw, needle):
    from ver_sim.env import VLNEnv

    with pytest.raises(ValueError) as e:
        VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph", **kw)
    assert f"{needle} must be an integer of 1 or more" in str(e.value)


def test_valid_resets_and_the_readme_env_in_a_vector_env(benchmark_dir, graph_env):
    import gymnasium                                           # VER/VLN-v0: registered by `import ver_sim`

    assert graph_env.reset(options={"episode": np.int64(1)})[1]["instr_id"] == graph_env.episodes[1].instr_id
    iid = graph_env.episodes[2].instr_id
    assert graph_env.reset(options={"episode": iid})[1]["instr_id"] == iid
    graph_env.reset(options={})
    wrapped = gymnasium.make("VER/VLN-v0", data=benchmark_dir, dataset="r2r", split="val_unseen", obs_mode="graph")
    venv = _vector(wrapped, 2)                                 # the README's env: unwrapped, not an AttributeError
    assert venv.reset([0, 1])["active"].all()
    venv.step(np.zeros(2, np.int64))
    assert not venv.active.any()


def test_camera_rig_refuses_views_past_vertical():
    from ver_sim.render import CameraRig

    with pytest.raises(ValueError, match="strictly between -90 and 90"):
        CameraRig(elevations=(0.0, 95.0))


def test_device_error_is_an_input_error():
    from ver_model.train.device import resolve_device
    from ver_sim.scene.errors import InputError

    with pytest.raises(InputError, match="auto, cpu or cuda"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA device"):
            resolve_device("cuda")
    else:
        with pytest.raises(InputError, match="CUDA devices"):
            resolve_device(f"cuda:{torch.cuda.device_count()}")


@pytest.fixture(scope="module")
def mixed_dataset(tiny_dataset, tmp_path_factory):
    """The tiny dataset beside a copy of its file whose pictures are 48 pixels wide: two rigs in one folder."""
    import h5py

    out = tmp_path_factory.mktemp("mixed")
    src = next(tiny_dataset.glob("*.h5"))
    shutil.copy(src, out / "a.h5")
    shutil.copy(src, out / "b.h5")
    with h5py.File(out / "b.h5", "r+") as h:
        for g in h.values():
            v, hh, _, c = g["rgb"].shape
            del g["rgb"]
            g["rgb"] = np.zeros((v, hh, 48, c), np.uint8)
    return out


@pytest.fixture(scope="module")
def perception_ckpt(tmp_path_factory) -> Path:
    """An untrained tiny perception checkpoint (its 2 levels: 4x15x15 and 8x30x30)."""
    from ver_model.config import load_config
    from ver_model.perception import VERPerception
    from ver_model.train import checkpoint

    cfg = load_config("tiny")
    path = tmp_path_factory.mktemp("ck") / "checkpoint.pt"
    checkpoint.save(path, kind="perception", config=cfg.to_dict(), model=VERPerception(cfg).state_dict(), step=0)
    return path


def test_a_folder_of_two_rigs_is_refused_when_opened(mixed_dataset, tiny_dataset):
    from ver_model.config import load_config
    from ver_model.data import PerceptionDataset
    from ver_sim.dataset import DatasetError

    cfg = load_config("tiny").model
    with pytest.raises(DatasetError) as e:
        PerceptionDataset(mixed_dataset, cfg)
    assert "b.h5" in str(e.value) and "a.h5" in str(e.value) and "width 48 here, 32 there" in str(e.value)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(DatasetError, match="limit must be a whole number of 1 or more"):
            PerceptionDataset(tiny_dataset, cfg, bad)
    assert len(PerceptionDataset(tiny_dataset, cfg, 2)) == 2 and len(PerceptionDataset(tiny_dataset, cfg)) == 3


def _trajectories(tmp_path, name, text):
    path = tmp_path / f"{name}_trajectories.json"
    path.write_text(text)
    return path


TRAJECTORIES = [
    ("not JSON", "nope", "line 1: not valid JSON"),
    ("not a list", '{"a": 1}', "expected a JSON list"),
    ("a record not an object", "[3]", "record 0: expected an object"),
    ("no trajectory", '[{"instr_id": "1_0"}]', "record 0: no 'trajectory'"),
    ("no instr_id", '[{"trajectory": [["a", 0, 0]]}]', "record 0: no 'instr_id'"),
    ("empty trajectory", '[{"instr_id": "1_0", "trajectory": []}]', "'trajectory' is not a non-empty list"),
    ("a step not a viewpoint", '[{"instr_id": "1_0", "trajectory": [[3, 0, 0]]}]', "record 0 trajectory[0]"),
]


@pytest.mark.parametrize("name,text,needle", TRAJECTORIES, ids=[c[0] for c in TRAJECTORIES])
def test_viewer_trajectories(tmp_path, name, text, needle):
    from ver_sim.scene.errors import SceneFormatError
    from ver_sim.viewer import load_trajectories

    path = _trajectories(tmp_path, "agent", text)
    with pytest.raises(SceneFormatError) as e:
        load_trajectories(path)
    assert str(e.value).startswith(str(path)) and needle in str(e.value), str(e.value)


def test_viewer_trace_beside_the_trajectories(tmp_path):
    from ver_sim.scene.errors import SceneFormatError
    from ver_sim.viewer import load_trajectories

    path = _trajectories(tmp_path, "ver", '[{"instr_id": "1_0", "trajectory": [["a", 0, 0], "b"]}]')
    assert load_trajectories(path) == ([{"instr_id": "1_0", "trajectory": [["a", 0, 0], "b"]}], {})
    (tmp_path / "ver_trace.json").write_text("[1]")
    with pytest.raises(SceneFormatError, match="ver_trace.json"):
        load_trajectories(path)


# ---- part 2: the commands ------------------------------------------------------------------------------------
# (script, arguments, the needle of the last stderr line); {bench}: the tiny benchmark, {ds}: a tiny rendered dataset,
# {mixed}: a folder of two rigs, {ck}: a tiny perception checkpoint, {tmp}: a scratch folder (nothing may be written
# into {tmp}/o: every row is refused before any work). FLAGS run each command's main() in this process, as its
# console command does (ver_sim.cli.run): the wiring of every flag to its type; COMMANDS run the scripts as a user
# does, one row at least per command and every check that is not a flag's type.
OUT = ["--out", "{tmp}/o"]
FLAGS = [
    ("render_dataset", ["--data", "{bench}", *OUT, "--limit", "-1"], "argument --limit: must be 1 or more, got -1"),
    ("render_dataset", ["--data", "{bench}", *OUT, "--height", "0"], "argument --height: must be in 1 .. 4096"),
    ("render_dataset", ["--data", "{bench}", *OUT, "--headings", "0"], "argument --headings"),
    ("render_dataset", ["--data", "{bench}", *OUT, "--vfov", "0"], "argument --vfov"),
    ("render_dataset", ["--data", "{bench}", *OUT, "--workers", "0"], "argument --workers: must be 1 or more"),
    ("render_dataset", ["--data", "{bench}", *OUT, "--elevations", "30,0"], "argument --elevations: give the elevations in"),
    ("eval_perception", ["--ckpt", "{ck}", "--data", "{ds}", *OUT, "--level", "-1"], "argument --level"),
    ("train_nav", ["--data", "{bench}", *OUT, "--steps", "-3"], "argument --steps: must be 0 or more"),
    ("train_nav", ["--data", "{bench}", *OUT, "--batch", "0"], "argument --batch: must be 1 or more"),
    ("train_nav", ["--data", "{bench}", *OUT, "--pretrain-batch", "0"], "argument --pretrain-batch"),
    ("train_nav", ["--data", "{bench}", *OUT, "--neighbourhood", "8"], "argument --neighbourhood: must be a square"),
    ("train_nav", ["--data", "{bench}", *OUT, "--seed", "-1"], "argument --seed"),
    ("train_nav", ["--data", "{bench}", *OUT, "--threads", "-1"], "argument --threads"),
    ("train_nav", ["--data", "{bench}", *OUT, "--time-limit", "-1"], "argument --time-limit"),
    ("train_nav", ["--data", "{bench}", *OUT, "--ema", "1"], "argument --ema"),
    ("train_nav", ["--data", "{bench}", *OUT, "--lr", "0"], "argument --lr: must be above 0"),
    ("train_nav", ["--data", "{bench}", *OUT, "--warmup", "-1"], "argument --warmup"),
    ("train_nav", ["--data", "{bench}", *OUT, "--sigma", "0"], "argument --sigma"),
    ("train_nav", ["--data", "{bench}", *OUT, "--dim", "0"], "argument --dim"),
    ("train_nav", ["--data", "{bench}", *OUT, "--dropout", "1"], "argument --dropout"),
    ("train_nav", ["--data", "{bench}", *OUT, "--view-cone", "180"], "argument --view-cone"),
    ("train_nav", ["--data", "{bench}", *OUT, "--view-size", "0"], "argument --view-size"),
    ("train_nav", ["--data", "{bench}", *OUT, "--features", "oracle", "--device", "tpu"], "--device must be auto"),
    ("evaluate", ["--data", "{bench}", *OUT, "--batch", "-2"], "argument --batch: must be 1 or more"),
    ("evaluate", ["--data", "{bench}", *OUT, "--seed", "-1"], "argument --seed"),
    ("evaluate", ["--data", "{bench}", *OUT, "--level", "-1"], "argument --level"),
    ("make_scenes", [*OUT, "--houses", "0"], "argument --houses"),
    ("make_scenes", [*OUT, "--seed", "-1"], "argument --seed"),
    ("make_benchmark", [*OUT, "--paths-per-house", "0"], "argument --paths-per-house"),
    ("make_benchmark", [*OUT, "--train-houses", "0"], "argument --train-houses"),
    ("make_benchmark", [*OUT, "--test-houses", "-1"], "argument --test-houses"),
    ("make_benchmark", [*OUT, "--extra-train-houses", "-1"], "argument --extra-train-houses"),
    ("make_benchmark", [*OUT, "--workers", "0"], "argument --workers"),
    ("fuse", ["--data", "{bench}", "--scan", "x", "--out", "{tmp}/o/f.ply", "--max-depth", "-1"], "argument --max-depth"),
    ("fuse", ["--data", "{bench}", "--scan", "x", "--out", "{tmp}/o/f.ply", "--elevations=-95"], "argument --elevations"),
    ("fuse", ["--data", "{bench}", "--scan", "x", "--out", "{tmp}/o/f.ply", "--width", "5000"], "argument --width"),
    ("fit_threshold", ["--ckpt", "{ck}", "--data", "{ds}", "--level", "-1"], "argument --level"),
    ("demo", [*OUT, "--size", "0"], "argument --size"),
    ("demo", [*OUT, "--perception-steps", "0"], "argument --perception-steps"),
    ("demo", [*OUT, "--pretrain-steps", "-1"], "argument --pretrain-steps"),
    ("demo", [*OUT, "--nav-minutes", "-1"], "argument --nav-minutes"),
]


@pytest.fixture(scope="module")
def where(benchmark_dir, tiny_dataset, mixed_dataset, perception_ckpt, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("edge")
    _trajectories(tmp, "bad", '[{"instr_id": "1_0"}]')
    return dict(bench=benchmark_dir, ds=tiny_dataset, mixed=mixed_dataset, ck=perception_ckpt, tmp=tmp)


@pytest.mark.parametrize("module,args,needle", FLAGS, ids=[f"{c[0]} {' '.join(c[1][-2:])}" for c in FLAGS])
def test_a_flag_refuses_a_bad_number_in_one_line(where, capsys, module, args, needle):
    import importlib

    from ver_sim.cli import run

    main = importlib.import_module(f"ver_cli.{module}").main
    with pytest.raises(SystemExit) as e:
        run(main, [a.format(**where) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and err and needle in err[-1], err
    assert not (where["tmp"] / "o").exists()


COMMANDS = [
    ("render_dataset.py", ["--data", "{bench}", *OUT, "--limit", "0"], "argument --limit: must be 1 or more, got 0 (leave"),
    ("render_dataset.py", ["--data", "{bench}", *OUT, "--elevations", "0,95"], "argument --elevations: 95 degrees"),
    ("render_dataset.py", ["--data", "{bench}", *OUT, "--width", "100000"], "argument --width: must be in 1 .. 4096"),
    ("eval_perception.py", ["--ckpt", "{ck}", "--data", "{ds}", *OUT, "--limit", "0"], "argument --limit"),
    ("eval_perception.py", ["--ckpt", "{ck}", "--data", "{ds}", *OUT, "--export-features", "--level", "5"],
     "--level 5: {ck} has the levels 0 (4x15x15), 1 (8x30x30)"),
    ("eval_perception.py", ["--ckpt", "{ck}", "--data", "{mixed}", *OUT], "rendered with another rig than a.h5"),
    ("train_perception.py", ["--config", "tiny", "--data", "{mixed}", *OUT, "train.batch_size=2"], "width 48 here, 32 there"),
    ("train_perception.py", ["--config", "tiny", "--data", "{ds}", *OUT, "train.steps=-1"], "train.steps = -1"),
    ("train_perception.py", ["--config", "tiny", "--data", "{ds}", *OUT, "model.dim=-4"], "model.dim = -4"),
    ("train_perception.py", ["--config", "tiny", "--data", "{ds}", *OUT, "--device", "tpu"], "--device must be auto"),
    ("train_nav.py", ["--data", "{bench}", *OUT, "--pretrain-steps", "-5", "--steps", "-3"], "argument --pretrain-steps"),
    ("train_nav.py", ["--data", "{bench}", *OUT, "--features", "oracle", "--scans", "../x"],
     "--scans: no episodes of scan '../x' in"),
    ("evaluate.py", ["--data", "{bench}", *OUT, "--limit", "0"], "argument --limit: must be 1 or more"),
    ("evaluate.py", ["--data", "{bench}", *OUT, "--batch", "0"], "argument --batch: must be 1 or more"),
    ("evaluate.py", ["--data", "{bench}", *OUT, "--scans", "nope"], "--scans: no episodes of scan 'nope' in"),
    ("make_scenes.py", [*OUT, "--first", "-3"], "argument --first: must be 0 or more"),
    ("make_benchmark.py", [*OUT, "--seed", "-1"], "argument --seed: must be in 0 .. 4294967295"),
    ("fuse.py", ["--data", "{bench}", "--scan", "x", "--out", "{tmp}/o/f.ply", "--voxel", "0"], "argument --voxel"),
    ("fit_threshold.py", ["--ckpt", "{ck}", "--data", "{ds}", "--limit", "0"], "argument --limit"),
    ("viewer.py", ["--data", "{bench}", "--port", "70000"], "argument --port: must be in 0 .. 65535"),
    ("viewer.py", ["--data", "{bench}", "--episodes", "{tmp}/bad_trajectories.json", "--export-html", "{tmp}/o/v.html"],
     "bad_trajectories.json: record 0: no 'trajectory'"),
]
if not torch.cuda.is_available():               # the machine has none: --device cuda is a user's mistake here
    COMMANDS += [("train_perception.py", ["--data", "{ds}", *OUT, "--device", "cuda"], "sees no CUDA device"),
                 ("eval_perception.py", ["--ckpt", "{ck}", "--data", "{ds}", *OUT, "--device", "cuda"], "sees no CUDA device")]


@pytest.mark.parametrize("script,args,needle", COMMANDS, ids=[f"{c[0]} {' '.join(c[1][-2:])}" for c in COMMANDS])
def test_a_command_refuses_a_bad_input_in_one_line(where, script, args, needle):
    r = subprocess.run([sys.executable, f"scripts/{script}", *(a.format(**where) for a in args)], capture_output=True,
                       text=True, timeout=300)
    last = (r.stderr.strip().splitlines() or [""])[-1]
    assert r.returncode == 2 and "Traceback" not in r.stderr, f"rc {r.returncode}\n{r.stderr[-2000:]}"
    assert needle.format(**where) in last, r.stderr[-2000:]
    assert not (where["tmp"] / "o").exists()                   # refused before any work: nothing written


def test_a_batch_larger_than_the_episodes_is_the_episodes(benchmark_dir, features, tmp_path, monkeypatch):
    """evaluate.py --batch 100000 ran 100000 slots (23 GB, killed); now the batch is the episodes evaluated."""
    from ver_cli import evaluate, train_nav
    from ver_sim import vector_env

    nav = tmp_path / "nav"
    train_nav.main(["--data", str(benchmark_dir), "--split", "val_unseen", "--features", str(features), "--out", str(nav),
                    "--steps", "1", "--batch", "2", "--dim", "16", "--layers", "1", "--text-layers", "1", "--heads", "2",
                    "--device", "cpu"])
    slots = []

    class Recorded(vector_env.VectorVLNEnv):
        def __init__(self, env, num_envs, **kw):
            slots.append(num_envs)
            assert num_envs <= 1000, "the batch was not capped"         # before 100000 slots are made
            super().__init__(env, num_envs, **kw)

    monkeypatch.setattr(vector_env, "VectorVLNEnv", Recorded)
    scores = evaluate.main(["--data", str(benchmark_dir), "--split", "val_unseen", "--agent", "ver", "--ckpt",
                            str(nav / "checkpoint.pt"), "--features", str(features), "--batch", "100000", "--limit", "2",
                            "--device", "cpu", "--out", str(tmp_path / "ev")])
    assert slots == [2] and "ver" in scores
    assert len(json.loads((tmp_path / "ev" / "ver_trajectories.json").read_text())) == 2
