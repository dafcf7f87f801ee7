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


@pytest.fixture(scope="module")
def features(benchmark_dir, tmp_path_factory):
    return write_random_features(benchmark_dir, "val_unseen", tmp_path_factory.mktemp("feats"))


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


@pytest.fixture()
def reverie_env(benchmark_dir, features):
    return VLNEnv(benchmark_dir, "reverie", "val_unseen", obs_mode="features", features=features)


def test_reverie_objects_are_the_visible_ones_in_the_volume_frame(reverie_env):
    from ver_sim.scene.scan import Scan

    env = reverie_env
    ep = env.episodes[0]
    scan = Scan.load(env.root, ep.scan)
    obs, info = env.reset(options={"episode": 0})
    for _ in range(len(ep.path) - 1):                      # walk the reference path to the goal
        obs, *_ = env.step(env.node_index[ep.path[len(env.path())]] + 1)
    assert env.cur == ep.goal
    o = obs["objects"]
    k = int(o["mask"].sum())
    ids = list(o["id"][:k])
    assert sorted(ids) == sorted(int(i) for i in env.bboxes[f"{ep.scan}_{ep.goal}"])
    assert int(ep.obj_id) in ids
    for j, oid in enumerate(ids):                          # volume frame = world box minus the viewpoint position
        np.testing.assert_allclose(o["box"][j, :3] + obs["position"], scan.objects[oid].box[:3], atol=1e-4)
    assert (o["id"][k:] == -1).all() and env.observation_space.contains(obs)


def test_grounding_scores_the_objects_and_trains(reverie_env, tmp_path):
    from ver_model.train.navigation import grounding_loss

    env = reverie_env
    agent = _agent(env)
    rng = np.random.default_rng(0)
    obs, info = env.reset(options={"episode": 0})
    d = agent.step(agent.start(obs), obs, info)
    k = int(obs["objects"]["mask"].sum())
    assert k == 0 or (d["obj_logits"].shape == (k,) and d["obj_ids"] == list(obs["objects"]["id"][:k]))
    with torch.no_grad():
        before = torch.stack([rollout(agent, env, i, "teacher", rng, action_loss=False)[0] for i in range(2)]).mean()
    env.episodes = env.episodes[:2]
    from ver_model.train.navigation import train_nav

    train_nav(agent, {"reverie": env}, tmp_path / "og", steps=6, stage="pretrain", batch=2, lr=3e-3, tasks=("og",),
              log=lambda *_: None)
    with torch.no_grad():
        after = torch.stack([rollout(agent, env, i, "teacher", rng, action_loss=False)[0] for i in range(2)]).mean()
    assert after < before
    assert grounding_loss({"obj_logits": None}, "3") is None


def test_pretraining_cycles_the_tasks_and_mlm_learns(env, reverie_env, tmp_path):
    from ver_model.train.navigation import mlm_loss, train_nav

    agent = _agent(env)
    rng = np.random.default_rng(0)
    with torch.no_grad():
        before = torch.stack([mlm_loss(agent, env, i, np.random.default_rng(1)) for i in range(2)]).mean()
    env.episodes = env.episodes[:2]
    train_nav(agent, {"r2r": env, "reverie": reverie_env}, tmp_path / "pre", steps=15, stage="pretrain", batch=2,
              lr=3e-3, log=lambda *_: None)
    log = [json.loads(l) for l in (tmp_path / "pre" / "log.jsonl").read_text().splitlines()]
    assert [(x["task"], x["dataset"]) for x in log[:5]] == [("mlm", "r2r"), ("mlm", "reverie"), ("sap", "r2r"),
                                                             ("sap", "reverie"), ("og", "reverie")]
    with torch.no_grad():
        after = torch.stack([mlm_loss(agent, env, i, np.random.default_rng(1)) for i in range(2)]).mean()
    assert after < before
    assert rng is not None


def test_closed_loop_reverie_names_an_object_it_sees(reverie_env):
    from ver_model.train.navigation import ClosedLoopVER
    from ver_sim.evaluation import run_closed_loop

    env = reverie_env
    res = run_closed_loop(env, ClosedLoopVER(_agent(env), env), limit=4)
    for i, r in enumerate(res):
        seen = env.bboxes.get(f"{env.episodes[i].scan}_{r['trajectory'][-1][0]}", {})
        if seen:
            assert r["pred_objid"] in seen
        else:
            assert r["pred_objid"] is None


