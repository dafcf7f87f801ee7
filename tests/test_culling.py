"""The renderer's frustum culling (ver_sim/render.py: `in_frustum`, `chunks`, Renderer(cull=True)): it never hides
a box that a pixel could show, cuts a dense mesh into pieces holding every face once, and leaves every picture as
it is without culling, byte for byte."""
from __future__ import annotations

import numpy as np
import pytest

from ver_sim import geometry
from ver_sim.render import CameraRig, chunks, in_frustum

RIG = CameraRig(headings=4, elevations=(0.0,), width=48, height=32, vfov=60.0)


def _box(centre, half):
    c = np.asarray(centre, float)
    return (c - half)[None], (c + half)[None]


def test_known_boxes_in_and_out_of_a_frustum():
    eye = np.eye(4)                                   # OpenGL axes at the origin: looking along -z
    assert in_frustum(*_box([0, 0, -5], 0.5), eye, RIG)[0]
    assert not in_frustum(*_box([0, 0, 5], 0.5), eye, RIG)[0]            # behind
    half_w = np.arctan(RIG.width / 2 / RIG.intrinsic[0, 0])
    edge = 5 * np.tan(half_w)
    assert in_frustum(*_box([edge + 0.05, 0, -5], 0.1), eye, RIG)[0]      # straddles the right side
    assert not in_frustum(*_box([edge + 1.0, 0, -5], 0.1), eye, RIG)[0]
    assert not in_frustum(*_box([0, 0, -0.02], 0.01), eye, RIG)[0]       # before the near plane


def test_no_box_a_pixel_shows_is_culled():
    """Random boxes and cameras: every box with a sampled point that projects into the image, beyond the near
    plane, is kept; and boxes far outside are culled (so the test can fail both ways)."""
    rng = np.random.default_rng(0)
    k = RIG.intrinsic
    kept = culled = 0
    for _ in range(40):
        h, e = rng.uniform(-np.pi, np.pi), rng.uniform(-0.5, 0.5)
        pos = rng.uniform(-2, 2, 3)
        m = geometry.camera_matrices(pos, np.array([h]), np.array([e]), k)
        c2w = m["cam2world_gl"][0]
        lo = rng.uniform(-8, 8, (200, 3))
        hi = lo + rng.uniform(0.05, 2.0, (200, 3))
        keep = in_frustum(lo, hi, c2w, RIG)
        u = rng.uniform(0, 1, (200, 64, 3))
        pts = lo[:, None] + u * (hi - lo)[:, None]                          # points inside each box
        cam = (pts - c2w[:3, 3]) @ c2w[:3, :3]                              # OpenGL camera axes
        z = -cam[..., 2]
        ok = z > RIG.near
        x = k[0, 0] * cam[..., 0] / np.where(ok, z, 1) + k[0, 2]
        y = -k[1, 1] * cam[..., 1] / np.where(ok, z, 1) + k[1, 2]
        seen = (ok & (x >= 0) & (x < RIG.width) & (y >= 0) & (y < RIG.height)).any(1)
        assert not (seen & ~keep).any()
        kept, culled = kept + keep.sum(), culled + (~keep).sum()
    assert kept > 0 and culled > kept


@pytest.fixture(scope="module")
def dense_scan(tmp_path_factory):
    from ver_sim.scene.procedural import generate_house, write_house_files
    from ver_sim.scene.scan import Scan

    h = generate_house(0, 2)
    root = tmp_path_factory.mktemp("dense")
    write_house_files(h, root, edge=0.15)
    return Scan.load(root, h.scan)


def test_chunks_hold_every_face_once(dense_scan):
    meshes = dense_scan.object_meshes()
    big = max(meshes.values(), key=lambda m: len(m["faces"]))
    parts = chunks(big)
    assert len(parts) > 1
    def rows(ms):                                    # each face as its 9 coordinates
        return np.concatenate([m["vertices"][m["faces"]].reshape(len(m["faces"]), 9) for m in ms])

    a, b = rows(parts), rows([big])
    np.testing.assert_array_equal(a[np.lexsort(a.T)], b[np.lexsort(b.T)])
    assert sum(len(m["faces"]) for m in parts) == len(big["faces"])
    small = {"vertices": big["vertices"], "normals": big["normals"], "colors": big["colors"], "faces": big["faces"][:10]}
    assert chunks(small) == [small]                  # a mesh of few faces stays one body


def test_culled_pictures_are_the_pictures(dense_scan):
    from ver_sim.render import Renderer

    rig = CameraRig(headings=12, elevations=(-30.0, 0.0, 30.0), width=64, height=48)
    plain, culled = Renderer(dense_scan, rig, cull=False), Renderer(dense_scan, rig, cull=True)
    assert len(culled._bodies) > len(plain._bodies)
    hidden = 0
    for vid in dense_scan.graph.viewpoints[:3]:
        a, b = plain.render(vid), culled.render(vid)
        hidden += int((~culled._shown).sum())
        for key in ("rgb", "depth", "semantic", "instance"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{vid} {key}")
    assert hidden > 0
    plain.close(), culled.close()


def test_culling_by_default_only_on_big_meshes(dense_scan, scan):
    from ver_sim.render import CULL_FACES, Renderer

    rig = CameraRig(headings=2, elevations=(0.0,), width=8, height=8)
    assert len(scan.mesh.faces) < CULL_FACES and not Renderer(scan, rig).cull
    assert Renderer(scan, rig, cull=True).cull
    big = len(dense_scan.mesh.faces) > CULL_FACES
    assert Renderer(dense_scan, rig).cull == big
