"""train_nav.py --ema: an exponential moving average of the navigation agent's weights, kept beside the trained
ones, carried across a resume and into the checkpoint, and read by evaluate.py unless told --weights raw."""
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tests.nav_helpers import tiny_agent
from ver_model.train import checkpoint
from ver_model.train.closed_loop import load_agent
from ver_model.train.navigation import OptimConfig, WeightEMA, train_nav
from ver_sim.vector_env import VectorVLNEnv

REPO = Path(__file__).resolve().parents[1]


class _Toy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(3))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))


def test_the_ema_follows_its_formula_with_the_warm_up():
    m = _Toy()
    ema = WeightEMA(m, 0.9)
    expect = torch.zeros(3)
    for step in range(1, 101):
        value = float(step % 7)
        with torch.no_grad():
            m.w.fill_(value)
            m.count.fill_(step)
        ema.update(m, step)
        d = min(0.9, (1 + step) / (10 + step))          # 2/11 at the first update: the start is not frozen
        expect = d * expect + (1 - d) * value
        torch.testing.assert_close(ema.state["w"], expect)
        assert int(ema.state["count"]) == step        # not floating point: copied
    assert d == 0.9                                   # the warm-up ends at step 80 (81/90 = 0.9)
    with pytest.raises(ValueError, match="decay"):
        WeightEMA(m, 1.0)


def _setup(env):
    env.episodes = env.episodes[:4]
    agent = tiny_agent(env)
    venv = VectorVLNEnv(env, 2)
    cfg = {"agent": dataclasses.asdict(agent.cfg), "vocab": env.vocab.words}
    return agent, venv, cfg


def test_the_ema_is_saved_resumed_and_read_back(env, tmp_path):
    agent, venv, cfg = _setup(env)
    oc = OptimConfig(lr=1e-2, ema=0.9)
    out = tmp_path / "nav"
    train_nav(agent, {"r2r": venv}, out, steps=2, lr=oc, config=cfg, log=lambda *_: None)
    ck2 = checkpoint.load(out / "checkpoint.pt", "navigation")
    assert ck2["config"]["optim"]["ema"] == 0.9
    assert set(ck2["model_ema"]) == set(ck2["model"])
    assert any(not torch.equal(ck2["model_ema"][k], ck2["model"][k]) for k in ck2["model"])
    train_nav(agent, {"r2r": venv}, out, steps=3, lr=oc, config=cfg, log=lambda *_: None)    # resumes at step 2
    ck3 = checkpoint.load(out / "checkpoint.pt", "navigation")
    d = min(0.9, (1 + 3) / (10 + 3))
    for k, v in ck3["model"].items():        # the third update moved the saved average, not a fresh one
        if v.is_floating_point():
            torch.testing.assert_close(ck3["model_ema"][k], d * ck2["model_ema"][k] + (1 - d) * v)
    ema_agent, _, ck = load_agent(out / "checkpoint.pt")
    assert ck["weights"] == "ema"
    assert all(torch.equal(v, ck3["model_ema"][k]) for k, v in ema_agent.state_dict().items())
    raw_agent, _, ck = load_agent(out / "checkpoint.pt", weights="raw")
    assert ck["weights"] == "raw"
    assert all(torch.equal(v, ck3["model"][k]) for k, v in raw_agent.state_dict().items())


def test_a_checkpoint_without_an_ema_reads_its_weights_and_refuses_ema(env, tmp_path):
    agent, venv, cfg = _setup(env)
    train_nav(agent, {"r2r": venv}, tmp_path / "nav", steps=1, config=cfg, log=lambda *_: None)
    assert "model_ema" not in checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")
    assert load_agent(tmp_path / "nav" / "checkpoint.pt")[2]["weights"] == "raw"
    with pytest.raises(checkpoint.CheckpointError, match="--weights raw"):
        load_agent(tmp_path / "nav" / "checkpoint.pt", weights="ema")


def test_the_scripts_carry_and_read_the_ema(benchmark_dir, tmp_path):
    """train_nav.py --ema with pretraining only: the final checkpoint carries the pretraining's EMA;
    evaluate.py reads it by default and the trained weights with --weights raw (two runs that say which)."""
    run = lambda script, *a: subprocess.run([sys.executable, script, *a], capture_output=True, text=True,
                                            timeout=600, cwd=REPO)
    out = tmp_path / "run"
    r = run("scripts/train_nav.py", "--data", str(benchmark_dir), "--features", "oracle", "--dim", "16",
            "--device", "cpu", "--steps", "0", "--pretrain-batch", "2", "--tasks", "sap", "--pretrain-steps", "3",
            "--ema", "0.9", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    final = checkpoint.load(out / "checkpoint.pt", "navigation")
    pre = checkpoint.load(out / "pretrain" / "checkpoint.pt", "navigation")
    assert all(torch.equal(final["model_ema"][k], v) for k, v in pre["model_ema"].items())
    said = {}
    for weights in ("auto", "raw"):
        r = run("scripts/evaluate.py", "--data", str(benchmark_dir), "--dataset", "r2r", "--split", "val_unseen",
                "--agent", "ver", "--ckpt", str(out / "checkpoint.pt"), "--features", "oracle", "--limit", "2",
                "--device", "cpu", "--weights", weights, "--out", str(tmp_path / f"eval_{weights}"))
        assert r.returncode == 0, r.stderr[-2000:]
        said[weights] = r.stdout
    assert "the weight EMA" in said["auto"] and "the trained weights" in said["raw"]
