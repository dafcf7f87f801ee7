"""The closed-loop environment."""
import gymnasium
import h5py
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ver_sim  # noqa: F401  (registers VER/VLN-v0)
from ver_sim.env import InvalidAction
from ver_sim.render import CameraRig

SMALL = CameraRig(headings=4, elevations=(0.0,), width=32, height=24)


def test_rgbd_env_passes_gymnasiums_checker(benchmark_dir):
    env = gymnasium.make("VER/VLN-v0", data=benchmark_dir, dataset="r2r", split="val_unseen", obs_mode="rgbd", rig=SMALL)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=1)
    assert obs["rgb"].shape == (4, 24, 32, 3) and obs["depth"].shape == (4, 24, 32)
    assert (obs["depth"] > 0).all()
    env.close()


@pytest.fixture()
def genv(benchmark_dir):
    env = gymnasium.make("VER/VLN-v0", data=benchmark_dir, dataset="r2r", split="val_unseen", obs_mode="graph").unwrapped
    yield env
    env.close()


def test_candidates_are_the_neighbours_in_the_volume_frame(genv):
    obs, info = genv.reset(options={"episode": 0})
    c = obs["candidates"]
    nbs = set(genv.g.graph.neighbors(genv.cur))
    assert c["mask"].sum() == len(nbs)
    for k in np.flatnonzero(c["mask"]):
        v = info["node_ids"][c["node"][k]]
        assert v in nbs
        assert np.allclose(c["position"][k], genv.g.position(v) - genv.g.position(genv.cur), atol=1e-5)
        assert np.isclose(c["distance"][k], np.linalg.norm(c["position"][k]), atol=1e-4)


def test_a_jump_travels_the_observed_shortest_path_and_tl_counts_every_edge(genv):
    obs, info = genv.reset(options={"episode": 0})
    start = genv.cur
    first = info["node_ids"][obs["candidates"]["node"][0]]
    obs, *_ , info = genv.step(genv.node_index[first] + 1)
    # jump back to another neighbour of the start: the route passes through the start
    others = [v for v in genv.g.graph.neighbors(start) if v != first]
    if not others:
        pytest.skip("start has one neighbour")
    target = others[0]
    obs, r, term, trunc, info = genv.step(genv.node_index[target] + 1)
    path = genv.path()
    assert path[-3:] == [first, start, target] or genv.g.graph.has_edge(first, target)
    for a, b in zip(path[:-1], path[1:]):
        assert genv.g.graph.has_edge(a, b)
    obs, r, term, trunc, info = genv.step(0)
    assert term and np.isclose(info["metrics"]["tl"], genv.g.path_length(path))


def test_illegal_actions_raise_clear_errors(genv):
    obs, info = genv.reset(options={"episode": 0})
    cur = genv.node_index[genv.cur] + 1
    with pytest.raises(InvalidAction, match="the current viewpoint"):
        genv.step(cur)
    with pytest.raises(InvalidAction, match="no observed node"):
        genv.step(genv.max_nodes)
    with pytest.raises(InvalidAction, match="not an integer"):
        genv.step(1.9)                                   # not silently read as 1
    assert obs["action_mask"][0] == 1 and obs["action_mask"][cur] == 0
    genv.step(np.float32(2.0))                            # an integral number is fine
    genv.step(0)
    with pytest.raises(RuntimeError, match="has ended"):
        genv.step(2)                                     # no moving after STOP


def test_the_step_limit_truncates(genv):
    obs, info = genv.reset(options={"episode": 1})
    for t in range(genv.max_steps):
        a = genv.action_space.sample(mask=obs["action_mask"] * np.r_[0, np.ones(genv.max_nodes, np.int8)].astype(np.int8))
        obs, r, term, trunc, info = genv.step(a)
        assert not term
    assert trunc and "metrics" in info
    with pytest.raises(RuntimeError, match="has ended"):
        genv.step(0)


