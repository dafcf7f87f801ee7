"""The viser viewer: the scene the server holds (no browser), the HTML export, and a headless Chromium
screenshot (PLATFORM.md) that must show the house."""
import json
import os
import shutil
import signal
import socket
import subprocess

import numpy as np
import pytest

viser = pytest.importorskip("viser")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def traced_episodes(benchmark_dir, tmp_path_factory):
    """A VER agent (untrained) run with --trace on the val_unseen split: trajectories + trace files."""
    import torch

    from tests.nav_helpers import write_random_features
    from ver_model.agent import AgentConfig, VERAgent
    from ver_model.train.closed_loop import ClosedLoopVER
    from ver_sim.env import VLNEnv
    from ver_sim.vector_env import VectorVLNEnv

    out = tmp_path_factory.mktemp("traced")
    feats = write_random_features(benchmark_dir, "val_unseen", out / "feats")
    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=feats)
    torch.manual_seed(0)
    agent = ClosedLoopVER(VERAgent(AgentConfig(dim=16, feat_dim=8, vocab_size=len(env.vocab), state_layers=1,
                                               global_layers=1, text_layers=1, heads=2)), VectorVLNEnv(env, 2), trace=True)
    res = agent.run(limit=2)
    (out / "ver_trajectories.json").write_text(json.dumps(res))
    (out / "ver_trace.json").write_text(json.dumps(agent.traces))
    return out / "ver_trajectories.json", env.episodes[0].scan


def _nodes(server):
    return set(server.scene._handle_from_node_name)


def test_the_server_holds_the_scene(benchmark_dir, traced_episodes, tmp_path):
    from ver_sim.viewer import SceneViewer

    traj, scan = traced_episodes
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        v = SceneViewer(server, benchmark_dir, scan, episodes=traj)
        nodes = _nodes(server)
        assert {"/mesh/colour", "/mesh/classes", "/graph/edges", "/episode/reference"} <= nodes
        assert {f"/graph/viewpoints/{vid}" for vid in v.positions} <= nodes
        assert len(v.episodes) >= 1 and v.episodes[0]["trace"]
        ep = v.episodes[0]
        assert "/episode/p3d" in _nodes(server)                       # the heatmap of step 0
        assert f"/episode/memory/nodes/{ep['reference'][0]}" in _nodes(server)
        if len(ep["trace"]) > 1:
            v.show_episode(ep["instr_id"], 1)
            assert "/episode/path" in _nodes(server)
        vid = ep["reference"][0]
        v.select(vid)
        nodes = _nodes(server)
        n_views = len(v._views["rgb"])
        assert {f"/viewpoint/frustum/{i}" for i in range(n_views)} <= nodes
        assert "/gt/occupancy/floor" in nodes and "/gt/occupancy/wall" in nodes and "/gt/layout" in nodes
        assert any(n.startswith("/gt/boxes/") for n in nodes)
        floor = server.scene._handle_from_node_name["/gt/occupancy/floor"]
        wall = server.scene._handle_from_node_name["/gt/occupancy/wall"]
        v.g_classes[2].value = True                                   # the class toggles
        v._update_class_visibility()
        assert floor.visible and wall.visible
        v.g_classes[1].value = False
        v._update_class_visibility()
        assert not wall.visible and floor.visible
        assert v.g_rgb.image.shape == v._views["rgb"][0].shape         # the picture and depth of view 0
        html = server.get_scene_serializer().as_html()
        assert "__VISER_EMBED_DATA__" in html and len(html) > 10_000
        v.close()
    finally:
        server.stop()


def test_export_html_script(benchmark_dir, traced_episodes, tmp_path):
    import sys

    traj, scan = traced_episodes
    out = tmp_path / "scene.html"
    r = subprocess.run([sys.executable, "scripts/viewer.py", "--data", str(benchmark_dir), "--scan", scan,
                        "--episodes", str(traj), "--port", str(_free_port()), "--export-html", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert out.read_text().count("__VISER_EMBED_DATA__") == 1


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed (make setup installs it)")
def test_a_browser_shows_the_house(benchmark_dir, traced_episodes, tmp_path):
    from PIL import Image

    from ver_sim.viewer import SceneViewer

    _, scan = traced_episodes
    port = _free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        v = SceneViewer(server, benchmark_dir, scan)
        # Headless chromium is flaky on a loaded or fresh machine (seen in CI: a hang with no screenshot
        # after 400 s, and a blank screenshot taken before the page had drawn, where it normally takes
        # 10 s): each try gets 120 s, a fresh profile and more virtual time; three tries at most. The
        # checks of the picture are the same for every try.
        tries = []
        for attempt, budget in enumerate((8000, 16000, 30000)):
            shot = tmp_path / f"shot{attempt}.png"
            cmd = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                   "--enable-unsafe-swiftshader", "--disable-background-networking", "--no-first-run",
                   f"--user-data-dir={tmp_path / f'profile{attempt}'}", "--window-size=1000,700",
                   f"--virtual-time-budget={budget}", f"--screenshot={shot}", f"http://127.0.0.1:{port}"]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)
            try:
                err = proc.communicate(timeout=120)[1][-500:]
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)                   # chromium's helpers too
                proc.communicate()
                tries.append(f"try {attempt + 1}: no screenshot in 120 s")
                continue
            if not shot.exists():
                tries.append(f"try {attempt + 1}: no screenshot ({err})")
                continue
            img = np.asarray(Image.open(shot).convert("RGB")).astype(np.int32)
            canvas = img[180:650, 150:640]                             # left of the GUI panel, below the notice
            drawn = (np.abs(canvas - canvas[-5:, :5].mean((0, 1))).sum(-1) > 40).mean()
            if img.std() > 5 and drawn > 0.05:                         # not blank, and the house is drawn
                break
            tries.append(f"try {attempt + 1}: picture std {img.std():.1f}, {drawn:.1%} of the canvas drawn")
        else:
            pytest.fail("; ".join(tries))
        v.close()
    finally:
        server.stop()


