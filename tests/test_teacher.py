"""The expert the rollouts learn from, and how the agent reads its instructions: the reference-path teacher,
a text encoder sized to the longest training instruction (R4R), the clause embedding, and the first-step
diagnostic of diagnostics/diag_nav.py."""
import numpy as np
import pytest
import torch

from tests.nav_helpers import tiny_agent
from ver_model.agent import VERAgent
from ver_model.train.navigation import action_total, rollout
from ver_sim.env import VLNEnv
from ver_sim.vector_env import VectorVLNEnv


def _detour_episode(env):
    """An episode whose reference is a simple path longer than the shortest one (as R4R's are)."""
    import dataclasses

    import networkx as nx

    for ep in env.episodes:
        g = env.graph(ep.scan)
        for u in g.viewpoints:
            for w in g.viewpoints:
                if u == w:
                    continue
                for p in nx.all_simple_paths(g.graph, u, w, cutoff=4):
                    if len(p) >= 3 and g.path_length(p) > g.distance(u, w) + 0.5:
                        return dataclasses.replace(ep, instr_id=f"{ep.instr_id}_detour", path=list(p))
    pytest.skip("no detour in the tiny benchmark's graphs")


@pytest.mark.parametrize("teacher", ["path", "goal"])
def test_the_path_teacher_follows_a_reference_that_is_not_a_shortest_path(benchmark_dir, features, teacher):
    base = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)
    ep = _detour_episode(base)
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features, episodes=[ep])
    venv = VectorVLNEnv(env, 1, teacher=teacher)
    rollout(tiny_agent(env), venv, [0], "teacher")
    walked = venv.envs[0].path()
    g = env.graph(ep.scan)
    if teacher == "path":
        assert walked == ep.path                                      # DUET's teacher-forced R4R expert
    else:
        assert walked[-1] == ep.goal and np.isclose(g.path_length(walked), g.distance(ep.start, ep.goal))
    with pytest.raises(ValueError, match="teacher must be one of"):
        VectorVLNEnv(env, 1, teacher="reference")


def test_off_the_reference_the_path_teacher_heads_for_the_goal(env):
    venv = VectorVLNEnv(env, 1)
    batch = venv.reset([0])
    e = venv.envs[0]
    ref = e.ep.path
    wrong = [k for k in np.flatnonzero(batch["cand_mask"][0]) if e.nodes[batch["cand_node"][0, k]] != ref[1]]
    if not wrong:
        pytest.skip("the start has one neighbour")
    batch = venv.step(np.array([batch["cand_node"][0, wrong[0]] + 1]))
    from ver_sim.vector_env import teacher_node

    assert batch["teacher"][0] == teacher_node(e, teacher="goal")      # off the path: the goal-directed expert


def test_the_text_encoder_is_sized_to_the_longest_instruction(benchmark_dir, features):
    """R4R's joined instructions reach 146 tokens: an agent trained on them gets that many positions,
    and an agent with fewer refuses them by name instead of failing inside an embedding."""
    import dataclasses

    base = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)
    ep = base.episodes[0]
    long = dataclasses.replace(ep, instruction=" ".join([ep.instruction] * 8))
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features, episodes=[long])
    assert env.max_tokens > 128
    from ver_model.nav_setup import PRESETS, agent_config

    import argparse

    args = argparse.Namespace(**PRESETS["small"], neighbourhood=9, no_volume_state=False, no_episodic_memory=False,
                              zero_visual=False, bert=None)
    cfg = agent_config(env, args)
    assert cfg.max_text_len == env.max_tokens
    st, _, _ = rollout(VERAgent(cfg), VectorVLNEnv(env, 1), [0], "teacher")
    assert torch.isfinite(action_total(st))
    with pytest.raises(ValueError, match=f"{env.max_tokens} tokens.*128 positions"):
        rollout(tiny_agent(env), VectorVLNEnv(env, 1), [0], "teacher")


def test_the_first_step_diagnostic_puts_every_reference_edge_in_its_named_sector(env, capsys):
    """diagnostics/diag_nav.py --first-step: the sector the first words name (the generator's `_turn`, from
    the episode's heading) holds the reference's first edge in every episode (it stops otherwise), and
    where that edge is alone in its sector, agreeing with the teacher and picking inside it are the same."""
    from ver_model import diagnostics as diag_nav

    agent = tiny_agent(env)
    out = diag_nav.first_step(agent, VectorVLNEnv(env, 4), list(range(len(env.episodes))))
    assert sum(g["decisions"] for g in out.values()) == len(env.episodes)
    assert set(out) <= {"alone in its sector", "2 edges in the sector", "3+ edges in the sector"}
    if "alone in its sector" in out:
        assert out["alone in its sector"]["agreement"] == out["alone in its sector"]["in_sector"]
    assert "| all |" in capsys.readouterr().out


