"""The VER navigation agent in closed loop, on synthetic VER features of the tiny benchmark."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train.navigation import rollout, train_dagger
from ver_sim.env import VLNEnv


@pytest.fixture(scope="module")
def features(benchmark_dir, tmp_path_factory):
    """Random (8, 4, 15, 15) features for every viewpoint of the val_unseen scans."""
    out = tmp_path_factory.mktemp("feats")
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph")
    rng = np.random.default_rng(0)
    for scan in {e.scan for e in env.episodes}:
        with h5py.File(out / f"{scan}.h5", "w") as f:
            for v in env.graph(scan).viewpoints:
                f[v] = rng.normal(size=(8, 4, 15, 15)).astype(np.float32)
    return out


@pytest.fixture()
def env(benchmark_dir, features):
    return VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)


def _agent(env, **kw):
    torch.manual_seed(0)
    return VERAgent(AgentConfig(dim=16, feat_dim=8, vocab_size=len(env.vocab), state_layers=1, global_layers=1,
                                text_layers=1, heads=2, dropout=0.0, **kw))


def test_a_decision_covers_the_memory_nodes(env):
    agent = _agent(env)
    obs, info = env.reset(options={"episode": 0})
    d = agent.step(agent.start(obs), obs, info)
    assert d["nodes"][0] == info["viewpoint"] and set(d["nodes"]) == set(info["node_ids"])
    assert d["p_hat"].shape == (len(d["nodes"]),) and (d["p_hat"] >= 0).all()
    assert torch.isclose(d["p2d"].sum(), torch.tensor(1.0))
    a = agent.to_env_action(d, d["nodes"][1], env.node_index)
    assert obs["action_mask"][a] == 1


def test_teacher_forcing_walks_the_reference_path(env):
    agent = _agent(env)
    rng = np.random.default_rng(0)
    for i in range(3):
        loss, path = rollout(agent, env, i, "teacher", rng)
        assert path == env.episodes[i].path and loss is not None and torch.isfinite(loss)


@pytest.mark.parametrize("flags", [{"use_volume_state": False}, {"use_memory": False}, {"omega": 25}, {"zero_visual": True}])
def test_ablations_run(env, flags):
    agent = _agent(env, **flags)
    loss, path = rollout(agent, env, 0, "sample", np.random.default_rng(0))
    assert torch.isfinite(loss) and path[0] == env.episodes[0].start


def test_dagger_steps_lower_the_teacher_loss(env, tmp_path):
    agent = _agent(env)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        before = torch.stack([rollout(agent, env, i, "teacher", rng)[0] for i in range(2)]).mean()
    env.episodes = env.episodes[:2]
    train_dagger(agent, env, tmp_path / "nav", steps=8, batch=2, lr=3e-3, ckpt_every=4, log=lambda *_: None)
    with torch.no_grad():
        after = torch.stack([rollout(agent, env, i, "teacher", rng)[0] for i in range(2)]).mean()
    assert after < before
    assert json.loads((tmp_path / "nav" / "log.jsonl").read_text().splitlines()[-1])["step"] == 8


def test_train_and_evaluate_scripts(benchmark_dir, features, tmp_path):
    r = subprocess.run([sys.executable, "scripts/train_nav.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                        "--features", str(features), "--out", str(tmp_path / "nav"), "--steps", "1", "--batch", "1", "--dim", "16"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for extra in ([], ["--zero-visual"]):
        r = subprocess.run([sys.executable, "scripts/evaluate.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                            "--agent", "ver", "--ckpt", str(tmp_path / "nav" / "checkpoint.pt"), "--features", str(features),
                            "--out", str(tmp_path / "ev"), *extra], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "ev" / "ver_metrics.json").exists() and (tmp_path / "ev" / "ver_zero_visual_metrics.json").exists()
