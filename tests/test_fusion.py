"""RGB-D fusion with open3d: the pixel convention, the fused surface against the scene mesh (and a control
that breaks the cameras), the depth-sensor occupancy, and the script."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ver_sim import fusion

VOXEL = 0.02


@pytest.fixture(scope="module")
def rendered(scan):
    from ver_sim.render import CameraRig, Renderer

    r = Renderer(scan, CameraRig(width=128, height=128))
    vid = scan.graph.viewpoints[0]
    views = r.render(vid)
    r.close()
    return vid, views


def test_open3d_back_projects_our_views_where_we_do(rendered):
    import open3d as o3d

    _, vw = rendered
    i = 7
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(vw["rgb"][i])), o3d.geometry.Image(np.ascontiguousarray(vw["depth"][i])),
        depth_scale=1.0, depth_trunc=100.0, convert_rgb_to_intensity=False)
    k = fusion._intrinsic(vw["intrinsic_cv"][i])
    ext = np.eye(4)
    ext[:3] = vw["extrinsic_cv"][i]
    cam = o3d.camera.PinholeCameraIntrinsic(128, 128, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    theirs = np.asarray(o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, cam, ext).points)
    ours, _ = fusion.view_points({key: v[i:i + 1] for key, v in vw.items()})
    assert theirs.shape == ours.shape and np.abs(theirs - ours).max() < 1e-4


def _chamfer(scan, views_list, mesh):
    from ver_sim.labels import sample_surface

    scene, _ = sample_surface(scan.mesh.vertices, scan.mesh.faces, 0.05)
    seen = fusion.visible_surface(scene, views_list, max_depth=4.0)
    a = fusion.distance_to_mesh(mesh["vertices"], scan.mesh.vertices, scan.mesh.faces)
    b = fusion.distance_to_mesh(scene[seen], mesh["vertices"], mesh["faces"])
    return a, b, int(seen.sum())


def test_the_fused_surface_lies_on_the_scene_mesh(scan, rendered):
    """Chamfer both ways within two voxels; with every camera turned one heading step (30 degrees) the same
    check fails, so it does test the cameras."""
    _, vw = rendered
    mesh = fusion.fuse_tsdf([vw], voxel=VOXEL)
    a, b, n = _chamfer(scan, [vw], mesh)
    assert len(mesh["faces"]) > 1000 and n > 1000
    assert a.mean() < 2 * VOXEL and np.percentile(a, 95) < 2 * VOXEL, (a.mean(), np.percentile(a, 95))
    assert b.mean() < 2 * VOXEL, b.mean()
    wrong = dict(vw, extrinsic_cv=np.roll(vw["extrinsic_cv"], 1, axis=0))
    a2, _, _ = _chamfer(scan, [wrong], fusion.fuse_tsdf([wrong], voxel=VOXEL))
    assert a2.mean() > 2 * VOXEL, a2.mean()


def test_depth_sensor_occupancy_is_a_subset_of_the_amodal_labels(scan, rendered, label_maker):
    """What the depth points occupy is, almost everywhere, occupied in the ground truth (visible surfaces
    are part of the amodal scene); the converse does not hold (occluded and interior cells)."""
    from ver_sim.geometry import GridSpec

    vid, vw = rendered
    spec = GridSpec(shape=(16, 60, 60))
    centre = scan.viewpoint_position(vid)
    pts, cls = fusion.view_points(vw)
    pred = fusion.surface_occupancy(pts, cls, centre, spec)
    gt = label_maker.at(centre, (spec,)).occupancy[spec.key()]
    occ = pred > 0
    precision = ((gt[occ] > 0) & (gt[occ] != 255)).mean()
    recall = (occ & (gt > 0) & (gt != 255)).sum() / ((gt > 0) & (gt != 255)).sum()
    assert occ.sum() > 500 and precision > 0.9 and recall < precision, (precision, recall)
    agree = (pred[occ & (gt > 0) & (gt != 255)] == gt[occ & (gt > 0) & (gt != 255)]).mean()
    assert agree > 0.8, agree


def test_fuse_script_writes_a_mesh_and_checks_it(benchmark_dir, tmp_path):
    import trimesh

    scan = json.loads((benchmark_dir / "splits.json").read_text())["val_unseen"][0]
    conn = json.loads((benchmark_dir / "connectivity" / f"{scan}_connectivity.json").read_text())
    vid = next(d["image_id"] for d in conn if d["included"])
    out = tmp_path / "fused.ply"
    r = subprocess.run([sys.executable, "scripts/fuse.py", "--data", str(benchmark_dir), "--scan", scan,
                        "--viewpoint", vid, "--out", str(out), "--check"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout[r.stdout.index("{"):])
    assert res["viewpoints"] == 1 and res["views"] == 36
    assert res["fused_to_scene_mean_m"] < 2 * VOXEL and res["seen_scene_to_fused_mean_m"] < 2 * VOXEL, res
    m = trimesh.load(out, process=False)
    assert len(m.faces) == res["faces"]
    r = subprocess.run([sys.executable, "scripts/fuse.py", "--data", str(benchmark_dir), "--scan", scan,
                        "--viewpoint", "nope", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "nope" in r.stderr and "Traceback" not in r.stderr


def test_depth_baseline_scores_a_rendered_dataset(benchmark_dir, tmp_path):
    out = tmp_path / "ds"
    r = subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--out", str(out),
                        "--split", "val_unseen", "--limit", "2", "--width", "64", "--height", "64"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "diagnostics/depth_baseline.py", "--data", str(out), "--out", str(tmp_path / "b.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "b.json").read_text())
    assert res["viewpoints"] == 2
    for key in ("4x15x15", "8x30x30", "16x60x60"):
        assert 5 < res[key]["iou"] < 100 and res[key]["miou"] > 0, res[key]
    # the classes from the pixels' colours (a rule fitted on these views): the same surfaces, so nearly the same
    # occupancy, but classes no better than the rendered ones
    r = subprocess.run([sys.executable, "diagnostics/depth_baseline.py", "--data", str(out), "--out", str(tmp_path / "c.json"),
                        "--colour-fit", str(out), "--bins", "8", "--every", "1"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    col = json.loads((tmp_path / "c.json").read_text())
    assert col["classes"].startswith("colour rule, 8^3 bins") and res["classes"] == "rendered"
    for key in ("4x15x15", "8x30x30", "16x60x60"):
        assert abs(col[key]["iou"] - res[key]["iou"]) < 10 and 0 < col[key]["miou"] < res[key]["miou"], (col[key], res[key])


def test_visibility_marks_what_the_views_reach(scan, rendered, label_maker):
    """The free space around the camera is observed; some occupied cells are occluded (behind walls, inside
    furniture); the cells under the rig's lowest view are outside every view."""
    from ver_sim.geometry import GridSpec

    vid, vw = rendered
    spec = GridSpec(shape=(16, 60, 60))
    centre = scan.viewpoint_position(vid)
    vis = fusion.visibility(vw, centre, spec)
    gt = label_maker.at(centre, (spec,)).occupancy[spec.key()]
    xs, ys, zs = spec.axis_centres()
    near = (np.abs(zs)[:, None, None] < 0.6) & (np.hypot(xs[None, None, :], ys[None, :, None]) < 1.0)
    free_near = near & (gt == 0)
    assert free_near.sum() > 20 and (vis[free_near] == fusion.OBSERVED).mean() > 0.9
    solid = (gt > 0) & (gt != 255)
    assert (vis[solid] == fusion.OCCLUDED).sum() > 100
    below = vis[:, 28:32, 28:32][:3]               # straight down, under the camera: no view looks there
    assert (below == fusion.OUTSIDE).all()


