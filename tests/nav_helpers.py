"""Helpers of the navigation tests (tests/conftest.py holds their fixtures)."""
import contextlib
import importlib
import io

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


def call(cmd: str, argv: list) -> tuple[int, str, str]:
    """ver_cli.<cmd>.main(argv) as its console command runs it -> (exit code, stdout, stderr)."""
    from ver_sim.cli import run

    main = importlib.import_module(f"ver_cli.{cmd}").main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            run(main, [str(a) for a in argv])
            rc = 0
        except SystemExit as e:
            rc = e.code
    return rc, out.getvalue(), err.getvalue()


def teacher_forced_fit(agent, venv, episodes: list[int], steps: int = 100, lr: float = 3e-3):
    """Teacher forcing on `episodes` for `steps` AdamW updates (the heatmap term at the small preset's weight and
    sigma) -> (teacher agreement before, teacher_replay's result after): the overfit tests of both agents."""
    from ver_model.train.navigation import LossConfig, action_total, rollout, teacher_replay

    opt = torch.optim.AdamW(agent.parameters(), lr=lr)
    lc = LossConfig(focal_weight=0.1, sigma=1.0)
    before = teacher_replay(agent, venv, episodes)["teacher_accuracy"]
    agent.train()
    for _ in range(steps):
        loss = action_total(rollout(agent, venv, episodes, "teacher", lc)[0])
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), 10.0)
        opt.step()
    return before, teacher_replay(agent, venv, episodes)
