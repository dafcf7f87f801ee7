"""The VER navigation agent learns: teacher forcing and student rollouts, an overfit of sixteen episodes, the
feature statistics, DAgger (equ:finetune1), object grounding, the pretraining tasks, checkpoints and resuming."""
import json

import numpy as np
import pytest
import torch

from tests.nav_helpers import teacher_forced_fit, tiny_agent
from ver_model.agent import AgentConfig, VERAgent
from ver_model.train.navigation import LossConfig, action_total, mlm_loss, rollout, train_nav
from ver_sim.env import VLNEnv
from ver_sim.vector_env import VectorVLNEnv


def test_teacher_forcing_walks_the_reference_paths(env):
    agent = tiny_agent(env)
    venv = VectorVLNEnv(env, 3)
    st, obs, _ = rollout(agent, venv, [0, 1, 2], "teacher")
    for b in range(3):
        assert venv.envs[b].path() == env.episodes[b].path
    assert st.decisions == sum(len(env.episodes[b].path) for b in range(3))      # one per viewpoint, STOP included
    assert torch.isfinite(action_total(st))


@pytest.mark.parametrize("student", ["sample", "argmax"])
def test_student_rollouts_end_at_the_goal(env, student):
    agent = tiny_agent(env)
    venv = VectorVLNEnv(env, 4)
    rollout(agent, venv, [0, 1, 2, 3], student, LossConfig(stop_at_goal=True), generator=torch.Generator().manual_seed(0))
    for e in venv.envs:
        arrivals = [sub[-1] for sub in e.trajectory]                          # where each action ended
        assert e.ep.goal not in arrivals[:-1]                                 # never walks on from the goal


def test_the_agent_overfits_sixteen_episodes(benchmark_dir, oracle_train):
    """A model and loss that can learn: teacher forcing on 16 training episodes (oracle VER) reaches at
    least 95% agreement with the teacher, and the fused STOP separates the goal from elsewhere."""
    from ver_model.train.navigation import feature_stats

    e = VLNEnv(benchmark_dir, "r2r", "train", obs_mode="features", features=oracle_train)
    e.episodes = e.episodes[:16]
    torch.manual_seed(0)
    agent = VERAgent(AgentConfig(dim=32, feat_dim=17, vocab_size=len(e.vocab), state_layers=1, global_layers=1,
                                 text_layers=1, heads=2, dropout=0.0, node_features="duet"))   # the preset's
    vps = {s: e.graph(s).viewpoints for s in {x.scan for x in e.episodes}}
    agent.set_feature_stats(*feature_stats(e._features, vps))
    before, fit = teacher_forced_fit(agent, VectorVLNEnv(e, 16), list(range(16)))
    assert before < 0.6 and fit["teacher_accuracy"] >= 0.95, (before, fit)
    assert fit["p_stop_at_goal"] > 0.5 > fit["p_stop_elsewhere"]


def test_feature_stats_scale_each_channel_so_an_unseen_class_stays_bounded():
    """A one-hot class seen at one cell only in training: per-(channel, cell) std is 0 elsewhere (clamped
    to 1e-3 by the agent: a 1000 in an unseen house), the per-channel scale is the cells' mean variance."""
    from ver_model.train.navigation import feature_stats

    rng = np.random.default_rng(0)
    feats = {}
    for i in range(50):
        f = np.zeros((2, 1, 3, 3), np.float32)
        f[0, 0, 0, 0] = i % 2                                       # class 0 only ever at cell (0, 0)
        f[1] = rng.normal(size=(1, 3, 3))
        feats[str(i)] = f

    class Cache:
        def get(self, scan, v):
            return feats[v]

    vps = {"s": list(feats)}
    m, sd = feature_stats(Cache(), vps)
    mc, sdc = feature_stats(Cache(), vps, scale="cell")
    np.testing.assert_allclose(m, mc)
    np.testing.assert_allclose(sdc[0, 0, 0, 0], 0.5, rtol=1e-5)
    assert sdc[0, 0, 1, 1] == 0
    np.testing.assert_allclose(sd[0], np.sqrt(0.25 / 9), rtol=1e-5)       # one cell of nine has variance 0.25
    assert np.ptp(sd[1]) == 0
    agent = VERAgent(AgentConfig(dim=8, feat_dim=2, volume_shape=(1, 3, 3), vocab_size=4, state_layers=1,
                                 global_layers=1, text_layers=1, heads=2))
    one = torch.zeros(2, 1, 3, 3)
    one[0, 0, 1, 1] = 1.0                                               # the class at a cell never seen in training
    agent.set_feature_stats(m, sd)
    assert float(((one - agent.feat_mean) / agent.feat_std)[0, 0, 1, 1]) < 10
    agent.set_feature_stats(mc, sdc)
    assert float(((one - agent.feat_mean) / agent.feat_std)[0, 0, 1, 1]) > 999
    with pytest.raises(ValueError, match="scale"):
        feature_stats(Cache(), vps, scale="pixel")


