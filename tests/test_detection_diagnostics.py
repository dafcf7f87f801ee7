"""The detection diagnostic of eval_perception: how many ground-truth boxes some query's box overlaps."""
import numpy as np


def test_boxes_localised_counts_the_ground_truth_some_query_overlaps():
    from ver_model.perception_metrics import boxes_localised

    gt = np.array([[0, 0, 1, 4, 3, 2.5, 0.1], [6, 6, 0.5, 1, 1, 1, 0.0]])
    shifted = gt[0] + np.array([2 * np.cos(0.1), 2 * np.sin(0.1), 0, 0, 0, 0, 0])   # half its length: IoU 1/3
    far = gt[1] + np.array([20, 0, 0, 0, 0, 0, 0])
    queries = np.stack([shifted, far, far])
    assert boxes_localised(queries, gt, 0.25) == 1                   # the first box only, by one query
    assert boxes_localised(queries, gt, 0.5) == 0
    assert boxes_localised(np.stack([shifted, gt[1]]), gt, 0.25) == 2
    assert boxes_localised(queries, gt[:0]) == 0 and boxes_localised(queries[:0], gt) == 0


def test_boxes_seeded_counts_the_ground_truth_a_reference_point_lies_in():
    from ver_model.perception_metrics import boxes_seeded

    gt = np.array([[0, 0, 1, 4, 3, 2.5, np.pi / 2], [6, 6, 0.5, 1, 1, 1, 0.0]])
    inside_rotated = [0.0, 1.9, 1.0]           # 1.9 m along y is inside the first box only because it is turned 90 deg
    outside_rotated = [1.9, 0.0, 1.0]
    assert boxes_seeded(np.array([inside_rotated]), gt) == 1
    assert boxes_seeded(np.array([outside_rotated]), gt) == 0
    assert boxes_seeded(np.array([inside_rotated, [6.2, 5.8, 0.9], [6.1, 6.1, 0.4]]), gt) == 2   # each box once
    assert boxes_seeded(np.zeros((0, 3)), gt) == 0 and boxes_seeded(np.array([inside_rotated]), gt[:0]) == 0


def test_diag_boxes_measures_the_best_query_box_of_each_ground_truth_box():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from diag_boxes import box_errors

    gt = np.array([[1.0, 2.0, 0.5, 2.0, 1.0, 1.0, 0.0]])
    # the best query: 0.3 m off in x and 0.1 m in z, twice as long, turned a half turn (the same box) plus 10 deg
    best = [1.3, 2.0, 0.6, 4.0, 1.0, 1.0, np.pi + np.radians(10)]
    far = [5.0, -4.0, 0.5, 1.0, 1.0, 1.0, 0.0]
    (row,) = box_errors(np.array([far, best]), gt, np.array([[1.0, 2.5, 0.5], [9.0, 9.0, 0.0]]))
    assert row[0] > 0.25
    assert np.allclose(row[1:9], [0.3, 0.1, np.log(2), 0, 0, 10, 0.5, np.hypot(0.3, 0.1)], atol=1e-6)
    (row,) = box_errors(np.array([far, best]), gt, None)
    assert np.isnan(row[7]) and np.isnan(row[9]) and np.isnan(row[10])
    # the best query names the box's class 3; only the start point at (1.0, 2.5) lies inside the box
    refs = np.array([[1.0, 2.5, 0.5], [9.0, 9.0, 0.0]])
    (row,) = box_errors(np.array([far, best]), gt, refs, np.array([0, 3]), np.array([3]), np.array([5, 3]))
    assert row[9] == 1 and row[10] == 0                 # the right class; the seed inside is of class 5, not 3
    (row,) = box_errors(np.array([far, best]), gt, refs, np.array([3, 0]), np.array([3]), np.array([3, 5]))
    assert row[9] == 0 and row[10] == 1
