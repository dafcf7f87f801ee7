"""The progress cue (AgentConfig.progress_cue, train_nav.py --progress-cue; a departure from the paper): the metres
walked that the vector env reports, each word's bin against them, an agent that starts as it was without the cue and
learns through it, and the words per metre train_nav.py reads from the training episodes."""

import numpy as np
import pytest
import torch

from tests.nav_helpers import tiny_agent
from ver_model.agent import PROGRESS_BINS
from ver_model.train.navigation import action_total, rollout
from ver_sim.vector_env import VectorVLNEnv

from ver_model.nav_setup import words_per_metre


def _teacher_steps(venv, batch, n):
    for _ in range(n):
        batch = venv.step(np.where(batch["teacher"] == batch["current"], 0, batch["teacher"] + 1))
    return batch


def test_travelled_is_the_length_of_the_walk_so_far(env):
    """0 at the start; after teacher steps and a jump back to the start (a walk over several edges), the
    metres between consecutive viewpoints of the flattened trajectory, which is also the episode's TL."""
    venv = VectorVLNEnv(env, 2)
    batch = venv.reset([0, 1])
    assert (batch["travelled"] == 0).all()
    batch = _teacher_steps(venv, batch, 2)
    start = [e.node_index[e.path()[0]] for e in venv.envs]
    batch = venv.step(np.array(start) + 1)                  # back to the start, along the observed graph
    for b, e in enumerate(venv.envs):
        path = e.path()
        assert len(path) >= 3 and path[-1] == path[0]
        want = sum(np.linalg.norm(e.g.position(u) - e.g.position(v)) for u, v in zip(path, path[1:]))
        assert want > 0
        np.testing.assert_allclose(batch["travelled"][b], want, rtol=1e-5)
        e.step(0)                                            # STOP: the metrics' trajectory length is the same
        np.testing.assert_allclose(e._info(final=True)["metrics"]["tl"], want, rtol=1e-4)


def test_each_word_is_binned_against_the_metres_walked(env):
    agent = tiny_agent(env, progress_cue=2.0)                # word i is reached after i / 2 m
    obs = {"travelled": torch.tensor([0.0, 3.0, 40.0])}
    bins = agent._progress(obs, 41) - PROGRESS_BINS          # metres ahead of the walk, rounded, clamped
    assert bins[0, 0] == 0 and bins[0, 2] == 1 and bins[0, 40] == PROGRESS_BINS
    assert bins[1, 6] == 0 and bins[1, 0] == -3 and bins[1, 10] == 2 and bins[1, 40] == PROGRESS_BINS
    assert (bins[2] == -PROGRESS_BINS).all()                 # 40 m walked: every word behind by 8 m or more
    with pytest.raises(ValueError, match="travelled"):
        agent._progress({}, 5)


def _decide(agent, env, steps):
    venv = VectorVLNEnv(env, 2)
    batch = _teacher_steps(venv, venv.reset([0, 1]), steps)
    obs = agent.inputs(batch)
    return agent.step(agent.start(obs), obs), obs


def test_the_cue_starts_at_zero_and_then_reads_the_metres(env):
    """With its embedding at zero (as built) the agent decides as the same weights without the cue; once the
    embedding is not zero, the same batch with other metres walked gets other decisions."""
    plain, cued = tiny_agent(env), tiny_agent(env, progress_cue=4.0)
    missing, unexpected = plain.load_state_dict(cued.state_dict(), strict=False)
    assert not missing and unexpected == ["progress_emb.weight"]
    plain.eval(), cued.eval()
    d0, _ = _decide(plain, env, 2)
    d1, obs = _decide(cued, env, 2)
    torch.testing.assert_close(d1["p_hat"], d0["p_hat"])
    with torch.no_grad():
        cued.progress_emb.weight.normal_(0, 1.0)
    a = cued.step(cued.start(obs), obs)["p_hat"]
    torch.testing.assert_close(cued.step(cued.start(obs), obs)["p_hat"], a, rtol=0, atol=0)   # deterministic
    obs = {**obs, "travelled": obs["travelled"] + 5.0}
    b = cued.step(cued.start(obs), obs)["p_hat"]
    assert (a - b).abs().max() > 1e-5


def test_the_cue_learns_in_a_rollout(env):
    agent = tiny_agent(env, progress_cue=4.0)
    venv = VectorVLNEnv(env, 2)
    st = rollout(agent, venv, [0, 1], "teacher")[0]
    action_total(st).backward()
    g = agent.progress_emb.weight.grad
    assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0


def test_words_per_metre_of_the_training_episodes(env):
    """The words of the episodes' instructions (tokenised as the agent reads them) over the metres between the
    consecutive viewpoints of their reference paths."""
    from ver_sim.episodes.instructions import tokenize

    words = sum(len(tokenize(e.instruction)) for e in env.episodes)
    metres = sum(sum(np.linalg.norm(env.graph(e.scan).position(u) - env.graph(e.scan).position(v))
                     for u, v in zip(e.path, e.path[1:])) for e in env.episodes)
    assert words > 0 and metres > 0
    np.testing.assert_allclose(words_per_metre(env), words / metres, rtol=1e-5)