def test_dagger_steps_lower_the_teacher_loss(env, tmp_path):
    agent = tiny_agent(env)
    env.episodes = env.episodes[:4]
    venv = VectorVLNEnv(env, 4)
    with torch.no_grad():
        before = action_total(rollout(agent, venv, [0, 1, 2, 3], "teacher")[0])
    train_nav(agent, {"r2r": venv}, tmp_path / "nav", steps=8, lr=3e-3, ckpt_every=4, log=lambda *_: None)
    with torch.no_grad():
        after = action_total(rollout(agent, venv, [0, 1, 2, 3], "teacher")[0])
    assert after < before
    log = [json.loads(x) for x in (tmp_path / "nav" / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 8 and log[-1]["decisions"] > 0 and "acc_tf" in log[-1]


@pytest.mark.parametrize("tf_weight,student", [(0.25, "sample"), (1.0, "argmax")])
def test_dagger_weighs_the_teacher_term(env, tmp_path, tf_weight, student):
    """equ:finetune1 with the teacher-forced term's weight and the student's rollout as configured."""
    agent = tiny_agent(env)
    env.episodes = env.episodes[:4]
    train_nav(agent, {"r2r": VectorVLNEnv(env, 2)}, tmp_path / "nav", steps=2, lr=1e-4, log=lambda *_: None,
              loss_cfg=LossConfig(tf_weight=tf_weight, student=student))
    for r in (json.loads(x) for x in (tmp_path / "nav" / "log.jsonl").read_text().splitlines()):
        assert r["tf"] is not None and r["sf"] is not None and r["og"] is None
        assert r["total"] == pytest.approx(tf_weight * r["tf"] + r["sf"], rel=1e-5)
    with pytest.raises(ValueError, match="student"):
        LossConfig(student="teacher")


def test_grounding_scores_the_visible_objects_and_trains(reverie_env, tmp_path):
    env = reverie_env
    agent = tiny_agent(env)
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    d = agent.step(agent.start(obs), obs)
    k = obs["obj_mask"].sum(1)
    assert d["obj_logits"].shape == obs["obj_mask"].shape
    assert torch.isinf(d["obj_logits"][~obs["obj_mask"]]).all() and torch.isfinite(d["obj_logits"][obs["obj_mask"]]).all()
    assert (k > 0).any()
    with torch.no_grad():                   # two episodes whose target has a rival object in view (else CE = 0)
        pair = [i for i in range(len(env.episodes))
                if rollout(agent, VectorVLNEnv(env, 1), [i], "teacher", action_loss=False)[0].mean("og") > 0][:2]
        assert len(pair) == 2
        env.episodes = [env.episodes[i] for i in pair]
        venv = VectorVLNEnv(env, 2)
        before = rollout(agent, venv, [0, 1], "teacher", action_loss=False)[0].mean("og")
    train_nav(agent, {"reverie": venv}, tmp_path / "og", steps=6, stage="pretrain", lr=3e-3, tasks=("og",),
              log=lambda *_: None)
    with torch.no_grad():
        after = rollout(agent, venv, [0, 1], "teacher", action_loss=False)[0].mean("og")
    assert after < before


def test_pretraining_cycles_the_tasks_and_mlm_learns(env, reverie_env, tmp_path):
    agent = tiny_agent(env)
    env.episodes = env.episodes[:2]
    venv = VectorVLNEnv(env, 2)
    with torch.no_grad():
        before = mlm_loss(agent, venv, [0, 1], torch.Generator().manual_seed(1))[0]
    train_nav(agent, {"r2r": venv, "reverie": VectorVLNEnv(reverie_env, 2)}, tmp_path / "pre", steps=15,
              stage="pretrain", lr=3e-3, log=lambda *_: None)
    log = [json.loads(x) for x in (tmp_path / "pre" / "log.jsonl").read_text().splitlines()]
    assert [(x["task"], x["dataset"]) for x in log[:5]] == [("mlm", "r2r"), ("mlm", "reverie"), ("sap", "r2r"),
                                                             ("sap", "reverie"), ("og", "reverie")]
    with torch.no_grad():
        after = mlm_loss(agent, venv, [0, 1], torch.Generator().manual_seed(1))[0]
    assert after < before


def test_mlm_masks_words_only(env):
    agent = tiny_agent(env)
    venv = VectorVLNEnv(env, 3)
    obs = agent.inputs(venv.reset([0, 1, 2]))
    ids, mask, words = agent.tokens(obs)
    assert (words == (ids != 0)).all() and mask[:, 0].all()
    loss, _ = mlm_loss(agent, venv, [0, 1, 2], torch.Generator().manual_seed(0))
    assert torch.isfinite(loss)


def test_a_navigation_checkpoint_round_trips_and_resumes(env, tmp_path):
    from ver_model.train import checkpoint
    from ver_model.train.closed_loop import load_agent

    env.episodes = env.episodes[:2]
    agent = tiny_agent(env)
    agent.set_feature_stats(torch.full((8, 4, 15, 15), 0.5), torch.full((8, 4, 15, 15), 2.0))
    venv = VectorVLNEnv(env, 2)
    cfg = {"agent": __import__("dataclasses").asdict(agent.cfg), "vocab": env.vocab.words}
    train_nav(agent, {"r2r": venv}, tmp_path / "nav", steps=2, config=cfg, log=lambda *_: None)
    again, words, ck = load_agent(tmp_path / "nav" / "checkpoint.pt")
    assert ck["step"] == 2 and words == env.vocab.words and float(again.feat_std[0, 0, 0, 0]) == 2.0
    for (k, a), b in zip(agent.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), k
    obs = agent.inputs(venv.reset([0, 1]))
    agent.eval(), again.eval()
    with torch.no_grad():
        torch.testing.assert_close(agent.step(agent.start(obs), obs)["p_hat"], again.step(again.start(obs), obs)["p_hat"])
    said = []
    train_nav(again, {"r2r": venv}, tmp_path / "nav", steps=3, config=cfg, log=said.append)
    assert any("resumed dagger" in s and "at step 2" in s for s in said)
    assert checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")["step"] == 3


def test_dagger_diagnostic_labels_teacher_rollouts_stop_or_candidate(env):
    """diagnostics/diag_dagger.py: along teacher-forced rollouts every label is a neighbour or STOP (one STOP per
    episode, at its end); a student that walks off the reference meets the expert's way back (far labels)."""
    from ver_model.diagnostics import label_table

    agent = tiny_agent(env).eval()
    venv = VectorVLNEnv(env, 4)
    batches = [[0, 1, 2, 3], [4, 5, 6, 7]]
    tf = label_table(agent, venv, batches, "teacher", torch.Generator().manual_seed(0))
    assert len(tf["far"]) == 0 and len(tf["stop"]) == 8
    assert len(tf["candidate"]) == sum(len(env.episodes[i].path) - 1 for b in batches for i in b)
    assert all(0 <= p <= 1 and nll >= 0 for nll, _, _, p in tf["stop"] + tf["candidate"])
    sf = label_table(agent, venv, batches * 3, "sample", torch.Generator().manual_seed(0))
    assert len(sf["far"]) > 0 and len(sf["stop"]) <= 24