def test_features_mode_reads_the_cache(benchmark_dir, tmp_path):
    env = gymnasium.make("VER/VLN-v0", data=benchmark_dir, split="val_unseen", obs_mode="graph").unwrapped
    scan = env.episodes[0].scan
    vps = env.graph(scan).viewpoints
    with h5py.File(tmp_path / f"{scan}.h5", "w") as f:
        for i, v in enumerate(vps):
            f[v] = np.full((8, 2, 3, 3), i, np.float32)
    fenv = gymnasium.make("VER/VLN-v0", data=benchmark_dir, split="val_unseen", obs_mode="features", features=tmp_path).unwrapped
    obs, info = fenv.reset(options={"episode": 0})
    assert obs["features"].shape == (8, 2, 3, 3) and obs["features"][0, 0, 0, 0] == vps.index(fenv.cur)
    check_env(fenv)


def test_without_a_vocabulary_file_the_training_words_are_used(benchmark_dir, tmp_path):
    """Real R2R data has no vocab.txt: the env builds the vocabulary from the training instructions."""
    import shutil

    from ver_sim.env import VLNEnv

    root = tmp_path / "bench"
    shutil.copytree(benchmark_dir, root, ignore=shutil.ignore_patterns("cache", "*.ply"))
    (root / "R2R" / "vocab.txt").unlink()
    with pytest.warns(UserWarning, match="no vocabulary file"):
        env = VLNEnv(root, "r2r", "val_unseen", obs_mode="graph")
    full = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph")
    assert env.vocab.words == full.vocab.words


def test_the_random_agent_names_a_visible_object_on_reverie(benchmark_dir):
    """REVERIE's chance level of RGS: the random walk names one of the objects seen where it stops."""
    from ver_sim.env import VLNEnv
    from ver_sim.evaluation import RandomAgent, run_closed_loop

    env = VLNEnv(benchmark_dir, "reverie", "val_unseen", obs_mode="graph")
    res = run_closed_loop(env, RandomAgent(0), limit=8)
    named = 0
    for r in res:
        scan = next(e.scan for e in env.episodes if e.instr_id == r["instr_id"])
        seen = env.bboxes.get(f"{scan}_{r['trajectory'][-1][0]}", {})
        assert (r["pred_objid"] in seen) if seen else r["pred_objid"] is None
        named += r["pred_objid"] is not None
    assert named > 0


def test_instruction_tokens_hold_the_longest_instruction_and_a_short_limit_is_refused(benchmark_dir):
    """R4R's joined instructions are twice R2R's: a fixed 80-token budget cut off their goal clauses."""
    import dataclasses

    from ver_sim.env import VLNEnv
    from ver_sim.episodes import load_split
    from ver_sim.episodes.instructions import tokenize

    eps = load_split(benchmark_dir, "r2r", "val_unseen")[:3]
    long = dataclasses.replace(eps[0], instruction=" ".join([eps[0].instruction] * 3))
    n = len(tokenize(long.instruction))
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph", episodes=[long, *eps[1:]])
    assert env.max_tokens == n and env.observation_space["instruction_tokens"].shape == (n,)
    obs, _ = env.reset(options={"episode": 0})
    toks = obs["instruction_tokens"]
    assert np.count_nonzero(toks) == n                                # nothing cut off: the last words are there
    assert toks[n - 1] == env.vocab.index[tokenize(long.instruction)[-1]]
    with pytest.raises(ValueError, match=f"{long.instr_id}.*{n} tokens.*max_instruction_tokens=80"):
        VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph", episodes=[long], max_instruction_tokens=80)


def test_the_text_encoder_refuses_an_instruction_longer_than_its_positions():
    import torch

    from ver_model.text import TextEncoder

    enc = TextEncoder(10, 8, layers=1, heads=2, max_len=16)
    ids = torch.ones(1, 17, dtype=torch.long)
    with pytest.raises(ValueError, match="17 tokens.*16 positions"):
        enc(ids, ids > 0)
    assert enc(ids[:, :16], ids[:, :16] > 0).shape == (1, 16, 8)