def test_the_clause_embedding_counts_the_clauses_and_travels_with_the_config(env):
    """--clause-embedding: a word's clause is the number of clause ends before it (a separator closes its
    own clause); the ids are the vocabulary's , . and then; the agent trains with them, an agent config
    read back from JSON keeps them, and a BERT text encoder with them is refused."""
    import argparse
    import dataclasses
    import json

    from ver_model.agent import AgentConfig
    from ver_model.text import MAX_CLAUSES, clause_index

    ids = torch.tensor([[5, 2, 6, 7, 2, 8, 3, 9, 0], [2] * 9])
    assert clause_index(ids, torch.tensor([2, 3])).tolist() == [[0, 0, 1, 1, 1, 2, 2, 3, 3],
                                                                [min(i, MAX_CLAUSES - 1) for i in range(9)]]
    from ver_model.nav_setup import CLAUSE_WORDS, PRESETS, agent_config

    args = argparse.Namespace(**{**PRESETS["small"], "clause_embedding": True}, neighbourhood=9, no_volume_state=False,
                              no_episodic_memory=False, zero_visual=False, bert=None)
    cfg = agent_config(env, args)
    assert cfg.clause_separators == tuple(env.vocab.index[w] for w in CLAUSE_WORDS if w in env.vocab.index)
    assert len(cfg.clause_separators) >= 2
    agent = VERAgent(cfg)
    obs = agent.inputs(VectorVLNEnv(env, 2).reset([0, 1]))
    text = agent.start(obs)["text"]
    agent.text.clause.weight.data.zero_()            # without the clause term the words read differently
    assert not torch.allclose(text, agent.start(obs)["text"])
    st, _, _ = rollout(agent, VectorVLNEnv(env, 2), [0, 1], "teacher")
    assert torch.isfinite(action_total(st))
    back = AgentConfig(**json.loads(json.dumps(dataclasses.asdict(cfg))))
    assert back.clause_separators == cfg.clause_separators
    with pytest.raises(ValueError, match="BERT"):
        AgentConfig(bert="some/folder", clause_separators=(2,))


def test_the_r4r_segments_split_a_joined_reference_into_its_parts(benchmark_dir, features, capsys):
    """diagnostics/diag_nav.py --r4r-segments: a joined reference first[:-1] + join + second[1:] is cut at the
    first path's end and the second path's start (one decision counts once, a join without an edge counts as
    the first path's end); replayed on R4R val_unseen, every decision falls in one part, each episode has one
    first step and one STOP, and a record whose path is not the join of its two R2R paths is refused."""
    import dataclasses

    from ver_model import diagnostics as diag_nav
    from ver_sim.env import VLNEnv
    from ver_sim.episodes import load_split

    # first = a b c (end at 2); join c x y; second = y d e (start at 4); path a b c x y d e
    parts = [diag_nav.r4r_segment(t, 2, 4, 6) for t in range(7)]
    assert parts == [diag_nav.R4R_SEGMENTS[i] for i in (0, 1, 2, 3, 4, 5, 6)]
    # no join edge: second starts where first ends
    assert [diag_nav.r4r_segment(t, 2, 2, 4) for t in range(5)] == [diag_nav.R4R_SEGMENTS[i] for i in (0, 1, 2, 5, 6)]

    eps = load_split(benchmark_dir, "r4r", "val_unseen")[:12]
    if not eps:
        pytest.skip("the tiny benchmark has no R4R val_unseen episodes")
    r2r = {e.path_id: e.path for e in load_split(benchmark_dir, "r2r", "val_unseen")}
    env = VLNEnv(benchmark_dir, "r4r", "val_unseen", obs_mode="features", features=features, episodes=eps)
    agent = tiny_agent(env)
    out = diag_nav.r4r_segments(agent, VectorVLNEnv(env, 4), list(range(len(eps))), r2r)
    table = capsys.readouterr().out
    n = {line.split(" | ")[0][2:]: int(line.split(" | ")[1]) for line in table.splitlines()[2:]}
    assert n["first path: first step"] == n["the goal (STOP)"] == len(eps)
    assert n["all"] == sum(len(e.path) for e in eps) == sum(v for k, v in n.items() if k != "all")
    assert set(out) <= set(diag_nav.R4R_SEGMENTS) and all(0 <= v <= 1 for v in out.values())

    bad = dataclasses.replace(eps[0], path=list(reversed(eps[0].path)))
    env = VLNEnv(benchmark_dir, "r4r", "val_unseen", obs_mode="features", features=features, episodes=[bad])
    with pytest.raises(SystemExit, match="is not first"):
        diag_nav.r4r_segments(agent, VectorVLNEnv(env, 1), [0], r2r)


