"""The VER navigation agent in closed loop, batched, on synthetic and oracle VER features of the tiny benchmark."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train.navigation import LossConfig, action_total, mlm_loss, rollout, teacher_replay, train_nav
from ver_sim.env import VLNEnv
from ver_sim.vector_env import VectorVLNEnv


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


@pytest.fixture()
def reverie_env(benchmark_dir, features):
    return VLNEnv(benchmark_dir, "reverie", "val_unseen", obs_mode="features", features=features)


def _agent(env, **kw):
    torch.manual_seed(0)
    c = env.observation_space["features"].shape[0] if "features" in env.observation_space.spaces else 8
    return VERAgent(AgentConfig(dim=16, feat_dim=c, vocab_size=len(env.vocab), state_layers=1, global_layers=1,
                                text_layers=1, heads=2, dropout=0.0, **kw))


def test_a_decision_covers_the_memory_nodes(env):
    agent = _agent(env)
    venv = VectorVLNEnv(env, 3)
    obs = agent.inputs(venv.reset([0, 1, 2]))
    d = agent.step(agent.start(obs), obs)
    B, V = obs["node_mask"].shape
    assert d["p_hat"].shape == (B, V) and (d["p_hat"] >= 0).all()
    torch.testing.assert_close(d["p_hat"].sum(1), torch.ones(B))
    torch.testing.assert_close(d["p2d"].sum(1), torch.ones(B))
    assert not (d["p_hat"] * ~d["legal"]).any()                               # nothing outside the legal nodes
    assert d["legal"][torch.arange(B), obs["current"]].all()                  # STOP is always legal
    for b in range(B):
        n = len(venv.envs[b].nodes)
        assert obs["node_mask"][b].sum() == n and not obs["node_mask"][b, n:].any()
    slots = agent.choose(d, "sample", torch.Generator().manual_seed(0))
    actions = agent.to_env_actions(slots, obs["current"])
    for b in range(B):
        assert venv.envs[b].legal_actions()[actions[b]] == 1


OPTIONS = [{}, {"step_embedding": True, "local_scores": "pillar", "node_features": "duet",
                                "graph_attention": True, "pillar_pool": "max"}]


@pytest.mark.parametrize("kw", OPTIONS, ids=["paper", "options"])
def test_no_tensor_of_a_step_is_made_off_the_model_device(env, reverie_env, kw):
    """Every tensor the step makes lives on the model's device: with the default device set to 'meta',
    a tensor created without device= would land there and mix with the CPU model (an error)."""
    for e in (env, reverie_env):
        agent = _agent(e, **kw)
        venv = VectorVLNEnv(e, 2, pair_walks=agent.cfg.graph_attention)
        obs = agent.inputs(venv.reset([0, 1]))
        with torch.device("meta"):
            state = agent.start(obs)
            d = agent.step(state, obs)
            d2 = agent.step(state, obs)
        for out in (d, d2):
            for k, v in out.items():
                if torch.is_tensor(v):
                    assert v.device == agent.device, k


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_a_step_runs_on_cuda(env):
    agent = _agent(env).cuda()
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    d = agent.step(agent.start(obs), obs)
    assert all(v.is_cuda for v in d.values() if torch.is_tensor(v))


@pytest.mark.parametrize("dataset,kw", [("r2r", {}), ("reverie", {}), ("r2r", OPTIONS[1])],
                         ids=["r2r", "reverie", "r2r_options"])
def test_one_batch_decides_as_its_episodes_alone(benchmark_dir, features, dataset, kw):
    """B = 3 and three runs of B = 1 give the same probabilities: padding and masks change nothing."""
    e = VLNEnv(benchmark_dir, dataset, "val_unseen", obs_mode="features", features=features)
    agent = _agent(e, **kw).eval()
    eps = [0, 3, 5]
    with torch.no_grad():
        big = VectorVLNEnv(e, 3, pair_walks=agent.cfg.graph_attention)
        obs = agent.inputs(big.reset(eps))
        st = agent.start(obs)
        together = []
        for _ in range(3):                      # three teacher-forced steps
            d = agent.step(st, obs)
            together.append((d["p_hat"], d["obj_logits"], obs["node_mask"]))
            obs = agent.inputs(big.step(agent.to_env_actions(obs["teacher"].clamp(min=0), obs["current"])))
        for b, i in enumerate(eps):
            one = VectorVLNEnv(e, 1, pair_walks=agent.cfg.graph_attention)
            o = agent.inputs(one.reset([i]))
            s1 = agent.start(o)
            for t in range(3):
                if not o["active"][0]:
                    break
                d1 = agent.step(s1, o)
                p, objl, nm = together[t]
                n = int(nm[b].sum())
                torch.testing.assert_close(d1["p_hat"][0, :n], p[b, :n], atol=1e-5, rtol=1e-4)
                if objl is not None and o["obj_mask"][0].any():
                    k = int(o["obj_mask"][0].sum())
                    torch.testing.assert_close(d1["obj_logits"][0, :k], objl[b, :k], atol=1e-5, rtol=1e-4)
                o = agent.inputs(one.step(agent.to_env_actions(o["teacher"].clamp(min=0), o["current"])))


def test_finished_rows_skip_the_volume_state_and_change_nothing(env):
    """The volume-state MLT runs on the active rows only: the active rows' outputs equal those of the
    full batch, the finished row gets finite placeholders, and gradients flow."""
    agent = _agent(env).eval()
    venv = VectorVLNEnv(env, 3)
    obs = agent.inputs(venv.reset([0, 1, 2]))
    st = agent.start(obs)
    feats = agent.proj((agent.ver(obs) - agent.feat_mean) / agent.feat_std)
    args = (st["text"], st["text_mask"], feats, None, obs["heading"], None)
    with torch.no_grad():
        full = agent._volume_state(*args, torch.ones(3, dtype=torch.bool))
        part = agent._volume_state(*args, torch.tensor([True, False, True]))
    for a, b in zip(full, part):
        torch.testing.assert_close(a[[0, 2]], b[[0, 2]], atol=1e-5, rtol=1e-4)
        assert torch.isfinite(b[1]).all()
    assert (part[0][1] == 0).all()
    agent.train()
    out = agent._volume_state(*args, torch.tensor([True, False, True]))
    out[0].sum().backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in agent.parameters())


def test_node_walks_are_shortest_walks_on_the_observed_graph(env):
    """node_dist / node_hops: the shortest walk from the current viewpoint over the edges of the visited
    viewpoints only, checked against a Dijkstra of our own on those edges after three teacher steps."""
    import heapq

    venv = VectorVLNEnv(env, 2, pair_walks=True)
    batch = venv.reset([0, 1])
    assert "node_pair_dist" not in VectorVLNEnv(env, 2).reset([0, 1])                 # only when asked for
    for _ in range(3):
        batch = venv.step(np.where(batch["teacher"] == batch["current"], 0, batch["teacher"] + 1))
    for b, e in enumerate(venv.envs):
        adj = {}
        for v in e.visited:
            for nb in e.g.graph.neighbors(v):
                w = float(np.linalg.norm(e.g.position(v) - e.g.position(nb)))
                adj.setdefault(v, []).append((nb, w))
                adj.setdefault(nb, []).append((v, w))
        best, heap = {}, [(0.0, 0, e.cur)]
        while heap:
            d, h, v = heapq.heappop(heap)
            if v in best:
                continue
            best[v] = (d, h)
            heap += [(d + w, h + 1, nb) for nb, w in adj.get(v, []) if nb not in best]
        for k, v in enumerate(e.nodes):
            np.testing.assert_allclose(batch["node_dist"][b, k], best[v][0], rtol=1e-5, atol=1e-5)
            assert batch["node_hops"][b, k] == best[v][1]
        cur, n = e.node_index[e.cur], len(e.nodes)
        assert batch["node_dist"][b, cur] == 0 and batch["node_hops"][b, cur] == 0
        pair = batch["node_pair_dist"][b, :n, :n]                                 # every pair; the current row
        np.testing.assert_allclose(pair, pair.T, atol=1e-5)
        np.testing.assert_allclose(pair[cur], batch["node_dist"][b, :n], rtol=1e-5, atol=1e-5)
        for nb in e.g.graph.neighbors(e.cur):                                # a neighbour: one edge away
            assert batch["node_hops"][b, e.node_index[nb]] == 1


def test_graph_attention_without_the_walks_is_a_clear_error(env):
    agent = _agent(env, graph_attention=True)
    obs = agent.inputs(VectorVLNEnv(env, 2).reset([0, 1]))
    with pytest.raises(ValueError, match="pair_walks=True"):
        agent.step(agent.start(obs), obs)


def test_teacher_forcing_walks_the_reference_paths(env):
    agent = _agent(env)
    venv = VectorVLNEnv(env, 3)
    st, obs, _ = rollout(agent, venv, [0, 1, 2], "teacher")
    for b in range(3):
        assert venv.envs[b].path() == env.episodes[b].path
    assert st.decisions == sum(len(env.episodes[b].path) for b in range(3))      # one per viewpoint, STOP included
    assert torch.isfinite(action_total(st))


@pytest.mark.parametrize("student", ["sample", "argmax"])
def test_student_rollouts_end_at_the_goal(env, student):
    agent = _agent(env)
    venv = VectorVLNEnv(env, 4)
    rollout(agent, venv, [0, 1, 2, 3], student, LossConfig(stop_at_goal=True), generator=torch.Generator().manual_seed(0))
    for e in venv.envs:
        arrivals = [sub[-1] for sub in e.trajectory]                          # where each action ended
        assert e.ep.goal not in arrivals[:-1]                                 # never walks on from the goal


@pytest.mark.parametrize("flags", [{"use_volume_state": False}, {"use_memory": False}, {"omega": 25},
                                   {"zero_visual": True}, {"fusion": "paper"}, {"height_groups": False},
                                   {"local_scores": "pillar"}, {"step_embedding": True}, {"node_features": "duet"},
                                   {"graph_attention": True}, {"pillar_pool": "max"}])
def test_ablations_run(env, flags):
    agent = _agent(env, **flags)
    venv = VectorVLNEnv(env, 2, pair_walks=agent.cfg.graph_attention)
    st = rollout(agent, venv, [0, 1], "sample", generator=torch.Generator().manual_seed(0))[0]
    assert torch.isfinite(action_total(st)) and venv.envs[0].path()[0] == env.episodes[0].start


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
    venv = VectorVLNEnv(e, 16)
    opt = torch.optim.AdamW(agent.parameters(), lr=3e-3)
    lc = LossConfig(focal_weight=0.1, sigma=1.0)
    before = teacher_replay(agent, venv, list(range(16)))["teacher_accuracy"]
    agent.train()
    for _ in range(100):
        loss = action_total(rollout(agent, venv, list(range(16)), "teacher", lc)[0])
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), 10.0)
        opt.step()
    fit = teacher_replay(agent, venv, list(range(16)))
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
    agent = _agent(env)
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
    agent = _agent(env)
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
    agent = _agent(env)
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
    agent = _agent(env)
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
    agent = _agent(env)
    venv = VectorVLNEnv(env, 3)
    obs = agent.inputs(venv.reset([0, 1, 2]))
    ids, mask, words = agent.tokens(obs)
    assert (words == (ids != 0)).all() and mask[:, 0].all()
    loss, _ = mlm_loss(agent, venv, [0, 1, 2], torch.Generator().manual_seed(0))
    assert torch.isfinite(loss)


def test_batched_evaluation_refills_slots_and_matches_one_at_a_time(env):
    """Closed loop with 2 slots over 5 episodes (finished slots take the next episode) gives the same
    trajectories as one episode at a time."""
    from ver_model.train.closed_loop import ClosedLoopVER

    agent = _agent(env)
    one = ClosedLoopVER(agent, VectorVLNEnv(env, 1)).run(limit=5)
    two = ClosedLoopVER(agent, VectorVLNEnv(env, 2), trace=True)
    res = two.run(limit=5)
    assert [r["instr_id"] for r in res] == [e.instr_id for e in env.episodes[:5]]
    assert res == one
    for r in res:
        tr = two.traces[r["instr_id"]]
        assert tr[0]["viewpoint"] == r["trajectory"][0][0] and len(tr) <= env.max_steps
        assert abs(sum(tr[0]["p_hat"]) - 1) < 1e-3 and len(tr[0]["p_hat"]) == len(tr[0]["nodes"])


def test_closed_loop_reverie_names_an_object_it_sees(reverie_env):
    from ver_model.train.closed_loop import ClosedLoopVER

    env = reverie_env
    res = ClosedLoopVER(_agent(env), VectorVLNEnv(env, 2)).run(limit=4)
    for i, r in enumerate(res):
        seen = env.bboxes.get(f"{env.episodes[i].scan}_{r['trajectory'][-1][0]}", {})
        if seen:
            assert r["pred_objid"] in seen
        else:
            assert r["pred_objid"] is None


def test_end_rule_goes_to_the_best_stop_score():
    """DUET's end rule: at the step limit the last action goes to the visited node with the highest
    STOP probability recorded there; before the limit the choice stands."""
    from ver_model.train.closed_loop import end_rule

    scores = {"a": 0.9, "b": 0.3}
    assert end_rule("c", "b", scores, steps=3, max_steps=15) == "c"
    assert end_rule("c", "b", scores, steps=14, max_steps=15) == "a"
    assert end_rule("b", "b", scores, steps=14, max_steps=15) == "b"          # a STOP stays a STOP
    assert end_rule("c", "b", {"b": 0.5}, steps=14, max_steps=15) == "b"


def test_a_local_bert_checkpoint_encodes_the_instruction(env, tmp_path):
    """Where the optional `transformers` is installed: a tiny random BERT saved locally drives the agent."""
    transformers = pytest.importorskip("transformers", reason="the optional transformers package is not installed")
    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"] + sorted(env.vocab.words[2:])
    (tmp_path / "vocab.txt").write_text("\n".join(words) + "\n")
    tok = transformers.BertTokenizerFast(vocab_file=str(tmp_path / "vocab.txt"))
    model = transformers.BertModel(transformers.BertConfig(vocab_size=len(words), hidden_size=16, num_hidden_layers=1,
                                                           num_attention_heads=2, intermediate_size=32))
    tok.save_pretrained(tmp_path / "bert")
    model.save_pretrained(tmp_path / "bert")
    agent = _agent(env, bert=str(tmp_path / "bert"))
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    ids, mask, words_pos = agent.tokens(obs)
    assert (ids[:, 0] == tok.cls_token_id).all() and (mask.sum(1) == words_pos.sum(1) + 2).all()
    d = agent.step(agent.start(obs), obs)
    torch.testing.assert_close(d["p_hat"].sum(1), torch.ones(2), atol=1e-4, rtol=0)
    assert torch.isfinite(mlm_loss(agent, venv, [0, 1], torch.Generator().manual_seed(0))[0])
    with pytest.raises(FileNotFoundError, match="config.json"):
        _agent(env, bert=str(tmp_path / "nowhere"))


def test_a_navigation_checkpoint_round_trips_and_resumes(env, tmp_path):
    from ver_model.train import checkpoint
    from ver_model.train.closed_loop import load_agent

    env.episodes = env.episodes[:2]
    agent = _agent(env)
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
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    with pytest.raises(ValueError, match="perception model"):
        agent.step(agent.start(obs), obs)
    agent.attach_encoder(perception, level=0)
    assert not any(n.startswith("encoder") for n in agent.state_dict())       # not part of the agent's checkpoint
    with torch.no_grad():
        want = perception.encode(obs["rgb"], obs["intrinsic_cv"], obs["extrinsic_cv"], obs["position"])[0]
    torch.testing.assert_close(agent.ver(obs), want)
    st = rollout(agent, venv, [0, 1], "teacher")[0]
    assert venv.envs[0].path() == env.episodes[0].path and torch.isfinite(action_total(st))
    venv.close()


def test_train_and_evaluate_scripts(benchmark_dir, tmp_path):
    """The scripts with the oracle VER: the checkpoint carries its vocabulary; another --vocab is a
    clear error (exit 2), not a silent re-mapping of every word."""
    r = subprocess.run([sys.executable, "scripts/train_nav.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                        "--features", "oracle", "--out", str(tmp_path / "nav"), "--steps", "1", "--batch", "2",
                        "--dim", "16", "--device", "cpu"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    for extra in ([], ["--zero-visual"]):
        r = subprocess.run([sys.executable, "scripts/evaluate.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                            "--agent", "ver", "--ckpt", str(tmp_path / "nav" / "checkpoint.pt"), "--features", "oracle",
                            "--batch", "4", "--out", str(tmp_path / "ev"), *extra], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "ev" / "ver_metrics.json").exists() and (tmp_path / "ev" / "ver_zero_visual_metrics.json").exists()
    (tmp_path / "other.txt").write_text("walk\nleft\n")
    r = subprocess.run([sys.executable, "scripts/evaluate.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                        "--agent", "ver", "--ckpt", str(tmp_path / "nav" / "checkpoint.pt"), "--features", "oracle",
                        "--vocab", str(tmp_path / "other.txt"), "--out", str(tmp_path / "ev2")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "differ" in r.stderr and "Traceback" not in r.stderr
