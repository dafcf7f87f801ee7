from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_MP3D = REPO.parent / "shared" / "data" / "mp3d"


@pytest.fixture(scope="session")
def mp3d_sample() -> Path:
    """The real Matterport3D connectivity graphs and R2R episodes of ../shared/data/mp3d."""
    if not (SHARED_MP3D / "connectivity").is_dir():
        pytest.skip(f"the real Matterport3D sample is absent: expected {SHARED_MP3D} (shared/data/mp3d beside the repo)")
    return SHARED_MP3D


@pytest.fixture(scope="session")
def houses():
    """Three procedural houses of seed 0 (in memory)."""
    from ver_sim.scene.procedural import generate_house

    return [generate_house(0, i) for i in range(3)]


@pytest.fixture(scope="session")
def scenes_dir(tmp_path_factory, houses) -> Path:
    """Those houses written in the real Matterport3D layout."""
    from ver_sim.scene.procedural import update_scans_txt, write_house_files

    root = tmp_path_factory.mktemp("scenes")
    for h in houses:
        write_house_files(h, root)
    update_scans_txt(root, [h.scan for h in houses])
    return root


@pytest.fixture(scope="session")
def scan(scenes_dir, houses):
    from ver_sim.scene.scan import Scan

    return Scan.load(scenes_dir, houses[0].scan)


@pytest.fixture(scope="session")
def label_maker(scan):
    from ver_sim.labels import LabelMaker

    return LabelMaker(scan)


@pytest.fixture(scope="session")
def benchmark_dir(tmp_path_factory) -> Path:
    """A tiny procedural benchmark: 2 train houses, 1 val_unseen, 1 test, R2R/REVERIE/R4R episodes."""
    from ver_cli import make_benchmark

    root = tmp_path_factory.mktemp("bench")
    make_benchmark.main(["--out", str(root), "--seed", "3", "--train-houses", "2", "--val-unseen-houses", "1",
                         "--test-houses", "1", "--paths-per-house", "6"])
    return root


@pytest.fixture(scope="session")
def oracle_train(benchmark_dir) -> Path:
    """The oracle VER (ground-truth occupancy, one-hot) of the tiny benchmark's training scans."""
    from ver_model.nav_setup import oracle_features, split_scans

    return oracle_features(benchmark_dir, split_scans(benchmark_dir, ["r2r"], "train"))


@pytest.fixture(scope="session")
def features(benchmark_dir, tmp_path_factory):
    """Random (8, 4, 15, 15) VER features of every viewpoint of the tiny benchmark's val_unseen scans."""
    from tests.nav_helpers import write_random_features

    return write_random_features(benchmark_dir, "val_unseen", tmp_path_factory.mktemp("feats"))


@pytest.fixture()
def env(benchmark_dir, features):
    """R2R val_unseen of the tiny benchmark in the features mode (a new env per test: tests cut its episodes)."""
    from ver_sim.env import VLNEnv

    return VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="features", features=features)


@pytest.fixture()
def reverie_env(benchmark_dir, features):
    from ver_sim.env import VLNEnv

    return VLNEnv(benchmark_dir, "reverie", "val_unseen", obs_mode="features", features=features)


@pytest.fixture(scope="module")
def tiny_dataset(benchmark_dir, tmp_path_factory) -> Path:
    """A tiny rendered dataset of the tiny benchmark's val_unseen: 3 viewpoints of 4 views at 32 x 32, elevation 0
    (one per test module: some modules write beside it)."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("pds")
    r = subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--split", "val_unseen",
                        "--out", str(out), "--limit", "3", "--width", "32", "--height", "32", "--headings", "4",
                        "--elevations=0"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out
