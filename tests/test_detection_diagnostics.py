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
    from ver_model.diagnostics import box_errors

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


def test_decode_detections_top_class_or_every_class():
    import torch

    from ver_model.train.perception import decode_detections

    p = torch.tensor([[0.9, 0.2], [0.04, 0.03], [0.3, 0.6]])           # 3 queries, 2 classes
    logits, boxes = torch.logit(p), torch.arange(21.0).reshape(3, 7)
    b, c, s = decode_detections(logits, boxes, 0.05)
    assert np.array_equal(c, [0, 1]) and np.allclose(s, [0.9, 0.6]) and np.array_equal(b, boxes[[0, 2]].numpy())
    b, c, s = decode_detections(logits, boxes, 0.0)
    assert np.array_equal(c, [0, 0, 1]) and len(b) == 3
    b, c, s = decode_detections(logits, boxes, 0.05, per_class=True)   # queries 0 and 2, each for both classes
    assert np.array_equal(c, [0, 1, 0, 1]) and np.allclose(s, [0.9, 0.2, 0.3, 0.6])
    assert np.array_equal(b, boxes[[0, 0, 2, 2]].numpy())


def test_average_precision_never_falls_when_lower_scored_detections_are_added():
    from ver_model.perception_metrics import DetectionMetric

    rng = np.random.default_rng(0)
    gt = np.array([[0, 0, 0.5, 1, 1, 1, 0.0], [3, 0, 0.5, 1, 1, 1, 0.0], [6, 0, 0.5, 1, 1, 1, 0.0]])
    preds = gt[[0, 1, 2, 0]] + np.array([[0.1, 0, 0, 0, 0, 0, 0], [2.0, 2.0, 0, 0, 0, 0, 0], [0, 0.1, 0, 0, 0, 0, 0],
                                         [0, 0, 0, 0, 0, 0, 0]])
    scores = np.array([0.9, 0.8, 0.3, 0.02])        # a hit, a miss, a hit, a duplicate of the first box
    aps = []
    for thr in (0.5, 0.05, 0.0):
        m = DetectionMetric(0.25)
        k = scores >= thr
        m.add("vp", preds[k], np.zeros(k.sum(), int), scores[k], gt, np.zeros(3, int))
        aps.append(m.compute()["map"])
    assert np.isclose(aps[0], 100 / 3) and np.isclose(aps[1], aps[2]) and aps[1] > aps[0]   # 1/3 recall at 1; 2/3 at 2/3
    assert np.isclose(aps[1], 100 * (1 / 3 + 1 / 3 * 2 / 3))
    for _ in range(20):                              # random detections appended below the rest never lower AP
        extra = gt[rng.integers(0, 3, 5)] + np.c_[rng.normal(0, 0.4, (5, 2)), np.zeros((5, 5))]
        m1, m2 = DetectionMetric(0.25), DetectionMetric(0.25)
        m1.add("vp", preds, np.zeros(4, int), scores, gt, np.zeros(3, int))
        m2.add("vp", np.r_[preds, extra], np.zeros(9, int), np.r_[scores, rng.uniform(0, 0.01, 5)], gt, np.zeros(3, int))
        assert m2.compute()["map"] >= m1.compute()["map"] - 1e-9
