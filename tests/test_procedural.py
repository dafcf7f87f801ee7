"""Invariants of the procedural houses (20 houses of seed 0)."""
import numpy as np
import pytest

from ver_sim import geometry
from ver_sim.categories import CLASS_NAMES, OBJECT_CLASSES, class_from_mpcat40
from ver_sim.graph import NavGraph
from ver_sim.scene.procedural import generate_house, to_formats

N_HOUSES = 20


@pytest.fixture(scope="module")
def twenty():
    out = []
    for i in range(N_HOUSES):
        h = generate_house(0, i)
        out.append((h, *to_formats(h)))
    return out


def _boxes(house, keep):
    objs = [o for o in house.objects if keep(house.categories[o.category].mpcat40_name)]
    return np.array([geometry.box_from_obb(o.centre, o.axes, o.radii) for o in objs]).reshape(-1, 7), objs


def test_same_seed_gives_byte_identical_files(tmp_path, houses):
    import subprocess
    import sys

    for d in ("a", "b"):
        subprocess.run([sys.executable, "scripts/make_scenes.py", "--out", str(tmp_path / d), "--houses", "2", "--seed", "7"],
                       check=True, capture_output=True)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    seg = [f for f in files_a if "matterport_mesh" not in f.parts and f.name != ".ver-output.json"]    # the marker
    textured = [f for f in files_a if "matterport_mesh" in f.parts]
    assert files_a == files_b and len(seg) == 2 * 3 + 1          # .house, .ply, connectivity each; scans.txt
    assert {f.suffix for f in textured} == {".obj", ".mtl", ".jpg"} and sum(f.suffix == ".obj" for f in textured) == 2
    for f in files_a:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert generate_house(0, 0).scan == houses[0].scan


def test_houses_have_3_to_8_rooms_of_matterport_kinds(twenty):
    for h, house, _, _ in twenty:
        assert 3 <= len(h.plan.rooms) <= 8
        assert {r.label for r in house.regions} <= set("abcdefghijklmnoprstuvwxyzBCDSZ-")
        assert "l" in {r.label for r in house.regions}


def test_every_object_class_appears_in_twenty_houses(twenty):
    seen = set()
    for _, house, _, _ in twenty:
        seen |= {class_from_mpcat40(house.categories[o.category].mpcat40_index) for o in house.objects}
    missing = [CLASS_NAMES[c] for c in range(1, 17) if c not in seen]
    assert not missing


def test_every_face_belongs_to_one_object_of_its_category(twenty):
    for _, house, mesh, _ in twenty:
        assert mesh.segment_id.min() >= 0 and mesh.segment_id.max() < len(house.objects)
        seg_obj = {s.id: s.object for s in house.segments}
        assert all(seg_obj[m] == s for m, s in zip(mesh.material_id[::97], mesh.segment_id[::97]))
        obj_cat = np.array([house.categories[o.category].mapping_index for o in house.objects])
        assert np.array_equal(obj_cat[mesh.segment_id], mesh.category_id)


def test_nothing_intersects_a_wall_or_another_object(twenty):
    furniture = lambda c: class_from_mpcat40_name(c) in OBJECT_CLASSES   # noqa: E731
    shrink = np.array([0, 0, 0, 0.02, 0.02, 0.02, 0])                    # touching is allowed
    for h, house, _, _ in twenty:
        fb, _ = _boxes(house, furniture)
        wb, _ = _boxes(house, lambda c: c == "wall")
        iou_ff = geometry.box3d_iou(fb - shrink, fb - shrink)
        np.fill_diagonal(iou_ff, 0)
        assert iou_ff.max() == 0, h.scan
        # wall objects are unions of pieces: test the furniture against each wall piece's box
        pieces = np.array([[*p.centre, *p.size, p.yaw] for o in h.objects if o.category == "wall" for p in o.parts])
        assert geometry.box3d_iou(fb - shrink, pieces - shrink).max() == 0, h.scan
        assert len(wb)


