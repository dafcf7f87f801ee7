"""The views agent (ver_model/views.py): its caches are what they say (each view's class shares; the backbone's pooled
maps, the same maps that make the VER), its geometry picks the view a candidate lies in, it trains and evaluates
through the VER agent's batched code, refuses a VER cache and is refused by a VER agent by kind, gives a row of a
batch what that row alone gets, and overfits sixteen training episodes."""
import json
import math

import h5py
import numpy as np
import pytest
import torch

from tests.nav_helpers import call, teacher_forced_fit
from ver_model.agent import AgentConfig, VERAgent
from ver_model.views import angle_features, bearing_elevation, class_shares, directions, facing_views
from ver_sim.geometry import view_angles

TINY = ["--dim", "16", "--layers", "1", "--text-layers", "1", "--heads", "2", "--device", "cpu"]
RIG36 = view_angles(12, tuple(np.deg2rad([-30.0, 0.0, 30.0])))


@pytest.fixture(scope="module")
def rendered(benchmark_dir, tmp_path_factory):
    """Every viewpoint of the tiny benchmark's val_unseen house rendered at 16 x 16, 4 headings at elevation 0, and
    its oracle views cache."""
    root = tmp_path_factory.mktemp("views")
    rc, _, err = call("render_dataset", ["--data", benchmark_dir, "--split", "val_unseen", "--out", root / "ds",
                                         "--width", "16", "--height", "16", "--headings", "4", "--elevations=0"])
    assert rc == 0, err[-2000:]
    rc, _, err = call("export_views", ["--data", root / "ds", "--out", root / "oracle", "--oracle"])
    assert rc == 0, err[-2000:]
    return root


def test_an_oracle_view_is_its_segmentations_class_shares(rendered):
    ds = next((rendered / "ds").glob("*.h5"))
    with h5py.File(ds) as d, h5py.File(rendered / "oracle" / ds.name) as f:
        assert f.attrs["kind"] == "views_oracle"
        np.testing.assert_allclose(f.attrs["view_headings"], np.deg2rad([0, 90, 180, 270]))
        np.testing.assert_allclose(f.attrs["view_elevations"], 0.0)
        assert set(f.keys()) == set(d.keys())
        for vid in list(d.keys())[:5]:
            sem = d[vid]["semantic"][()]
            got = f[vid][()]
            assert got.shape == (4, 17)
            for v in range(4):
                ids = sem[v].ravel()
                want = np.array([(ids == c).sum() for c in range(17)]) / ids.size
                np.testing.assert_allclose(got[v], want, atol=1e-6)
    sem = np.array([[[0, 1], [255, 16]]], np.uint8)              # 255: in the denominator, in no channel
    np.testing.assert_allclose(class_shares(sem, 17)[0, [0, 1, 16]], [0.25, 0.25, 0.25])
    assert class_shares(sem, 17).sum() == pytest.approx(0.75)


def test_learned_views_are_the_pooled_maps_the_ver_is_lifted_from(rendered):
    from ver_model.data import PerceptionDataset, collate
    from ver_model.perception import load_perception

    rc, _, err = call("train_perception", ["--config", "tiny", "--data", rendered / "ds", "--out", rendered / "p",
                                           "train.steps=1", "model.depth_input=true"])
    assert rc == 0, err[-2000:]
    ck = rendered / "p" / "checkpoint.pt"
    rc, out, err = call("export_views", ["--data", rendered / "ds", "--out", rendered / "learned", "--ckpt", ck,
                                         "--device", "cpu"])
    assert rc == 0, err[-2000:]
    model = load_perception(ck).eval()
    data = PerceptionDataset(rendered / "ds", model.cfg.model, limit=2)
    f, vid = data.items[1]
    b = collate([data[1]])
    with torch.no_grad():
        _, maps, _ = model.encode(b["rgb"], b["intrinsic_cv"], b["extrinsic_cv"], b["position"], depth=b["depth"],
                                  return_maps=True)
    with h5py.File(rendered / "learned" / f.name) as h:
        assert h.attrs["kind"] == "views" and h.attrs["perception_ckpt"] == str(ck) and len(h.attrs["perception_digest"]) == 64
        np.testing.assert_allclose(h[vid][()], maps.mean((2, 3)).numpy(), rtol=1e-5, atol=1e-6)
        assert h[vid][()].shape == (4, model.cfg.model.dim)
    # a second export of another source into the folder is refused, and nothing there changes
    before = (rendered / "learned" / f.name).read_bytes()
    rc, _, err = call("export_views", ["--data", rendered / "ds", "--out", rendered / "learned", "--oracle"])
    assert rc == 2 and "kind 'views' vs 'views_oracle'" in err and "another folder" in err
    assert (rendered / "learned" / f.name).read_bytes() == before