def test_end_rule_goes_to_the_best_stop_score(env):
    """DUET's end rule: at the step limit the last action goes to the visited node with the highest
    STOP probability recorded there; before the limit the argmax is taken."""
    from ver_model.train.navigation import ClosedLoopVER

    agent = ClosedLoopVER(_agent(env), env)
    obs, info = env.reset(options={"episode": 0})
    start = info["viewpoint"]
    other = info["node_ids"][1]
    obs, _, _, _, info = env.step(env.node_index[other] + 1)
    third = next(v for v in info["node_ids"] if v not in (start, other))
    agent.reset(obs, info)
    agent.agent.step = lambda ep, o, i: {"nodes": [other, third], "current": other, "p_hat": torch.tensor([0.3, 0.7]),
                                        "obj_logits": None}
    agent.stop_scores = {start: 0.9}
    assert agent.act(obs, info) == env.node_index[third] + 1          # before the limit: the argmax
    env.steps = env.max_steps - 1
    assert agent.act(obs, info) == env.node_index[start] + 1          # at the limit: the best stop score
    assert agent.stop_scores[other] == pytest.approx(0.3)


def test_a_local_bert_checkpoint_encodes_the_instruction(env, tmp_path):
    """Where the optional `transformers` is installed: a tiny random BERT saved locally drives the agent."""
    transformers = pytest.importorskip("transformers", reason="the optional transformers package is not installed")
    from ver_model.train.navigation import mlm_loss

    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"] + sorted(env.vocab.words[2:])
    (tmp_path / "vocab.txt").write_text("\n".join(words) + "\n")
    tok = transformers.BertTokenizerFast(vocab_file=str(tmp_path / "vocab.txt"))
    model = transformers.BertModel(transformers.BertConfig(vocab_size=len(words), hidden_size=16, num_hidden_layers=1,
                                                           num_attention_heads=2, intermediate_size=32))
    tok.save_pretrained(tmp_path / "bert")
    model.save_pretrained(tmp_path / "bert")
    agent = _agent(env, bert=str(tmp_path / "bert"))
    obs, info = env.reset(options={"episode": 0})
    ids, mask, words_pos = agent.tokens(obs)
    assert ids[0, 0] == tok.cls_token_id and int(mask.sum()) == len(words_pos) + 2
    d = agent.step(agent.start(obs), obs, info)
    assert torch.isclose(d["p_hat"].sum(), torch.tensor(1.0), atol=1e-4)
    assert torch.isfinite(mlm_loss(agent, env, 0, np.random.default_rng(0)))
    with pytest.raises(FileNotFoundError, match="config.json"):
        _agent(env, bert=str(tmp_path / "nowhere"))


def test_a_navigation_checkpoint_round_trips_and_resumes(env, tmp_path):
    from ver_model.train import checkpoint
    from ver_model.train.navigation import train_nav

    env.episodes = env.episodes[:2]
    agent = _agent(env)
    train_nav(agent, {"r2r": env}, tmp_path / "nav", steps=2, stage="dagger", batch=1, log=lambda *_: None)
    ck = checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")
    assert ck["step"] == 2
    again = _agent(env)
    again.load_state_dict(ck["model"])
    for (k, a), b in zip(agent.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), k
    obs, info = env.reset(options={"episode": 0})
    agent.eval(), again.eval()
    with torch.no_grad():
        torch.testing.assert_close(agent.step(agent.start(obs), obs, info)["p_hat"], again.step(again.start(obs), obs, info)["p_hat"])
    said = []
    train_nav(again, {"r2r": env}, tmp_path / "nav", steps=3, stage="dagger", batch=1, log=said.append)
    assert any("resumed dagger" in s and "at step 2" in s for s in said)
    assert checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")["step"] == 3


def test_live_mode_computes_the_ver_from_rgbd(benchmark_dir):
    """rgbd observations + a frozen perception model give the agent the VER it would read from a cache."""
    from ver_model.config import load_config
    from ver_model.perception import VERPerception
    from ver_sim.render import CameraRig

    torch.manual_seed(0)
    perception = VERPerception(load_config("tiny")).eval()
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="rgbd", rig=CameraRig(headings=4, elevations=(0.0,), width=32, height=32))
    agent = VERAgent(AgentConfig(dim=16, feat_dim=perception.cfg.model.dim, vocab_size=len(env.vocab), state_layers=1,
                                 global_layers=1, text_layers=1, heads=2, dropout=0.0))
    obs, info = env.reset(options={"episode": 0})
    with pytest.raises(ValueError, match="perception model"):
        agent.step(agent.start(obs), obs, info)
    agent.attach_encoder(perception, level=0)
    assert not any(n.startswith("encoder") for n in agent.state_dict())       # not part of the agent's checkpoint
    with torch.no_grad():
        want = perception.encode(torch.as_tensor(obs["rgb"])[None], torch.as_tensor(obs["intrinsic_cv"])[None],
                                 torch.as_tensor(obs["extrinsic_cv"])[None], torch.as_tensor(obs["position"])[None])[0]
    torch.testing.assert_close(agent.ver(obs), want)
    loss, path = rollout(agent, env, 0, "teacher", np.random.default_rng(0))
    assert path == env.episodes[0].path and torch.isfinite(loss)
    env.close()
