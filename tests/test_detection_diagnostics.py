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