def test_a_candidate_takes_the_view_it_lies_in():
    dirs = directions(*map(torch.tensor, RIG36)).float()
    # +x is heading 90 degrees (view 3 of a row); 2 m away and 1.2 m down is below -15 degrees: the lower row
    off = torch.tensor([[[2.0, 0.0, 0.0], [2.0, 0.0, -1.2], [0.0, -2.0, 0.9], [-1.0, 1.0, 0.0]]])
    assert facing_views(off, dirs).tolist() == [[12 + 3, 3, 24 + 6, 12 + 10]]   # 315 degrees rounds to view 10 or 11
    h, e = bearing_elevation(off)
    assert h[0, 0] == pytest.approx(math.pi / 2) and e[0, 1] == pytest.approx(-math.atan2(1.2, 2.0))
    a = angle_features(h - math.pi / 2, e)                    # an agent facing +x: the first candidate dead ahead
    assert a[0, 0].tolist() == pytest.approx([0.0, 1.0, 0.0, 1.0], abs=1e-6)


def test_facing_views_is_the_nearest_direction():
    """Against a brute force over every view: the largest cosine, for random offsets."""
    dirs = directions(*map(torch.tensor, RIG36)).float()
    off = torch.randn(3, 50, 3, generator=torch.Generator().manual_seed(0))
    got = facing_views(off, dirs)
    cos = torch.nn.functional.cosine_similarity(off[..., None, :], dirs[None, None], dim=-1)
    assert torch.equal(got, cos.argmax(-1))


def test_a_views_config_refuses_the_volumes_options():
    with pytest.raises(ValueError, match="view_headings"):
        AgentConfig(representation="views")
    with pytest.raises(ValueError, match="options of the volume"):
        AgentConfig(representation="views", view_headings=(0.0,), view_elevations=(0.0,), view_cone=30.0)
    with pytest.raises(ValueError, match="representation"):
        AgentConfig(representation="pixels")


def _views_agent(env, n_views=4, feat_dim=17, **kw):
    torch.manual_seed(0)
    h, e = view_angles(n_views, (0.0,))
    return VERAgent(AgentConfig(dim=16, feat_dim=feat_dim, vocab_size=len(env.vocab), state_layers=1, global_layers=1,
                                text_layers=1, heads=2, dropout=0.0, representation="views",
                                view_headings=tuple(h), view_elevations=tuple(e), **kw))


@pytest.mark.parametrize("dataset", ["r2r", "reverie"])
def test_a_row_of_a_batch_is_decided_as_that_row_alone(benchmark_dir, rendered, dataset):
    """The views agent's step over a batch of 3 episodes gives each row what a batch of one gives it (p_hat, p2d
    and, on REVERIE, the object logits), at the first step and after the teacher's first action."""
    from ver_sim.env import VLNEnv
    from ver_sim.vector_env import VectorVLNEnv

    env = VLNEnv(benchmark_dir, dataset, "val_unseen", obs_mode="features", features=rendered / "oracle")
    agent = _views_agent(env).eval()

    def decisions(rows):
        venv = VectorVLNEnv(env, len(rows))
        obs = agent.inputs(venv.reset(rows))
        out = []
        with torch.no_grad():
            st = agent.start(obs)
            d = agent.step(st, obs)
            out.append(d)
            obs = agent.inputs(venv.step(agent.to_env_actions(obs["teacher"], obs["current"])))   # the teacher's
            out.append(agent.step(st, obs))
        return out

    both = decisions([0, 1, 2])
    for r in range(3):
        alone = decisions([r])
        for t in range(2):
            v = alone[t]["p_hat"].shape[1]
            torch.testing.assert_close(both[t]["p_hat"][r, :v], alone[t]["p_hat"][0], atol=1e-5, rtol=1e-4)
            n = alone[t]["p2d"].shape[1]
            torch.testing.assert_close(both[t]["p2d"][r, :n], alone[t]["p2d"][0], atol=1e-5, rtol=1e-4)
            if dataset == "reverie":
                k = alone[t]["obj_logits"].shape[1]
                torch.testing.assert_close(both[t]["obj_logits"][r, :k], alone[t]["obj_logits"][0], atol=1e-5,
                                           rtol=1e-4)


