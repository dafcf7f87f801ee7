"""The VER navigation agent's decisions, batched, on synthetic and oracle VER features of the tiny benchmark: the
memory and candidates of a step, devices, batch against one episode, closed-loop evaluation, live mode, the scripts.
Its training (teacher forcing, DAgger, the pretraining tasks, checkpoints) is tests/test_nav_training.py."""
import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.nav_helpers import tiny_agent
from ver_model.agent import AgentConfig, VERAgent
from ver_model.train.navigation import action_total, mlm_loss, rollout
from ver_sim.env import VLNEnv
from ver_sim.vector_env import VectorVLNEnv


def test_a_decision_covers_the_memory_nodes(env):
    agent = tiny_agent(env)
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
                                "graph_attention": True, "pillar_pool": "max", "view_cone": 20.0, "progress_cue": 4.0}]


@pytest.mark.parametrize("kw", OPTIONS, ids=["paper", "options"])
def test_no_tensor_of_a_step_is_made_off_the_model_device(env, reverie_env, kw):
    """Every tensor the step makes lives on the model's device: with the default device set to 'meta',
    a tensor created without device= would land there and mix with the CPU model (an error)."""
    for e in (env, reverie_env):
        agent = tiny_agent(e, **kw)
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
    agent = tiny_agent(env).cuda()
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    d = agent.step(agent.start(obs), obs)
    assert all(v.is_cuda for v in d.values() if torch.is_tensor(v))


@pytest.mark.parametrize("dataset,kw", [("r2r", {}), ("reverie", {}), ("r2r", OPTIONS[1])],
                         ids=["r2r", "reverie", "r2r_options"])
def test_one_batch_decides_as_its_episodes_alone(benchmark_dir, features, dataset, kw):
    """B = 3 and three runs of B = 1 give the same probabilities: padding and masks change nothing."""
    e = VLNEnv(benchmark_dir, dataset, "val_unseen", obs_mode="features", features=features)
    agent = tiny_agent(e, **kw).eval()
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
    agent = tiny_agent(env).eval()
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
    agent = tiny_agent(env, graph_attention=True)
    obs = agent.inputs(VectorVLNEnv(env, 2).reset([0, 1]))
    with pytest.raises(ValueError, match="pair_walks=True"):
        agent.step(agent.start(obs), obs)


@pytest.mark.parametrize("flags", [{"use_volume_state": False}, {"use_memory": False}, {"omega": 25},
                                   {"zero_visual": True}, {"fusion": "paper"}, {"height_groups": False},
                                   {"local_scores": "pillar"}, {"step_embedding": True}, {"node_features": "duet"},
                                   {"graph_attention": True}, {"pillar_pool": "max"}, {"view_cone": 20.0},
                                   {"progress_cue": 4.0}])
def test_ablations_run(env, flags):
    agent = tiny_agent(env, **flags)
    venv = VectorVLNEnv(env, 2, pair_walks=agent.cfg.graph_attention)
    st = rollout(agent, venv, [0, 1], "sample", generator=torch.Generator().manual_seed(0))[0]
    assert torch.isfinite(action_total(st)) and venv.envs[0].path()[0] == env.episodes[0].start


def test_batched_evaluation_refills_slots_and_matches_one_at_a_time(env):
    """Closed loop with 2 slots over 5 episodes (finished slots take the next episode) gives the same
    trajectories as one episode at a time."""
    from ver_model.train.closed_loop import ClosedLoopVER

    agent = tiny_agent(env)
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
    res = ClosedLoopVER(tiny_agent(env), VectorVLNEnv(env, 2)).run(limit=4)
    for i, r in enumerate(res):
        seen = env.bboxes.get(f"{env.episodes[i].scan}_{r['trajectory'][-1][0]}", {})
        if seen:
            assert r["pred_objid"] in seen
        else:
            assert r["pred_objid"] is None


def test_end_rule_goes_to_the_best_stop_score():
    """The end rules: at the step limit the last action goes to the visited node with the highest STOP
    probability recorded there; before the limit the choice stands; "duet" sends a STOP there too."""
    from ver_model.train.closed_loop import end_rule

    scores = {"a": 0.9, "b": 0.3}
    for rule in ("limit", "duet"):
        assert end_rule("c", "b", scores, steps=3, max_steps=15, rule=rule) == "c"
        assert end_rule("c", "b", scores, steps=14, max_steps=15, rule=rule) == "a"
        assert end_rule("c", "b", {"b": 0.5}, steps=14, max_steps=15, rule=rule) == "b"
    assert end_rule("b", "b", scores, steps=14, max_steps=15) == "b"          # limit: a STOP stays a STOP
    assert end_rule("b", "b", scores, steps=3, max_steps=15) == "b"
    assert end_rule("b", "b", scores, steps=3, max_steps=15, rule="duet") == "a"
    assert end_rule("b", "b", {"b": 0.5}, steps=3, max_steps=15, rule="duet") == "b"
    with pytest.raises(ValueError, match="end rule"):
        end_rule("b", "b", scores, steps=3, max_steps=15, rule="best")


