"""The box head seeded from a centre heatmap (model.det_seeds=heatmap, CenterPoint / TransFusion): the heatmap
labels, the seeds and their classes, TransFusion's score, and the model end to end."""
import math

import pytest
import torch

from ver_model.config import load_config
from ver_model.heads.query import centre_heatmap_targets, heatmap_seeds, transfusion_scores
from ver_model.perception import VERPerception

LO, HI = torch.tensor([-6.0, -6.0, -1.5]), torch.tensor([6.0, 6.0, 2.0])
SHAPE = (8, 30, 30)                                   # (Z, Y, X): 0.4 m cells in x and y, 0.4375 m in z


def _cell_centre(ix, iy, iz):
    n = torch.tensor([SHAPE[2], SHAPE[1], SHAPE[0]], dtype=torch.float32)
    return LO + (torch.tensor([ix, iy, iz], dtype=torch.float32) + 0.5) * (HI - LO) / n


def test_heatmap_labels_peak_at_each_centre_in_its_class_only():
    a = torch.cat([_cell_centre(20, 10, 3) + 0.1, torch.tensor([1.2, 0.4, 0.8, 0.0])])   # 3 x 1 cells, off-centre
    b = torch.cat([_cell_centre(5, 25, 1), torch.tensor([0.4, 0.4, 0.4, 0.0])])
    out = torch.cat([torch.tensor([9.0, 9.0, 0.0]), torch.tensor([0.4, 0.4, 0.4, 0.0])])  # centre outside: no label
    none = (torch.zeros(0, dtype=torch.long), torch.zeros(0, 7))
    targets = [(torch.tensor([3, 7, 3]), torch.stack([a, b, out])), none]
    hm = centre_heatmap_targets(targets, 11, SHAPE, LO, HI)
    assert hm.shape == (2, 11, *SHAPE)
    assert hm[1].abs().sum() == 0                                        # no boxes, no heat
    assert hm[0, 3, 3, 10, 20] == 1 and hm[0, 7, 1, 25, 5] == 1          # value 1 at the cell of each centre
    assert hm[0].eq(1).sum() == 2                                        # and nowhere else
    assert hm[0, [0, 1, 2, 4, 5, 6, 8, 9, 10]].abs().sum() == 0          # only the boxes' classes carry heat
    # sigma per axis (extent in cells + 1) / 6: x 4 / 6 cells, y (1 + 1) / 6 -> floor 0.5
    assert math.isclose(float(hm[0, 3, 3, 10, 21]), math.exp(-0.5 * (6 / 4) ** 2), rel_tol=1e-5)
    assert math.isclose(float(hm[0, 3, 3, 11, 20]), math.exp(-0.5 * 4), rel_tol=1e-5)
    # a yaw of 90 degrees swaps the footprint's extents
    r = a.clone()
    r[6] = math.pi / 2
    hr = centre_heatmap_targets([(torch.tensor([3]), r[None])], 11, SHAPE, LO, HI)
    assert math.isclose(float(hr[0, 3, 3, 11, 20]), math.exp(-0.5 * (6 / 4) ** 2), rel_tol=1e-4)
    # two boxes of one class: the maximum, not the sum
    two = centre_heatmap_targets([(torch.tensor([3, 3]), torch.stack([a, a]))], 11, SHAPE, LO, HI)
    assert torch.equal(two[0, 3], centre_heatmap_targets([(torch.tensor([3]), a[None])], 11, SHAPE, LO, HI)[0, 3])


def test_seeds_are_the_classwise_peaks_best_first_with_their_class_and_heat():
    logits = torch.full((1, 11, *SHAPE), -8.0)
    logits[0, 2, 3, 10, 20] = 2.0                        # a strong peak of class 2
    logits[0, 2, 3, 10, 21] = 1.0                        # its shoulder: suppressed, not a second seed
    logits[0, 9, 3, 10, 20] = 0.0                        # the same cell, class 9: a seed of its own
    logits[0, 5, 6, 2, 4] = -1.0
    refs, cls, heat = heatmap_seeds(logits, 4)
    assert cls[0, :3].tolist() == [2, 9, 5]
    cells = (refs[0] * torch.tensor([30.0, 30.0, 8.0]) - 0.5).round().long().tolist()
    assert cells[:3] == [[20, 10, 3], [20, 10, 3], [4, 2, 6]]
    assert torch.allclose(heat[0, :3], torch.sigmoid(torch.tensor([2.0, 0.0, -1.0])))
    assert cells[3] != [21, 10, 3] or cls[0, 3] != 2      # the shoulder comes after every peak of every class
    with pytest.raises(ValueError, match="seeds asked"):
        heatmap_seeds(logits, 11 * 8 * 30 * 30 + 1)


def test_transfusion_score_is_the_seed_class_times_its_heat():
    logits = torch.tensor([[[0.0, 2.0, -1.0], [1.0, 0.0, 0.0]]])
    s = torch.sigmoid(transfusion_scores(logits, torch.tensor([[0, 1]]), torch.tensor([[0.5, 0.8]])))
    assert torch.allclose(s[0, 0], torch.tensor([0.25, 0.0, 0.0]), atol=1e-4)
    assert torch.allclose(s[0, 1], torch.tensor([0.0, 0.4, 0.0]), atol=1e-4)


def _seeded_model():
    from tests.test_perception import _batch

    cfg = load_config("tiny", ["model.det_seeds=heatmap"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    return cfg, model, batch


def test_the_model_seeds_from_its_heatmap_and_trains_it():
    cfg, model, batch = _seeded_model()
    out = model(batch)
    assert len(out["centre_heatmaps"]) == len(model.box_levels)
    assert out["det_refs"].shape == (1, cfg.model.det_queries, 3)
    p = torch.sigmoid(out["det_logits"])                  # one class per query, the seed's
    assert ((p > 1e-4).sum(-1) <= 1).all()
    loss, parts = model.loss(out, batch)
    assert parts["centre_heatmap"] > 0
    loss.backward()
    assert model.centre.net[-1].weight.grad.abs().sum() > 0
    assert model.det.seed_cls.weight.grad.abs().sum() > 0              # the class embedding is trained
    with pytest.raises(ValueError, match="seed_classes"):
        model.det(out["volumes"][-1], out["det_refs"])


def test_a_few_steps_on_one_batch_put_the_first_seed_on_the_object():
    """The heatmap learns: after training on one batch, the best seed of the finest level is within a cell of a
    labelled box's centre, in the box's class (it starts elsewhere)."""
    cfg, model, batch = _seeded_model()
    cls, boxes = batch["targets"][0]
    assert len(boxes), "the test batch needs a box"
    shape = model.shapes[-1]
    n = torch.tensor([shape[2], shape[1], shape[0]], dtype=torch.float32)

    def first_seed():
        with torch.no_grad():
            out = model(batch)
        return out["det_refs"][0, 0] * (HI - LO) + LO, int(out["det_logits"][0, 0].argmax())

    def near(pos, k):
        return any(int(c) == k and ((pos - b[:3]).abs() <= (HI - LO) / n).all() for c, b in zip(cls, boxes))

    assert not near(*first_seed())
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    model.train()
    for _ in range(40):
        opt.zero_grad()
        loss, _ = model.loss(model(batch), batch)
        loss.backward()
        opt.step()
    model.eval()
    assert near(*first_seed())