def test_the_views_agent_overfits_sixteen_episodes(benchmark_dir, tmp_path):
    """The views agent's model and loss can learn: teacher forcing on 16 training episodes (random view features,
    one fixed (36, 8) array a viewpoint) reaches at least 95% agreement with the teacher, as the VER agent's own test
    asks of it."""
    from ver_model.train.navigation import feature_stats
    from ver_sim.env import VLNEnv
    from ver_sim.vector_env import VectorVLNEnv

    g = VLNEnv(benchmark_dir, "r2r", "train", obs_mode="graph")
    rng = np.random.default_rng(0)
    for scan in sorted({e.scan for e in g.episodes}):
        with h5py.File(tmp_path / f"{scan}.h5", "w") as f:
            for v in g.graph(scan).viewpoints:
                f[v] = rng.normal(size=(36, 8)).astype(np.float32)
    e = VLNEnv(benchmark_dir, "r2r", "train", obs_mode="features", features=tmp_path)
    e.episodes = e.episodes[:16]
    torch.manual_seed(0)
    agent = VERAgent(AgentConfig(dim=32, feat_dim=8, vocab_size=len(e.vocab), state_layers=1, global_layers=1,
                                 text_layers=1, heads=2, dropout=0.0, node_features="duet", representation="views",
                                 view_headings=tuple(RIG36[0]), view_elevations=tuple(RIG36[1])))
    vps = {s: e.graph(s).viewpoints for s in {x.scan for x in e.episodes}}
    agent.set_feature_stats(*feature_stats(e._features, vps, channel_axis=-1))
    before, fit = teacher_forced_fit(agent, VectorVLNEnv(e, 16), list(range(16)))
    assert before < 0.6 and fit["teacher_accuracy"] >= 0.95, (before, fit)
    assert fit["p_stop_at_goal"] > 0.5 > fit["p_stop_elsewhere"]


def test_feature_stats_of_views_scale_each_channel_over_the_views():
    from ver_model.train.navigation import feature_stats

    rng = np.random.default_rng(1)
    arrs = {str(i): (rng.normal(size=(6, 3)) * np.array([1.0, 10.0, 0.1])).astype(np.float32) for i in range(400)}

    class Cache:
        def get(self, scan, v):
            return arrs[v]

    mean, std = feature_stats(Cache(), {"s": list(arrs)}, channel_axis=-1)
    assert mean.shape == std.shape == (6, 3)
    assert np.allclose(std, std[:1]) and std[0].tolist() == pytest.approx([1.0, 10.0, 0.1], rel=0.1)


def test_a_views_agent_trains_evaluates_and_the_kinds_are_kept_apart(benchmark_dir, rendered, tmp_path):
    nav = tmp_path / "nav"
    rc, out, err = call("train_nav", ["--data", benchmark_dir, "--split", "val_unseen", "--features", rendered / "oracle",
                                      "--out", nav, "--pretrain-steps", "2", "--steps", "1", "--batch", "2",
                                      "--pretrain-batch", "2", "--dataset", "r2r", "reverie", "--tasks", "sap", "og",
                                      *TINY])
    assert rc == 0, err[-2000:]
    ck = torch.load(nav / "checkpoint.pt", weights_only=False)
    assert ck["config"]["agent"]["representation"] == "views" and ck["config"]["feature_source"]["kind"] == "views_oracle"
    assert len(ck["config"]["agent"]["view_headings"]) == 4
    for dataset in ("r2r", "reverie"):
        rc, out, err = call("evaluate", ["--data", benchmark_dir, "--split", "val_unseen", "--dataset", dataset,
                                         "--agent", "ver", "--ckpt", nav / "checkpoint.pt", "--features",
                                         rendered / "oracle", "--out", tmp_path / f"ev_{dataset}", "--device", "cpu"])
        assert rc == 0, err[-2000:]
        m = json.loads((tmp_path / f"ev_{dataset}" / "ver_metrics.json").read_text())["summary"]
        assert m["episodes"] > 0 and 0 <= m["sr"] <= 100
    # a views agent given the oracle VER, and a VER agent given the views, are refused by kind
    rc, _, err = call("evaluate", ["--data", benchmark_dir, "--split", "val_unseen", "--agent", "ver", "--ckpt",
                                   nav / "checkpoint.pt", "--features", "oracle", "--out", tmp_path / "x1"])
    assert rc == 2 and "kind 'views_oracle' vs 'oracle'" in err
    ver = tmp_path / "ver"
    rc, _, err = call("train_nav", ["--data", benchmark_dir, "--split", "val_unseen", "--features", "oracle", "--out",
                                    ver, "--pretrain-steps", "1", "--steps", "0", "--pretrain-batch", "2", "--tasks",
                                    "sap", *TINY])
    assert rc == 0, err[-2000:]
    rc, _, err = call("evaluate", ["--data", benchmark_dir, "--split", "val_unseen", "--agent", "ver", "--ckpt",
                                   ver / "checkpoint.pt", "--features", rendered / "oracle", "--out", tmp_path / "x2"])
    assert rc == 2 and "kind 'oracle' vs 'views_oracle'" in err
    # a VER checkpoint cannot start a views agent (--init)
    rc, _, err = call("train_nav", ["--data", benchmark_dir, "--split", "val_unseen", "--features", rendered / "oracle",
                                    "--out", nav, "--init", ver / "checkpoint.pt", "--steps", "1", *TINY])
    assert rc == 2 and "Traceback" not in err
