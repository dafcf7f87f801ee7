"""Ground truth from geometry: the invariants a user relies on."""
import numpy as np

from ver_sim import geometry
from ver_sim.categories import CLASS_ID, EMPTY, FLOOR_ID, IGNORE, OBJECT_CLASSES
from ver_sim.labels import LabelMaker, _reduce_occupied, build_scene_grid
from ver_sim.scene.scan import Scan

SOLID = {CLASS_ID[c] for c in ("bed", "cabinet", "counter")}   # whose box centre is inside matter (a sofa's is above the seat)


def test_the_voxel_at_a_solid_objects_centre_carries_its_class(scan, label_maker):
    objs = [o for o in scan.objects if o.class_id in SOLID]
    assert len(objs) >= 3
    got = label_maker.grid.lookup(np.stack([o.box[:3] for o in objs]))
    assert np.array_equal(got, [o.class_id for o in objs])


def test_objects_are_filled_amodally(scan, label_maker):
    # a cabinet is a closed box: the voxels inside its box (1 voxel in from every face) are all cabinet
    cab = next(o for o in scan.objects if o.class_id == CLASS_ID["cabinet"])
    b = cab.box.copy()
    b[3:6] -= 4 * label_maker.res
    pts = geometry.box_corners(b[None])[0]
    lin = np.linspace(0, 1, 5)
    inner = pts.min(0) + (pts.max(0) - pts.min(0)) * np.stack(np.meshgrid(lin, lin, lin), -1).reshape(-1, 3)
    inner = inner[geometry.points_in_boxes(inner, b[None])[:, 0]]
    assert (label_maker.grid.lookup(inner) == CLASS_ID["cabinet"]).all()


def test_the_floor_under_every_viewpoint_and_the_empty_camera_cell(scan, label_maker):
    for vid in scan.graph.viewpoints:
        p = scan.viewpoint_position(vid)
        assert label_maker.grid.lookup(np.array([p[0], p[1], -0.02])) == FLOOR_ID
        lab = label_maker.viewpoint(vid)
        for key, occ in lab.occupancy.items():
            spec = lab.grids[key]
            iz, iy, ix = spec.point_to_index(np.zeros(3))
            if spec.cell_size.max() > 0.25:           # a 0.4 m cell may hold a door frame or a sofa's foot
                continue
            assert occ[iz, iy, ix] == EMPTY, (vid, key)                       # the camera's cell
            if p[2] + spec.lo[2] > -label_maker.res / 2:
                continue     # the floor's top (z = 0) within half a scene voxel of the grid's bottom: sampled out
            iz0, _, _ = spec.point_to_index(np.array([0.0, 0.0, -p[2] + 1e-3]))
            assert occ[max(iz0, 0), iy, ix] == FLOOR_ID, (vid, key)           # under the feet


def test_no_viewpoint_is_inside_an_object_or_a_wall(scan, label_maker):
    for vid in scan.graph.viewpoints:
        p = scan.viewpoint_position(vid)
        column = np.array([[p[0], p[1], z] for z in np.arange(0.1, 1.9, 0.05)])
        assert (label_maker.grid.lookup(column) == EMPTY).all(), vid


def test_boxes_agree_with_the_house_boxes_after_the_frame_change(scan, label_maker):
    n = 0
    for vid in scan.graph.viewpoints[:10]:
        lab = label_maker.viewpoint(vid)
        p = scan.viewpoint_position(vid)
        for b, c, i in zip(lab.boxes, lab.box_classes, lab.box_instances):
            o = scan.house.objects[i]
            want = geometry.box_from_obb(o.centre, o.axes, o.radii)
            assert np.allclose(b[:3] + p, want[:3]) and np.allclose(b[3:6], want[3:6])
            assert np.isclose(geometry.wrap_angle(b[6] - want[6]), 0)
            assert c == scan.objects[i].class_id and c in OBJECT_CLASSES
            assert scan.objects[i].region == lab.region     # the room's objects, occluded ones included
            n += 1
    assert n > 0


def test_layout_is_the_room_cuboid_in_the_volume_frame(scan, label_maker, houses):
    h = houses[0]
    vid = scan.graph.viewpoints[0]
    lab = label_maker.viewpoint(vid)
    room = h.plan.rooms[lab.region]
    p = scan.viewpoint_position(vid)
    assert room.x0 <= p[0] <= room.x1 and room.y0 <= p[1] <= room.y1
    cx, cy, cz, dx, dy, dz, yaw = lab.layout
    assert np.isclose(cx + p[0], (room.x0 + room.x1) / 2) and np.isclose(cy + p[1], (room.y0 + room.y1) / 2)
    assert {round(dx, 6), round(dy, 6)} == {round(room.x1 - room.x0, 6), round(room.y1 - room.y0, 6)}
    assert np.isclose(dz, h.plan.height) and np.isclose(cz + p[2], h.plan.height / 2)


def test_levels_have_the_requested_shapes_and_agree_with_each_other(scan, label_maker):
    lab = label_maker.viewpoint(scan.graph.viewpoints[1])
    assert set(lab.occupancy) == {"4x15x15", "8x30x30", "16x60x60", "32x120x120", "35x120x120"}
    fine, coarse = lab.occupancy["32x120x120"], lab.occupancy["16x60x60"]
    blocks = fine.reshape(16, 2, 60, 2, 60, 2).transpose(0, 2, 4, 1, 3, 5).reshape(16, 60, 60, 8)
    assert np.array_equal(coarse != EMPTY, (blocks != EMPTY).any(-1))
    # any grid is served: a sampled coarse level equals the pooled one where they share the rule
    direct = label_maker.occupancy(scan.viewpoint_position(scan.graph.viewpoints[1]), geometry.GridSpec(shape=(16, 60, 60)))
    assert np.mean(direct == coarse) > 0.97