class _Scripted:
    """The tiny agent's inputs and state with scripted decisions: at the first step STOP has 0.4 and the
    reference's second viewpoint 0.6 (the agent walks on), then STOP with 0.3 (lower than at the start)."""

    def __init__(self, agent, venv):
        self.a, self.venv, self.device, self.t = agent, venv, agent.device, 0

    def eval(self):
        return self

    def __getattr__(self, name):          # inputs, start, restart_rows: the real agent's
        return getattr(self.a, name)

    def step(self, state, obs):
        d = dict(self.a.step(state, obs))
        p = torch.zeros_like(d["p_hat"])
        env = self.venv.envs[0]
        cur = int(obs["current"][0])
        if self.t == 0:
            p[0, cur], p[0, env.node_index[env.ep.path[1]]] = 0.4, 0.6
        else:
            p[0, cur] = 0.3
        self.t += 1
        d["p_hat"] = p
        return d


@pytest.mark.parametrize("rule, ends", [("limit", 1), ("duet", 0)])
def test_the_duet_end_rule_takes_a_stop_back_to_the_best_stop_score(env, rule, ends):
    """In closed loop: a STOP at a node whose STOP probability (0.3) is below the start's (0.4) ends the
    episode at the start under "duet" (the walk goes back along the observed graph), where it is under "limit"."""
    from ver_model.train.closed_loop import ClosedLoopVER

    ep = env.episodes[0]
    venv = VectorVLNEnv(env, 1)
    runner = ClosedLoopVER(_Scripted(tiny_agent(env), venv), venv, end=rule)
    res = runner.run(limit=1)
    walked = [e[0] for e in res[0]["trajectory"]]
    assert walked[:2] == [ep.path[0], ep.path[1]] and walked[-1] == ep.path[ends]
    assert len(walked) == (2 if rule == "limit" else 3) and runner.decisions == 2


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
    agent = tiny_agent(env, bert=str(tmp_path / "bert"))
    venv = VectorVLNEnv(env, 2)
    obs = agent.inputs(venv.reset([0, 1]))
    ids, mask, words_pos = agent.tokens(obs)
    assert (ids[:, 0] == tok.cls_token_id).all() and (mask.sum(1) == words_pos.sum(1) + 2).all()
    d = agent.step(agent.start(obs), obs)
    torch.testing.assert_close(d["p_hat"].sum(1), torch.ones(2), atol=1e-4, rtol=0)
    assert torch.isfinite(mlm_loss(agent, venv, [0, 1], torch.Generator().manual_seed(0))[0])
    with pytest.raises(FileNotFoundError, match="config.json"):
        tiny_agent(env, bert=str(tmp_path / "nowhere"))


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


def test_dagger_after_a_pretraining_only_run_starts_from_its_weights(benchmark_dir, tmp_path):
    """A pretraining-only run writes OUT/checkpoint.pt with the pretrained weights and no optimiser; DAgger into the
    same --out later starts from those weights with a fresh optimiser (it once failed with KeyError 'optimizer')."""
    from ver_model.train import checkpoint

    common = [sys.executable, "scripts/train_nav.py", "--data", str(benchmark_dir), "--split", "val_unseen",
              "--features", "oracle", "--out", str(tmp_path / "nav"), "--batch", "2", "--pretrain-batch", "2",
              "--dim", "16", "--device", "cpu", "--pretrain-steps", "1"]
    r = subprocess.run([*common, "--steps", "0"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    pre = checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")
    assert pre["step"] == 0 and "optimizer" not in pre
    r = subprocess.run([*common, "--steps", "1", "--lr", "1e-9"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "starts from the weights of" in r.stdout + r.stderr
    ck = checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")
    assert ck["step"] == 1 and "optimizer" in ck
    moved = max((ck["model"][k].float() - v.float()).abs().max().item() for k, v in pre["model"].items())
    assert moved < 1e-3                       # one step at lr 1e-9 from the pretrained weights, not a fresh init


def test_the_revisit_fusion_trains_with_the_path_teacher_and_evaluates(benchmark_dir, tmp_path):
    """`train_nav.py --fusion revisit` takes the path teacher unless told otherwise (the reference itself is then a
    legal label) and records both in the checkpoint; evaluate.py runs the agent it wrote."""
    from ver_model.train import checkpoint

    common = ["--data", str(benchmark_dir), "--split", "val_unseen", "--features", "oracle", "--device", "cpu"]
    r = subprocess.run([sys.executable, "scripts/train_nav.py", *common, "--out", str(tmp_path / "nav"), "--steps", "1",
                        "--batch", "2", "--dim", "16", "--fusion", "revisit"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    cfg = checkpoint.load(tmp_path / "nav" / "checkpoint.pt", "navigation")["config"]
    assert cfg["agent"]["fusion"] == "revisit" and cfg["args"]["teacher"] == "path"
    r = subprocess.run([sys.executable, "scripts/evaluate.py", *common, "--agent", "ver", "--batch", "4",
                        "--ckpt", str(tmp_path / "nav" / "checkpoint.pt"), "--out", str(tmp_path / "ev")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "ev" / "ver_metrics.json").exists()