def class_from_mpcat40_name(name):
    from ver_sim.categories import MPCAT40_INDEX

    return class_from_mpcat40(MPCAT40_INDEX[name])


def test_navigation_graphs_are_connected_and_sized_like_the_real_ones(twenty):
    degrees = []
    for h, house, _, conn in twenty:
        g = NavGraph(conn)
        assert g.is_connected(), h.scan
        assert 20 <= len(g.viewpoints) <= 60
        assert max(g.graph.edges[e]["weight"] for e in g.graph.edges) <= 3.5 + 1e-6
        assert np.array_equal(conn.unobstructed, conn.unobstructed.T) and not conn.unobstructed.diagonal().any()
        degrees.append(g.mean_degree())
        # viewpoints about 1.3 m apart (Poisson-disc; the three real scans: median 0.95-1.30 m); bridging
        # waypoints may come closer, rarely
        p = conn.positions
        nn = (np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(len(p)) * 99).min(1)
        assert 1.25 <= np.median(nn) <= 2.5 and np.mean(nn < 1.0) < 0.25, h.scan
    # real graphs: 4.06 (reference/vln_formats.md §2.1), 3.90 over the three scans of shared/data/mp3d, none
    # below 3.77; sparse graphs make navigation a corridor walk
    assert 3.6 <= np.mean(degrees) <= 5.0 and min(degrees) >= 2.8, (np.mean(degrees), min(degrees))


def test_no_edge_walks_through_a_common_neighbour(twenty):
    """An edge i-j passing within PASS_THROUGH of a viewpoint joined to both is two hops made one: a
    shortest path may take either (on the graphs of before, 22% of the steps of random shortest paths
    had such a tie within 5 cm; real scans 4.6%, docs/notebook/RESULTS.md). None is left; the rule itself
    on a hand-made graph: a line a-b-c with b 5 cm off it, and d 1 m off."""
    from ver_sim.scene.viewpoints import PASS_THROUGH, pass_through

    for h, _, _, conn in twenty:
        adj = conn.unobstructed
        assert not pass_through(conn.positions[:, :2], adj, PASS_THROUGH).any(), h.scan
    pos = np.array([[0.0, 0.0], [1.3, 0.05], [2.6, 0.0], [1.3, 1.0]])
    adj = np.ones((4, 4), dtype=bool) & ~np.eye(4, dtype=bool)
    got = pass_through(pos, adj, 0.1)
    assert got[0, 2] and got[2, 0] and got.sum() == 2                 # a-c only: d is 1 m off the line


def test_poses_follow_the_simulator_convention(twenty):
    for h, _, _, conn in twenty:
        m = conn.poses.reshape(-1, 4, 4)
        assert np.allclose(m[:, 3], [0, 0, 0, 1])
        assert np.allclose(np.linalg.det(m[:, :3, :3]), 1)
        assert np.allclose(conn.positions, h.positions)
        assert np.all((conn.positions[:, 2] > 1.4) & (conn.positions[:, 2] < 1.55))


def test_every_room_and_every_doorway_has_a_viewpoint(twenty):
    for h, house, _, conn in twenty:
        xy = conn.positions[:, :2]
        for r in h.plan.rooms:
            assert np.any((xy[:, 0] > r.x0) & (xy[:, 0] < r.x1) & (xy[:, 1] > r.y0) & (xy[:, 1] < r.y1)), (h.scan, r)
        for w, o in h.plan.doors():
            assert np.min(np.linalg.norm(xy - w.point((o.u0 + o.u1) / 2), axis=1)) < 1e-6


def test_visible_is_true_line_of_sight(twenty):
    for h, _, _, conn in twenty:
        assert conn.visible[conn.unobstructed].all()         # an edge is walked in a straight line
        assert not conn.visible.all()                        # walls hide most of the house