def test_reduction_takes_the_majority_of_occupied_samples():
    s = np.array([[0, 0, 0, 0], [0, 6, 6, 7], [0, 0, 0, 9], [IGNORE, IGNORE, 7, 0]], dtype=np.uint8)
    assert _reduce_occupied(s).tolist() == [0, 6, 9, IGNORE]


def _tiny_scan(tmp_path, category_ids):
    """Two boxes in a real-format file: a wall (category 1) and a second box whose faces carry
    `category_ids` (e.g. -1, unlabelled)."""
    from ver_sim.scene.connectivity import Connectivity, write_connectivity
    from ver_sim.scene.house import Category, House, HouseObject, Segment, write_house
    from ver_sim.scene.ply import SegmentationMesh, write_ply
    from ver_sim.scene.primitives import Part, part_mesh

    parts = [Part("box", (0, 0, 1), (2, 0.2, 2), (200, 200, 200)), Part("box", (0, 0.3, 1), (2, 0.4, 2), (90, 90, 90))]
    vs, ns, fs, seg, cat, mat = [], [], [], [], [], []
    off = 0
    for k, p in enumerate(parts):
        v, n, f = part_mesh(p)
        vs.append(v), ns.append(n), fs.append(f + off)
        off += len(v)
        seg.append(np.full(len(f), k)), mat.append(np.full(len(f), 10 + k))
        cat.append(np.full(len(f), 1 if k == 0 else category_ids))
    mesh = SegmentationMesh(np.concatenate(vs).astype(np.float32), np.concatenate(ns).astype(np.float32),
                            np.zeros((off, 2), np.float32), np.full((off, 3), 128, np.uint8),
                            np.concatenate(fs).astype(np.int32), np.concatenate(mat).astype(np.int32),
                            np.concatenate(seg).astype(np.int32), np.concatenate(cat).astype(np.int32))
    objs = [HouseObject(0, -1, 0, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([1, 0.1, 1])),
            HouseObject(1, -1, -1, np.array([0, 0.3, 1.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([1, 0.2, 1]))]
    segs = [Segment(k, k, 10 + k, 1.0, np.zeros(3), np.zeros(6)) for k in range(2)]
    cats = [Category(0, 1, "wall", 1, "wall"), Category(1, 2, "picture", 6, "picture")]
    house = House("tiny", "-", np.array([-1, -1, 0, 1, 1, 2.0]), categories=cats,
                  objects=objs, segments=segs)
    seg_dir = tmp_path / "v1" / "scans" / "tiny" / "house_segmentations"
    write_house(house, seg_dir / "tiny.house")
    write_ply(mesh, seg_dir / "tiny.ply")
    pose = geometry.pose_from_position(np.array([0, -2.0, 1.5]))
    write_connectivity(Connectivity(["vp0"], pose[None], np.ones(1, bool), np.zeros((1, 1), bool), np.zeros((1, 1), bool),
                                    np.array([1.5])), tmp_path / "connectivity" / "tiny_connectivity.json")
    return Scan.load(tmp_path, "tiny")


def test_unlabelled_surfaces_take_the_nearest_label(tmp_path):
    scan = _tiny_scan(tmp_path, category_ids=-1)
    grid = build_scene_grid(scan)
    # the unlabelled box touches the wall: its surface voxels become wall, none is left unlabelled
    assert grid.lookup(np.array([[0, 0.5, 1.0], [0.9, 0.5, 1.9], [0, 0.3, 1.0]])).tolist() == [1, 1, EMPTY]
    assert set(np.unique(grid.labels)) == {EMPTY, 1}


def test_categories_outside_our_classes_are_ignored(tmp_path):
    scan = _tiny_scan(tmp_path, category_ids=2)          # mapping 2 = 'picture', not one of ours
    grid = build_scene_grid(scan)
    assert grid.lookup(np.array([[0, 0.5, 1.0], [0, -0.1, 1.0]])).tolist() == [IGNORE, 1]
    lm = LabelMaker(scan, cache_dir=tmp_path / "cache")
    again = LabelMaker(scan, cache_dir=tmp_path / "cache")        # read back from the cache
    assert np.array_equal(lm.grid.labels, again.grid.labels) and list((tmp_path / "cache").glob("*.npz"))


def test_the_scene_grid_is_the_same_counted_in_small_chunks(scan, monkeypatch):
    """build_scene_grid votes a chunk of samples at a time and sums the counts: with chunks of a few thousand
    samples (hundreds of them) it is the grid of chunks of two million."""
    from ver_sim import labels

    whole = labels.build_scene_grid(scan)
    chunks = labels.surface_chunks
    monkeypatch.setattr(labels, "surface_chunks", lambda v, f, spacing: chunks(v, f, spacing, size=5000))
    assert sum(1 for _ in labels.surface_chunks(scan.mesh.vertices, scan.mesh.faces, 0.025)) > 100
    parts = labels.build_scene_grid(scan)
    np.testing.assert_array_equal(parts.labels, whole.labels)
    assert (whole.labels != 0).sum() > 1000
