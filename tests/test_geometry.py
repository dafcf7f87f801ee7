import numpy as np
import pytest

from ver_sim import geometry as g


def test_heading_zero_faces_plus_y_and_turns_clockwise():
    assert np.allclose(g.heading_to_direction(0.0), [0, 1, 0])
    assert np.allclose(g.heading_to_direction(np.pi / 2), [1, 0, 0])   # right turn from +y is +x
    assert np.isclose(g.direction_to_heading(np.array([1.0, 0.0])), np.pi / 2)
    assert np.isclose(g.direction_to_heading(np.array([0.0, -1.0])), np.pi)


def test_view_index_matches_the_simulator_36_views():
    h, e = g.view_angles(12, tuple(np.deg2rad([-30, 0, 30])))
    for ix in range(36):     # MatterSim: heading (ix % 12) * 30 deg, elevation (ix // 12 - 1) * 30 deg
        assert np.isclose(h[ix], np.deg2rad((ix % 12) * 30))
        assert np.isclose(e[ix], np.deg2rad((ix // 12 - 1) * 30))
    with pytest.raises(ValueError):
        g.view_angles(12, (0.5, 0.0))


def test_relative_heading_is_positive_to_the_right():
    h, e, d = g.relative_heading_elevation(np.zeros(3), np.array([1.0, 1.0, 0.0]), heading=0.0)
    assert np.isclose(h, np.pi / 4) and np.isclose(e, 0) and np.isclose(d, np.sqrt(2))
    h, e, _ = g.relative_heading_elevation(np.zeros(3), np.array([-1.0, 0.0, 1.0]), heading=0.0, elevation=0.1)
    assert np.isclose(h, -np.pi / 2) and np.isclose(e, np.pi / 4 - 0.1)


def test_known_point_projects_to_the_pixel_centre():
    k = g.intrinsic_from_vfov(640, 480, np.deg2rad(60))
    assert np.isclose(k[0, 0], 240 / np.tan(np.deg2rad(30)))          # 415.69 px as MatterSim
    pos = np.array([1.0, 2.0, 1.5])
    m = g.camera_matrices(pos, np.array([np.pi / 2]), np.array([0.0]), k)
    # a point 3 m straight ahead (+x at heading 90 deg) lands on the principal point
    uv, depth = g.project_points(pos[None] + [[3.0, 0, 0]], k, m["extrinsic_cv"][0])
    assert np.allclose(uv, [[320, 240]]) and np.isclose(depth[0], 3.0)
    # up in the world is up in the image (smaller row), right is right (larger column)
    uv, _ = g.project_points(pos[None] + [[3.0, -0.5, 0.4]], k, m["extrinsic_cv"][0])
    assert uv[0, 0] > 320 and uv[0, 1] < 240


def test_backprojection_inverts_projection():
    k = g.intrinsic_from_vfov(32, 24, np.deg2rad(60))
    m = g.camera_matrices(np.array([0.3, -1.0, 1.4]), np.array([0.7]), np.array([-0.4]), k)
    depth = np.full((24, 32), 2.5)
    world = g.backproject_depth(depth, k, m["extrinsic_cv"][0])
    uv, d = g.project_points(world.reshape(-1, 3), k, m["extrinsic_cv"][0])
    cols, rows = np.meshgrid(np.arange(32) + 0.5, np.arange(24) + 0.5)
    assert np.allclose(uv, np.stack([cols, rows], -1).reshape(-1, 2)) and np.allclose(d, 2.5)


def test_cam2world_gl_is_the_opencv_pose_with_y_and_z_flipped():
    m = g.camera_matrices(np.array([1.0, 2.0, 3.0]), np.array([0.3]), np.array([0.2]), np.eye(3))
    e = np.vstack([m["extrinsic_cv"][0], [0, 0, 0, 1]])
    assert np.allclose(np.diag([1, -1, -1, 1]) @ np.linalg.inv(m["cam2world_gl"][0]), e)


def test_grid_cell_centres_follow_the_convention():
    spec = g.GridSpec(shape=(4, 15, 15))
    xs, ys, zs = spec.axis_centres()
    assert np.isclose(xs[0], -6 + 0.4) and np.isclose(zs[-1], 2.0 - 3.5 / 8)
    assert tuple(spec.point_to_index(np.array([0.0, 0.0, 0.0]))) == (1, 7, 7)
    assert [s.shape for s in g.VER_LEVELS] == [(4, 15, 15), (8, 30, 30), (16, 60, 60), (32, 120, 120)]


def test_box_iou_of_identical_rotated_and_disjoint_boxes():
    a = np.array([[0, 0, 0, 2, 1, 1, 0.0]])
    assert np.isclose(g.box3d_iou(a, a)[0, 0], 1.0)
    b = np.array([[0, 0, 0, 1, 2, 1, np.pi / 2]])          # the same box turned by 90 degrees
    assert np.isclose(g.box3d_iou(a, b)[0, 0], 1.0)
    c = np.array([[1, 0, 0, 2, 1, 1, 0.0]])                 # half overlap: 1 / 3
    assert np.isclose(g.box3d_iou(a, c)[0, 0], 1 / 3)
    d = np.array([[5, 0, 0, 2, 1, 1, 0.3]])
    assert g.box3d_iou(a, d)[0, 0] == 0 and g.box3d_iou(a, d, generalized=True)[0, 0] < 0


def test_box_from_points_recovers_a_rotated_box():
    box = np.array([1.0, -2.0, 0.5, 2.0, 0.6, 1.0, 0.4])
    pts = g.box_corners(box[None])[0]
    fit = g.box_from_points(pts)
    assert np.isclose(g.box3d_iou(box[None], fit[None])[0, 0], 1.0, atol=1e-6)