def _return_episode(env):
    """An episode whose reference goes out and back over viewpoints it passed (as 89% of R4R's do here)."""
    import dataclasses

    for ep in env.episodes:
        g = env.graph(ep.scan)
        p = ep.path
        for w in g.graph.neighbors(p[-1]):
            if w not in p:
                back = p + [w] + p[::-1][:2]                        # ... goal, w, goal, the viewpoint before it
                return dataclasses.replace(ep, instr_id=f"{ep.instr_id}_back", path=back)
    pytest.skip("no reference to extend in the tiny benchmark")


def test_the_first_visits_teacher_never_names_a_visited_node(benchmark_dir, features):
    """On a reference that goes back, the path teacher's labels there are visited nodes (no legal action under
    the masked fusion); the first-visits teacher names every viewpoint of the reference in the order of its first
    visit, each unvisited when named, and ends with STOP; on R2R's references the two teachers agree."""
    from ver_model.memory import legal_nodes

    base = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)
    ep = _return_episode(base)
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features, episodes=[ep])
    agent = tiny_agent(env)
    illegal = {}
    for teacher in ("path", "first_visits"):
        venv = VectorVLNEnv(env, 1, teacher=teacher)
        obs = agent.inputs(venv.reset([0]))
        n_illegal, named = 0, []
        while venv.active.any():
            t = obs["teacher"].clamp(min=0)
            legal = legal_nodes(obs["node_mask"], obs["node_visited"], obs["current"])
            n_illegal += int(not legal[0, t[0]])
            e = venv.envs[0]
            named.append(e.nodes[int(t[0])])
            action = 0 if int(t[0]) == int(obs["current"][0]) else int(t[0]) + 1
            obs = agent.inputs(venv.step(np.array([action])))
        illegal[teacher] = n_illegal
        if teacher == "first_visits":
            assert named[:-1] == list(dict.fromkeys(ep.path))[1:] and named[-1] == named[-2]   # then STOP
            first = list(dict.fromkeys(ep.path))
            assert venv.envs[0].path()[-1] == first[-1] != ep.goal   # the last new viewpoint: the goal lies behind
    assert illegal["path"] >= 1 and illegal["first_visits"] == 0
    r2r = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)
    a, b = VectorVLNEnv(r2r, 4, teacher="path"), VectorVLNEnv(r2r, 4, teacher="first_visits")
    oa, ob = a.reset([0, 1, 2, 3]), b.reset([0, 1, 2, 3])
    while a.active.any():
        assert (oa["teacher"] == ob["teacher"]).all()
        act = np.where(oa["teacher"] == oa["current"], 0, oa["teacher"] + 1) * a.active
        oa, ob = a.step(act), b.step(act)


def test_under_the_revisit_fusion_the_path_teacher_walks_a_returning_reference_to_its_goal(benchmark_dir, features):
    """`--fusion revisit`: visited nodes are legal, so on a reference that goes back the path teacher's every
    label is a legal action, the walk retraces the reference viewpoint by viewpoint and STOPs at its goal (an
    earlier viewpoint); off the reference the goal-directed expert may name a visited goal."""
    from ver_model.memory import legal_nodes
    from ver_sim.vector_env import teacher_node

    base = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)
    ep = _return_episode(base)
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features, episodes=[ep])
    agent = tiny_agent(env, fusion="revisit")
    venv = VectorVLNEnv(env, 1, teacher="path", exclude_visited=False)
    obs = agent.inputs(venv.reset([0]))
    while venv.active.any():
        t = int(obs["teacher"][0])
        assert legal_nodes(obs["node_mask"], obs["node_visited"], obs["current"], "revisit")[0, t]
        obs = agent.inputs(venv.step(np.array([0 if t == int(obs["current"][0]) else t + 1])))
    e = venv.envs[0]
    assert e.path() == ep.path and e.cur == ep.goal and ep.goal in ep.path[:-1]
    st, _, _ = rollout(agent, VectorVLNEnv(env, 1, teacher="path", exclude_visited=False), [0], "teacher")
    assert torch.isfinite(action_total(st))
    # the goal-directed expert one step past the goal, the goal visited: it names the goal, legal here
    venv = VectorVLNEnv(env, 1, teacher="goal", exclude_visited=False)
    venv.reset([0])
    e = venv.envs[0]
    for v in ep.path[1:ep.path.index(ep.goal) + 2]:
        venv.step(np.array([e.node_index[v] + 1]))
    assert e.cur != ep.goal and ep.goal in e.visited
    assert e.nodes[teacher_node(e, exclude_visited=False, teacher="goal")] == ep.goal