# ---- point-accumulation labels (paper §3.4) ------------------------------------------------------------


def _agreement(mesh_occ, acc_occ, mask):
    """(IoU of the occupied cells, share of the accumulated cells the mesh labels occupy, class agreement on
    the cells both occupy), over the cells of `mask`."""
    om = (mesh_occ > 0) & (mesh_occ != 255) & mask
    oa = (acc_occ > 0) & (acc_occ != 255) & mask
    both = om & oa
    return both.sum() / (om | oa).sum(), both.sum() / oa.sum(), (mesh_occ[both] == acc_occ[both]).mean()


def test_accumulated_labels_agree_with_the_mesh_labels_where_the_views_see(scan, rendered, label_maker):
    """On observed cells the two label methods agree (occupancy and class); turning every camera one heading
    step breaks the agreement, so the accumulation does use the cameras."""
    from ver_sim.geometry import GridSpec
    from ver_sim.labels import LabelMaker

    vid, vw = rendered
    spec = GridSpec(shape=(16, 60, 60))
    centre = scan.viewpoint_position(vid)
    acc = LabelMaker(scan, method="accumulate")
    a = acc.viewpoint(vid, (spec,), vw).occupancy[spec.key()]
    m = label_maker.viewpoint(vid, (spec,)).occupancy[spec.key()]
    seen = fusion.visibility(vw, centre, spec) == fusion.OBSERVED
    iou, precision, agree = _agreement(m, a, seen)
    assert iou > 0.75 and precision > 0.9 and agree > 0.9, (iou, precision, agree)
    iou_all, _, _ = _agreement(m, a, np.ones_like(seen))
    assert iou_all < iou          # the mesh labels are amodal: occluded walls and interiors too
    wrong = dict(vw, extrinsic_cv=np.roll(vw["extrinsic_cv"], 1, axis=0))
    w = acc.viewpoint(vid, (spec,), wrong).occupancy[spec.key()]
    assert _agreement(m, w, seen)[0] < 0.5


def test_accumulation_fills_seen_objects_amodally_and_boxes_them_by_their_points(scan, rendered, label_maker):
    from ver_sim.geometry import GridSpec, box3d_iou
    from ver_sim.labels import LabelMaker

    vid, vw = rendered
    spec = GridSpec(shape=(32, 120, 120))
    centre = scan.viewpoint_position(vid)
    a = LabelMaker(scan, method="accumulate").viewpoint(vid, (spec,), [vw])
    pts, cls = fusion.view_points(vw)
    surface = fusion.surface_occupancy(pts, cls, centre, spec)
    occ = a.occupancy[spec.key()]
    assert ((occ > 0) & (occ != 255)).sum() > (surface > 0).sum()      # the boxes' empty cells filled
    m = label_maker.viewpoint(vid, (spec,))
    assert len(a.boxes) >= 1 and set(a.box_instances) <= set(m.box_instances)   # only seen objects
    for i, inst in enumerate(a.box_instances):
        j = list(m.box_instances).index(inst)
        assert a.box_classes[i] == m.box_classes[j]
        assert box3d_iou(a.boxes[i:i + 1], m.boxes[j:j + 1])[0, 0] > 0.5, inst


def test_accumulation_needs_the_views(scan):
    from ver_sim.labels import LabelMaker

    with pytest.raises(ValueError, match="views"):
        LabelMaker(scan, method="accumulate").viewpoint(scan.graph.viewpoints[0])
    with pytest.raises(ValueError, match="method"):
        LabelMaker(scan, method="lidar")
