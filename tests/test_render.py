"""Rendering: conventions checked against SAPIEN, geometry and the labels."""
import os
import subprocess
import sys

import numpy as np
import pytest

from ver_sim import geometry
from ver_sim.categories import IGNORE
from ver_sim.render import CameraRig, Renderer, panorama

RIG = CameraRig(width=96, height=72, vfov=60.0)


@pytest.fixture(scope="module")
def renderer(scan):
    r = Renderer(scan, RIG)
    yield r
    r.close()


@pytest.fixture(scope="module")
def views(renderer, scan):
    vid = max(scan.graph.viewpoints, key=lambda v: scan.graph.graph.degree[v])
    return vid, renderer.render(vid)


def test_outputs_have_the_documented_shapes_and_types(views):
    _, o = views
    v, h, w = RIG.n_views, RIG.height, RIG.width
    assert o["rgb"].shape == (v, h, w, 3) and o["rgb"].dtype == np.uint8
    assert o["depth"].shape == (v, h, w) and o["depth"].dtype == np.float32
    assert o["semantic"].dtype == np.uint8 and o["instance"].dtype == np.int32
    assert o["intrinsic_cv"].shape == (v, 3, 3) and o["extrinsic_cv"].shape == (v, 3, 4) and o["cam2world_gl"].shape == (v, 4, 4)
    # a closed house: every ray hits something, and every hit has an instance
    assert (o["depth"] > 0).all() and (o["instance"] >= 0).all()
    assert o["rgb"].std() > 10                                          # not a blank picture


def test_our_camera_matrices_are_sapiens(renderer, views):
    _, o = views
    s = renderer.sapien_camera_matrices()           # the camera as posed for the last view
    assert np.allclose(s["intrinsic_cv"], o["intrinsic_cv"][-1], atol=1e-3)
    assert np.allclose(s["extrinsic_cv"], o["extrinsic_cv"][-1], atol=1e-5)
    assert np.allclose(s["cam2world_gl"], o["cam2world_gl"][-1], atol=1e-5)


def test_every_object_pixel_back_projects_inside_its_box(scan, views):
    _, o = views
    boxes = np.stack([ob.box for ob in scan.objects])
    checked = 0
    for i in range(RIG.n_views):
        world = geometry.backproject_depth(o["depth"][i], o["intrinsic_cv"][i], o["extrinsic_cv"][i])
        inst = o["instance"][i]
        for k in np.unique(inst):
            pts = world[inst == k]
            inside = geometry.points_in_boxes(pts, boxes[k][None], margin=0.03)[:, 0]
            assert inside.mean() > 0.995, (i, k, scan.objects[k].category, inside.mean())
            checked += len(pts)
    assert checked == RIG.n_views * RIG.height * RIG.width


def test_semantic_is_the_class_of_the_instance(scan, views):
    _, o = views
    cls = np.array([ob.class_id for ob in scan.objects])
    want = cls[o["instance"]]
    want = np.where(want > 16, IGNORE, want)
    assert np.array_equal(o["semantic"], want)


def test_view_index_follows_heading_and_elevation(scan, views):
    vid, o = views
    pos = scan.viewpoint_position(vid)
    heads, elevs = RIG.angles()
    for i in (0, 5, 13, 30):
        # the principal ray of view i points along (heading, elevation) of the simulator convention
        world = geometry.backproject_depth(o["depth"][i], o["intrinsic_cv"][i], o["extrinsic_cv"][i])
        ray = world[RIG.height // 2, RIG.width // 2] - pos
        ray /= np.linalg.norm(ray)
        assert np.allclose(ray, geometry.heading_to_direction(heads[i], elevs[i]), atol=0.03)


def test_a_known_point_projects_where_the_image_shows_it(tmp_path):
    # the real-format two-box scan of test_labels: a wall box spanning y in [-0.1, 0.1], z in [0, 2]
    from tests.test_labels import _tiny_scan

    scan = _tiny_scan(tmp_path, category_ids=1)
    rig = CameraRig(headings=4, elevations=(0.0,), width=64, height=48, vfov=60.0)
    r = Renderer(scan, rig)
    o = r.render("vp0")                      # at (0, -2, 1.5), view 0 faces +y: the wall's face is 1.9 m ahead
    r.close()
    k, e = o["intrinsic_cv"][0], o["extrinsic_cv"][0]
    uv, depth = geometry.project_points(np.array([[0.3, -0.1, 1.2]]), k, e)
    col, row = np.floor(uv[0]).astype(int)
    assert o["instance"][0, row, col] == 0 and abs(o["depth"][0, row, col] - 1.9) < 0.01
    # the wall's top edge (z = 2) is 0.5 m above the camera: rows above it see nothing, rows below see the wall
    uv_top, _ = geometry.project_points(np.array([[0.0, -0.1, 2.0]]), k, e)
    top_row = int(np.floor(uv_top[0, 1]))
    assert (o["depth"][0, : top_row - 1, rig.width // 2] == 0).all()
    assert (o["instance"][0, top_row + 1:, rig.width // 2] == 0).all()
    # the other three views look away from the boxes (the wall spans 2 m of width only)
    assert (o["depth"][2] == 0).all()


def test_panorama_tiles_rows_from_the_highest_elevation(views):
    _, o = views
    pano = panorama(o["rgb"], RIG)
    assert pano.shape == (3 * RIG.height, 12 * RIG.width, 3)
    assert np.array_equal(pano[: RIG.height, : RIG.width], o["rgb"][24])


def test_no_vulkan_device_gives_one_clear_error():
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent_icd.json", VK_DRIVER_FILES="/nonexistent_icd.json")
    code = ("from ver_sim.render import Renderer, RenderDeviceError\n"
            "try:\n    Renderer(None)\nexcept RenderDeviceError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert "ERR" in out.stdout and "mesa-vulkan-drivers" in out.stdout, out.stdout + out.stderr