def test_a_perception_overlay_is_drawn_beside_the_ground_truth(benchmark_dir, traced_episodes, tmp_path):
    """ver-viewer --ckpt: the viewer is handed a predictor (ver_model.overlay) and draws its occupancy under /pred,
    shifted off the ground truth; at a level the model lacks it draws nothing there. The viewer itself imports no
    model code (tests/test_layout.py)."""
    import sys

    import torch

    from ver_model.config import load_config
    from ver_model.overlay import PerceptionOverlay
    from ver_model.perception import VERPerception
    from ver_sim import geometry
    from ver_sim.viewer import SceneViewer

    _, scan = traced_episodes
    views = tmp_path / "views"
    r = subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--split", "val_unseen", "--out", str(views), "--limit", "1", "--width", "32", "--height", "32",
                        "--headings", "4", "--elevations=0"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    torch.manual_seed(0)
    overlay = PerceptionOverlay(VERPerception(load_config("tiny")))
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        with pytest.raises(ValueError, match="--views"):
            SceneViewer(server, benchmark_dir, scan, predictor=overlay)
        v = SceneViewer(server, benchmark_dir, scan, views=views, predictor=overlay)
        import h5py

        with h5py.File(views / f"{scan}.h5") as f:
            vid = next(k for k in sorted(f) if k in v.positions)          # the one viewpoint rendered
        drawn = {}
        for spec in geometry.VER_LEVELS:
            v.g_level.value = spec.key()
            v.select(vid)
            drawn[spec.key()] = any(n.startswith("/pred/") for n in _nodes(server))
        shapes = {tuple(s) for s in overlay.shapes}
        assert drawn == {s.key(): tuple(s.shape) in shapes for s in geometry.VER_LEVELS}
        assert any(drawn.values())
        v.close()
    finally:
        server.stop()


def test_the_overlay_reads_the_headings_its_model_was_trained_on(benchmark_dir, tmp_path):
    """A checkpoint trained with model.heading_stride=2 on 4-heading views: the overlay loaded for those views feeds
    the model views 0 and 2 of the 4, as the dataset did in training; the prediction equals the model's own on them."""
    import sys

    import numpy as np

    from ver_model.overlay import PerceptionOverlay
    from ver_sim import geometry
    from ver_sim.dataset import read_viewpoint

    views = tmp_path / "views"
    r = subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--split",
                        "val_unseen", "--out", str(views), "--limit", "1", "--width", "32", "--height", "32",
                        "--headings", "4", "--elevations=0"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([sys.executable, "scripts/train_perception.py", "--config", "tiny", "--data", str(views),
                        "--out", str(tmp_path / "run"), "train.steps=1", "model.heading_stride=2"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (h5,) = views.glob("*.h5")
    overlay = PerceptionOverlay.load(tmp_path / "run" / "checkpoint.pt", views=h5)
    assert overlay.views == [0, 2]
    import h5py

    with h5py.File(h5) as f:
        vid = next(k for k in sorted(f) if isinstance(f[k], h5py.Group))
    v = read_viewpoint(h5, vid, ("rgb", "intrinsic_cv", "extrinsic_cv"))
    pos = np.zeros(3, np.float32)
    spec = next(s for s in geometry.VER_LEVELS if tuple(s.shape) in overlay.shapes)
    got = overlay(v, pos, spec)
    plain = PerceptionOverlay(overlay.model)                       # no selection: fed exactly what it is given
    want = plain({k: a[[0, 2]] for k, a in v.items()}, pos, spec)
    np.testing.assert_array_equal(got["occupancy"], want["occupancy"])
    np.testing.assert_allclose(got["layout"], want["layout"], rtol=1e-6)
    assert len(v["rgb"]) == 4
