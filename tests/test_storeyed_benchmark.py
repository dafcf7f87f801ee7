"""A benchmark of three-storey houses (make_benchmark with small storeyed houses in place of `--shape mp3d`'s, for
the time) through what an agent meets: gymnasium's env checker, the vector env with its teacher walking episodes
that take the stairs, the oracle VER, the closed-loop VER agent and the scoring of evaluate.py."""
from __future__ import annotations

import numpy as np
import pytest

CLIMB = 0.5         # m between two viewpoints: a step up or down the stairs (graph_stats.py's measure)


@pytest.fixture(scope="module")
def tower_bench(tmp_path_factory):
    """One training and one val_unseen house, each of three storeys of 6 rooms."""
    from ver_cli import make_benchmark
    from ver_sim.scene.storeys import generate_storeyed_house

    root = tmp_path_factory.mktemp("tower_bench")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(make_benchmark, "generate", lambda seed, i, shape: generate_storeyed_house(
            seed, i, storeys=3, rooms=(6, 7)))
        make_benchmark.main(["--out", str(root), "--seed", "5", "--train-houses", "1", "--val-unseen-houses", "1",
                             "--test-houses", "0", "--paths-per-house", "16", "--shape", "mp3d"])
    return root


def _climbs(g, path) -> bool:
    return any(abs(g.position(a)[2] - g.position(b)[2]) > CLIMB for a, b in zip(path[:-1], path[1:]))


@pytest.fixture(scope="module")
def graph_env(tower_bench):
    from ver_sim.env import VLNEnv

    env = VLNEnv(tower_bench, "r2r", "val_unseen", obs_mode="graph")
    yield env
    env.close()


def test_the_episodes_climb_and_say_so(graph_env):
    env = graph_env
    climbing = [e for e in env.episodes if _climbs(env.graph(e.scan), e.path)]
    assert 0 < len(climbing) < len(env.episodes)
    for e in climbing:
        assert "stairs" in e.instruction, e.instruction


def test_gymnasium_checks_the_rgbd_env_on_three_storeys(tower_bench):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import ver_sim  # noqa: F401  (registers VER/VLN-v0)
    from ver_sim.render import CameraRig

    rig = CameraRig(headings=4, elevations=(0.0,), width=32, height=24)
    env = gymnasium.make("VER/VLN-v0", data=tower_bench, dataset="r2r", split="val_unseen", obs_mode="rgbd", rig=rig)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert (obs["depth"] > 0).all()
    env.close()


def test_the_vector_env_teacher_walks_every_episode_up_and_down_to_its_goal(graph_env):
    """Every slot stepped by its teacher ends at the goal, along the reference; candidates up the stairs carry
    their height in the volume frame."""
    from ver_sim.evaluation import score_results, trajectory_entries
    from ver_sim.vector_env import VectorVLNEnv

    env = graph_env
    venv = VectorVLNEnv(env, 3)
    episodes = list(range(len(env.episodes)))
    results, rising = [], 0
    for start in range(0, len(episodes), 3):
        chunk = episodes[start:start + 3]
        venv.reset(chunk + [chunk[-1]] * (3 - len(chunk)))
        for _ in range(env.max_steps):
            b = venv.batch()
            rising += int((np.abs(b["cand_pos"][..., 2]) * b["cand_mask"] > CLIMB).sum())
            acts = [int(t) + 1 if b["current"][i] != t else 0 for i, t in enumerate(b["teacher"])]
            acts = [a if venv.active[i] else 0 for i, a in enumerate(acts)]
            if not venv.active.any():
                break
            venv.step(acts)
        for i, e in enumerate(chunk):
            assert venv.envs[i].path() == env.episodes[e].path
            results.append({"instr_id": env.episodes[e].instr_id,
                            "trajectory": trajectory_entries(env.graph(env.episodes[e].scan), venv.envs[i].path())})
    assert rising > 0
    scores = score_results(results, env.episodes, {s: env.graph(s) for s in {e.scan for e in env.episodes}})
    summary = scores["summary"]
    assert summary["sr"] == pytest.approx(100.0) and summary["ndtw"] == pytest.approx(100.0, abs=1e-6)


def test_the_oracle_ver_and_the_agent_close_the_loop_on_three_storeys(tower_bench):
    """The oracle VER of each viewpoint (a volume on the stairs holds two storeys' classes) read by a VER agent,
    batched, over val_unseen; its trajectories score as evaluate.py scores them."""
    import h5py

    from tests.nav_helpers import tiny_agent
    from ver_model.nav_setup import oracle_features, split_scans
    from ver_model.train.closed_loop import ClosedLoopVER
    from ver_sim.env import VLNEnv
    from ver_sim.evaluation import score_results
    from ver_sim.vector_env import VectorVLNEnv

    scans = split_scans(tower_bench, ["r2r"], "val_unseen")
    feats = oracle_features(tower_bench, scans)
    with h5py.File(next(feats.glob("*.h5"))) as f:
        one = f[next(iter(f.keys()))][()]
    assert one.ndim == 4 and np.allclose(one.sum(0), 1.0)             # one-hot classes, every cell
    env = VLNEnv(tower_bench, "r2r", "val_unseen", obs_mode="features", features=feats)
    res = ClosedLoopVER(tiny_agent(env), VectorVLNEnv(env, 2)).run(limit=6)
    assert len(res) == 6
    g = {s: env.graph(s) for s in scans}
    scan_of = {e.instr_id: e.scan for e in env.episodes}
    for r in res:
        path = [p[0] for p in r["trajectory"]]
        for a, b in zip(path[:-1], path[1:]):
            assert a == b or g[scan_of[r["instr_id"]]].graph.has_edge(a, b)
    summary = score_results(res, env.episodes[:6], g)["summary"]
    assert 0.0 <= summary["sr"] <= 100.0 and summary["tl"] > 0
    env.close()
