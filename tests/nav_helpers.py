"""Helpers of the navigation tests (tests/conftest.py holds their fixtures)."""
import h5py
import numpy as np
import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_sim.env import VLNEnv


def write_random_features(benchmark_dir, split, out):
    """Random (8, 4, 15, 15) features for every viewpoint of the split's scans."""
    out.mkdir(parents=True, exist_ok=True)
    env = VLNEnv(benchmark_dir, "r2r", split, obs_mode="graph")
    rng = np.random.default_rng(0)
    for scan in sorted({e.scan for e in env.episodes}):
        with h5py.File(out / f"{scan}.h5", "w") as f:
            for v in env.graph(scan).viewpoints:
                f[v] = rng.normal(size=(8, 4, 15, 15)).astype(np.float32)
    return out


def tiny_agent(env, **kw):
    """A one-layer agent of width 16 for env's features (8 channels where env has none), seed 0."""
    torch.manual_seed(0)
    c = env.observation_space["features"].shape[0] if "features" in env.observation_space.spaces else 8
    return VERAgent(AgentConfig(dim=16, feat_dim=c, vocab_size=len(env.vocab), state_layers=1, global_layers=1,
                                text_layers=1, heads=2, dropout=0.0, **kw))
