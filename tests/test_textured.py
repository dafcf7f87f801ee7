"""Textured meshes in the Matterport3D layout: the procedural writer, the checks on a scan's files, and the
textured renderer against the segmentation one (same cameras: depth within 1 cm at 99% of the pixels)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from ver_sim.scene.errors import InputError, SceneFormatError
from ver_sim.scene.textured import find_textured_mesh, mesh_dir, pattern, texture_image, textured_files


def test_procedural_houses_write_the_matterport_mesh_layout(scenes_dir, scan):
    obj = find_textured_mesh(scenes_dir, scan.id)
    assert obj is not None and obj.parent.parent == mesh_dir(scenes_dir, scan.id)
    assert obj.stem == obj.parent.name and len(obj.stem) == 32          # <mesh id>/<mesh id>.obj
    files = textured_files(obj)
    jpgs = [f for f in files if f.suffix == ".jpg"]
    assert files[1].suffix == ".mtl" and len(jpgs) >= 5 and all(f.exists() for f in files)
    text = obj.read_text().splitlines()
    n_faces = sum(line.startswith("f ") for line in text)
    assert n_faces == len(scan.mesh.faces)
    verts = np.array([[float(x) for x in line.split()[1:]] for line in text if line.startswith("v ")])
    assert np.abs(verts - scan.mesh.vertices).max() < 1e-4           # the segmentation PLY's frame


def test_textures_are_deterministic_and_differ_by_kind():
    a, b = pattern("wood", 3), pattern("wood", 3)
    assert np.array_equal(a, b)
    kinds = ["wood", "tiles", "carpet", "fabric", "paint"]
    pats = [pattern(k, 3) for k in kinds]
    for i in range(len(kinds)):
        for j in range(i + 1, len(kinds)):
            assert np.abs(pats[i] - pats[j]).mean() > 0.02, (kinds[i], kinds[j])
    img = texture_image("tiles", (200, 100, 50), 0)
    assert img.dtype == np.uint8 and img.shape == (128, 128, 3) and img[..., 0].mean() > img[..., 2].mean()
    with pytest.raises(ValueError, match="unknown texture kind"):
        pattern("marble", 0)


@pytest.fixture(scope="module")
def both(scan):
    from ver_sim.render import CameraRig, Renderer

    rig = CameraRig(width=96, height=96)
    vid = scan.graph.viewpoints[1]
    tex = Renderer(scan, rig, mesh="textured")
    flat = Renderer(scan, rig)
    out = tex.render(vid, textured_depth=True), flat.render(vid)
    tex.close()
    flat.close()
    return out


def test_textured_and_segmentation_renders_agree_on_depth_and_labels(both):
    t, f = both
    d_tex, d_seg = t["depth_textured"], t["depth"]
    both_hit = (d_tex > 0) & (d_seg > 0)
    agree = both_hit & (np.abs(d_tex - d_seg) <= 0.01)
    assert agree.sum() >= 0.99 * max((d_tex > 0).sum(), (d_seg > 0).sum())
    for k in ("depth", "semantic", "instance", "extrinsic_cv"):         # labels from the segmentation mesh
        assert np.array_equal(t[k], f[k]), k


def test_textured_pictures_carry_texture(both):
    """Within the floor, the textured picture varies from pixel to pixel (planks, tiles, carpet); the flat one
    is smooth shading of one vertex colour."""
    from ver_sim.categories import CLASS_ID

    t, f = both
    floor = t["semantic"] == CLASS_ID["floor"]
    inner = floor & np.roll(floor, 1, axis=2)

    def roughness(rgb):
        g = rgb.astype(np.float64).mean(-1)
        return np.abs(g - np.roll(g, 1, axis=2))[inner].mean()

    assert inner.sum() > 500 and roughness(t["rgb"]) > 2 * roughness(f["rgb"]) + 0.5
    assert not np.array_equal(t["rgb"], f["rgb"])


def test_missing_textured_files_are_named(scenes_dir, houses, tmp_path):
    from ver_sim.render import Renderer
    from ver_sim.scene.scan import Scan

    h = houses[2]
    root = tmp_path / "copy"
    shutil.copytree(scenes_dir / "v1" / "scans" / h.scan, root / "v1" / "scans" / h.scan)
    shutil.copytree(scenes_dir / "connectivity", root / "connectivity")
    obj = find_textured_mesh(root, h.scan)
    victim = [p for p in textured_files(obj) if p.suffix == ".jpg"][0]
    victim.unlink()
    with pytest.raises(SceneFormatError, match=victim.name):
        find_textured_mesh(root, h.scan)
    shutil.rmtree(mesh_dir(root, h.scan))
    assert find_textured_mesh(root, h.scan) is None
    with pytest.raises(InputError, match="no textured mesh.*--mesh segmentation"):
        Renderer(Scan.load(root, h.scan), mesh="textured")


def test_the_env_renders_the_textured_mesh_when_asked(benchmark_dir):
    from ver_sim.env import VLNEnv
    from ver_sim.render import CameraRig

    rig = CameraRig(headings=4, elevations=(0.0,), width=32, height=24)
    flat = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="rgbd", rig=rig)
    tex = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="rgbd", rig=rig, mesh="textured")
    a, _ = flat.reset(options={"episode": 0})
    b, _ = tex.reset(options={"episode": 0})
    assert np.array_equal(a["depth"], b["depth"]) and not np.array_equal(a["rgb"], b["rgb"])
    with pytest.raises(ValueError, match="mesh must be one of"):
        VLNEnv(benchmark_dir, "r2r", "val_unseen", mesh="glb")
